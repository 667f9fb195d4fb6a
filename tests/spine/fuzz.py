"""Fuzzing every loader with mutated copies of valid files (issue 24); used by test_fuzz_loaders.py and
bench/fuzz_loaders.py.

A corpus of small valid inputs (a session with depth, confidence, IMU, given poses, a video camera and ground
truth; a scan with points, masks, depth and a condition clip; a clip with its reference and video; a mask
folder; evaluate's --pred/--gt/--masks folders) is built once. Case ``i`` of seed ``s`` copies one input,
applies 1-3 seeded mutations (truncation, bit flips, edited JSON fields and CSV cells, declared shapes in .npy
headers, image headers, a file swapped for a symlink out of the folder) and runs every reader of that input on
it. Each case runs in a worker process under a 2 GB address-space limit (``RLIMIT_AS``); the parent kills a
case that runs over 10 s. Outcomes: ``ok``, ``hoicap`` (a one-line :class:`~hoicap.errors.HoicapError`) and
the failures ``other`` (any other exception), ``memory`` (MemoryError), ``hang``, ``crash`` (the worker
died), ``multiline`` (an error of more than one line) and ``escaped`` (a file outside the input was changed).

Worker: ``python tests/spine/fuzz.py --worker`` reads ``CORPUS SEED CASE`` lines, answers one JSON line each.
"""

from __future__ import annotations

import json
import os
import random
import resource
import select
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import traceback
import zlib
from collections import Counter
from pathlib import Path
from typing import Any

ADDRESS_SPACE = 2 * 2**30
CASE_TIMEOUT_S = 10.0
KINDS = ("session", "scan", "clip", "masks", "evaluate")
FAILURES = ("other", "memory", "hang", "crash", "multiline", "escaped")
SECRET = b"outside the input: never read, moved or copied\n"


