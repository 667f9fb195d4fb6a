"""Scripted interactions: each preset turns a seed into hand and object trajectories.

World frame: origin at the centre of the table top, z up (table top at z = 0),
+y away from the operator, +x to the operator's right. Hands come from the
operator's side (-y). A grasped object follows its hand rigidly: while
attached, ``world_from_hand = world_from_object @ object_from_hand`` with a
constant grasp transform.

Motion variants (``SyntheticConfig.motion``): variant 0 is the preset's script. Variant k >= 1 keeps the scene
and everything up to the grasp (so frame 0 is identical) and redraws where the held object goes (lift height
and put-down place, slide destination, pour approach and put-down place, hand-over put-down place,
bimanual carry) from its own stream
``(seed, 9, k)``; the scene's own draws are made in the same order, so they do not change. Even variants
(k = 2, 4, ..) are *wander* variants instead: no grasp, the objects stay where they are, and each hand leaves
its frame-0 pose for random waypoints over the table (:func:`wander`), so its path has nothing to do with
where the objects are. A clip's reference then no longer tells where its hands go; only the motion does (the
generator's training data).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hoicap.capture.synthetic.hand import HandShape
from hoicap.capture.synthetic.motion import Track, offset, pose, rot, side_grasp, top_grasp
from hoicap.capture.synthetic.objects import SceneObject, make_board, make_large_box, make_object
from hoicap.geometry import invert_pose

PRESETS = ("lift", "pour", "slide", "handover", "bimanual", "charuco")

SKIN_TONES = np.array([[0.96, 0.80, 0.69], [0.90, 0.70, 0.57], [0.80, 0.58, 0.44], [0.66, 0.46, 0.33],
                       [0.50, 0.34, 0.24], [0.36, 0.24, 0.17]])


@dataclass
class Script:
    """Per-frame trajectories: hands (``world_from_hand`` [F, 4, 4], grasp [F]) and objects [F, O, 4, 4]."""

    task: str
    objects: list[SceneObject]
    hands: dict[str, HandShape]
    hand_poses: dict[str, np.ndarray] = field(default_factory=dict)
    grasps: dict[str, np.ndarray] = field(default_factory=dict)
    object_poses: np.ndarray | None = None
    #: per hand [F, 3]: the held cylinder (x, z, radius) in the hand frame the fingers close around, NaN = none
    wraps: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class _Attach:
    obj: int
    u0: float
    u1: float
    object_from_hand: np.ndarray
    #: side grasps: (axis x, axis y, radius) of the grasp cylinder in the object frame and the time window
    #: (pre-grasp to pre-release) in which the fingers close around it
    cylinder: tuple[float, float, float] | None = None
    window: tuple[float, float] = (0.0, 0.0)


class _Builder:
    """Collects object tracks and hand tracks with attachments, then samples them at the frame times."""

    def __init__(self, rng: np.random.Generator, motion_rng: np.random.Generator | None = None) -> None:
        self.rng = rng
        self.motion_rng = motion_rng
        self.objects: list[SceneObject] = []
        self.tracks: list[Track] = []
        self.hand_tracks: dict[str, Track] = {}
        self.attach: dict[str, list[_Attach]] = {}
        self.shapes: dict[str, HandShape] = {}
        tone = SKIN_TONES[rng.integers(0, len(SKIN_TONES))] * rng.uniform(0.95, 1.05, 3)
        self.skin = tuple(float(c) for c in np.clip(tone, 0, 1))
        self.length = float(rng.uniform(0.17, 0.20))
        self.width = float(rng.uniform(0.93, 1.07))

    def add_object(self, obj: SceneObject, xy: tuple[float, float], yaw_deg: float) -> int:
        names = [o.name for o in self.objects]
        if obj.name in names:
            obj.name = f"{obj.name}_{sum(n.startswith(obj.name) for n in names) + 1}"
        self.objects.append(obj)
        self.tracks.append(Track().add(0.0, pose(rot("z", yaw_deg), [xy[0], xy[1], 0.0])))
        return len(self.objects) - 1

    def hand(self, side: str) -> HandShape:
        if side not in self.shapes:
            self.shapes[side] = HandShape(self.length, self.width, self.skin)
            self.hand_tracks[side] = Track()
            self.attach[side] = []
        return self.shapes[side]

    def obj_pose(self, k: int, u: float) -> np.ndarray:
        return self.tracks[k].at(u)[0]

    def grasp_hand(self, side: str, k: int, u0: float, u1: float, world_from_hand_at_u0: np.ndarray) -> None:
        """Attach ``side`` to object ``k`` from u0 to u1 with the hand at the given pose at u0."""
        G = invert_pose(self.obj_pose(k, u0)) @ world_from_hand_at_u0
        self.attach[side].append(_Attach(k, u0, u1, G))

    def attached_pose(self, side: str, u: float) -> np.ndarray:
        a = next(a for a in self.attach[side] if a.u0 - 1e-9 <= u <= a.u1 + 1e-9)
        return self.obj_pose(a.obj, u) @ a.object_from_hand

    def build(self, task: str, u: np.ndarray) -> Script:
        script = Script(task, self.objects, self.shapes)
        for side, track in self.hand_tracks.items():
            poses, gs = [], []
            for ui in u:
                T, g = track.at(float(ui))
                for a in self.attach[side]:
                    if a.u0 <= ui <= a.u1:
                        T = self.obj_pose(a.obj, float(ui)) @ a.object_from_hand
                poses.append(T)
                gs.append(g)
            script.hand_poses[side] = np.stack(poses)
            script.grasps[side] = np.asarray(gs)
            script.wraps[side] = np.stack([self._wrap(side, float(ui), T) for ui, T in zip(u, poses, strict=True)])
        script.object_poses = np.stack([[tr.at(float(ui))[0] for tr in self.tracks] for ui in u]).reshape(
            len(u), len(self.tracks), 4, 4)
        return script

    def _wrap(self, side: str, u: float, world_from_hand: np.ndarray) -> np.ndarray:
        for a in self.attach[side]:
            if a.cylinder is None or not a.window[0] <= u <= a.window[1]:
                continue
            T = invert_pose(world_from_hand) @ self.obj_pose(a.obj, u)
            if abs(T[1, 2]) < 0.9:  # the object's axis is not along the hand's flexion axis
                continue
            p = T[:3, :3] @ [a.cylinder[0], a.cylinder[1], 0.0] + T[:3, 3]
            return np.array([p[0], p[2], a.cylinder[2]])
        return np.full(3, np.nan)

    def distractors(self, n: int, slots: list[tuple[float, float]], kinds: tuple[str, ...]) -> None:
        order = self.rng.permutation(len(slots))[:n]
        for i in order:
            kind = str(self.rng.choice(kinds))
            self.add_object(make_object(kind, kind, self.rng, scale=0.9), slots[int(i)],
                            float(self.rng.uniform(0, 360)))

    def vary(self, default: list[float], low: list[float], high: list[float]) -> np.ndarray:
        """``default`` for motion variant 0, else a uniform draw in [low, high] from the variant's stream."""
        if self.motion_rng is None:
            return np.asarray(default, dtype=np.float64)
        return self.motion_rng.uniform(low, high)

    def jitter(self, keys: list[float], amount: float = 0.025) -> list[float]:
        """Randomised timing: each phase time moved by up to ``amount``, order and gaps kept."""
        k = np.asarray(keys) + self.rng.uniform(-amount, amount, len(keys))
        k = np.maximum.accumulate(np.clip(k, 0.0, 1.0))
        return [float(x) for x in k + np.arange(len(k)) * 1e-4]


