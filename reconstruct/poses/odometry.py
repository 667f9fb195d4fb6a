"""RGB-D odometry with Open3D.

Two trackers: ``model`` (default) tracks each frame against a depth map raycast from a TSDF of the frames tracked
so far (Open3D's tensor SLAM pieces, KinectFusion-style frame-to-model point-to-plane ICP, coarse to fine), so
the error does not accumulate frame by frame; ``keyframes`` (legacy pipelines) chains frame-to-frame and
frame-to-keyframe edges, adds loop closures between keyframes that see the same place, and optimises the pose
graph (Levenberg-Marquardt). Every composed pose is projected back onto SE(3) and the result is checked.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hoicap.errors import InputError
from hoicap.formats.session import Session
from hoicap.geometry import compose, invert_pose, rigid, rotation_error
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
    the odometry (and, with the ``model`` tracker, only the static scene is fused into the TSDF).
    """
    import cv2

    cam = session.camera(camera)
    if not cam.has_depth:
        raise InputError(f"--poses rgbd-odometry needs depth; camera '{camera}' of {session.root} has none "
                         "(use --poses sfm)")
    K = cam.intrinsics
    s = cfg.scale
    W, H = round(cam.width * s), round(cam.height * s)
    Ks = np.array([[K[0, 0] * s, 0, (K[0, 2] + 0.5) * s - 0.5], [0, K[1, 1] * s, (K[1, 2] + 0.5) * s - 0.5],
                   [0, 0, 1]])
    labels = labels or NoLabels()

    def load(k: int) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 [H, W, 3] and depth float32 [H, W] (m, 0 = none) of frame ``k`` at the odometry's scale."""
        i = frames[k]
        rgb = session.rgb(camera, i)
        d = np.nan_to_num(session.depth(camera, i), nan=0.0).astype(np.float32)
        lab = labels.labels_for_frame(k) if cfg.mask_dynamic else None
        if lab is not None:  # label maps only: a skin-colour guess removes too much of a real room
            d[dynamic_mask(rgb, lab)] = 0.0
        if s != 1:
            rgb = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA)
            d = cv2.resize(d, (W, H), interpolation=cv2.INTER_NEAREST)
        return np.ascontiguousarray(rgb), d

    n = len(frames)
    images = [load(k) for k in progress(range(n), "odometry: loading", total=n)]
    spread = np.array([_normal_spread(d, Ks) for _, d in images])
    tracker = cfg.tracker
    if tracker == "auto":  # a table top fills the view: point-to-plane ICP on the TSDF would slide along it
        tracker = "model" if np.median(spread) >= cfg.min_normal_spread else "keyframes"
    if tracker == "model":
        world_from_cam, info = _track_to_model(images, Ks, spread < cfg.min_normal_spread, cfg)
    else:
        world_from_cam, info = _keyframe_graph(images, Ks, cfg)
    Wc = rigid(world_from_cam)
    err = float(np.max(rotation_error(Wc)))
    if not np.isfinite(Wc).all() or err > 1e-9:  # cannot happen after rigid(); a guard for the scan's own check
        raise PoseRefusal(f"RGB-D odometry produced invalid poses (rotation error {err:.1e}); try --poses sfm")
    if info["failed"] > n // 2:
        raise PoseRefusal(f"RGB-D odometry failed on {info['failed']} of {n - 1} frames (too little depth or "
                          "texture, or too fast motion); try --poses sfm or a higher frame rate")
    info.update({"tracker": tracker, "normal_spread_median": round(float(np.median(spread)), 3),
                 "world": "the first frame's camera", "scale": "metric"})
    return PoseResult(invert_pose(Wc), K, info)


