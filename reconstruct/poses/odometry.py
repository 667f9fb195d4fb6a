"""RGB-D odometry with Open3D (legacy pipelines): frame-to-frame and frame-to-keyframe edges, loop closures
between keyframes that see the same place, and a global pose-graph optimisation (Levenberg-Marquardt)."""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.formats.session import Session
from hoicap.geometry import invert_pose
from hoicap.log import get_logger, progress
from hoicap.reconstruct.config import OdometryConfig
from hoicap.reconstruct.labels import LabelSource, NoLabels
from hoicap.reconstruct.poses import PoseRefusal, PoseResult
from hoicap.reconstruct.poses.sfm import dynamic_mask

log = get_logger("reconstruct")


def _angle_deg(T: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))


def _moves_more(T: np.ndarray, metres: float, degrees: float) -> bool:
    """Whether the rigid motion ``T`` (4x4) translates more than ``metres`` or rotates more than ``degrees``."""
    return bool(np.linalg.norm(T[:3, 3]) > metres or _angle_deg(T) > degrees)


def odometry_poses(session: Session, camera: str, frames: list[int], cfg: OdometryConfig,
                   labels: LabelSource | None = None) -> PoseResult:
    """``cam_from_world`` of ``frames`` (session indices); the world is the first frame's camera.

    Hands and objects of the label maps (when given) get no depth here, so only the static scene drives
    the odometry.
    """
    import cv2
    import open3d as o3d

    cam = session.camera(camera)
    if not cam.has_depth:
        raise InputError(f"--poses rgbd-odometry needs depth; camera '{camera}' of {session.root} has none "
                         "(use --poses sfm)")
    K = cam.intrinsics
    s = cfg.scale
    W, H = round(cam.width * s), round(cam.height * s)
    intr = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0] * s, K[1, 1] * s, (K[0, 2] + 0.5) * s - 0.5,
                                             (K[1, 2] + 0.5) * s - 0.5)
    option = o3d.pipelines.odometry.OdometryOption()
    option.depth_max = cfg.max_depth
    option.depth_diff_max = cfg.depth_diff_max
    jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()

    labels = labels or NoLabels()

    def rgbd(k: int) -> Any:
        i = frames[k]
        rgb = session.rgb(camera, i)
        d = np.nan_to_num(session.depth(camera, i), nan=0.0).astype(np.float32)
        lab = labels.labels_for_frame(k) if cfg.mask_dynamic else None
        if lab is not None:  # label maps only: a skin-colour guess removes too much of a real room
            d[dynamic_mask(rgb, lab)] = 0.0
        if s != 1:
            rgb = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA)
            d = cv2.resize(d, (W, H), interpolation=cv2.INTER_NEAREST)
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(rgb)), o3d.geometry.Image(d), depth_scale=1.0,
            depth_trunc=cfg.max_depth, convert_rgb_to_intensity=True)

    def odo(a: Any, b: Any, init: np.ndarray, sequential: bool = False) -> tuple[bool, np.ndarray, np.ndarray]:
        ok, T, info = o3d.pipelines.odometry.compute_rgbd_odometry(a, b, intr, init, jac, option)
        T = np.asarray(T)
        # a 'success' that moves far from its initialisation diverged (e.g. into a wrong basin); between
        # consecutive frames the motion itself is bounded too, else a wrong step feeds the constant-velocity
        # guess of the next pair, which may then go max_jump further, and the chain runs away
        if _moves_more(invert_pose(np.asarray(init)) @ T, cfg.max_jump, 30.0) or (
                sequential and _moves_more(T, cfg.max_jump, 30.0)):
            ok = False
        return bool(ok), T, np.asarray(info)

    n = len(frames)
    images = [rgbd(k) for k in progress(range(n), "odometry: loading", total=n)]
    graph = o3d.pipelines.registration.PoseGraph()
    world_from_cam = [np.eye(4)]
    graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(np.eye(4)))
    keyframes = [0]
    edges = {"sequential": 0, "keyframe": 0, "keyframe_rejected": 0, "loop": 0, "failed": 0}
    velocity = np.eye(4)
    for i in progress(range(1, n), "odometry", total=n - 1):
        # frame-to-frame, initialised with constant velocity (trans maps frame i's points into frame i-1's)
        ok, T, info = odo(images[i], images[i - 1], invert_pose(velocity), sequential=True)
        if not ok:
            ok, T, info = odo(images[i], images[i - 1], np.eye(4), sequential=True)
        if not ok:
            edges["failed"] += 1
            T, info = invert_pose(velocity), np.eye(6) * 1e-3
        pose = world_from_cam[i - 1] @ T
        velocity = invert_pose(T)
        kf = keyframes[-1]
        if kf != i - 1:  # frame to keyframe: a longer baseline, less drift
            init_k = invert_pose(world_from_cam[kf]) @ pose
            ok_k, T_k, info_k = odo(images[i], images[kf], init_k)
            corr = invert_pose(init_k) @ T_k  # it refines the chain's drift: a large change is a wrong basin
            if ok_k and _moves_more(corr, cfg.keyframe_max_correction, 3.0):
                ok_k = False
                edges["keyframe_rejected"] += 1
            if ok_k:
                pose = world_from_cam[kf] @ T_k
                graph.edges.append(o3d.pipelines.registration.PoseGraphEdge(i, kf, T_k, info_k, uncertain=False))
                edges["keyframe"] += 1
        world_from_cam.append(pose)
        graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(pose))
        graph.edges.append(o3d.pipelines.registration.PoseGraphEdge(i, i - 1, T, info, uncertain=False))
        edges["sequential"] += 1
        rel = invert_pose(world_from_cam[kf]) @ pose
        if np.linalg.norm(rel[:3, 3]) > cfg.keyframe_translation or _angle_deg(rel) > cfg.keyframe_rotation_deg:
            # loop closures: older keyframes near this pose
            cands = []
            for j in keyframes[:-cfg.loop_min_gap] if len(keyframes) > cfg.loop_min_gap else []:
                rel_j = invert_pose(world_from_cam[j]) @ pose
                dist, ang = float(np.linalg.norm(rel_j[:3, 3])), _angle_deg(rel_j)
                if dist <= cfg.loop_radius and ang <= cfg.loop_angle_deg:
                    cands.append((dist / cfg.loop_radius + ang / cfg.loop_angle_deg, j, rel_j))
            for _, j, rel_j in sorted(cands, key=lambda c: c[0])[:cfg.loop_max]:
                ok_l, T_l, info_l = odo(images[i], images[j], rel_j)
                corr = invert_pose(rel_j) @ T_l  # how far the loop moves the odometry's estimate
                small = not _moves_more(corr, cfg.loop_max_correction, 3.0)
                if ok_l and small and _fitness(info_l, W * H) >= cfg.min_fitness:
                    graph.edges.append(o3d.pipelines.registration.PoseGraphEdge(i, j, T_l, info_l, uncertain=True))
                    edges["loop"] += 1
            keyframes.append(i)
    criteria = o3d.pipelines.registration.GlobalOptimizationConvergenceCriteria()
    opt = o3d.pipelines.registration.GlobalOptimizationOption(max_correspondence_distance=0.03,
                                                              edge_prune_threshold=0.25, reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        o3d.pipelines.registration.global_optimization(
            graph, o3d.pipelines.registration.GlobalOptimizationLevenbergMarquardt(), criteria, opt)
    Wc = np.stack([np.asarray(node.pose) for node in graph.nodes])
    chained = np.stack(world_from_cam)
    path = float(np.linalg.norm(np.diff(chained[:, :3, 3], axis=0), axis=1).sum())
    moved = float(np.linalg.norm(Wc[:, :3, 3] - chained[:, :3, 3], axis=1).max())
    graph_state = "optimised"
    if not np.isfinite(Wc).all() or moved > 0.2 + 0.1 * path:  # the optimisation diverged: keep the odometry
        log.warning("pose-graph optimisation moved a camera by %.2f m (path %.2f m): rejected, keeping the "
                    "odometry chain", moved, path)
        Wc, graph_state = chained, "rejected (diverged)"
    if edges["failed"] > n // 2:
        raise PoseRefusal(f"RGB-D odometry failed on {edges['failed']} of {n - 1} frame pairs (too little depth or "
                          "texture, or too fast motion); try --poses sfm or a higher frame rate")
    info = {"keyframes": len(keyframes), "edges": edges, "pose_graph": graph_state, "max_graph_correction_m":
            round(moved, 4), "world": "the first frame's camera", "scale": "metric"}
    return PoseResult(invert_pose(Wc), K, info)


def _fitness(info: np.ndarray, pixels: int) -> float:
    """Fraction of pixels with correspondences (Open3D's information matrix [5, 5] entry counts them)."""
    return float(info[5, 5]) / max(pixels, 1)