# -- the corpus ---------------------------------------------------------------------------------------
def build_corpus(root: Path) -> Path:
    """Valid inputs of every kind under ``root/<kind>/``; returns ``root``."""
    import numpy as np

    sys.path.insert(0, str(Path(__file__).parent))
    from factories import K_SMALL, make_clip, make_scan, make_session  # type: ignore[import-not-found]

    from hoicap import io as hio
    from hoicap.formats.gt import GroundTruthWriter, GTCamera
    from hoicap.reconstruct.masks.result import MaskTrack, empty_landmarks
    from hoicap.video import write_video

    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (24, 32, 3)).astype(np.uint8) for _ in range(3)]

    # session: cam0 PNG + depth + confidence (+ IMU, poses), cam1 a video, ground truth
    s = make_session(root / "session" / "s", frames=3)
    doc = json.loads((s / "session.json").read_text())
    cam0 = doc["cameras"][0]
    cam0["streams"]["imu"] = {"encoding": "csv-imu", "path": "cam0/imu.csv", "scale": None, "meaning": ""}
    cam0["streams"]["poses"] = {"encoding": "npz-poses", "path": "cam0/poses.npz", "scale": None, "meaning": ""}
    (s / "cam0" / "imu.csv").write_text("timestamp_ns,ax,ay,az,gx,gy,gz\n" + "".join(
        f"{1_000_000_000 + k * 10_000_000},0,0,9.8,0,0,0.{k}\n" for k in range(5)))
    hio.atomic_save_npz(s / "cam0" / "poses.npz", {"cam_from_world": np.stack([np.eye(4)] * 3)})
    cam1 = json.loads(json.dumps(cam0))
    cam1.update(name="cam1", streams={"rgb": {"encoding": "video", "path": "cam1/rgb.mp4", "scale": None,
                                              "meaning": ""}})
    doc["cameras"].append(cam1)
    (s / "cam1").mkdir()
    write_video(s / "cam1" / "rgb.mp4", frames, 20.0)
    (s / "cam1" / "frames.csv").write_text("index,timestamp_ns,rgb,depth,confidence\n" + "".join(
        f"{k},{1_000_000_000 + k * 50_000_000},{k},,\n" for k in range(3)))
    gt = GroundTruthWriter(s / "gt")
    for k in range(3):
        gt.write_frame(k, rng.normal(size=(20, 3)), rng.integers(1, 4, 20), {"cam0": np.ones((24, 32), np.uint8)},
                       {"cam0": np.full((24, 32), 0.7)}, normals=np.tile([0.0, 0.0, 1.0], (20, 1)))
    gt.finish(timestamps_ns=np.arange(3) * 50_000_000 + 1_000_000_000,
              cameras={"cam0": GTCamera(K=K_SMALL.tolist(), width=32, height=24)},
              cam_from_world={"cam0": np.stack([np.eye(4)] * 3)}, hand_joints=np.zeros((3, 2, 21, 3)),
              joints_2d={"cam0": np.zeros((3, 2, 21, 2))}, object_poses=np.stack([np.eye(4)[None]] * 3),
              label_names={1: "left_hand", 2: "right_hand", 3: "mug"}, objects=[{"label": 3, "name": "mug"}])
    doc["has_gt"] = True
    (s / "session.json").write_text(json.dumps(doc, indent=2))

    # scan: points, masks, depth, one condition clip with its index
    w = make_scan(root / "scan" / "s", frames=3, points=50)
    for k in range(3):
        w.write_depth(k, np.full((24, 32), 0.7), np.full((24, 32), 0.9))
    clip = make_clip(frames=2)
    clip.write(w.root / "conditions" / "clip_000.npz")
    hio.write_rgb(w.root / "conditions" / "clip.png", frames[0])
    hio.atomic_write_json(w.root / "conditions" / "index.json", {
        "format": "hoicap.condition-index", "schema_version": 1, "params": {},
        "clips": [{"name": "clip_000", "file": "clip_000.npz", "scan_frames": [0, 1], "flags": {}}]})

    # a clip with its reference frame and video
    clip.write(root / "clip" / "c" / "clip.npz")
    hio.write_rgb(root / "clip" / "c" / "clip.png", frames[0])
    write_video(root / "clip" / "c" / "clip.mp4", frames[:2], 20.0)

    # a mask folder written by `hoicap masks`
    maps = np.stack([rng.integers(0, 4, (24, 32)) for _ in range(3)]).astype(np.uint8)
    MaskTrack(maps, {1: "left_hand", 2: "right_hand", 3: "mug"}, ["000000", "000001", "000002"],
              *empty_landmarks(3), quality=[{1: {"area": 10, "iou_prev": 1.0, "flags": []}}] * 3,
              info={"backend": "test"}).save(root / "masks" / "m")

    # evaluate: a frame-folder clip and a video clip in --pred and --gt, masks for the first
    ev = root / "evaluate" / "e"
    for side in ("pred", "gt"):
        for k, f in enumerate(frames):
            hio.write_rgb(ev / side / "a" / f"{k:06d}.png", f)
        write_video(ev / side / "b.mp4", frames, 20.0)
    for k in range(3):
        hio.write_gray(ev / "masks" / "a" / f"{k:06d}.png", maps[k])
    return root


# -- the readers of each kind ----------------------------------------------------------------------
def _load_session(root: Path) -> None:
    from hoicap.formats.session import Session

    s = Session.read(root)
    s.summary()
    for cam in s.camera_names:
        for i in range(s.num_frames(cam)):
            s.rgb(cam, i)
            s.depth(cam, i)
            s.confidence(cam, i)
        s.poses(cam)
        s.imu(cam)
    gt = s.gt
    if gt is not None:
        for cam in gt.camera_names:
            gt.K(cam)
            gt.cam_from_world(cam)
            for i in range(gt.num_frames):
                gt.masks(cam, i)
                gt.depth(cam, i)
                gt.joints_2d(cam, i)
        for i in range(gt.num_frames):
            gt.points(i)
            gt.normals(i)
            gt.hand_joints(i)
            gt.object_poses(i)


def _check_and_repair(root: Path) -> None:
    from hoicap.capture import session_ops

    session_ops.check(root)
    session_ops.repair(root)


def _load_scan(root: Path) -> None:
    from hoicap.condition.export import read_condition_index
    from hoicap.formats.condition import ConditionClip
    from hoicap.formats.scan import Scan
    from hoicap.reconstruct.labels import FolderLabels

    scan = Scan.read(root)
    scan.summary()
    for i in range(len(scan)):
        scan.masks(i)
        scan.depth(i)
    labels = FolderLabels(root, scan.frame_names, scan.image_size)
    for i in range(len(scan)):
        labels.labels_for_frame(i)
    for entry in read_condition_index(root) or []:
        clip = ConditionClip.read(root / "conditions" / entry["file"])
        if clip.reference is not None and clip.reference.is_file():
            clip.reference.read_bytes()


