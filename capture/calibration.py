"""ChArUco calibration: printable boards, per-camera intrinsics, rig extrinsics (OpenCV 4.7+ / 5 API).

Detection uses ``cv2.aruco.CharucoDetector`` and ``CharucoBoard.matchImagePoints`` (the old
``calibrateCameraCharuco`` is gone in OpenCV 5), then ``cv2.calibrateCamera`` per camera and
``cv2.stereoCalibrate`` with fixed intrinsics for each camera against the rig's reference camera.
Results are written into ``session.json`` (``K``, ``dist``, ``cam_from_rig``) with a ``history`` entry.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.capture.sync import match_frames
from hoicap.errors import InputError
from hoicap.formats.session import SESSION_FILE, Session
from hoicap.log import get_logger, progress

log = get_logger("calibrate")
MM_PER_INCH = 25.4


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: squares (columns x rows), square and marker side in millimetres, ArUco dictionary."""

    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 50.0
    marker_mm: float = 37.0
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        import cv2

        if self.squares_x < 2 or self.squares_y < 2:
            raise InputError(f"a ChArUco board needs at least 2x2 squares, got {self.squares_x}x{self.squares_y}")
        if not 0 < self.marker_mm < self.square_mm:
            raise InputError(f"marker size ({self.marker_mm} mm) must be > 0 and smaller than the square "
                             f"({self.square_mm} mm)")
        if not hasattr(cv2.aruco, self.dictionary):
            raise InputError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_4X4_50, DICT_5X5_100)")
        n_markers = (self.squares_x * self.squares_y) // 2
        size = int(self.dictionary.rsplit("_", 1)[-1])
        if n_markers > size:
            raise InputError(f"{self.dictionary} has {size} markers; the board needs {n_markers}")

    def cv_board(self) -> Any:
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_mm / 1000.0,
                                      self.marker_mm / 1000.0, d)


