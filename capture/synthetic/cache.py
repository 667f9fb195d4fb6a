"""Synthetic captures rendered on demand and cached by their options (for tests and benchmarks).

The cache lives in ``$HOICAP_CACHE`` (default ``~/.cache/hoicap/synthetic``); each
entry is a folder named by the scene and a hash of the resolved options. A
capture is rendered into a temporary folder and renamed into place, so a
parallel reader sees either a whole capture or none.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

from hoicap import __version__

CACHE_VERSION = 1
MOTION_VERSION = 3  #: the motion variants of presets.py (3: even variants wander); bumped when they change


def cache_root() -> Path:
    """``$HOICAP_CACHE`` or ``~/.cache/hoicap/synthetic``."""
    env = os.environ.get("HOICAP_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "hoicap" / "synthetic"


def cache_key(cfg: Any) -> str:
    """A short hash of every option of ``cfg`` (a :class:`SyntheticConfig`) and the generator version."""
    opts = asdict(cfg)
    if not opts.get("follow"):  # captures made before --follow existed keep their key
        opts.pop("follow", None)
    if opts.get("motion") == 0:  # motion variant 0 is the capture made before variants existed: same key
        del opts["motion"]
    else:
        opts["motion_version"] = MOTION_VERSION
    blob = json.dumps({"cfg": opts, "version": __version__, "cache": CACHE_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cached_capture(scene: str, cache_dir: str | Path | None = None, **options: Any) -> Path:
    """The session folder of a synthetic capture of ``scene`` with ``options``, rendering it if needed.

    ``options`` are :class:`~hoicap.capture.synthetic.config.SyntheticConfig` fields
    (``cameras=2, frames=12, width=160, height=120, depth=True, seed=7``, ...);
    ``size="160x120"`` and ``distortion="mild"`` are accepted as on the command line.
    ``cache_dir`` overrides :func:`cache_root`.
    """
    from hoicap.capture.synthetic.config import SyntheticConfig, parse_distortion, parse_size
    from hoicap.capture.synthetic.recorder import render_into

    if "size" in options:
        options["width"], options["height"] = parse_size(options.pop("size"))
    if isinstance(options.get("distortion"), str):
        options["distortion"] = parse_distortion(options["distortion"])
    cfg = SyntheticConfig(scene=scene, **options)
    root = Path(cache_dir) if cache_dir is not None else cache_root()
    final = root / f"{scene}-{cache_key(cfg)}"
    if (final / "session.json").is_file():
        return final
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=root))
    tmp.chmod(0o755)  # mkdtemp makes it private; the session is an ordinary folder
    try:
        render_into(cfg, tmp)
        try:
            os.rename(tmp, final)
        except OSError:  # another process finished first: use its copy
            if not (final / "session.json").is_file():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final