def _rest(side: str, T_grasp: np.ndarray) -> np.ndarray:
    """A relaxed pose near the operator, oriented like the grasp that follows."""
    d = np.array([0.09, -0.17, 0.08]) if side == "right" else np.array([-0.09, -0.17, 0.08])
    return offset(T_grasp, d)


def _away(T: np.ndarray, dist: float = 0.06, up: float = 0.03) -> np.ndarray:
    """A pre-grasp pose: backed off along the back of the hand and raised."""
    return offset(T, T[:3, 2] * dist + [0, 0, up])


def _closure(obj: SceneObject) -> float:
    """How far the fingers close around ``obj`` (grasp parameter)."""
    return float(np.clip(1.05 - 6.0 * (obj.grasp_radius - 0.008), 0.35, 1.0))


def _reach_grasp_release(b: _Builder, side: str, k: int, keys: list[float], z: float, angle_world: float,
                         g: float | None = None) -> None:
    """Hand ``side``: rest, pre-grasp, grasp at keys[2], attached until keys[3], pre-release, rest at keys[5]."""
    obj = b.objects[k]
    L = b.hand(side).length
    T_obj = b.obj_pose(k, keys[2])
    yaw_obj = float(np.arctan2(T_obj[1, 0], T_obj[0, 0]))
    alpha = obj.grasp_angle if obj.grasp_angle is not None else angle_world - yaw_obj
    T_g = side_grasp(T_obj, obj.grasp_axis, obj.grasp_radius, z, alpha, side, L)
    g = _closure(obj) if g is None else g
    b.grasp_hand(side, k, keys[2], keys[3], T_g)
    b.attach[side][-1].cylinder = (obj.grasp_axis[0], obj.grasp_axis[1], obj.grasp_radius)
    b.attach[side][-1].window = (keys[1], keys[4])
    T_end = b.attached_pose(side, keys[3])
    tr = b.hand_tracks[side]
    tr.add(keys[0], _rest(side, T_g), 0.15).add(keys[1], _away(T_g), 0.0).add(keys[2], T_g, g)
    tr.add(keys[3], T_end, g).add(keys[4], _away(T_end), 0.0).add(keys[5], _rest(side, T_end), 0.15)


