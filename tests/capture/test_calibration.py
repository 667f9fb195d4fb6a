"""ChArUco calibration against synthetic truth: focal within 0.5%, rig rotation < 0.2 deg, translation < 2 mm."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from PIL import Image

import hoicap
from hoicap.capture.calibration import BoardSpec, board_image, calibrate_intrinsics, calibrate_rig, detect, write_board
from hoicap.errors import InputError
from hoicap.geometry import invert_pose


def test_printed_board_is_to_scale_and_detectable(tmp_path):
    spec = BoardSpec()
    png = write_board(spec, tmp_path / "board.png", dpi=150)
    img = Image.open(png)
    assert img.info["dpi"] == pytest.approx((150, 150), abs=0.05)  # PNG stores dots per metre (integer)
    page = np.asarray(img)
    # the board's 7 x 50 mm = 350 mm width at 150 dpi, plus 2 x 15 mm margins
    assert page.shape[1] == round(350 * 150 / 25.4) + 2 * round(15 * 150 / 25.4)
    obj, uv, ids = detect(np.repeat(page[..., None], 3, axis=2), spec)
    assert len(ids) == (7 - 1) * (5 - 1)  # every inner corner
    # pixel distance between neighbouring corners = 50 mm at 150 dpi
    order = np.argsort(ids)
    step = np.linalg.norm(uv[order][1] - uv[order][0])
    assert step == pytest.approx(50 * 150 / 25.4, rel=2e-3)
    pdf = write_board(spec, tmp_path / "board.pdf")
    assert pdf.read_bytes().startswith(b"%PDF")
    assert board_image(spec, dpi=72).dtype == np.uint8


def test_board_spec_errors():
    with pytest.raises(InputError, match="smaller than the square"):
        BoardSpec(marker_mm=60)
    with pytest.raises(InputError, match="unknown ArUco dictionary"):
        BoardSpec(dictionary="DICT_9X9_1")
    with pytest.raises(InputError, match="has 50 markers; the board needs 60"):
        BoardSpec(squares_x=12, squares_y=10, dictionary="DICT_4X4_50")
    with pytest.raises(InputError, match=r"\.png or \.pdf"):
        write_board(BoardSpec(), "board.svg")


def _angle_deg(Ra, Rb):
    c = (np.trace(Ra.T @ Rb) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


@pytest.mark.slow
def test_intrinsics_and_rig_against_ground_truth(tmp_path, synthetic_session):
    src = synthetic_session("charuco", cameras=2, frames=40, size="640x480", seed=1)
    session = tmp_path / "calib"
    shutil.copytree(src, session)
    spec = BoardSpec()
    res = calibrate_intrinsics(session, spec)
    gt = hoicap.load(session).gt
    for r in res:
        K, Kt = np.asarray(r.K), gt.K(r.camera)
        assert abs(K[0, 0] / Kt[0, 0] - 1) < 0.005 and abs(K[1, 1] / Kt[1, 1] - 1) < 0.005, (r.camera, K, Kt)
        assert r.rms_px < 0.5
    s = hoicap.load(session)  # written into session.json
    np.testing.assert_allclose(s.camera("cam1").intrinsics, res[1].K)
    assert s.doc.history[-1]["action"] == "calibrate intrinsics"

    rig = calibrate_rig(session, spec)
    truth = gt.cam_from_world("cam1")[0] @ invert_pose(gt.cam_from_world("cam0")[0])
    est = hoicap.load(session).camera("cam1").rig_pose
    baseline = np.linalg.norm(truth[:3, 3])
    assert 0.5 < baseline < 2.0
    assert _angle_deg(truth[:3, :3], est[:3, :3]) < 0.2
    assert np.linalg.norm(truth[:3, 3] - est[:3, 3]) < 0.002 * baseline  # < 2 mm at 1 m
    assert rig[0].cam_from_rig == np.eye(4).tolist()


def test_no_board_in_view_is_one_clear_error(tmp_path, synthetic_session):
    src = synthetic_session("pour", frames=4, size="96x72")
    with pytest.raises(InputError, match=r"the board was found in 0 of 4 frames"):
        calibrate_intrinsics(src, BoardSpec(), write=False)
    with pytest.raises(InputError, match="at least 2 cameras"):
        calibrate_rig(src, BoardSpec(), write=False)
