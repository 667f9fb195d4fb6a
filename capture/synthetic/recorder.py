"""Record a synthetic capture: render a preset and write a Session plus its ground truth in ``gt/``."""

from __future__ import annotations

import datetime as _dt
import os
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.capture.sync import sync_report
from hoicap.capture.synthetic.camera import TARGET, CameraModel, handheld_poses, intrinsics, rig_poses
from hoicap.capture.synthetic.config import SyntheticConfig
from hoicap.capture.synthetic.hand import hand_world, skin_albedo
from hoicap.capture.synthetic.mesh import eval_samples, surface_samples
from hoicap.capture.synthetic.presets import Script, follow, run_preset, wanders
from hoicap.capture.synthetic.renderer import FrameScene, Instance, Light, environment
from hoicap.capture.synthetic.sensor import MEANING, sense
from hoicap.capture.synthetic.textures import Noise3D
from hoicap.conventions import FIRST_OBJECT_LABEL, LABEL_LEFT_HAND, LABEL_RIGHT_HAND
from hoicap.geometry import invert_pose
from hoicap.log import get_logger, progress

WORLD_FRAME = ("table-centred: origin at the centre of the table top, z up (table top at z = 0), "
               "+y away from the operator, +x to the operator's right; metres")
HAND_SIDES = (("left", LABEL_LEFT_HAND), ("right", LABEL_RIGHT_HAND))


def timestamps_ns(frames: int, fps: float) -> np.ndarray:
    """``t_i = round(i * 1e9 / fps)`` int64 [F] (all cameras share them)."""
    return np.rint(np.arange(frames) * (1e9 / fps)).astype(np.int64)


def _check_output(out: Path, overwrite: bool) -> None:
    from hoicap.outdir import check_output

    check_output(out, "session", overwrite=overwrite)  # absent, empty, or a session (with --overwrite)


def record(cfg: SyntheticConfig, out: str | Path, overwrite: bool = False, preview: bool = False,
           workers: int | None = 0) -> Path:
    """Render ``cfg`` into the session folder ``out`` (written in a temporary folder, then moved there).

    ``workers``: render processes besides this one, which writes the files (0: render here too; ``None``:
    :func:`default_workers`). Worker processes are spawned, so a calling script needs an
    ``if __name__ == "__main__":`` guard."""
    out = Path(out)
    _check_output(out, overwrite)
    log = get_logger("capture")
    log.info("synthetic capture: %s", cfg.as_source())
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; the session is an ordinary folder
    try:
        render_into(cfg, tmp, workers=workers)
        if preview:
            from hoicap.formats.session import Session
            from hoicap.preview import session_contact_sheet

            session_contact_sheet(Session.read(tmp), tmp / "preview.png")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("wrote %s (%d frames x %d cameras)", out, cfg.frames, cfg.cameras)
    return out


def _camera_poses(cfg: SyntheticConfig, u: np.ndarray) -> list[np.ndarray]:
    """Per camera ``cam_from_world`` [F, 4, 4]."""
    if cfg.camera_path == "handheld":
        return [handheld_poses(u, np.random.default_rng([cfg.seed, 3]))]
    return [np.repeat(T[None], len(u), axis=0) for T in rig_poses(cfg.cameras)]


def _script(cfg: SyntheticConfig, u: np.ndarray, cfw: list[np.ndarray]) -> Script:
    """The preset's script for ``cfg`` (its motion variant included) at times ``u``, cameras ``cfw``."""
    dirs = np.stack([invert_pose(c[0])[:3, 3] for c in cfw]) - TARGET
    return run_preset(cfg.scene, np.random.default_rng([cfg.seed, 2]), u, dirs / np.linalg.norm(dirs, axis=1,
                                                                                                  keepdims=True),
                      np.random.default_rng([cfg.seed, 9, cfg.motion]) if cfg.motion else None,
                      wander_variant=wanders(cfg.motion))


def _instances(script: Script, f: int, skin_noise: Noise3D) -> tuple[list[Instance], np.ndarray]:
    """Dynamic instances at frame ``f`` (hands then objects, each with its label) and joints [2, 21, 3]."""
    joints = np.full((2, 21, 3), np.nan)
    insts: list[Instance] = []
    for h, (side, label) in enumerate(HAND_SIDES):
        if side not in script.hands:
            continue
        shape = script.hands[side]
        w = script.wraps[side][f]
        mesh, J = hand_world(shape, side, script.hand_poses[side][f], float(script.grasps[side][f]),
                             tuple(float(x) for x in w) if np.isfinite(w).all() else None)
        joints[h] = J
        skin = np.asarray(shape.skin)
        insts.append(Instance(mesh, label, lambda loc, fp, s=skin: skin_albedo(s, loc, skin_noise)))
    for k, obj in enumerate(script.objects):
        insts.append(Instance(obj.mesh.transformed(script.object_poses[f, k]), FIRST_OBJECT_LABEL + k, obj.albedo))
    return insts, joints