def lift(b: _Builder) -> str:
    kind = str(b.rng.choice(["mug", "bottle", "box", "cylinder", "bowl"]))
    k = b.add_object(make_object(kind, kind, b.rng), (0.03, 0.0), float(b.rng.uniform(60, 120)))
    b.distractors(int(b.rng.integers(0, 3)), [(-0.2, 0.18), (0.0, 0.26), (-0.25, -0.06)], ("mug", "box", "cylinder"))
    t = b.jitter([0.12, 0.25, 0.33, 0.36, 0.55, 0.62, 0.74, 0.76, 0.84])
    T0 = b.obj_pose(k, 0)
    up = b.vary([-0.02, -0.04, 0.15], [-0.20, -0.12, 0.05], [0.14, 0.12, 0.25])
    down = b.vary([0.0, 0.0], [-0.20, -0.10], [0.12, 0.14])
    b.tracks[k].add(t[3], T0).add(t[4], offset(T0, up)).add(t[5], offset(T0, up))
    b.tracks[k].add(t[6], offset(T0, [down[0], down[1], 0.0]))
    obj = b.objects[k]
    _reach_grasp_release(b, "right", k, [t[0], t[1], t[2], t[7], t[8], 1.0], 0.45 * obj.height,
                         float(b.rng.uniform(-25, 5)) * np.pi / 180)
    return f"pick up the {obj.name} and put it back down"


