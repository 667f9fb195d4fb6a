"""Self-consistency measures of a synthetic capture's ground truth (used by the benchmark and the docs).

The tests check the same properties with their own code; this module reports numbers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.geometry import invert_pose


def _rays(K: np.ndarray, dist: np.ndarray, w: int, h: int) -> np.ndarray:
    from hoicap.capture.synthetic.camera import CameraModel

    return CameraModel(w, h, K, dist).rays_cam()


def consistency_report(session: Any, frames: int = 4) -> dict[str, float]:
    """Numbers for ``session`` (with ``gt/``), over up to ``frames`` frames evenly spaced and all cameras:

    * ``backprojection_median_mm``: noise-free depth inside the masks, back-projected, to the GT surface
      samples of the same label (point-to-plane distance to the nearest sample, median, mm);
    * ``mask_agreement``: fraction of visible GT points whose pixel in the mask carries their label;
    * ``joint_reprojection_max_px``: 2D joints vs ``cv2.projectPoints`` of the 3D joints;
    * ``rig_extrinsics_max_error``: ``cam_from_rig`` vs per-frame ``cam_from_world`` (matrix entries);
    * ``sift_keypoints_background``: SIFT keypoints on the background of the first frame of the first camera.
    """
    import cv2
    from scipy.spatial import cKDTree

    gt = session.gt
    idx = np.unique(np.rint(np.linspace(0, gt.num_frames - 1, min(frames, gt.num_frames))).astype(int))
    plane: list[np.ndarray] = []
    agree = total = 0
    jerr = 0.0
    rig_err = 0.0
    for cam in gt.camera_names:
        c = gt.doc.cameras[cam]
        K, dist = gt.K(cam), gt.dist(cam)
        rays = _rays(K, dist, c.width, c.height)
        T_all = gt.cam_from_world(cam)
        ref = gt.cam_from_world(gt.camera_names[0])
        rig = session.camera(cam).rig_pose
        if session.doc.source.get("camera_path", "static") == "static":
            rig_err = max(rig_err, float(np.abs(T_all @ invert_pose(ref) - rig).max()))
        for f in idx:
            T = T_all[f]
            xyz, labels = gt.points(int(f))
            normals = gt.normals(int(f))
            depth, mask = gt.depth(cam, int(f)), gt.masks(cam, int(f))
            inner = cv2.erode((mask > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
            sel = inner & np.isfinite(depth)
            wfc = invert_pose(T)
            pw = (rays[sel] * depth[sel][:, None]) @ wfc[:3, :3].T + wfc[:3, 3]
            for lab in np.unique(mask[sel]):
                m = mask[sel] == lab
                pts = xyz[labels == lab]
                _, j = cKDTree(pts).query(pw[m])
                if normals is not None:
                    plane.append(np.abs(np.sum((pw[m] - pts[j]) * normals[labels == lab][j], axis=1)))
            pc = xyz @ T[:3, :3].T + T[:3, 3]
            uv, _ = cv2.projectPoints(pc.astype(np.float64), np.zeros(3), np.zeros(3), K, dist if len(dist) else None)
            px = np.rint(uv[:, 0]).astype(int)
            ok = (px[:, 0] >= 0) & (px[:, 0] < c.width) & (px[:, 1] >= 0) & (px[:, 1] < c.height) & (pc[:, 2] > 0)
            px, lab_ok, z = px[ok], labels[ok], pc[ok, 2]
            vis = np.abs(depth[px[:, 1], px[:, 0]] - z) < 0.002
            agree += int(np.sum(mask[px[vis, 1], px[vis, 0]] == lab_ok[vis]))
            total += int(vis.sum())
            J, J2 = gt.hand_joints(int(f)), gt.joints_2d(cam, int(f))
            for h in range(2):
                if np.isfinite(J[h]).all():
                    pj = J[h] @ T[:3, :3].T + T[:3, 3]
                    uvj, _ = cv2.projectPoints(pj, np.zeros(3), np.zeros(3), K, dist if len(dist) else None)
                    jerr = max(jerr, float(np.nanmax(np.abs(uvj[:, 0] - J2[h]))))
    cam0 = gt.camera_names[0]
    gray = cv2.cvtColor(session.rgb(cam0, 0), cv2.COLOR_RGB2GRAY)
    kp = cv2.SIFT_create().detect(gray, (gt.masks(cam0, 0) == 0).astype(np.uint8))
    back = np.concatenate(plane) if plane else np.zeros(0)
    return {"backprojection_median_mm": float(np.median(back) * 1000) if len(back) else float("nan"),
            "backprojection_p90_mm": float(np.percentile(back, 90) * 1000) if len(back) else float("nan"),
            "mask_agreement": agree / max(total, 1), "joint_reprojection_max_px": jerr,
            "rig_extrinsics_max_error": rig_err, "sift_keypoints_background": float(len(kp))}
