"""Static / moving / partly moving camera, decided from the frames before SfM; the static path and the SfM fallback;
the intrinsics guess and its one warning. Ground truth: the synthetic cameras' own poses and intrinsics."""

from __future__ import annotations

import logging
import subprocess
import sys

import cv2
import numpy as np
import pytest

from hoicap.capture.synthetic.cache import cached_capture
from hoicap.errors import InputError
from hoicap.formats.scan import Scan
from hoicap.formats.session import Session
from hoicap.geometry import invert_pose
from hoicap.reconstruct.inputs import DEFAULT_FOV_DEG, guess_intrinsics, provisional_K
from hoicap.reconstruct.labels import GroundTruthLabels
from hoicap.reconstruct.pipeline import run
from hoicap.reconstruct.poses.motion import MOVING_FLAG, CameraMotion, MotionConfig, camera_motion, static_poses

from .helpers import REAL, write_session

NO_DEPTH = {"depth": {"source": "none"}}
SIZE = {"width": 160, "height": 120}


def _capture(frames: int = 16, **kw) -> Session:
    return Session.read(cached_capture(scene="pour", frames=frames, seed=31, **SIZE, **kw))


def _rgb(s: Session, idx) -> list[np.ndarray]:
    return [s.rgb("cam0", int(i)) for i in idx]


def _gt_moves(s: Session) -> np.ndarray:
    """bool [F-1]: the ground-truth camera moves between consecutive frames (centre > 1 mm or 0.1 deg)."""
    T = s.gt.cam_from_world("cam0")
    rel = [T[k + 1] @ invert_pose(T[k]) for k in range(len(T) - 1)]
    return np.array([np.linalg.norm(r[:3, 3]) > 1e-3 or np.degrees(np.arccos(np.clip((np.trace(r[:3, :3]) - 1) / 2,
                                                                                       -1, 1))) > 0.1 for r in rel])


def test_a_static_camera_is_static_and_a_handheld_one_moving():
    static, moving = _capture(), _capture(camera_path="handheld")
    assert not _gt_moves(static).any() and _gt_moves(moving).all()  # what the decision must find
    m = camera_motion(lambda k: static.rgb("cam0", k), 16)
    assert m.decision == "static" and m.segments == [(0, 15)]
    assert m.evidence["still_fraction_median"] > 0.8 and m.evidence["motion_px_median"] < 0.1
    h = camera_motion(lambda k: moving.rgb("cam0", k), 16)
    assert h.decision == "moving" and h.segments == []
    assert h.evidence["still_fraction_median"] < 0.1 and h.evidence["motion_px_median"] > 2.0
    # the hands move in the static clip: with the ground-truth label maps left out, still more of the rest is still
    gt = camera_motion(lambda k: static.rgb("cam0", k), 16, GroundTruthLabels(static, "cam0", list(range(16))))
    assert gt.decision == "static" and gt.evidence["still_fraction_median"] >= m.evidence["still_fraction_median"]
    assert m.evidence["seconds_per_sample"] < 0.5


STOP = 6  # the partly moving camera: handheld for frames 0-5, then held still at frame 6's pose


@pytest.fixture(scope="module")
def partly(tmp_path_factory) -> tuple[list[np.ndarray], np.ndarray]:
    """16 rendered frames (160x120) of the handheld camera that stops at frame STOP; its cam_from_world [16, 4, 4]."""
    from hoicap.capture.synthetic.config import SyntheticConfig
    from hoicap.capture.synthetic.recorder import RenderContext

    ctx = RenderContext(SyntheticConfig(scene="pour", camera_path="handheld", frames=16, seed=31, **SIZE))
    cfw = ctx.cfw[0].copy()
    cfw[STOP:] = cfw[STOP]
    ctx.cfw[0] = cfw
    return [ctx.render_frame(f)["views"]["cam0"]["rgb"] for f in range(16)], cfw