def pour(b: _Builder) -> str:
    kind = str(b.rng.choice(["kettle", "bottle"]))
    mug = b.add_object(make_object("mug", "mug", b.rng), (-0.10, 0.05), float(b.rng.uniform(70, 110)))
    k = b.add_object(make_object(kind, kind, b.rng), (0.11, -0.01), float(b.rng.uniform(-10, 10)))
    b.distractors(int(b.rng.integers(0, 2)), [(-0.05, 0.26), (-0.28, -0.02)], ("box", "cylinder", "bowl"))
    obj, T0 = b.objects[k], b.obj_pose(k, 0)
    mug_top = b.obj_pose(mug, 0)[:3, 3] + [0, 0, b.objects[mug].height + 0.035]
    if kind == "kettle":
        spout, tilt = np.array([-obj.size["radius_m"] * 1.55, 0, obj.height * 0.85]), b.rng.uniform(35, 50)
    else:
        spout, tilt = np.array([0, 0, obj.height]), b.rng.uniform(80, 100)
    R_yaw = T0[:3, :3]
    R_tilt = rot("y", -tilt) @ R_yaw
    approach = b.vary([0.06, 0.0, 0.05], [0.0, -0.12, 0.03], [0.20, 0.12, 0.20])
    down = b.vary([0.0, 0.0], [-0.10, -0.15], [0.15, 0.15])
    lifted = pose(R_yaw, mug_top + approach - R_yaw @ spout)
    tilted = pose(R_tilt, mug_top - R_tilt @ spout)
    t = b.jitter([0.12, 0.22, 0.30, 0.45, 0.57, 0.68, 0.77, 0.88, 0.90, 0.95])
    b.tracks[k].add(t[2], T0).add(t[3], lifted).add(t[4], tilted).add(t[5], tilted).add(t[6], lifted)
    b.tracks[k].add(t[7], offset(T0, [down[0], down[1], 0.0]))
    z = (0.55 if kind == "kettle" else 0.4) * obj.height
    _reach_grasp_release(b, "right", k, [t[0], t[1], t[2], t[8], t[9], 1.0], z,
                         float(b.rng.uniform(-20, 0)) * np.pi / 180)
    return f"pour water from the {obj.name} into the mug"


def slide(b: _Builder) -> str:
    k = b.add_object(make_object("box", "box", b.rng), (0.08, -0.04), float(b.rng.uniform(-20, 20)))
    b.distractors(int(b.rng.integers(0, 2)), [(0.2, 0.2), (-0.3, -0.05)], ("mug", "cylinder", "bottle"))
    obj, T0 = b.objects[k], b.obj_pose(k, 0)
    t = b.jitter([0.12, 0.25, 0.33, 0.36, 0.74, 0.78, 0.86])
    turn = float(b.rng.uniform(15, 35))
    dest = b.vary([-0.12, 0.10, turn], [-0.30, -0.15, -45.0], [0.15, 0.20, 45.0])
    end = pose(rot("z", float(dest[2])) @ T0[:3, :3], [dest[0], dest[1], 0.0])
    b.tracks[k].add(t[3], T0).add(t[4], end)
    L = b.hand("right").length
    yaw_obj = float(np.arctan2(T0[1, 0], T0[0, 0]))
    T_g = top_grasp(T0, obj.height, np.pi / 2 - yaw_obj, L)
    b.grasp_hand("right", k, t[2], t[5], T_g)
    T_end = b.attached_pose("right", t[5])
    tr = b.hand_tracks["right"]
    tr.add(t[0], _rest("right", T_g), 0.15).add(t[1], offset(T_g, [0, -0.02, 0.07]), 0.05).add(t[2], T_g, 0.3)
    tr.add(t[5], T_end, 0.3).add(t[6], offset(T_end, [0, -0.02, 0.07]), 0.05).add(1.0, _rest("right", T_end), 0.15)
    return f"slide the {obj.name} across the table"


def handover(b: _Builder) -> str:
    kind = str(b.rng.choice(["bottle", "cylinder", "box"]))
    k = b.add_object(make_object(kind, kind, b.rng), (0.15, -0.02), float(b.rng.uniform(0, 360)))
    b.distractors(int(b.rng.integers(0, 2)), [(0.0, 0.25), (-0.22, 0.22)], ("mug", "bowl"))
    obj, T0 = b.objects[k], b.obj_pose(k, 0)
    t = b.jitter([0.08, 0.16, 0.22, 0.24, 0.42, 0.44, 0.5, 0.56, 0.6, 0.64, 0.8, 0.82, 0.88])
    e = b.vary([-0.17, 0.02], [-0.30, -0.10], [-0.05, 0.16])  # the hand-over place stays: the left hand's
    mid = offset(pose(T0[:3, :3], [0.0, 0.0, 0.0]), [0, 0, 0.13])  # rest pose at frame 0 is set by it
    end = pose(T0[:3, :3], [e[0], e[1], 0.0])
    b.tracks[k].add(t[3], T0).add(t[4], mid).add(t[8], mid).add(t[10], end)
    z = 0.5 * obj.height
    b.hand("right")
    b.hand("left")
    _reach_grasp_release(b, "right", k, [t[0], t[1], t[2], t[7], t[9], 0.9], z, 0.0)
    _reach_grasp_release(b, "left", k, [t[4], t[5], t[6], t[11], t[12], 1.0], z, np.pi)
    return f"pass the {obj.name} from the right hand to the left hand"