def _normal_spread(d: np.ndarray, Ks: np.ndarray) -> float:
    """Smallest eigenvalue of the mean ``n n^T`` of the surface normals of depth ``d`` [H, W] (m, 0 = none):
    about 1/3 for a room seen from inside, near 0 when one plane dominates (a table top), where point-to-plane
    ICP cannot see sliding along the plane."""
    from hoicap.geometry import backproject_depth

    P = backproject_depth(np.where(d > 0, d, np.nan), Ks)
    n = np.cross(P[1:-1, 2:] - P[1:-1, :-2], P[2:, 1:-1] - P[:-2, 1:-1]).reshape(-1, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
    n = n[np.isfinite(n).all(axis=1)]
    return float(np.linalg.eigvalsh(n.T @ n / len(n))[0]) if len(n) > 100 else 0.0


def _track_to_model(images: list[tuple[np.ndarray, np.ndarray]], Ks: np.ndarray, planar: np.ndarray,
                    cfg: OdometryConfig) -> tuple[np.ndarray, dict[str, Any]]:
    """Frame-to-model tracking: ``world_from_cam`` [F, 4, 4] of the RGB-D ``images`` (RGB uint8, depth m; intrinsics
    ``Ks`` [3, 3] at their size) and what was measured. Each frame is registered (3 pyramid levels, initialised
    with constant velocity) to the TSDF raycast at the previous pose, then fused into the TSDF: point-to-plane
    ICP, or the hybrid (depth + intensity) term on the frames marked ``planar`` [F] (nearly one plane)."""
    import open3d as o3d
    import open3d.core as o3c

    odometry, slam = o3d.t.pipelines.odometry, o3d.t.pipelines.slam
    H, W = images[0][1].shape
    dev = o3c.Device("CPU:0")
    intr = o3c.Tensor(Ks, o3c.float64)
    model = slam.Model(cfg.voxel_size, 16, 10_000, o3c.Tensor(np.eye(4)), dev)
    frame, raycast = slam.Frame(H, W, intr, dev), slam.Frame(H, W, intr, dev)
    criteria = [odometry.OdometryConvergenceCriteria(k) for k in (12, 6, 4)]  # coarse to fine
    loss = odometry.OdometryLossParams(cfg.depth_diff_max)
    trunc = 8.0  # voxels
    pose, velocity = np.eye(4), np.eye(4)
    world_from_cam, failed, fitness = [], 0, []
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        for k in progress(range(len(images)), "odometry", total=len(images)):
            rgb, d = images[k]
            frame.set_data_from_image("depth", o3d.t.geometry.Image(o3c.Tensor(d)))
            frame.set_data_from_image("color", o3d.t.geometry.Image(o3c.Tensor(rgb.astype(np.float32) / 255)))
            ok = True
            if k > 0:
                method = odometry.Method.Hybrid if planar[k] else odometry.Method.PointToPlane
                try:  # velocity maps this frame's camera into the previous one (constant-velocity guess)
                    r = odometry.rgbd_odometry_multi_scale(
                        o3d.t.geometry.RGBDImage(frame.get_data_as_image("color"), frame.get_data_as_image("depth")),
                        o3d.t.geometry.RGBDImage(raycast.get_data_as_image("color"),
                                                 raycast.get_data_as_image("depth")),
                        intr, o3c.Tensor(velocity), 1.0, cfg.max_depth, criteria, method, loss)
                    step, fitness_px = rigid(r.transformation.numpy()), float(r.fitness)
                except RuntimeError:  # "Singular 6x6 linear system": too few correspondences at some level
                    step, fitness_px = velocity, 0.0
                valid = max(int(np.count_nonzero((d > 0) & (d < cfg.max_depth))), 1)
                fit = fitness_px * H * W / valid  # inliers per valid depth pixel
                fitness.append(fit)
                ok = bool(np.isfinite(step).all() and fit >= cfg.min_track_fitness
                          and not _moves_more(invert_pose(velocity) @ step, cfg.max_jump, 30.0)
                          and not _moves_more(step, cfg.max_jump, 30.0))
                if not ok:  # keep the guess; the frame is not fused, so a wrong step cannot corrupt the model
                    failed += 1
                    step = velocity
                pose, velocity = compose(pose, step), step
            world_from_cam.append(pose)
            model.update_frame_pose(k, o3c.Tensor(pose))
            if ok:
                model.integrate(frame, 1.0, cfg.max_depth, trunc)
            colour = k + 1 < len(images) and planar[k + 1]  # the hybrid term needs the model's colours
            model.synthesize_model_frame(raycast, 1.0, 0.1, cfg.max_depth, trunc, colour)
    info = {"failed": failed, "voxel_size_m": cfg.voxel_size, "hybrid_frames": int(sum(planar[1:])),
            "fitness_median": round(float(np.median(fitness)), 3) if fitness else None,
            "fitness_min": round(float(np.min(fitness)), 3) if fitness else None}
    return np.stack(world_from_cam), info


class _PairOdometry:
    """Open3D's hybrid (depth + intensity) RGB-D odometry between two frames, its results bounded."""

    def __init__(self, Ks: np.ndarray, W: int, H: int, cfg: OdometryConfig) -> None:
        import open3d as o3d

        self.cfg = cfg
        self.intr = o3d.camera.PinholeCameraIntrinsic(W, H, Ks[0, 0], Ks[1, 1], Ks[0, 2], Ks[1, 2])
        self.option = o3d.pipelines.odometry.OdometryOption()
        self.option.depth_max = cfg.max_depth
        self.option.depth_diff_max = cfg.depth_diff_max
        self.jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()

    def rgbd(self, rgb: np.ndarray, d: np.ndarray) -> Any:
        """Open3D's RGBD image of RGB uint8 [H, W, 3] and depth float32 [H, W] (m)."""
        import open3d as o3d

        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(rgb), o3d.geometry.Image(d), depth_scale=1.0, depth_trunc=self.cfg.max_depth,
            convert_rgb_to_intensity=True)

    def __call__(self, a: Any, b: Any, init: np.ndarray, sequential: bool = False
                 ) -> tuple[bool, np.ndarray, np.ndarray]:
        """Success, the transformation [4, 4] mapping ``a``'s points into ``b``'s, and its information [6, 6]."""
        import open3d as o3d

        cfg = self.cfg
        ok, T, info = o3d.pipelines.odometry.compute_rgbd_odometry(a, b, self.intr, init, self.jac, self.option)
        T = rigid(np.asarray(T))
        # a 'success' that moves far from its initialisation diverged (e.g. into a wrong basin); between
        # consecutive frames the motion itself is bounded too, else a wrong step feeds the constant-velocity
        # guess of the next pair, which may then go max_jump further, and the chain runs away
        if _moves_more(invert_pose(np.asarray(init)) @ T, cfg.max_jump, 30.0) or (
                sequential and _moves_more(T, cfg.max_jump, 30.0)):
            ok = False
        return bool(ok), T, np.asarray(info)