def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    r = a[:3, :3].T @ b[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def test_a_camera_that_moves_then_stays_still_is_partly_moving_with_the_still_segment(partly):
    frames, cfw = partly
    moves = [not np.allclose(cfw[k + 1], cfw[k]) for k in range(15)]
    assert moves == [True] * STOP + [False] * (15 - STOP)  # the truth the decision must find
    m = camera_motion(lambda k: frames[k], 16)
    assert m.decision == "partly moving"
    assert m.segments == [(STOP, 15)] and m.longest == (STOP, 15)
    assert m.static_mask().tolist() == [False] * STOP + [True] * (16 - STOP)
    assert m.as_info()["static_frames"] == 16 - STOP and f"{STOP}-15" in m.why()


def test_a_partly_moving_camera_is_posed_by_sfm_where_it_can(tmp_path, partly):
    frames, cfw = partly
    root = write_session(tmp_path / "session", frames, None)
    scan = Scan.read(run(root, tmp_path / "scan", NO_DEPTH))
    src, info = _poses(scan)
    assert src == "sfm" and info["camera_motion"]["decision"] == "partly moving" and info["posed_frames"] == 16
    assert info["camera_motion"]["static_segments"] == [[STOP, 15]]
    T = scan.cam_from_world  # relative rotations against the truth, from the frame the camera stops at
    errs = [_rotation_deg(T[k] @ invert_pose(T[STOP]), cfw[k] @ invert_pose(cfw[STOP])) for k in range(16)]
    assert max(errs) < 3.0, errs


def test_a_slow_pan_whose_every_step_is_small_is_not_static():
    """Each step 0.5 px (below still_px), 7.5 px in all: the summed drift breaks the static runs."""
    st = _capture()
    frames = [cv2.warpAffine(f, np.float32([[1, 0, 0.5 * k], [0, 1, 0]]), (160, 120), borderMode=cv2.BORDER_REFLECT)
              for k, f in enumerate(_rgb(st, range(16)))]
    m = camera_motion(lambda k: frames[k], 16)
    assert m.decision != "static"
    assert all(b - a <= 2 for a, b in m.segments)  # runs of at most 3 frames (1 px of drift)


def test_one_frame_is_static_and_bad_config_is_one_error():
    st = _capture()
    m = camera_motion(lambda k: st.rgb("cam0", 0), 1)
    assert m.decision == "static" and m.segments == [(0, 0)] and "one frame" in m.evidence["note"]
    with pytest.raises(InputError, match="motion.samples must be >= 2"):
        MotionConfig(samples=1)
    with pytest.raises(InputError, match="no frames"):
        camera_motion(lambda k: st.rgb("cam0", 0), 0)


def test_static_poses_are_the_identity_and_list_the_moving_frames():
    K = provisional_K(160, 120)
    motion = CameraMotion("partly moving", [(0, 2), (6, 15)], 16)
    res = static_poses(16, K, motion, "SfM refused")
    assert np.array_equal(res.cam_from_world, np.repeat(np.eye(4)[None], 16, axis=0))
    assert res.info["static_segment"] == [6, 15] and res.info["moving_frames"] == [0, 1, 2, 3, 4, 5]
    assert res.info["fallback"] == "SfM refused" and np.array_equal(res.K, K)


def test_the_intrinsics_guess_is_a_65_degree_lens_near_the_synthetic_cameras(tmp_path):
    st = _capture()
    root = write_session(tmp_path / "s", _rgb(st, range(2)), None)
    K, how = guess_intrinsics(Session.read(root), "cam0")
    assert np.isclose(np.degrees(2 * np.arctan(80 / K[0, 0])), DEFAULT_FOV_DEG)
    assert np.allclose(K[:2, 2], [79.5, 59.5]) and how["source"] == "guess" and "65 deg" in how["how"]
    gt = st.camera("cam0").intrinsics  # the renderer's 62 deg lens: the guess is within 10 % of its focal length
    assert abs(K[0, 0] / gt[0, 0] - 1) < 0.1


def test_the_guess_reads_a_35mm_focal_length_from_exif(tmp_path):
    from PIL import Image

    st = _capture()
    folder = tmp_path / "photos"
    folder.mkdir()
    exif = Image.Exif()
    exif.get_ifd(0x8769)[41989] = 26  # FocalLengthIn35mmFilm: a phone's main camera
    for i, f in enumerate(_rgb(st, range(3))):
        Image.fromarray(f).save(folder / f"{i * 50:06d}.jpg", exif=exif)
    from hoicap.reconstruct.inputs import open_input

    session, _ = open_input(folder, tmp_path / "scan", fps=20.0)
    K, how = guess_intrinsics(session, "cam0")
    assert np.isclose(K[0, 0], 26 / np.hypot(36, 24) * np.hypot(160, 120)) and "EXIF" in how["how"]


class _Records(logging.Handler):
    """The hoicap logger's records (it does not propagate to the root logger pytest's caplog listens on)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> _Records:
        logging.getLogger("hoicap").addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        logging.getLogger("hoicap").removeHandler(self)


def _poses(scan: Scan) -> tuple[str, dict]:
    p = scan.stages["poses"]
    return p.inputs["source"], p.info


def test_a_static_rgb_video_without_intrinsics_gets_static_poses_and_the_guess(tmp_path):
    st = _capture()
    root = write_session(tmp_path / "session", _rgb(st, range(8)), None)
    with _Records() as caplog:
        scan = Scan.read(run(root, tmp_path / "scan", NO_DEPTH))
    src, info = _poses(scan)
    assert src == "static" and info["camera_motion"]["decision"] == "static"
    assert "does not move" in scan.stages["poses"].inputs["why"] and "sfm" not in info
    assert not (tmp_path / "scan" / "sfm").exists()  # decided before SfM ran
    assert np.array_equal(scan.cam_from_world, np.repeat(np.eye(4)[None], 8, axis=0))
    T = st.gt.cam_from_world("cam0")  # the truth: the camera does not move relative to its first frame
    assert all(np.allclose(T[k] @ invert_pose(T[0]), np.eye(4), atol=1e-9) for k in range(8))
    assert np.allclose(scan.K, provisional_K(160, 120)) and info["intrinsics"]["fov_long_side_deg"] == 65.0
    warns = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING and "intrinsics" in r.getMessage()]
    assert len(warns) == 1 and "--intrinsics" in warns[0] and "hoicap calibrate intrinsics" in warns[0]
    assert "EXIF" in warns[0] and "field of view" in warns[0]
    assert not any(MOVING_FLAG in f for fl in scan.doc.flags.values() for f in fl)


def test_a_moving_camera_goes_to_sfm_and_is_posed(tmp_path):
    hh = _capture(camera_path="handheld")
    root = write_session(tmp_path / "session", _rgb(hh, range(12)), None)
    scan = Scan.read(run(root, tmp_path / "scan", NO_DEPTH))
    src, info = _poses(scan)
    assert src == "sfm" and info["camera_motion"]["decision"] == "moving" and info["posed_frames"] == 12
    # SfM's relative rotations match the ground truth's (the scale is SfM's own)
    T, G = scan.cam_from_world, hh.gt.cam_from_world("cam0")
    for k in (4, 11):
        r = (T[k] @ invert_pose(T[0]))[:3, :3].T @ (G[k] @ invert_pose(G[0]))[:3, :3]
        assert np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))) < 2.0


def test_when_sfm_cannot_pose_a_moving_camera_the_static_path_takes_over(tmp_path):
    """A camera that only turns (frames shifted: no parallax) and a 3-frame handheld clip: never an SfM error."""
    st, hh = _capture(), _capture(camera_path="handheld")
    turning = [cv2.warpAffine(f, np.float32([[1, 0, 2.0 * k], [0, 1, 1.0 * k]]), (160, 120),
                              borderMode=cv2.BORDER_REFLECT) for k, f in enumerate(_rgb(st, range(16)))]
    with _Records() as caplog:
        for name, frames in (("turning", turning), ("three", _rgb(hh, (0, 7, 15)))):
            root = write_session(tmp_path / name, frames, None)
            scan = Scan.read(run(root, tmp_path / f"{name}_scan", NO_DEPTH))
            src, info = _poses(scan)
            assert src == "static" and info["camera_motion"]["decision"] == "moving", name
            why = scan.stages["poses"].inputs["why"]
            assert info["sfm_refused"].startswith("SfM") and "SfM could not pose it" in why
            assert info["posed_frames"] == len(frames) and info["moving_frames"] == list(range(len(frames)))
            assert all(MOVING_FLAG in scan.doc.flags[n] for n in scan.frame_names)
    fallbacks = [r for r in caplog.records if "SfM could not pose it" in r.getMessage()]
    assert len(fallbacks) == 2 and all(r.levelno == logging.WARNING for r in fallbacks)


def test_a_resumed_scan_keeps_the_decision_without_measuring_again(tmp_path, monkeypatch):
    st = _capture()
    root = write_session(tmp_path / "session", _rgb(st, range(6)), None)
    first = Scan.read(run(root, tmp_path / "scan", NO_DEPTH))
    from hoicap.reconstruct.poses import motion

    def fail(*a, **k):
        raise AssertionError("camera_motion ran again")
    monkeypatch.setattr(motion, "camera_motion", fail)
    again = Scan.read(run(root, tmp_path / "scan", NO_DEPTH))
    assert again.stages["poses"].started == first.stages["poses"].started
    assert again.stages["depth"].inputs["source"] == "none" and _poses(again)[0] == "static"


def test_requested_poses_skip_the_decision(tmp_path):
    st = _capture()
    root = write_session(tmp_path / "session", _rgb(st, range(4)), None)
    scan = Scan.read(run(root, tmp_path / "scan", {**NO_DEPTH, "poses": {"source": "rig"}}))
    src, info = _poses(scan)
    assert src == "rig" and "camera_motion" not in info and np.allclose(scan.K, provisional_K(160, 120))


def test_hoicap_reconstruct_on_a_static_mp4_with_no_flags(tmp_path):
    """`hoicap reconstruct clip.mp4` on a static RGB video: refused before ("the camera does not move ... no
    parallax for SfM"); now static poses, hand-lift depth and one intrinsics warning, exit 0."""
    from hoicap.video import write_video

    st = _capture()
    clip = tmp_path / "clip.mp4"
    write_video(clip, _rgb(st, range(5)), 20.0)
    proc = subprocess.run([sys.executable, "-m", "hoicap.cli.main", "reconstruct", str(clip), "-o",
                           str(tmp_path / "scan")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    log = " ".join((proc.stdout + proc.stderr).split())
    assert log.count("has no intrinsics: guessed") == 1 and "--intrinsics" in log
    assert "no parallax" not in log
    scan = Scan.read(tmp_path / "scan")
    assert _poses(scan)[0] == "static" and scan.stages["depth"].inputs["source"] == "hand-lift"
    assert scan.stages["points"].status == "done"


CLIPS = {"02_cups": REAL / "hoi-video" / "02_cups.mp4", "03_blocks": REAL / "hoi-video" / "03_blocks.mp4",
         "teddy": REAL / "handheld" / "teddy.mp4"}


@pytest.mark.realdata
@pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real is absent")
@pytest.mark.parametrize(("name", "want"), [("02_cups", "static"), ("03_blocks", "static"), ("teddy", "moving")])
def test_real_clips_static_tabletops_and_a_handheld_phone(name, want):
    from hoicap.video import VideoReader

    reader = VideoReader(CLIPS[name])
    n = len(reader.timestamps_ns()) - 1  # teddy's container declares one frame more than it decodes
    m = camera_motion(reader.frame, n)
    e = m.evidence
    print(name, m.decision, m.segments, {k: e[k] for k in ("still_fraction_median", "motion_px_median",
                                                            "homography_residual_px_median", "seconds_per_sample")})
    assert m.decision == want
    assert e["seconds_per_sample"] < 1.0


def test_the_fallback_names_the_refusal_without_its_advice():
    from hoicap.reconstruct.pipeline import _first_clause

    assert _first_clause("SfM registered no model from 3 keyframes (too little texture; see x/colmap.log); more "
                         "overlap helps; a static camera ...") == ("SfM registered no model from 3 keyframes (too "
                                                                   "little texture; see x/colmap.log)")
    assert _first_clause("SfM registered 4 of 16 keyframes (25% < 50%); see /x") == "SfM registered 4 of 16 " \
                                                                                     "keyframes (25% < 50%)"
    assert _first_clause("no advice") == "no advice"