def bimanual(b: _Builder) -> str:
    k = b.add_object(make_large_box("box", b.rng), (0.0, 0.02), float(b.rng.uniform(-8, 8)))
    b.distractors(int(b.rng.integers(0, 2)), [(0.0, 0.3), (-0.3, 0.2)], ("mug", "cylinder"))
    obj, T0 = b.objects[k], b.obj_pose(k, 0)
    t = b.jitter([0.12, 0.22, 0.30, 0.32, 0.52, 0.60, 0.78, 0.82, 0.9])
    turn = float(b.rng.uniform(10, 20))
    u_ = b.vary([0.0, -0.08, 0.14, turn], [-0.15, -0.12, 0.06, -35.0], [0.15, 0.06, 0.25, 35.0])
    e = b.vary([-0.02, 0.08], [-0.20, -0.06], [0.20, 0.16])
    up = pose(rot("z", float(u_[3])) @ T0[:3, :3], [u_[0], u_[1], u_[2]])
    end = pose(up[:3, :3], [e[0], e[1], 0.0])
    b.tracks[k].add(t[3], T0).add(t[4], up).add(t[5], up).add(t[6], end)
    for side, ang in (("right", 0.0), ("left", np.pi)):
        b.hand(side)
        _reach_grasp_release(b, side, k, [t[0], t[1], t[2], t[7], t[8], 1.0], 0.5 * obj.height, ang, g=0.3)
    return "lift the box with both hands and carry it"


def charuco(b: _Builder, view_dirs: np.ndarray) -> str:
    """The board through eight poses; each faces one camera of the rig in turn (half-way to the rig's mean
    direction, so neighbouring cameras see it too), tilted by up to ~25 degrees and turned in its plane."""
    board = make_board()
    b.objects.append(board)
    w, h = board.size["width_m"], board.size["height_m"]
    mean = view_dirs.mean(0) / np.linalg.norm(view_dirs.mean(0))
    tr = Track()
    n = 8
    for i in range(n):
        d = 0.5 * view_dirs[i % len(view_dirs)] + 0.5 * mean + b.rng.uniform(-0.25, 0.25, 3) * [1, 1, 0.6]
        zb = -d / np.linalg.norm(d)  # the printed face looks along -z of the board, towards the cameras
        xb = np.cross([0.0, 0.0, 1.0], zb)
        xb = -xb / np.linalg.norm(xb)
        yb = np.cross(zb, xb)
        R = np.stack([xb, yb, zb], axis=1) @ rot("z", float(b.rng.uniform(-20, 20)))
        centre = np.array([b.rng.uniform(-0.06, 0.06), b.rng.uniform(-0.06, 0.06), b.rng.uniform(0.12, 0.22)])
        tr.add(i / (n - 1), pose(R, centre - R @ [w / 2, h / 2, 0]))
    b.tracks.append(tr)
    return "move the ChArUco calibration board in front of the cameras"


WANDER_REACH = ((-0.22, 0.22), (0.02, 0.34), (-0.02, 0.09))  #: waypoint offsets from the rest pose, x y z (m)
WANDER_TURN_DEG = 35.0  #: waypoint yaw about the world z axis, at most (degrees)


def wanders(motion: int) -> bool:
    """Whether motion variant ``motion`` is a wander variant (even k >= 2) rather than other destinations."""
    return motion > 0 and motion % 2 == 0