def board_image(spec: BoardSpec, dpi: float = 300.0, margin_mm: float = 15.0) -> np.ndarray:
    """The board at print scale (``dpi``), with a 100 mm ruler and its parameters printed below; uint8 [H, W]."""
    import cv2

    px_per_mm = dpi / MM_PER_INCH
    bw, bh = spec.squares_x * spec.square_mm, spec.squares_y * spec.square_mm
    board = spec.cv_board().generateImage((round(bw * px_per_mm), round(bh * px_per_mm)), marginSize=0)
    m = round(margin_mm * px_per_mm)
    footer = round(25 * px_per_mm)
    page = np.full((board.shape[0] + 2 * m + footer, board.shape[1] + 2 * m), 255, np.uint8)
    page[m:m + board.shape[0], m:m + board.shape[1]] = board
    y = m + board.shape[0] + round(8 * px_per_mm)
    x0 = m
    x1 = m + round(100 * px_per_mm)
    thick = max(1, round(0.4 * px_per_mm))
    cv2.line(page, (x0, y), (x1, y), 0, thick)
    for k in range(11):  # ticks every 10 mm
        x = x0 + round(k * 10 * px_per_mm)
        cv2.line(page, (x, y - round((3 if k % 5 else 5) * px_per_mm)), (x, y), 0, thick)
    scale = 3.0 * px_per_mm / 22.0  # ~3 mm tall text (Hershey simplex is ~22 px tall at scale 1)
    lines = ["100 mm - print at 100% and check this ruler",
             f"ChArUco {spec.squares_x}x{spec.squares_y}, square {spec.square_mm:g} mm, marker {spec.marker_mm:g} mm, "
             f"{spec.dictionary}"]
    for k, text in enumerate(lines):
        cv2.putText(page, text, (x1 + round(5 * px_per_mm), y + round((k * 5 - 1) * px_per_mm)),
                    cv2.FONT_HERSHEY_SIMPLEX, scale, 0, max(1, thick // 2), cv2.LINE_AA)
    return page


def write_board(spec: BoardSpec, out: str | Path, dpi: float = 300.0) -> Path:
    """Write the printable board as PNG (with ``dpi`` metadata) or PDF (page size = board at scale)."""
    from PIL import Image

    out = Path(out)
    if out.suffix.lower() not in (".png", ".pdf"):
        raise InputError(f"board output must be .png or .pdf, got {out.name}")
    img = Image.fromarray(board_image(spec, dpi))
    import io as _io

    buf = _io.BytesIO()
    img.save(buf, format="PDF" if out.suffix.lower() == ".pdf" else "PNG", resolution=dpi, dpi=(dpi, dpi))
    hio.atomic_write_bytes(out, buf.getvalue())
    return out


def detect(rgb: np.ndarray, spec: BoardSpec, board: Any = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ChArUco corners in an RGB image: object points [N, 3] (m, board frame), image points [N, 2], ids [N]."""
    import cv2

    board = board or spec.cv_board()
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if ids is None or len(ids) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    obj, img = board.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float64), img.reshape(-1, 2).astype(np.float64), ids.reshape(-1)


def _select(n: int, k: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int))


@dataclass
class IntrinsicsResult:
    camera: str
    K: list[list[float]]
    dist: list[float]
    rms_px: float
    views: int
    image_size: list[int]


def calibrate_intrinsics(session_path: str | Path, spec: BoardSpec, cameras: list[str] | None = None,
                         max_views: int = 40, min_corners: int = 8, write: bool = True) -> list[IntrinsicsResult]:
    """Calibrate K and distortion (k1, k2, p1, p2, k3) of each camera from board views; write session.json."""
    import cv2

    session = Session.read(session_path)
    board = spec.cv_board()
    results = []
    for name in cameras or session.camera_names:
        cam = session.camera(name)
        obj_pts, img_pts = [], []
        n = session.num_frames(name)
        for i in progress(_select(n, max_views * 3), f"detecting the board ({name})"):
            o, p, _ = detect(session.rgb(name, int(i)), spec, board)
            if len(o) >= min_corners:
                obj_pts.append(o.astype(np.float32))
                img_pts.append(p.astype(np.float32))
        if len(obj_pts) < 4:
            raise InputError(f"camera '{name}': the board was found in {len(obj_pts)} of {n} frames (need >= 4 "
                             f"with >= {min_corners} corners); check --squares/--square-mm/--dictionary")
        keep = _select(len(obj_pts), max_views)
        obj_pts, img_pts = [obj_pts[k] for k in keep], [img_pts[k] for k in keep]
        rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, (cam.width, cam.height), None, None)
        res = IntrinsicsResult(name, K.tolist(), dist.ravel().tolist(), float(rms), len(obj_pts),
                               [cam.width, cam.height])
        log.info("%s: fx=%.2f fy=%.2f cx=%.2f cy=%.2f, rms %.3f px over %d views", name, K[0, 0], K[1, 1],
                 K[0, 2], K[1, 2], rms, len(obj_pts))
        results.append(res)
    if write:
        _update_session(Path(session_path), {r.camera: {"K": r.K, "dist": r.dist} for r in results},
                        {"action": "calibrate intrinsics", "board": asdict(spec),
                         "results": [asdict(r) for r in results]})
    return results


@dataclass
class RigResult:
    camera: str
    cam_from_rig: list[list[float]]
    rms_px: float
    views: int


def calibrate_rig(session_path: str | Path, spec: BoardSpec, max_views: int = 40, min_corners: int = 8,
                  tolerance_ms: float | None = None, write: bool = True) -> list[RigResult]:
    """Rig extrinsics: ``cam_from_rig`` of every camera (the first is the reference), intrinsics fixed."""
    import cv2

    session = Session.read(session_path)
    names = session.camera_names
    if len(names) < 2:
        raise InputError("a rig calibration needs a session with at least 2 cameras")
    for name in names:
        if session.camera(name).K is None:
            raise InputError(f"camera '{name}' has no intrinsics; run `hoicap calibrate intrinsics` first")
    sets = match_frames({n: session.timestamps_ns(n) for n in names},
                        None if tolerance_ms is None else tolerance_ms * 1e6)
    if not sets:
        raise InputError("no frames of all cameras coincide in time; are the cameras synchronised?")
    board = spec.cv_board()
    ref = names[0]
    per_cam: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {n: [] for n in names[1:]}
    for match in progress([sets[k] for k in _select(len(sets), max_views * 3)], "detecting the board (rig)"):
        o_r, p_r, id_r = detect(session.rgb(ref, match[ref]), spec, board)
        if len(id_r) < min_corners:
            continue
        for name in names[1:]:
            o_c, p_c, id_c = detect(session.rgb(name, match[name]), spec, board)
            common, ir, ic = np.intersect1d(id_r, id_c, return_indices=True)
            if len(common) >= min_corners:
                per_cam[name].append((o_r[ir].astype(np.float32), p_r[ir].astype(np.float32),
                                      p_c[ic].astype(np.float32)))
    cref = session.camera(ref)
    K_r, d_r = np.asarray(cref.K), np.asarray(cref.dist or [0.0] * 5)
    results = [RigResult(ref, np.eye(4).tolist(), 0.0, len(sets))]
    for name in names[1:]:
        views = per_cam[name]
        if len(views) < 3:
            raise InputError(f"the board was seen by both '{ref}' and '{name}' in only {len(views)} frame sets "
                             "(need >= 3); move it through the region both cameras see")
        views = [views[k] for k in _select(len(views), max_views)]
        cam = session.camera(name)
        rms, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
            [v[0] for v in views], [v[1] for v in views], [v[2] for v in views], K_r, d_r, np.asarray(cam.K),
            np.asarray(cam.dist or [0.0] * 5), (cref.width, cref.height), flags=cv2.CALIB_FIX_INTRINSIC)
        T_cr = np.eye(4)
        T_cr[:3, :3], T_cr[:3, 3] = R, T.ravel()
        log.info("%s: baseline %.1f mm to %s, rms %.3f px over %d views", name, 1000 * np.linalg.norm(T), ref,
                 rms, len(views))
        results.append(RigResult(name, T_cr.tolist(), float(rms), len(views)))
    if write:
        _update_session(Path(session_path), {r.camera: {"cam_from_rig": r.cam_from_rig} for r in results},
                        {"action": "calibrate rig", "board": asdict(spec), "reference": ref,
                         "results": [asdict(r) for r in results]})
    return results


def _update_session(root: Path, changes: dict[str, dict[str, Any]], history: dict[str, Any]) -> None:
    """Rewrite session.json atomically with new camera fields and a history entry."""
    session = Session.read(root)
    doc = session.doc
    for i, cam in enumerate(doc.cameras):
        if cam.name in changes:
            doc.cameras[i] = cam.model_validate({**cam.model_dump(), **changes[cam.name]})
    history["time"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    doc.history.append(history)
    hio.atomic_write_json(root / SESSION_FILE, doc.model_dump(mode="json"))