def _load_clip(root: Path) -> None:
    from hoicap.formats.condition import ConditionClip
    from hoicap.io import read_rgb

    path = root / "clip.npz"
    ConditionClip.read_meta(path)
    clip = ConditionClip.read(path)
    clip.summary()
    if clip.reference is not None and clip.reference.is_file():
        read_rgb(clip.reference)


def _load_masks(root: Path) -> None:
    from hoicap.reconstruct.labels import FolderLabels
    from hoicap.reconstruct.masks.result import MaskTrack

    track = MaskTrack.load(root)
    track.summary()
    labels = FolderLabels(root, ["000000", "000001", "000002"], (32, 24))
    for i in range(3):
        labels.labels_for_frame(i)


def _load_evaluate(root: Path) -> None:
    from hoicap.evaluate.pairing import find_masks, pair_clips

    for name, pred, gt in pair_clips(root / "pred", root / "gt"):
        pred.read()
        gt.read()
        if name == "a":
            find_masks(root / "masks", name).read()


LOADERS = {"session": (_load_session, _check_and_repair), "scan": (_load_scan,), "clip": (_load_clip,),
           "masks": (_load_masks,), "evaluate": (_load_evaluate,)}


# -- mutations ------------------------------------------------------------------------------------
#: paths out of the input: the folder ``outside`` lies beside the input's parent (``CASE/in/INPUT``)
OUT_PATHS = ["../../outside", "../../outside/secret.png", "../../../outside/secret.png",
             "../../../../outside/secret.png", "/etc/passwd", "..", "."]
EVIL_VALUES: list[Any] = [None, -1, 0, 1, 2**31, 10**12, 1e308, -1e-9, True, "", "x", *OUT_PATHS, "a\u0000b", [],
                          [1, 2], {}, {"1": 2}, "€" * 50]


def _json_paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _json_paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _json_paths(v, (*prefix, i))
    return out


def _edit_json(data: bytes, rnd: random.Random) -> bytes:
    try:
        doc = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return data
    paths = [p for p in _json_paths(doc) if p]
    if not paths:
        return data
    path = rnd.choice(paths)
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if rnd.random() < 0.15 and isinstance(parent, dict):
        del parent[path[-1]]
    elif rnd.random() < 0.1 and isinstance(parent, list):
        parent.append(parent[path[-1]])
    else:
        parent[path[-1]] = rnd.choice(EVIL_VALUES)
    return json.dumps(doc).encode()


def _edit_csv(data: bytes, rnd: random.Random) -> bytes:
    lines = data.decode(errors="replace").split("\n")
    rows = [i for i, line in enumerate(lines) if line]
    if not rows:
        return data
    i = rnd.choice(rows)
    cells = lines[i].split(",")
    j = rnd.randrange(len(cells))
    cells[j] = str(rnd.choice([*OUT_PATHS, "abc", "-1", "99999999999999999999", "", "0", "000000.png", "a\"b"]))
    lines[i] = ",".join(cells)
    if rnd.random() < 0.2:
        lines.insert(rnd.randrange(1, len(lines) + 1), lines[i])
    return "\n".join(lines).encode()


def _png_header(data: bytes, rnd: random.Random) -> bytes:
    """A PNG whose IHDR declares another size (valid CRC), e.g. 32000 x 32000."""
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return data
    w, h = rnd.choice([(32000, 32000), (8193, 8193), (1, 1), (2**31 - 1, 1), (0, 24), (100000, 10)])
    ihdr = b"IHDR" + struct.pack(">II", w, h) + data[24:29]
    return data[:12] + ihdr + struct.pack(">I", zlib.crc32(ihdr) & 0xFFFFFFFF) + data[33:]


def _jpeg_header(data: bytes, rnd: random.Random) -> bytes:
    for marker in (b"\xff\xc0", b"\xff\xc2"):
        k = data.find(marker)
        if k > 0:
            h, w = rnd.choice([(32000, 32000), (65535, 65535), (0, 10)])
            return data[:k + 5] + struct.pack(">HH", h, w) + data[k + 9:]
    return data


