"""A loopback Hugging Face hub for tests: serves folders as model repositories with the endpoints
``huggingface_hub.snapshot_download`` calls (repo info, recursive tree, HEAD + GET of ``resolve``), so the real
fetching code runs with ``HF_ENDPOINT=http://127.0.0.1:PORT`` and no network."""

from __future__ import annotations

import hashlib
import json
import threading
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import unquote, urlparse

SHA = "0123456789abcdef0123456789abcdef01234567"


def _oid(data: bytes) -> str:
    """git's blob id (what the hub returns as a file's oid)."""
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


@contextmanager
def loopback_hub(repos: dict[str, Path]):
    """Serve ``{repo_id: folder}`` on 127.0.0.1; yields (endpoint URL, list of requested paths)."""
    requests: list[str] = []

    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):  # quiet
            pass

        def _file(self) -> tuple[Path, str] | None:
            path = unquote(urlparse(self.path).path)
            for repo, root in repos.items():
                prefix = f"/{repo}/resolve/"
                if path.startswith(prefix):
                    rel = path[len(prefix):].split("/", 1)[1]
                    f = root / rel
                    return (f, rel) if f.is_file() else None
            return None

        def _send(self, code: int, body: bytes, headers: dict[str, str], head: bool = False) -> None:
            self.send_response(code)
            for k, v in headers.items():
                self.send_header(k, v)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            if not head:
                self.wfile.write(body)

        def _api(self) -> bytes | None:
            path = unquote(urlparse(self.path).path)
            for repo, root in repos.items():
                if path.startswith(f"/api/models/{repo}/revision/"):
                    sib = [{"rfilename": str(p.relative_to(root))} for p in sorted(root.rglob("*")) if p.is_file()]
                    return json.dumps({"id": repo, "modelId": repo, "sha": SHA, "siblings": sib}).encode()
                if path.startswith(f"/api/models/{repo}/tree/"):
                    return json.dumps([{"type": "file", "path": str(p.relative_to(root)), "size": p.stat().st_size,
                                        "oid": _oid(p.read_bytes())} for p in sorted(root.rglob("*"))
                                       if p.is_file()]).encode()
            return None

        def do_HEAD(self) -> None:  # noqa: N802
            self._serve(head=True)

        def do_GET(self) -> None:  # noqa: N802
            self._serve(head=False)

        def _serve(self, head: bool) -> None:
            requests.append(self.path)
            api = self._api()
            if api is not None:
                return self._send(200, api, {"Content-Type": "application/json"}, head)
            got = self._file()
            if got is None:
                return self._send(404, b'{"error": "not found"}', {"Content-Type": "application/json",
                                                                  "X-Error-Code": "EntryNotFound"}, head)
            data = got[0].read_bytes()
            self._send(200, data, {"X-Repo-Commit": SHA, "ETag": f'"{_oid(data)}"',
                                   "Content-Type": "application/octet-stream"}, head)

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", requests
    finally:
        server.shutdown()
        server.server_close()