class RenderContext:
    """Everything a frame needs, rebuilt deterministically from the config (also inside worker processes)."""

    def __init__(self, cfg: SyntheticConfig) -> None:
        self.cfg = cfg
        F = cfg.frames
        self.u = np.arange(F) / max(F - 1, 1)
        self.ts = timestamps_ns(F, cfg.fps)
        self.K = intrinsics(cfg.width, cfg.height, cfg.hfov_deg)
        self.model = CameraModel(cfg.width, cfg.height, self.K, np.asarray(cfg.distortion, dtype=np.float64))
        self.rays = self.model.rays_cam().astype(np.float32)
        self.cfw = _camera_poses(cfg, self.u)
        self.names = [f"cam{i}" for i in range(len(self.cfw))]
        self.script = _script(cfg, self.u, self.cfw)
        if cfg.follow:
            scene, seed = cfg.follow_source()
            other = replace(cfg, scene=scene, seed=seed, follow="")
            other_cfw = _camera_poses(other, self.u)
            self.script = follow(self.script, _script(other, self.u, other_cfw), self.cfw[0], other_cfw[0],
                                 f"{scene}:{seed}")
        lrng = np.random.default_rng([cfg.seed, 4])
        a = lrng.uniform(0, 2 * np.pi)
        self.light = Light(np.array([0.6 * np.cos(a), 0.6 * np.sin(a) - 0.2, lrng.uniform(1.3, 1.8)]),
                           ambient=float(lrng.uniform(0.28, 0.42)), intensity=float(lrng.uniform(0.9, 1.1)),
                           shadows=cfg.shadows)
        self.background = lrng.uniform(0.2, 0.4, 3).astype(np.float32)
        self.static = environment(np.random.default_rng([cfg.seed, 1]))
        self.skin_noise = Noise3D(np.random.default_rng([cfg.seed, 6]))
        # GT surface samples: fixed triangles and barycentrics per instance (the topology never changes)
        srng = np.random.default_rng([cfg.seed, 5])
        dyn0, _ = _instances(self.script, 0, self.skin_noise)
        self.samples = [(k, *surface_samples(inst.mesh, cfg.gt_points, srng)) for k, inst in enumerate(dyn0)]

    def render_frame(self, f: int) -> dict[str, Any]:
        """Views of every camera at frame ``f`` plus the frame's ground truth (arrays only, picklable)."""
        cfg = self.cfg
        dyn, joints = _instances(self.script, f, self.skin_noise)
        pts = [eval_samples(dyn[k].mesh, tri, bary) for k, tri, bary in self.samples]
        out: dict[str, Any] = {
            "joints": joints, "views": {}, "joints_2d": {},
            "xyz": np.concatenate([p for p, _ in pts]) if pts else np.zeros((0, 3)),
            "normals": np.concatenate([n for _, n in pts]) if pts else np.zeros((0, 3)),
            "labels": np.concatenate([np.full(len(p), dyn[k].label, np.uint8)
                                      for (k, _, _), (p, _) in zip(self.samples, pts, strict=True)])
            if pts else np.zeros(0, np.uint8)}
        scene = FrameScene(self.static + dyn)
        for c, name in enumerate(self.names):
            view = scene.render(self.rays, self.cfw[c][f], self.K[0, 0], self.light,
                                np.random.default_rng([cfg.seed, 7, c, f]), self.background)
            if cfg.depth:
                view["sensor_depth"], view["confidence"] = sense(view["depth"], view["cos_incidence"],
                                                                 np.random.default_rng([cfg.seed, 8, c, f]))
            del view["cos_incidence"]
            out["views"][name] = view
            j2 = np.full((2, 21, 2), np.nan)
            for h in range(2):
                if np.isfinite(joints[h]).all():
                    uv, z = self.model.project(self.cfw[c][f], joints[h])
                    uv[z <= 0] = np.nan
                    j2[h] = uv
            out["joints_2d"][name] = j2
        return out


_WORKER_CTX: RenderContext | None = None


def _worker_init(cfg: SyntheticConfig) -> None:
    global _WORKER_CTX
    _WORKER_CTX = RenderContext(cfg)


def _worker_frame(f: int) -> dict[str, Any]:
    assert _WORKER_CTX is not None
    return _WORKER_CTX.render_frame(f)


def default_workers(cfg: SyntheticConfig) -> int:
    """Render processes worth starting besides the writing one: none for small captures (each costs about
    a second to start), else one per spare CPU (the writing process keeps one busy encoding PNGs), at most 4."""
    if cfg.frames * cfg.cameras * cfg.width * cfg.height < 40 * 320 * 240:
        return 0
    return max(1, min((os.cpu_count() or 1) - 1, 4))