def _npy_shape(data: bytes, rnd: random.Random, patch_sizes: bool) -> bytes:
    """An .npz one of whose members' .npy header declares another shape; with ``patch_sizes`` the zip's sizes
    for that member are made to agree with the declared array (a small file declaring gigabytes)."""
    import io
    import zipfile

    import numpy as np

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            members = {i.filename: zf.read(i) for i in zf.infolist()}
    except Exception:  # noqa: BLE001 - already corrupt
        return data
    if not members:
        return data
    name = rnd.choice(sorted(members))
    raw = members[name]
    try:
        f = io.BytesIO(raw)
        version = np.lib.format.read_magic(f)
        shape, fortran, dtype = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                                  else np.lib.format.read_array_header_2_0)(f)
        body = raw[f.tell():]
    except Exception:  # noqa: BLE001
        return data
    shape = list(shape) or [1]
    k = rnd.randrange(len(shape))
    shape[k] = rnd.choice([0, 1, shape[k] + 1, shape[k] * 1000, 10**6, 2**20 * 50, 10**12])
    if rnd.random() < 0.2:
        shape.append(rnd.choice([1, 3, 10**5]))
    header = io.BytesIO()
    d = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": fortran, "shape": tuple(shape)}
    (np.lib.format.write_array_header_1_0 if version == (1, 0) else np.lib.format.write_array_header_2_0)(header, d)
    members[name] = header.getvalue() + body
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    blob = bytearray(out.getvalue())
    if patch_sizes:
        declared = len(header.getvalue()) + int(np.prod(shape, dtype=object)) * dtype.itemsize
        declared = min(declared, 0xFFFFFFFE)
        fname = name.encode()
        for sig, size_at in ((b"PK\x01\x02", 24), (b"PK\x03\x04", 22)):
            pos = blob.find(sig)
            while pos >= 0:
                name_at = pos + (46 if sig == b"PK\x01\x02" else 30)
                if blob[name_at:name_at + len(fname)] == fname:
                    blob[pos + size_at:pos + size_at + 4] = struct.pack("<I", declared)
                pos = blob.find(sig, pos + 4)
    return bytes(blob)


def mutate(root: Path, rnd: random.Random, outside: Path) -> list[str]:
    """Apply 1-3 mutations to the files under ``root``; returns what was done."""
    done = []
    for _ in range(rnd.choice([1, 1, 1, 2, 3])):
        files = sorted(p for p in root.rglob("*") if p.is_file() and not p.is_symlink())
        if not files:
            break
        path = rnd.choice(files)
        data = path.read_bytes()
        ext = path.suffix.lower()
        ops = ["truncate", "bitflip", "bitflip"]
        if rnd.random() < 0.03:
            ops = ["delete", "symlink"]
        elif ext == ".json":
            ops += ["json"] * 8
        elif ext == ".csv":
            ops += ["csv"] * 6
        elif ext == ".npz":
            ops += ["npy-shape", "npy-shape", "npy-shape-sized", "npy-shape-sized", "npy-shape-sized"]
        elif ext == ".png":
            ops += ["png-header"] * 2
        elif ext in (".jpg", ".jpeg"):
            ops += ["jpeg-header"] * 2
        op = rnd.choice(ops)
        if op == "truncate":
            data = data[:rnd.randrange(len(data) + 1)]
        elif op == "bitflip":
            buf = bytearray(data)
            for _ in range(rnd.randint(1, 8)):
                if buf:
                    buf[rnd.randrange(len(buf))] ^= 1 << rnd.randrange(8)
            data = bytes(buf)
        elif op == "json":
            data = _edit_json(data, rnd)
        elif op == "csv":
            data = _edit_csv(data, rnd)
        elif op == "png-header":
            data = _png_header(data, rnd)
        elif op == "jpeg-header":
            data = _jpeg_header(data, rnd)
        elif op.startswith("npy-shape"):
            data = _npy_shape(data, rnd, patch_sizes=op == "npy-shape-sized")
        if op == "delete":
            path.unlink()
        elif op == "symlink":
            path.unlink()
            path.symlink_to(outside / "secret.png")
        else:
            path.write_bytes(data)
        done.append(f"{op} {path.relative_to(root)}")
    return done


