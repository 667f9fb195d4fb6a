"""RGB-D odometry on the shared 7-Scenes frames: ATE (SE(3)-aligned, metres) and seconds per frame of hoicap's
trackers against Open3D's plain frame-to-frame odometry (``compute_rgbd_odometry`` chained), in the same run.

    python bench/bench_odometry.py [--frames 100] [--scale 0.5] [--out results.json]

The frames are every 4th of 7-Scenes frames 0-396 (../shared/data/real/rgbd/7scenes, KinectFusion poses as
ground truth). Prints a table and one JSON object: wall-clock seconds per frame (compare rows of one run) and the
process's CPU seconds per frame (all threads; less sensitive to other load on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
if not REAL.is_dir():  # the repository may sit in a worktree beside shared/
    REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "real"


def open3d_frame_to_frame(session: Any, n: int, scale: float) -> np.ndarray:
    """``cam_from_world`` [n, 4, 4] from Open3D's hybrid RGB-D odometry between consecutive frames, chained
    (identity initialisation, Open3D's default options but hoicap's depth range): the reference."""
    import cv2
    import open3d as o3d

    from hoicap.geometry import compose, invert_pose

    cam = session.camera("cam0")
    K = cam.intrinsics
    W, H = round(cam.width * scale), round(cam.height * scale)
    intr = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0] * scale, K[1, 1] * scale, (K[0, 2] + 0.5) * scale - 0.5,
                                             (K[1, 2] + 0.5) * scale - 0.5)
    option = o3d.pipelines.odometry.OdometryOption()
    option.depth_max = 4.0

    def rgbd(i: int) -> Any:
        rgb = cv2.resize(session.rgb("cam0", i), (W, H), interpolation=cv2.INTER_AREA)
        d = cv2.resize(np.nan_to_num(session.depth("cam0", i), nan=0.0).astype(np.float32), (W, H),
                       interpolation=cv2.INTER_NEAREST)
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(rgb)), o3d.geometry.Image(d), depth_scale=1.0, depth_trunc=4.0,
            convert_rgb_to_intensity=True)

    world_from_cam = [np.eye(4)]
    prev = rgbd(0)
    for i in range(1, n):
        cur = rgbd(i)
        ok, T, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
            cur, prev, intr, np.eye(4), o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(), option)
        world_from_cam.append(compose(world_from_cam[-1], np.asarray(T) if ok else np.eye(4)))
        prev = cur
    return invert_pose(np.stack(world_from_cam))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--scale", type=float, default=0.5, help="image scale of every tracker (0.5 = 320x240)")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()

    from hoicap.capture.record import record
    from hoicap.capture.sources.files import FileSource
    from hoicap.formats.session import Session
    from hoicap.reconstruct.config import OdometryConfig
    from hoicap.reconstruct.metrics import ate
    from hoicap.reconstruct.poses.odometry import odometry_poses

    src = REAL / "rgbd" / "7scenes"
    if not src.is_dir():
        print(json.dumps({"skipped": f"{src} absent"}))
        return
    tmp = Path(tempfile.mkdtemp())
    record(FileSource(src), tmp / "s", max_frames=args.frames, handle_signals=False)
    s = Session.read(tmp / "s")
    n = s.num_frames()
    gt = s.poses("cam0")
    runs = {
        "hoicap frame-to-model (TSDF), the default": lambda: odometry_poses(
            s, "cam0", list(range(n)), OdometryConfig(scale=args.scale)).cam_from_world,
        "hoicap keyframes + loops + pose graph": lambda: odometry_poses(
            s, "cam0", list(range(n)), OdometryConfig(tracker="keyframes", scale=args.scale)).cam_from_world,
        "Open3D frame-to-frame, chained": lambda: open3d_frame_to_frame(s, n, args.scale),
    }
    out: dict[str, Any] = {"machine": platform.platform(), "frames": n, "scale": args.scale, "results": {}}
    for label, fn in runs.items():
        t, c = time.perf_counter(), time.process_time()
        T = fn()
        dt, dc = time.perf_counter() - t, time.process_time() - c
        a = ate(T, gt, with_scale=False)
        out["results"][label] = {"ate_rmse_m": round(a["rmse_m"], 4), "ate_max_m": round(a["max_m"], 4),
                                 "rotation_mean_deg": round(a["rotation_mean_deg"], 2),
                                 "seconds_per_frame": round(dt / n, 3), "cpu_seconds_per_frame": round(dc / n, 3)}
    out["trajectory_m"] = round(a["trajectory_length_m"], 3)
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"7-Scenes, {n} frames, {out['trajectory_m']} m, scale {args.scale}")
    print(f"{'tracker':45s} {'ATE RMSE cm':>11s} {'max cm':>7s} {'rot deg':>7s} {'s/frame':>7s} {'CPU s/frame':>11s}")
    for label, r in out["results"].items():
        print(f"{label:45s} {r['ate_rmse_m'] * 100:11.2f} {r['ate_max_m'] * 100:7.2f} {r['rotation_mean_deg']:7.2f} "
              f"{r['seconds_per_frame']:7.3f} {r['cpu_seconds_per_frame']:11.3f}")
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