def wander(b: _Builder) -> str:
    """Turn the built script into a wander variant, drawing from ``b.motion_rng``: objects keep their frame-0
    pose, no hand grasps, and each hand holds its frame-0 pose until a start in [0.05, 0.2], then moves through
    2-4 waypoints (offsets from that pose in :data:`WANDER_REACH`, turned by up to :data:`WANDER_TURN_DEG`, the
    fingers half open to closed) at jittered, increasing times, the last at 0.85-1.0."""
    r = b.motion_rng
    assert r is not None
    for k, tr in enumerate(b.tracks):
        b.tracks[k] = Track().add(0.0, tr.at(0.0)[0])
    lo, hi = np.array(WANDER_REACH).T
    for side in sorted(b.hand_tracks):
        T0, g0 = b.hand_tracks[side].at(0.0)
        b.attach[side] = []
        n = int(r.integers(2, 5))
        start, end = r.uniform(0.05, 0.2), r.uniform(0.85, 1.0)
        gaps = np.cumsum(r.uniform(0.5, 1.5, n))
        tr = Track().add(start, T0, g0)
        for ti in gaps:
            d = r.uniform(lo, hi) * ([1.0, 1.0, 1.0] if side == "right" else [-1.0, 1.0, 1.0])  # x mirrored
            R = rot("z", float(r.uniform(-WANDER_TURN_DEG, WANDER_TURN_DEG))) @ T0[:3, :3]
            tr.add(float(start + (end - start) * ti / gaps[-1]), pose(R, T0[:3, 3] + d), float(r.uniform(0.1, 0.6)))
        b.hand_tracks[side] = tr
    return "move the hands over the table"


def follow(script: Script, other: Script, cam_from_world: np.ndarray, other_cam_from_world: np.ndarray,
           name: str) -> Script:
    """``script``'s scene with ``other``'s hand motion (a *follow* variant, ``--follow``): every hand of
    ``script`` that ``other`` also has takes, per frame, ``other``'s pose relative to ``other``'s camera 0
    (``cam_from_world`` [F, 4, 4] each), so it lands where ``other``'s hand is in ``other``'s image, with
    ``other``'s grasp values and no wrap around an object; a hand ``other`` lacks holds its frame-0 pose; the
    objects keep their frame-0 pose (nothing is carried). What a clip's reference should become under another
    clip's condition."""
    F = len(script.object_poses)
    out = Script(f"move the hands as in {name}: {other.task}", script.objects, script.hands)
    for side in script.hands:
        if side in other.hand_poses:
            out.hand_poses[side] = np.stack([invert_pose(cam_from_world[f]) @ other_cam_from_world[f] @
                                             other.hand_poses[side][f] for f in range(F)])
            out.grasps[side] = other.grasps[side].copy()
        else:
            out.hand_poses[side] = np.repeat(script.hand_poses[side][:1], F, axis=0)
            out.grasps[side] = np.repeat(script.grasps[side][:1], F)
        out.wraps[side] = np.full((F, 3), np.nan)
    out.object_poses = np.repeat(script.object_poses[:1], F, axis=0)
    return out


def run_preset(scene: str, rng: np.random.Generator, u: np.ndarray, view_dirs: np.ndarray,
               motion_rng: np.random.Generator | None = None, wander_variant: bool = False) -> Script:
    """The script of ``scene`` sampled at normalised times ``u`` [F] in [0, 1]; ``view_dirs`` [C, 3] are unit
    vectors from the table centre towards each camera (at the first frame); ``motion_rng`` (a motion variant's
    stream, None = variant 0) redraws where the held objects go, or with ``wander_variant`` where the free hands
    go (:func:`wander`)."""
    fns: dict[str, Callable[[_Builder], str]] = {"lift": lift, "pour": pour, "slide": slide,
                                                "handover": handover, "bimanual": bimanual}
    b = _Builder(rng, motion_rng)
    task = charuco(b, np.asarray(view_dirs, dtype=np.float64)) if scene == "charuco" else fns[scene](b)
    if wander_variant and motion_rng is not None and scene != "charuco":
        task = wander(b)
    return b.build(task, u)