def _keyframe_graph(images: list[tuple[np.ndarray, np.ndarray]], Ks: np.ndarray,
                    cfg: OdometryConfig) -> tuple[np.ndarray, dict[str, Any]]:
    """Frame-to-frame and frame-to-keyframe hybrid RGB-D odometry, loop closures and a pose graph:
    ``world_from_cam`` [F, 4, 4] of the RGB-D ``images`` (intrinsics ``Ks`` at their size) and what was measured."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    H, W = images[0][1].shape
    odo = _PairOdometry(Ks, W, H, cfg)
    n = len(images)
    rgbd = [odo.rgbd(*im) for im in images]
    graph = reg.PoseGraph()
    world_from_cam = [np.eye(4)]
    graph.nodes.append(reg.PoseGraphNode(np.eye(4)))
    keyframes = [0]
    edges = {"sequential": 0, "keyframe": 0, "keyframe_rejected": 0, "loop": 0, "failed": 0}
    velocity = np.eye(4)
    for i in progress(range(1, n), "odometry", total=n - 1):
        # frame-to-frame, initialised with constant velocity (trans maps frame i's points into frame i-1's)
        ok, T, info = odo(rgbd[i], rgbd[i - 1], invert_pose(velocity), sequential=True)
        if not ok:
            ok, T, info = odo(rgbd[i], rgbd[i - 1], np.eye(4), sequential=True)
        if not ok:
            edges["failed"] += 1
            T, info = invert_pose(velocity), np.eye(6) * 1e-3
        pose = compose(world_from_cam[i - 1], T)
        velocity = invert_pose(T)
        kf = keyframes[-1]
        if kf != i - 1:  # frame to keyframe: a longer baseline, less drift
            pose = _keyframe_edge(odo, rgbd, graph, edges, world_from_cam[kf], pose, i, kf)
        world_from_cam.append(pose)
        graph.nodes.append(reg.PoseGraphNode(pose))
        graph.edges.append(reg.PoseGraphEdge(i, i - 1, T, info, uncertain=False))
        edges["sequential"] += 1
        rel = invert_pose(world_from_cam[kf]) @ pose
        if np.linalg.norm(rel[:3, 3]) > cfg.keyframe_translation or _angle_deg(rel) > cfg.keyframe_rotation_deg:
            _loop_edges(odo, rgbd, graph, edges, world_from_cam, keyframes, pose, i, W * H)
            keyframes.append(i)
    Wc, graph_state, moved = _optimise(graph, np.stack(world_from_cam))
    info = {"failed": edges["failed"], "keyframes": len(keyframes), "edges": edges, "pose_graph": graph_state,
            "max_graph_correction_m": round(moved, 4)}
    return Wc, info


def _keyframe_edge(odo: _PairOdometry, rgbd: list[Any], graph: Any, edges: dict[str, int], kf_pose: np.ndarray,
                   pose: np.ndarray, i: int, kf: int) -> np.ndarray:
    """Frame ``i`` registered to keyframe ``kf`` (world_from_cam ``kf_pose``) from the chain's ``pose``: the
    refined pose, with its edge added to ``graph``, or ``pose`` when the registration failed or moved it by more
    than ``keyframe_max_correction`` (a wrong basin)."""
    import open3d as o3d

    init_k = compose(invert_pose(kf_pose), pose)
    ok_k, T_k, info_k = odo(rgbd[i], rgbd[kf], init_k)
    corr = invert_pose(init_k) @ T_k  # it refines the chain's drift: a large change is a wrong basin
    if ok_k and _moves_more(corr, odo.cfg.keyframe_max_correction, 3.0):
        ok_k = False
        edges["keyframe_rejected"] += 1
    if not ok_k:
        return pose
    graph.edges.append(o3d.pipelines.registration.PoseGraphEdge(i, kf, T_k, info_k, uncertain=False))
    edges["keyframe"] += 1
    return compose(kf_pose, T_k)


def _loop_edges(odo: _PairOdometry, rgbd: list[Any], graph: Any, edges: dict[str, int],
                world_from_cam: list[np.ndarray], keyframes: list[int], pose: np.ndarray, i: int, pixels: int) -> None:
    """Loop closures of the new keyframe ``i`` (at ``pose``): up to ``loop_max`` older keyframes near it,
    registered and added to ``graph`` as uncertain edges when the registration moves the estimate little and
    covers ``min_fitness`` of the ``pixels``."""
    import open3d as o3d

    cfg = odo.cfg
    cands = []
    for j in keyframes[:-cfg.loop_min_gap] if len(keyframes) > cfg.loop_min_gap else []:
        rel_j = compose(invert_pose(world_from_cam[j]), pose)
        dist, ang = float(np.linalg.norm(rel_j[:3, 3])), _angle_deg(rel_j)
        if dist <= cfg.loop_radius and ang <= cfg.loop_angle_deg:
            cands.append((dist / cfg.loop_radius + ang / cfg.loop_angle_deg, j, rel_j))
    for _, j, rel_j in sorted(cands, key=lambda c: c[0])[:cfg.loop_max]:
        ok_l, T_l, info_l = odo(rgbd[i], rgbd[j], rel_j)
        corr = invert_pose(rel_j) @ T_l  # how far the loop moves the odometry's estimate
        small = not _moves_more(corr, cfg.loop_max_correction, 3.0)
        if ok_l and small and _fitness(info_l, pixels) >= cfg.min_fitness:
            graph.edges.append(o3d.pipelines.registration.PoseGraphEdge(i, j, T_l, info_l, uncertain=True))
            edges["loop"] += 1


def _optimise(graph: Any, chained: np.ndarray) -> tuple[np.ndarray, str, float]:
    """Levenberg-Marquardt on the pose graph: world_from_cam [F, 4, 4], "optimised" or (when it moved a camera by
    more than 0.2 m + 10 % of the path of the odometry chain ``chained`` [F, 4, 4], which is kept) "rejected
    (diverged)", and the largest move (m)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    criteria = reg.GlobalOptimizationConvergenceCriteria()
    opt = reg.GlobalOptimizationOption(max_correspondence_distance=0.03, edge_prune_threshold=0.25, reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(), criteria, opt)
    Wc = np.stack([np.asarray(node.pose) for node in graph.nodes])
    path = float(np.linalg.norm(np.diff(chained[:, :3, 3], axis=0), axis=1).sum())
    moved = float(np.linalg.norm(Wc[:, :3, 3] - chained[:, :3, 3], axis=1).max())
    if not np.isfinite(Wc).all() or moved > 0.2 + 0.1 * path:  # the optimisation diverged: keep the odometry
        log.warning("pose-graph optimisation moved a camera by %.2f m (path %.2f m): rejected, keeping the "
                    "odometry chain", moved, path)
        return chained, "rejected (diverged)", moved
    return Wc, "optimised", moved


def _fitness(info: np.ndarray, pixels: int) -> float:
    """Fraction of pixels with correspondences (Open3D's information matrix [5, 5] entry counts them)."""
    return float(info[5, 5]) / max(pixels, 1)