def render_into(cfg: SyntheticConfig, root: Path, workers: int | None = 0) -> Path:
    """Render every frame of ``cfg`` and write the session and ``gt/`` into the empty folder ``root``.

    ``workers`` >= 1 renders frames in that many processes (spawned, each rebuilding the scene from
    ``cfg``) while this one writes; 0 renders here; ``None`` = :func:`default_workers`. The output does not
    depend on it:
    every random draw is seeded by (seed, purpose, camera, frame).
    """
    from hoicap.formats.gt import GroundTruthWriter, GTCamera
    from hoicap.formats.session import SessionWriter, Take

    ctx = RenderContext(cfg)
    script, names, K, F = ctx.script, ctx.names, ctx.K, cfg.frames
    label_names = {lab: f"{side}_hand" for side, lab in HAND_SIDES if side in script.hands}
    label_names.update({FIRST_OBJECT_LABEL + k: o.name for k, o in enumerate(script.objects)})
    cams = []
    for i, name in enumerate(names):
        kw: dict[str, Any] = {"confidence_meaning": MEANING} if cfg.depth else {}
        rig = ctx.cfw[i][0] @ invert_pose(ctx.cfw[0][0]) if cfg.camera_path == "static" else np.eye(4)
        cams.append(SessionWriter.camera(
            name, cfg.width, cfg.height, K, depth=cfg.depth, confidence=cfg.depth, dist=list(cfg.distortion),
            cam_from_rig=rig.tolist(), fps=cfg.fps, model="hoicap synthetic pinhole", serial=f"synthetic-{i}", **kw))
    created = _dt.datetime(2024, 1, 1, tzinfo=_dt.timezone.utc) + _dt.timedelta(seconds=cfg.seed)  # deterministic
    writer = SessionWriter(root, cams, source=cfg.as_source(), overwrite=True, rgb_format=cfg.rgb_format,
                           take=Take(task=script.task, objects=[o.name for o in script.objects]),
                           created=created.isoformat(timespec="seconds"))
    gtw = GroundTruthWriter(root / "gt")
    joints_all = np.full((F, 2, 21, 3), np.nan)
    j2d = {n: np.full((F, 2, 21, 2), np.nan) for n in names}
    workers = default_workers(cfg) if workers is None else max(0, int(workers))
    pool = None
    if workers >= 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                   initargs=(cfg,))
        frames = pool.map(_worker_frame, range(F))
    else:
        frames = map(ctx.render_frame, range(F))
    try:
        for f, fr in enumerate(progress(frames, "rendering", total=F)):
            joints_all[f] = fr["joints"]
            for name in names:
                v = fr["views"][name]
                writer.add_frame(name, int(ctx.ts[f]), v["rgb"], depth=v.get("sensor_depth"),
                                 confidence=v.get("confidence"))
                j2d[name][f] = fr["joints_2d"][name]
            gtw.write_frame(f, fr["xyz"], fr["labels"], {n: fr["views"][n]["labels"] for n in names},
                            {n: fr["views"][n]["depth"] for n in names}, normals=fr["normals"])
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    gtw.finish(timestamps_ns=ctx.ts, cameras={n: GTCamera(K=K.tolist(), dist=list(cfg.distortion), width=cfg.width,
                                                           height=cfg.height) for n in names},
               cam_from_world=dict(zip(names, ctx.cfw, strict=True)), hand_joints=joints_all, joints_2d=j2d,
               object_poses=script.object_poses, label_names=label_names,
               objects=[{"label": FIRST_OBJECT_LABEL + k, **o.describe()} for k, o in enumerate(script.objects)],
               scene=_scene_record(cfg, script, ctx.light))
    writer.doc.has_gt = True
    writer.doc.sync = sync_report({n: ctx.ts for n in names}) if len(names) > 1 else {}
    return writer.close()


def _scene_record(cfg: SyntheticConfig, script: Script, light: Light) -> dict[str, Any]:
    return {"preset": cfg.scene, "seed": cfg.seed, "task": script.task, "world_frame": WORLD_FRAME,
            "hands": {s: {"length_m": round(h.length, 5), "width_scale": round(h.width, 4),
                          "skin_rgb": [round(c, 4) for c in h.skin]} for s, h in script.hands.items()},
            "light": {"position_m": [round(float(x), 5) for x in light.position], "ambient": round(light.ambient, 4),
                      "intensity": round(light.intensity, 4), "shadows": light.shadows},
            "gt_points_per_instance": cfg.gt_points, "depth_model": MEANING if cfg.depth else None,
            "hand_joint_order": "hoicap.conventions.HAND_JOINT_NAMES; index 0 left hand, 1 right hand"}