# -- one case, in the worker ----------------------------------------------------------------------
def run_case(corpus: Path, seed: int, case: int, work: Path) -> dict[str, Any]:
    """Copy an input, mutate it, run its readers; the outcome of the first reader that fails (or ``ok``)."""
    from hoicap.errors import HoicapError

    rnd = random.Random(seed * 1_000_003 + case)
    kind = KINDS[case % len(KINDS)]
    case_dir = work / f"case{case}"
    shutil.rmtree(case_dir, ignore_errors=True)
    outside = case_dir / "outside"
    outside.mkdir(parents=True)
    (outside / "secret.png").write_bytes(SECRET)
    shutil.copyfile(corpus / "clip" / "c" / "clip.png", outside / "real.png")
    before = sorted(p.name for p in outside.iterdir())
    src = next((corpus / kind).iterdir())
    root = case_dir / "in" / src.name
    shutil.copytree(src, root, symlinks=True)
    result: dict[str, Any] = {"case": case, "kind": kind, "mutations": mutate(root, rnd, outside)}
    outcome, message = "ok", ""
    for loader in LOADERS[kind]:
        try:
            loader(root)
        except HoicapError as e:
            outcome, message = ("multiline" if "\n" in str(e).strip() else "hoicap"), str(e)
        except MemoryError as e:
            outcome, message = "memory", f"MemoryError: {e}"
        except Exception as e:  # noqa: BLE001 - what the fuzzer is looking for
            tb = traceback.extract_tb(e.__traceback__)[-3:]
            where = " <- ".join(f"{Path(f.filename).name}:{f.lineno}" for f in reversed(tb))
            outcome, message = "other", f"{type(e).__name__}: {e} [{where}]"
        if outcome != "ok":
            break
    if sorted(p.name for p in outside.iterdir()) != before or (outside / "secret.png").read_bytes() != SECRET:
        outcome, message = "escaped", f"the folder beside the input changed: {sorted(os.listdir(outside))}"
    if any(p.name == "secret.png" and not p.is_symlink() for p in root.rglob("*")):
        outcome, message = "escaped", "the file outside the input was copied or moved into it"
    shutil.rmtree(case_dir, ignore_errors=True)
    result.update(outcome=outcome, message=message[:500])
    return result


def worker_main() -> None:
    """Answer ``CORPUS SEED CASE`` lines from stdin with one JSON line each (under the address-space limit)."""
    import logging

    logging.getLogger("hoicap").setLevel(logging.CRITICAL)
    work = Path(tempfile.mkdtemp(prefix="hoicap-fuzz-"))
    try:
        for line in sys.stdin:
            corpus, seed, case = line.split()
            print(json.dumps(run_case(Path(corpus), int(seed), int(case), work)), flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)


# -- the parent: workers, timeouts, counts --------------------------------------------------------
def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


class _Worker:
    def __init__(self) -> None:
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
                                     preexec_fn=_limit)

    def ask(self, corpus: Path, seed: int, case: int, timeout: float) -> dict[str, Any] | None:
        """The case's result; None when the worker died; raises TimeoutError when it ran over ``timeout``."""
        assert self.proc.stdin and self.proc.stdout
        try:
            self.proc.stdin.write(f"{corpus} {seed} {case}\n")
            self.proc.stdin.flush()
        except BrokenPipeError:
            return None
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            raise TimeoutError
        line = self.proc.stdout.readline()
        return json.loads(line) if line else None

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


def fuzz(corpus: Path, cases: int, seed: int = 0, start: int = 0) -> dict[str, Any]:
    """Run cases ``start .. start + cases - 1``; counts by outcome and kind, the failures, and the seconds."""
    t0 = time.perf_counter()
    worker, results = _Worker(), []
    for case in range(start, start + cases):
        try:
            r = worker.ask(corpus, seed, case, CASE_TIMEOUT_S)
        except TimeoutError:
            r = {"case": case, "kind": KINDS[case % len(KINDS)], "outcome": "hang", "message": "over 10 s"}
            worker.kill()
            worker = _Worker()
        if r is None:
            code = worker.proc.wait()
            r = {"case": case, "kind": KINDS[case % len(KINDS)], "outcome": "crash", "message": f"exit {code}"}
            worker = _Worker()
        results.append(r)
    worker.proc.stdin.close()  # type: ignore[union-attr]
    worker.proc.wait()
    outcomes = Counter(r["outcome"] for r in results)
    by_kind = {k: dict(Counter(r["outcome"] for r in results if r["kind"] == k)) for k in KINDS}
    return {"cases": len(results), "seed": seed, "outcomes": dict(outcomes), "by_kind": by_kind,
            "failures": [r for r in results if r["outcome"] in FAILURES],
            "seconds": round(time.perf_counter() - t0, 1)}


if __name__ == "__main__" and "--worker" in sys.argv:
    worker_main()
