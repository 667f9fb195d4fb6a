"""Objects without depth on a static RGB camera: a table plane from the scene, objects placed on it or in a hand.

Hand-lift gives metric depth on the hands only. The objects get depth from what the scene tells
(docs/reconstruct.md, "Objects without depth"):

1. **Table plane** (once per clip, :func:`fit_table`, camera frame): its *orientation* from the vertical
   vanishing point of standing objects' straight silhouette sides (:func:`up_from_edges`; too few agreeing
   edges: a level camera pitched ``prior_pitch_deg`` down, source ``prior``), or from the median normal of
   hands lying flat and still (:func:`palms_up`, source ``palms``) where there is no edges' vertical or the
   palms disagree with it and read a more consistent height; its *height* measured by the hands lying flat and
   still on it (:func:`resting`, source ``rests``, with a standard error), else at or below the hands' lowest
   points (source ``hands``), moved down to where touched objects' feet say the table is when the hands
   hovered (source ``touches``: the vertical from the touch point meets the object's foot in the image).
   No hand in any frame: no plane, nothing placed.
2. **Objects standing on the table** (:func:`place_objects`): each mask column whose lowest pixel has background
   below it is a clean foot; its ray meets the plane; the column's pixels get the depth of a vertical wall
   standing on that foot facing the camera (``shape='vertical'``; ``'facing'``: the foot's depth).
3. **Objects held in a hand** (the mask touches a hand and the standing hypothesis puts the foot farther than
   ``held_tol_m`` from the hand's depth): the touching hand pixels' median depth plus a finger's thickness.
4. **Held memory** (:func:`held_memory`, ``memory``): an object that a hand touched (held or not) keeps that
   depth in the frames before and after the contact while its mask stays still (its centroid column and foot
   row within ``memory_move_tol`` of its size of where they are in the frame, on every frame in between). With
   a standing placement too, the two are fused by inverse variance where they agree (within 3 combined
   sigmas), else the surer one is kept; the shape is the standing wall shifted to the fused depth (no clean
   foot: facing the camera at it). A moving camera (:mod:`hoicap.reconstruct.depth.handscale`) uses the same
   memory with a :class:`Carry` of its poses: "still" is judged after the camera's own motion.

Confidence, in [0, 1] on the object's pixels:

* standing: ``orientation weight x height weight x (0.5 + 0.5 x clean foot columns / mask columns) x
  min(1, cos(ray, normal) / 0.2)``; orientation weight edges 1.0, palms 0.9, prior 0.8; height weight
  (:meth:`TablePlane.height_weight`) of a measured height: the probability that its standard error, carried
  to the object's depth, keeps it within ``object_tol_m``; else touches 0.95, hands 0.55, x
  ``exp(-rmse / 0.05 m)``;
* held: ``0.85 x`` the median hand confidence where the object touches the hand;
* remembered: the best contact's held confidence ``x exp(-|frames to it| / memory_tau_frames) x (1 - (m /
  memory_move_tol)^2)``, m the largest mask move on the way; fused with a standing placement: each confidence
  read as P(|error| <= object_tol_m) of a Gaussian error, sigma = tol / (sqrt 2 erfinv c), the fused sigma
  (1 / sqrt(sum sigma^-2)) read back the same way.

The module takes per-frame hand depth [H, W] (m, NaN off the hands), confidence and label maps, and K; it does
not care where the hand depth came from.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.log import get_logger
from hoicap.reconstruct.config import TableConfig

log = get_logger("reconstruct")

#: what the confidence of placed object pixels means (the depth stage's manifest adds it to hand-lift's)
MEANING = ("objects standing on a table plane (orientation from the objects' vertical edges, resting palms or a prior, "
           "height from hands resting on it, the hands' lowest points or touched objects' feet): orientation weight "
           "x height weight (a measured height: P(its error at the object's depth <= object_tol_m)) x (0.5 + 0.5 x "
           "clean-foot fraction) x grazing factor; objects held in a hand: 0.85 x the touching hand's confidence")
#: the hand's visible surface lies about a finger's thickness in front of what it touches (m; twice the hand-lift
#: capsules' mean finger radius of ~9 mm): touch points and held objects are moved back along the ray by it
FINGER_THICKNESS_M = 0.018
#: a held object's confidence is this times the touching hand's (its extent in depth is not known)
HELD_WEIGHT = 0.85
#: plane quality = orientation weight x height weight x exp(-rmse / 5 cm); a height from the hands alone keeps
#: every object below the 0.5 cut (hands that hover cannot be told from hands that rest)
ORIENTATION_WEIGHT = {"edges": 1.0, "palms": 0.9, "prior": 0.8}
OFFSET_WEIGHT = {"touches": 0.95, "hands": 0.55}
RMSE_SCALE_M = 0.05
#: the edges' orientation stands unless the resting palms' normal is farther from it than this (degrees; the
#: palms' own median scatters by a few degrees) and reads a more consistent height (real 03_blocks: 17 degrees,
#: the edges' roll of 15 degrees at the limit; its cubes, seen from above, show few vertical sides)
PALMS_DISAGREE_DEG = 5.0


@dataclass(frozen=True)
class TablePlane:
    """The table in camera coordinates: ``normal . x + offset = 0``; ``normal`` [3] unit, pointing up (the
    camera's side), ``offset`` > 0 the camera's height above it (m)."""

    normal: np.ndarray
    offset: float
    #: '<orientation>+<offset>': orientation 'edges' (objects' vertical side edges) or 'prior' (a level camera
    #: pitched ``prior_pitch_deg``); offset 'hands' (the hands' lowest points), 'touches' (touched objects' feet)
    #: or 'rests' (hands lying flat and still on the table); or 'known' (given: a calibration's, the ground truth's)
    source: str
    #: RMS distance of the contacts on the plane (m)
    rmse_m: float = 0.0
    contacts: int = 0
    frames: int = 0
    info: dict[str, Any] = field(default_factory=dict)
    #: standard error of ``offset`` (m) where it is measured ('rests'); None: the categorical height weight
    height_se_m: float | None = None
    #: the object tolerance (m) the height weight is the probability of (``TableConfig.object_tol_m``)
    object_tol_m: float = 0.04
    #: depth (m) at which :attr:`quality` evaluates the height weight: the table under the image centre
    ref_depth_m: float | None = None

    def height_weight(self, z: float | None) -> float:
        """[0, 1]: how far the table height can be trusted for a point at depth ``z`` (m) on it. Measured height
        (``height_se_m``): the probability that the height's error, carried to the depth (a ray meets the plane
        at z = offset / cos, so dz = z x d offset / offset), stays within ``object_tol_m``:
        ``erf(tol x offset / (sqrt 2 x se x z))``; otherwise by source (touches 0.95, hands 0.55) x
        exp(-rmse / 5 cm)."""
        if self.height_se_m is not None:
            if z is None or not np.isfinite(z) or z <= 0:
                return 0.0
            from math import erf

            sz = max(self.height_se_m, 1e-6) * z / max(self.offset, 1e-6)
            return float(erf(self.object_tol_m / (np.sqrt(2.0) * sz)))
        offset = self.source.partition("+")[2]
        return float(OFFSET_WEIGHT.get(offset, 0.55) * np.exp(-self.rmse_m / RMSE_SCALE_M))

    @property
    def orientation_weight(self) -> float:
        """1 for 'known', else by the orientation's source (edges 1, prior 0.8)."""
        return 1.0 if self.source == "known" else ORIENTATION_WEIGHT.get(self.source.partition("+")[0], 0.8)

    @property
    def quality(self) -> float:
        """[0, 1]: orientation weight (edges 1, prior 0.8) x :meth:`height_weight` at ``ref_depth_m``;
        'known': exp(-rmse / 5 cm)."""
        if self.source == "known":  # given, not fitted (a calibration, the ground truth)
            return float(np.exp(-self.rmse_m / RMSE_SCALE_M))
        return float(self.orientation_weight * self.height_weight(self.ref_depth_m))

    def height(self, X: np.ndarray) -> np.ndarray:
        """Signed height above the plane (m) of points X [..., 3]."""
        return np.asarray(X) @ self.normal + self.offset

    def as_dict(self) -> dict[str, Any]:
        se = {} if self.height_se_m is None else {"height_se_m": round(self.height_se_m, 5),
                                                  "ref_depth_m": round(float(self.ref_depth_m or 0.0), 4)}
        return {"normal": [round(float(v), 5) for v in self.normal], "offset_m": round(self.offset, 5),
                "source": self.source, "rmse_m": round(self.rmse_m, 5), "contacts": self.contacts,
                "frames": self.frames, "quality": round(self.quality, 4), **se, **self.info}


def rays(K: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Camera rays [N, 3] with z = 1 through pixels (u, v) [N] of a pinhole K."""
    K = np.asarray(K, np.float64)
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], -1)


def _dilate(mask: np.ndarray, px: int) -> np.ndarray:
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


def _touch_px(shape: tuple[int, ...], cfg: TableConfig) -> int:
    return max(2, int(round(cfg.touch_fraction * float(np.hypot(*shape[:2])))))


@dataclass
class Touch:
    """A hand touching object ``label``: median hand depth (m) and confidence at the touching pixels."""

    label: int
    depth: float
    confidence: float


def _touching(depth: np.ndarray, conf: np.ndarray, labels: np.ndarray, cfg: TableConfig
              ) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """(label, object mask, the hand pixels touching it) of each object that a hand with depth (confidence >=
    ``min_hand_confidence``) touches in one frame (depth, conf, labels [H, W]): at least 3 hand pixels within
    ``touch_fraction`` of the image diagonal."""
    hand = np.isin(labels, list(HAND_LABELS)) & np.isfinite(depth) & (conf >= cfg.min_hand_confidence)
    if not hand.any():
        return
    px = _touch_px(labels.shape, cfg)
    near_hand = _dilate(hand, px)
    for o in np.unique(labels[labels >= FIRST_OBJECT_LABEL]):
        obj = labels == o
        if not (obj & near_hand).any():
            continue
        at = hand & _dilate(obj, px)
        if at.sum() >= 3:
            yield int(o), obj, at


def touches(depth: np.ndarray, conf: np.ndarray, labels: np.ndarray, cfg: TableConfig) -> dict[int, Touch]:
    """The objects that a hand with depth touches in one frame (depth, conf, labels [H, W])."""
    return {o: Touch(o, float(np.median(depth[at])), float(np.median(conf[at])))
            for o, _, at in _touching(depth, conf, labels, cfg)}


def foot_columns(obj: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The object's foot in the image: per mask column u, its lowest pixel v, and whether the pixels below it are
    background (a clean contact with the table, not hidden by a hand or another object or the image border)."""
    H = obj.shape[0]
    cols = np.flatnonzero(obj.any(0))
    v = H - 1 - np.argmax(obj[::-1, cols], axis=0)
    below = np.minimum(v + 2, H - 1)
    clean = (v + 2 < H) & (labels[np.minimum(v + 1, H - 1), cols] == 0) & (labels[below, cols] == 0)
    return cols, v, clean


def _plane_depth_of_rays(plane: TablePlane, r: np.ndarray) -> np.ndarray:
    """z (m) where rays r [N, 3] (z = 1) meet the plane; NaN for rays that do not (parallel or upwards)."""
    den = r @ plane.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -plane.offset / den
    return np.where((den < -1e-6) & (t > 0), t, np.nan)


def _vertical_depth(r: np.ndarray, foot: np.ndarray, n: np.ndarray) -> np.ndarray:
    """z (m) of rays r [N, 3] on vertical planes (normal horizontal, facing the camera) through feet [N, 3]."""
    m = -(foot - (foot @ n)[:, None] * n)  # horizontal direction from the foot towards the camera
    m /= np.linalg.norm(m, axis=1, keepdims=True) + 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sum(m * foot, 1) / np.sum(m * r, 1)


@dataclass
class TouchFoot:
    """A hand touching a standing candidate object: the touch point [3] (camera frame, m) and the object's clean
    foot pixels (columns [N], rows [N])."""

    point: np.ndarray
    cols: np.ndarray
    rows: np.ndarray


@dataclass
class HandShape:
    """One hand's 3D shape in one frame, for the resting test: the normal [3] of the plane its points lie in
    (unit, the smallest axis of their spread), ``flatness`` (smallest over middle axis length, 0 = a flat
    sheet), its image centre ``uv`` [2] (px), the image diagonal (px) and the median of its points [3] (m)."""

    label: int
    normal: np.ndarray
    flatness: float
    uv: np.ndarray
    diag: float
    centre: np.ndarray


@dataclass
class FrameContacts:
    """Plane-fit evidence of one frame: hand points [N, 3] (camera frame, m), touches of objects with a visible
    foot, the objects' side edges as image segments [M, 4] (midpoint u, v and unit direction du, dv) and each
    hand's shape."""

    hand: np.ndarray
    touches: list[TouchFoot]
    edges: np.ndarray
    shapes: list[HandShape] = field(default_factory=list)


def hand_shape(depth: np.ndarray, u: np.ndarray, v: np.ndarray, K: np.ndarray, label: int) -> HandShape | None:
    """The :class:`HandShape` of a hand seen at pixels (u, v) [N] of ``depth`` [H, W] (m); None under 50
    pixels. An even sample of 5,000 pixels is enough for the spread."""
    if len(u) < 50:
        return None
    i = np.linspace(0, len(u) - 1, min(len(u), 5000)).astype(int)
    u, v = u[i].astype(float), v[i].astype(float)
    X = rays(K, u, v) * depth[v.astype(int), u.astype(int)][:, None]
    diag = float(np.hypot(*depth.shape[:2]))
    c = np.median(X, 0)
    ev, evec = np.linalg.eigh(np.cov((X - X.mean(0)).T))
    flat = float(np.sqrt(max(ev[0], 0.0) / max(ev[1], 1e-12)))
    return HandShape(label, evec[:, 0], flat, np.array([u.mean(), v.mean()]), diag, c)


def side_edges(obj: np.ndarray, labels: np.ndarray, min_rows: int = 12, max_rms_px: float = 1.0) -> np.ndarray:
    """The object's left and right silhouette sides as straight image segments [M, 4] (midpoint u, v; unit
    direction): the middle 60 % of its rows where the side borders background, kept when a line fits them within
    ``max_rms_px``. For a cylinder or box standing on the table they are images of vertical lines."""
    rows = np.flatnonzero(obj.any(1))
    if len(rows) < min_rows:
        return np.zeros((0, 4))
    r0, r1 = rows[0] + int(0.2 * len(rows)), rows[-1] - int(0.2 * len(rows))
    W = obj.shape[1]
    sub = obj[r0:r1 + 1]
    has = sub.any(1)
    left = np.argmax(sub, 1)
    right = W - 1 - np.argmax(sub[:, ::-1], 1)
    vv = np.arange(r0, r1 + 1)
    out = []
    for u, nb, off in ((left, left - 1, -0.5), (right, right + 1, 0.5)):
        ok = has & (nb >= 0) & (nb < W)
        ok[ok] &= labels[vv[ok], nb[ok]] == 0  # the side borders background, not an occluder
        if ok.sum() < 8:
            continue
        A = np.stack([vv[ok].astype(float), np.ones(int(ok.sum()))], 1)
        uu = u[ok] + off
        (k, c), *_ = np.linalg.lstsq(A, uu, rcond=None)
        if np.sqrt(np.mean((A @ [k, c] - uu) ** 2)) > max_rms_px:
            continue
        vm = float(vv[ok].mean())
        dvec = np.array([k, 1.0]) / np.hypot(k, 1.0)
        out.append([k * vm + c, vm, *dvec])
    return np.asarray(out, np.float64).reshape(-1, 4)


def frame_contacts(depth: np.ndarray, conf: np.ndarray, labels: np.ndarray | None, K: np.ndarray,
                   cfg: TableConfig, rng: np.random.Generator) -> FrameContacts:
    """Plane-fit evidence of one frame: a sample of each hand's points, the objects a hand touches with their
    clean foot pixels, and the objects' straight side edges."""
    ok = np.isfinite(depth) & (conf >= cfg.min_hand_confidence)
    pts = []
    shapes: list[HandShape] = []
    for h in (list(HAND_LABELS) if labels is not None else [None]):
        sel = ok & (labels == h) if h is not None else ok
        v, u = np.nonzero(sel)
        if len(v) == 0:
            continue
        i = rng.choice(len(v), min(len(v), cfg.points_per_hand), replace=False)
        pts.append(rays(K, u[i], v[i]) * depth[v[i], u[i]][:, None])
        if h is not None and (shape := hand_shape(depth, u, v, K, int(h))) is not None:
            shapes.append(shape)
    feet: list[TouchFoot] = []
    edges = []
    if labels is not None:
        edges = [side_edges(labels == o, labels) for o in np.unique(labels[labels >= FIRST_OBJECT_LABEL])]
        for _, obj, at in _touching(depth, conf, labels, cfg):
            cols, v, clean = foot_columns(obj, labels)
            if clean.sum() < 2:
                continue
            vv, uu = np.nonzero(at)
            X = rays(K, uu.astype(float), vv.astype(float)) * depth[vv, uu][:, None]
            Xt = np.median(X, 0)
            feet.append(TouchFoot(Xt * (1 + FINGER_THICKNESS_M / np.linalg.norm(Xt)), cols[clean], v[clean]))
    return FrameContacts(np.concatenate(pts) if pts else np.zeros((0, 3)), feet,
                         np.concatenate(edges) if edges else np.zeros((0, 4)), shapes)


def _orient(n: np.ndarray, d: float) -> tuple[np.ndarray, float]:
    """The plane n . x + d = 0 with its normal towards the camera (d > 0)."""
    return (n, d) if d >= 0 else (-n, -d)


def _plausible(n: np.ndarray, cfg: TableConfig) -> bool:
    """A table seen from above by a roughly upright camera: its up normal has no downward (+y) and no forward
    (+z) part, leans sideways (roll) at most ``max_roll_deg`` and the camera looks down at it by a pitch within
    ``pitch_range_deg`` (0 = level, 90 = straight down)."""
    pitch = np.degrees(np.arctan2(-n[2], -n[1]))
    return bool(n[1] <= 0.05 and n[2] <= 0.05 and abs(n[0]) <= np.sin(np.radians(cfg.max_roll_deg))
                and cfg.pitch_range_deg[0] <= pitch <= cfg.pitch_range_deg[1])


def up_from_edges(edges: np.ndarray, K: np.ndarray, cfg: TableConfig, rng: np.random.Generator
                  ) -> tuple[np.ndarray | None, int]:
    """The table's up normal [3] from the vertical vanishing point of standing objects' side edges [M, 4]
    (RANSAC over pairs, inliers within ``edge_tol_deg``, refined by least squares); (None, inliers) when fewer
    than ``min_edges`` edges agree."""
    if len(edges) < max(2, cfg.min_edges):
        return None, 0
    m, dv = edges[:, :2], edges[:, 2:]
    lines = np.stack([dv[:, 1], -dv[:, 0], dv[:, 0] * m[:, 1] - dv[:, 1] * m[:, 0]], 1)  # l . (u, v, 1) = 0
    Kinv = np.linalg.inv(np.asarray(K, np.float64))
    tol = np.sin(np.radians(cfg.edge_tol_deg))

    def up_of(vp: np.ndarray) -> np.ndarray | None:
        D = Kinv @ vp
        if np.linalg.norm(D) < 1e-12:
            return None
        D = D / np.linalg.norm(D)
        D = D if D[1] >= 0 else -D  # "down" points down the image
        return -D if _plausible(-D, cfg) else None

    def residual(vp: np.ndarray) -> np.ndarray:  # sine of the angle between each edge and the way to the VP
        to = vp[:2, None].T - m * vp[2]
        to = to / (np.linalg.norm(to, axis=1, keepdims=True) + 1e-12)
        return np.abs(to[:, 0] * dv[:, 1] - to[:, 1] * dv[:, 0])

    best: tuple[int, np.ndarray] | None = None
    for _ in range(min(cfg.iterations, len(edges) * (len(edges) - 1) // 2 * 2)):
        i, j = rng.choice(len(edges), 2, replace=False)
        vp = np.cross(lines[i], lines[j])
        if up_of(vp) is None:
            continue
        inl = residual(vp) < tol
        if best is None or inl.sum() > best[0]:
            best = (int(inl.sum()), inl)
    if best is None or best[0] < cfg.min_edges:
        return None, best[0] if best else 0
    inl = best[1]
    for _ in range(2):
        ln = lines[inl] / np.linalg.norm(lines[inl, :2], axis=1, keepdims=True)
        vp = np.linalg.svd(ln)[2][-1]
        inl2 = residual(vp) < tol
        if inl2.sum() >= cfg.min_edges:
            inl = inl2
    n = up_of(vp)
    return n, int(inl.sum())


def _touch_offset(t: TouchFoot, n: np.ndarray, K: np.ndarray) -> float | None:
    """The table offset implied by a touch: the vertical line down from the touch point meets the object's foot
    (its image crosses the foot's row in that column); None when it does not within 0.5 m."""
    s = np.arange(0.0, 0.5, 0.002)
    X = t.point[None] - s[:, None] * n[None]
    if (X[:, 2] <= 0).any():
        return None
    uv = X[:, :2] / X[:, 2:3] @ np.asarray(K)[:2, :2].T + np.asarray(K)[:2, 2]
    col = np.rint(uv[:, 0]).astype(int)
    pos = np.searchsorted(t.cols, col).clip(0, len(t.cols) - 1)
    inside = t.cols[pos] == col
    hit = np.flatnonzero(inside & (uv[:, 1] >= t.rows[pos]))
    if len(hit) == 0:
        return None
    return float(-n @ X[hit[0]])


def _distinct(edges: np.ndarray) -> np.ndarray:
    """Edges [M, 4] with repeats removed (a still object shows the same edge in every frame: it counts once);
    repeats are within 2 px and 1 degree."""
    if len(edges) == 0:
        return edges
    key = np.round(np.stack([edges[:, 0] / 2, edges[:, 1] / 2, np.degrees(np.arctan2(edges[:, 2], edges[:, 3]))], 1))
    return edges[np.sort(np.unique(key, axis=0, return_index=True)[1])]


def _lowest_supported(offsets: np.ndarray, tol: float, support: int) -> float | None:
    """The largest table offset (the lowest table) that at least ``support`` touches agree with (within ``tol``),
    as their median: a touch of a lifted object reads a higher table, and a lone reading is an outlier."""
    o = np.sort(offsets)[::-1]
    for v in o:
        near = o[(o <= v) & (o >= v - tol)]
        if len(near) >= support:
            return float(np.median(near))
    return None


def resting(contacts: list[FrameContacts], n: np.ndarray, cfg: TableConfig) -> list[tuple[int, float]]:
    """(frame, table offset it reads (m)) of each hand lying on the table: flat (``rest_flatness``), its plane
    within ``rest_angle_deg`` of the table's up normal ``n`` [3] (from the objects' edges, so independent of
    the hand's depth scale) and still (its image centre within ``rest_move_fraction`` of the image diagonal of
    where it was on the previous frame and where it is on the next). Its visible surface (the back of the hand)
    lies a finger's thickness above the table: offset = thickness - n . median point."""
    cos_max = np.cos(np.radians(cfg.rest_angle_deg))
    return [(k, FINGER_THICKNESS_M - float(s.centre @ n)) for k, s in _still(contacts, cfg)
            if abs(float(s.normal @ n)) >= cos_max]


def _still(contacts: list[FrameContacts], cfg: TableConfig) -> Iterator[tuple[int, HandShape]]:
    """(frame, shape) of each flat hand (``rest_flatness``) whose image centre stays within
    ``rest_move_fraction`` of the image diagonal of where it is on the previous and the next frame."""
    at = [{s.label: s for s in c.shapes} for c in contacts]
    for k, here in enumerate(at):
        for h, s in here.items():
            if s.flatness > cfg.rest_flatness:
                continue
            near = [at[j].get(h) for j in (k - 1, k + 1) if 0 <= j < len(at)]
            if len(near) == 2 and all(o is not None and np.linalg.norm(o.uv - s.uv) <= cfg.rest_move_fraction * s.diag
                                      for o in near):
                yield k, s


def palms_up(contacts: list[FrameContacts], n: np.ndarray, cfg: TableConfig) -> tuple[np.ndarray, int] | None:
    """The up normal [3] of the flat, still hands (:func:`_still`; their median normal, turned to ``n``'s side,
    a plausible table: :func:`_plausible`) and on how many frames; None on fewer than ``min_rest_frames``. A
    hand-lift hand's orientation comes from the landmarks' shape (PnP), not from its depth's scale."""
    got = [(k, s.normal * (1.0 if s.normal @ n >= 0 else -1.0)) for k, s in _still(contacts, cfg)]
    if len({k for k, _ in got}) < cfg.min_rest_frames:
        return None
    m = np.median(np.array([v for _, v in got]), 0)
    m /= np.linalg.norm(m) + 1e-12
    return (m, len({k for k, _ in got})) if _plausible(m, cfg) else None


def _rest_height(contacts: list[FrameContacts], n: np.ndarray, P: np.ndarray, frame_of: np.ndarray,
                 cfg: TableConfig) -> tuple[float, float, dict[str, Any], float] | None:
    """The table offset (m) that the resting hands (:func:`resting`) read under the up normal ``n`` [3], its
    standard error (m), the evidence and the readings' robust spread (m); None on fewer than
    ``min_rest_frames`` resting frames. The hands must not go through the table: how far below it they reach
    on the lowest tenth of the frames (the sampled hand points P [N, 3] of frames ``frame_of`` [N]) is
    hand-lift's depth error between frames, which the resting frames alone may not show; it is added to the
    error in quadrature."""
    rests = resting(contacts, n, cfg)
    if len({k for k, _ in rests}) < cfg.min_rest_frames:
        return None
    d, se, info = rest_offset(rests)
    below = max(0.0, -float(np.quantile(_lowest_per_frame(P @ n + d, frame_of), 0.1)))
    info["hands_below_m"] = round(below, 4)
    spread = 1.4826 * float(np.median(np.abs(np.array([o for _, o in rests]) - d)))
    return d, float(np.hypot(se, below)), info, spread


def _episodes(frames: np.ndarray, gap: int = 3) -> int:
    """How many runs of nearby frames (``frames`` [N] indices; apart by at most ``gap``) there are: readings in
    one run share the hand-lift track's error, so a run counts as one measurement."""
    f = np.unique(frames)
    return int(1 + np.sum(np.diff(f) > gap)) if len(f) else 0


#: the resting reading's own systematic error (m): the hand's thickness under its visible surface (palm 2.2 cm,
#: fingers 1.4 cm: +-4 mm about the finger's 1.8 cm) and the capsules' fit to the real hand
REST_SYSTEMATIC_M = 0.005


def rest_offset(readings: list[tuple[int, float]]) -> tuple[float, float, dict[str, Any]]:
    """The table offset (m) from resting hands' readings (frame, offset), its standard error (m) and the
    evidence: the median; the error from the readings' robust spread (1.4826 x MAD) over the square root of
    the number of independent runs of frames (:func:`_episodes`) less one (few runs measure their own spread
    poorly; one run: the spread itself), with :data:`REST_SYSTEMATIC_M` added in quadrature."""
    f = np.array([k for k, _ in readings])
    r = np.array([o for _, o in readings])
    med = float(np.median(r))
    spread = 1.4826 * float(np.median(np.abs(r - med)))
    runs = _episodes(f)
    se = float(np.hypot(spread / np.sqrt(max(1, runs - 1)), REST_SYSTEMATIC_M))
    return med, se, {"rest_frames": int(len(np.unique(f))), "rest_runs": runs,
                     "rest_offsets_m": [round(float(x), 4) for x in np.percentile(r, [5, 50, 95])]}


def fit_table(contacts: list[FrameContacts], K: np.ndarray, cfg: TableConfig) -> TablePlane | None:
    """The clip's table plane from per-frame evidence (see the module docstring); None without hands."""
    rng = np.random.default_rng(cfg.seed)
    frame_of = np.concatenate([np.full(len(c.hand), k) for k, c in enumerate(contacts)]) if contacts else np.zeros(0)
    P = np.concatenate([c.hand for c in contacts]) if contacts else np.zeros((0, 3))
    if len(P) == 0:
        return None
    n_frames = len({int(k) for k in frame_of})
    edges = _distinct(np.concatenate([c.edges for c in contacts]) if contacts else np.zeros((0, 4)))
    info: dict[str, Any] = {}
    n, n_edges = up_from_edges(edges, K, cfg, rng)
    if n is not None:
        orient = "edges"
        info["orientation"] = f"vertical vanishing point of {n_edges} object side edges"
    else:
        orient = "prior"
        p = np.radians(cfg.prior_pitch_deg)
        n = np.array([0.0, -np.cos(p), -np.sin(p)])
        info["orientation"] = (f"prior: a level camera pitched {cfg.prior_pitch_deg:g} deg down ({n_edges} of "
                               f"{len(edges)} object side edges agreed, fewer than {cfg.min_edges})")
    rest = _rest_height(contacts, n, P, frame_of, cfg) if orient == "edges" else None  # a prior cannot test palms
    palm = palms_up(contacts, n, cfg)
    if palm is not None:
        n_palm, n_flat = palm
        angle = float(np.degrees(np.arccos(np.clip(n_palm @ n, -1.0, 1.0))))
        info["palms_angle_deg"] = round(angle, 2)  # how far the resting palms' normal is from this orientation
        alt = _rest_height(contacts, n_palm, P, frame_of, cfg)
        # the orientation under which the resting hands read one height: the palms' where the edges' is a
        # prior or reads a less consistent one (the true up makes the readings agree wherever the hand lies)
        if alt is not None and (rest is None or (angle > PALMS_DISAGREE_DEG and alt[1] < rest[1])):
            info["orientation"] = (f"the normal of hands lying flat and still on {n_flat} frames ({angle:.1f} deg "
                                   f"from the {orient}'s, whose resting readings "
                                   f"{'agree less' if rest is not None else 'were not taken'})")
            if rest is not None:  # what the edges' vertical would have given
                info["edges_height_se_m"] = round(rest[1], 4)
            n, orient, rest = n_palm, "palms", alt
    # the table lies at or below the hands' lowest points (1 % may be noise below it)
    s_hand = P @ n
    d = -float(np.quantile(s_hand, 0.01))
    on = np.abs(s_hand + d) < cfg.contact_tol_m
    rmse = float(np.sqrt(np.mean((s_hand[on] + d) ** 2))) if on.any() else cfg.contact_tol_m
    offset = "hands"
    touch = [o for t in (t for c in contacts for t in c.touches) if (o := _touch_offset(t, n, K)) is not None]
    info["touches"] = len(touch)
    if touch:  # the touches' readings of the camera's height above the table (m): their spread
        info["touch_offsets_m"] = [round(float(x), 4) for x in np.percentile(touch, [5, 50, 95])]
    d_touch = _lowest_supported(np.asarray(touch), cfg.touch_tol_m, max(2, int(np.ceil(0.2 * len(touch)))))
    if d_touch is not None:  # how many of the touches agree with it (the rest read other heights)
        info["touch_support"] = round(float(np.mean(np.abs(np.asarray(touch) - d_touch) <= cfg.touch_tol_m)), 3)
    se: float | None = None
    if rest is not None:  # hands lying on the table: its height, with an error
        d, se, rest_info, rmse = rest
        info.update(rest_info)
        info["offset"] = (f"hands lying flat and still on the table on {rest_info['rest_frames']} frames "
                          f"({rest_info['rest_runs']} runs): their median reading")
        offset = "rests"
    elif d_touch is not None and d_touch > d + cfg.contact_tol_m:
        # the touched objects stand below the hands' lowest points: the hands hovered, never rested
        info["hover_m"] = round(d_touch - d, 4)
        d, offset = d_touch, "touches"
        tt = np.asarray(touch)
        rmse = float(np.sqrt(np.mean(np.square(tt[np.abs(tt - d) <= cfg.touch_tol_m] - d))))
    else:
        info["offset"] = "the hands' lowest points (1st percentile of their heights)"
    info["hands_above_mm"] = _lowest_per_frame_mm(P @ n + d, frame_of)
    source = f"{orient}+{offset}"
    r = np.linalg.inv(np.asarray(K, np.float64)) @ [K[0, 2], K[1, 2], 1.0]
    den = float(r @ n)
    ref = -d / den if den < -1e-6 else None  # the table's depth under the image centre
    return TablePlane(n, d, source, rmse, int(on.sum()), n_frames, info, se, cfg.object_tol_m, ref)


def _lowest_per_frame(heights: np.ndarray, frame_of: np.ndarray) -> np.ndarray:
    """Each frame's lowest hand-point height (m) [F'] from the sampled hand points' heights [N] and their frame
    index ``frame_of`` [N]."""
    order = np.argsort(frame_of, kind="stable")
    f, h = frame_of[order], heights[order]
    starts = np.flatnonzero(np.r_[True, f[1:] != f[:-1]])
    return np.minimum.reduceat(h, starts)


def _lowest_per_frame_mm(heights: np.ndarray, frame_of: np.ndarray) -> list[float]:
    """How far above the plane the hands come down on each frame: the 5th, 50th and 95th percentile over the
    frames of each frame's lowest hand-point height (mm; see :func:`_lowest_per_frame`). Hands that rest give
    a low median; hands that hover, or a height that is off, a high one; a wide spread is hand-lift's depth
    noise."""
    lowest = _lowest_per_frame(heights, frame_of)
    return [round(float(x) * 1000, 1) for x in np.percentile(lowest, [5, 50, 95])]


def mask_place(obj: np.ndarray) -> np.ndarray:
    """Where an object's mask [H, W] (bool, not empty) sits in the image: [centroid column, foot row (95th
    percentile of its rows), size (square root of its area), centroid row] (px)."""
    v, u = np.nonzero(obj)
    return np.array([u.mean(), np.quantile(v, 0.95), np.sqrt(len(v)), v.mean()])


def _moved(a: np.ndarray, b: np.ndarray) -> float:
    """How far the mask moved between two :func:`mask_place` readings, in units of its size (the larger)."""
    return float(max(abs(a[0] - b[0]), abs(a[1] - b[1])) / max(a[2], b[2], 1.0))


@dataclass
class Memory:
    """An object's remembered depth in one frame: depth (m; on a moving camera, :class:`Carry`, scan units),
    confidence and the frame of the contact."""

    depth: float
    confidence: float
    contact: int


@dataclass(frozen=True)
class Carry:
    """A moving camera for :func:`held_memory`: whether a mask stayed still is judged after the camera's own
    motion. ``K`` [3, 3], ``cam_from_world`` [F, 4, 4] (scan units; NaN where a frame is not posed),
    ``per_metre``: scan units per metre (1 / the clip's metric factor; the touches' depths are metric)."""

    K: np.ndarray
    cam_from_world: np.ndarray
    per_metre: float

    def _world(self, k: int, u: np.ndarray, v: np.ndarray, z: float) -> np.ndarray | None:
        """World points [N, 3] of frame ``k``'s pixels (u, v) [N] at depth ``z`` (scan units); None: not posed."""
        T = self.cam_from_world[k]
        if not np.isfinite(T).all() or not np.isfinite(z):
            return None
        return (rays(self.K, u, v) * z - T[:3, 3]) @ T[:3, :3]  # R^T (x - t), row-wise

    def _camera(self, i: int, X: np.ndarray) -> np.ndarray | None:
        """World points X [N, 3] in frame ``i``'s camera [N, 3]; None: not posed."""
        T = self.cam_from_world[i]
        return X @ T[:3, :3].T + T[:3, 3] if np.isfinite(T).all() else None

    def depth_in(self, j: int, place: np.ndarray, z: float, k: int) -> float:
        """The depth (scan units) in frame ``k`` of the point on frame ``j``'s mask centroid ray (``place``, a
        :func:`mask_place`) at depth ``z`` (scan units); NaN where a frame is not posed."""
        X = self._world(j, place[:1], place[3:4], z)
        x = None if X is None else self._camera(k, X)
        return float(x[0, 2]) if x is not None else float("nan")

    def move(self, k: int, ref: np.ndarray, z: float, i: int, place: np.ndarray) -> float:
        """How far frame ``k``'s mask (``ref``, a :func:`mask_place`), at depth ``z`` (scan units) there and
        carried into frame ``i`` by the camera's motion, lies from frame ``i``'s mask (``place``): the largest of
        the centroid column's, the foot row's and the size's (``size x z / z_i``) differences, in units of the
        size (the larger); inf where a frame is not posed or the point is behind the camera."""
        X = self._world(k, ref[[0, 0]], ref[[3, 1]], z)  # the centroid and the foot, at the carried depth
        x = None if X is None else self._camera(i, X)
        if x is None or not (x[:, 2] > 0).all():
            return float("inf")
        uv = x @ np.asarray(self.K, np.float64).T
        uv = uv[:, :2] / uv[:, 2:]
        size = ref[2] * z / x[0, 2]
        d = max(abs(place[0] - uv[0, 0]), abs(place[1] - uv[1, 1]), abs(place[2] - size))
        return float(d / max(place[2], size, 1.0))


def held_memory(places: list[dict[int, np.ndarray]], contacts: list[dict[int, Touch]], cfg: TableConfig,
                carry: Carry | None = None) -> list[dict[int, Memory]]:
    """Per frame, the objects that keep a hand's depth: ``places[k][o]`` the :func:`mask_place` of object ``o``
    in frame ``k``, ``contacts[k][o]`` a hand's :class:`Touch` of it. For a frame without a touch of ``o``, walk
    to earlier and later frames while the mask is there and within ``memory_move_tol`` of its place in this
    frame; the nearest touch met on each side is a candidate, depth ``touch + FINGER_THICKNESS_M``, confidence
    ``HELD_WEIGHT x touch confidence x exp(-|dk| / memory_tau_frames) x (1 - (m / memory_move_tol)^2)`` (m: the
    largest move on the way); the surer candidate is kept. ``carry``: a moving camera (:class:`Carry`): the
    touch's depth is carried along the contact's centroid ray into this frame (scan units), and the move of
    each frame on the way is :meth:`Carry.move` of this frame's mask at that depth; None: a still camera."""
    F = len(places)
    out: list[dict[int, Memory]] = [{} for _ in range(F)]
    touched = sorted({o for c in contacts for o in c})
    for o in touched:
        for k in range(F):
            if o not in places[k] or o in contacts[k]:
                continue
            cand = [m for step in (-1, 1) if (m := _remembered(places, contacts, o, k, step, cfg, carry))]
            if cand:
                out[k][o] = max(cand, key=lambda m: m.confidence)
    return out


def _remembered(places: list[dict[int, np.ndarray]], contacts: list[dict[int, Touch]], o: int, k: int, step: int,
                cfg: TableConfig, carry: Carry | None) -> Memory | None:
    """:func:`held_memory`'s candidate for object ``o`` in frame ``k`` from the nearest contact in direction
    ``step`` (-1, +1); None where the mask leaves, moves or no contact is met."""
    tol, ref = cfg.memory_move_tol, places[k][o]
    j, worst, path = k + step, 0.0, []
    while 0 <= j < len(places) and o in places[j]:
        if carry is None:  # a still camera: the mask's own place
            m = _moved(places[j][o], ref)
            if m > tol:
                return None
            worst = max(worst, m)
        path.append(j)
        t = contacts[j].get(o)
        if t is not None:  # the nearest contact on this side: the hand as it found or left it
            break
        j += step
    else:
        return None
    z = t.depth + FINGER_THICKNESS_M
    if carry is not None:
        z = carry.depth_in(j, places[j][o], z * carry.per_metre, k)
        worst = max(carry.move(k, ref, z, i, places[i][o]) for i in path)
        if not worst <= tol:
            return None
    c = HELD_WEIGHT * t.confidence * np.exp(-abs(j - k) / cfg.memory_tau_frames) * (1 - (worst / tol) ** 2)
    return Memory(z, float(c), j)


def _sigma(c: float, tol: float) -> float:
    """The Gaussian depth error (m) of a placement whose confidence ``c`` is P(|error| <= tol)."""
    from scipy.special import erfinv

    return float(tol / (np.sqrt(2.0) * erfinv(np.clip(c, 1e-3, 1 - 1e-6))))


def fuse(z_a: float, c_a: float, z_b: float, c_b: float, tol: float) -> tuple[float, float, bool]:
    """Two depth readings (m) with confidences (P(|error| <= tol)): inverse-variance fused (depth, confidence,
    True) where they agree within 3 combined sigmas, else the surer one (depth, confidence, False)."""
    from math import erf

    sa, sb = _sigma(c_a, tol), _sigma(c_b, tol)
    if abs(z_a - z_b) > 3 * np.hypot(sa, sb):
        return (z_a, c_a, False) if c_a >= c_b else (z_b, c_b, False)
    wa, wb = sa ** -2, sb ** -2
    sf = (wa + wb) ** -0.5
    return float((wa * z_a + wb * z_b) / (wa + wb)), float(erf(tol / (np.sqrt(2.0) * sf))), True


def place_objects(depth: np.ndarray, conf: np.ndarray, labels: np.ndarray | None, K: np.ndarray,
                  plane: TablePlane | None, cfg: TableConfig, memory: dict[int, Memory] | None = None,
                  took: list[int] | None = None, touch: dict[int, Touch] | None = None
                  ) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Hand depth/confidence [H, W] with the frame's object pixels added (copies; hand pixels unchanged);
    ``memory``: the frame's remembered depths (:func:`held_memory`); ``took`` receives the labels placed by them;
    ``touch``: the frame's :func:`touches` when already measured.

    Returns (depth, confidence, counts) with counts ``{"standing": n, "held": n, "remembered": n, "fused": n}``
    (objects placed; remembered: by their remembered depth alone or the surer, fused: with a standing placement).
    """
    depth = np.array(depth, np.float32, copy=True)
    conf = np.array(conf, np.float32, copy=True)
    counts = {"standing": 0, "held": 0, "remembered": 0, "fused": 0}
    memory = memory or {}
    if labels is None or plane is None or not (labels >= FIRST_OBJECT_LABEL).any():
        return depth, conf, counts
    touch = touches(depth, conf, labels, cfg) if touch is None else touch
    for o in np.unique(labels[labels >= FIRST_OBJECT_LABEL]):
        obj = labels == o
        v_all, u_all = np.nonzero(obj)
        cols, v_foot, clean = foot_columns(obj, labels)
        z_foot = _plane_depth_of_rays(plane, rays(K, cols.astype(float), v_foot.astype(float)))
        good = clean & np.isfinite(z_foot)
        t = touch.get(int(o))
        z_stand = float(np.median(z_foot[good])) if good.any() else np.nan
        if t is not None and not (np.isfinite(z_stand) and abs(z_stand - t.depth) <= cfg.held_tol_m):
            depth[obj] = t.depth + FINGER_THICKNESS_M  # held: behind the hand where they touch
            conf[obj] = HELD_WEIGHT * t.confidence
            counts["held"] += 1
            continue
        mem = memory.get(int(o))
        if good.sum() < 2:
            if mem is not None:  # no visible foot: facing the camera at the remembered depth
                depth[obj] = mem.depth
                conf[obj] = mem.confidence
                counts["remembered"] += 1
                if took is not None:
                    took.append(int(o))
            continue  # no visible foot and no hand: nothing tells where it is
        # a foot for every column: the clean ones, the others interpolated from their neighbours
        foot_z = np.interp(cols, cols[good], z_foot[good])
        foot_v = np.interp(cols, cols[good], v_foot[good].astype(float))
        feet = rays(K, cols.astype(float), foot_v) * foot_z[:, None]
        col_of = np.searchsorted(cols, u_all)
        r = rays(K, u_all.astype(float), v_all.astype(float))
        if cfg.shape == "vertical":
            z = _vertical_depth(r, feet[col_of], plane.normal)
            z = np.where(np.isfinite(z) & (z > 0), z, foot_z[col_of])
        else:
            z = foot_z[col_of]
        rn = rays(K, cols[good].astype(float), v_foot[good].astype(float))
        cos = np.median(np.abs(rn @ plane.normal) / np.linalg.norm(rn, axis=1))
        q = plane.quality if plane.source == "known" else plane.orientation_weight * plane.height_weight(z_stand)
        c = q * (0.5 + 0.5 * good.sum() / len(cols)) * min(1.0, float(cos) / 0.2)
        kind = "standing"
        if mem is not None:  # the standing wall shifted so that its median depth is the fused (or surer) one
            z_med = float(np.median(z))  # a held object's depth is one value on all its pixels
            zf, c_new, fused = fuse(z_med, c, mem.depth, mem.confidence, cfg.object_tol_m)
            kind = "fused" if fused else ("remembered" if c < mem.confidence else "standing")  # fuse kept the surer
            z, c = z + (zf - z_med), c_new
        depth[v_all, u_all] = z.astype(np.float32)
        conf[v_all, u_all] = np.float32(c)
        counts[kind] += 1
        if took is not None and kind != "standing":
            took.append(int(o))
    return depth, conf, counts


def with_table_objects(frames: Iterable[tuple[np.ndarray, np.ndarray]], labels_for_frame: Callable[[int],
                       np.ndarray | None], K: np.ndarray, cfg: TableConfig, info: dict[str, Any],
                       plane: TablePlane | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Wrap a per-frame hand depth source: hand depth (restricted to the hand labels), plus objects placed on the
    clip's table plane. Reads the whole source first (the plane needs the clip; only hand pixels are kept), then
    yields (depth, confidence) per frame; ``info`` receives the plane and the placement counts. A known ``plane``
    (a calibration's, or the ground truth's) is used instead of fitting one."""
    rng = np.random.default_rng(cfg.seed)
    kept: list[tuple[tuple[int, int], np.ndarray, np.ndarray, np.ndarray]] = []
    contacts: list[FrameContacts] = []
    places: list[dict[int, np.ndarray]] = []
    touched: list[dict[int, Touch]] = []
    for k, (d, c) in enumerate(frames):
        lab = labels_for_frame(k)
        d = np.asarray(d, np.float32)
        c = np.asarray(c, np.float32)
        if lab is not None:
            d = np.where(np.isin(lab, list(HAND_LABELS)), d, np.nan)
        idx = np.flatnonzero(np.isfinite(d))
        kept.append((d.shape, idx, d.ravel()[idx], c.ravel()[idx]))
        contacts.append(frame_contacts(d, c, lab, K, cfg, rng))
        objs = np.unique(lab[lab >= FIRST_OBJECT_LABEL]) if lab is not None else []
        places.append({int(o): mask_place(lab == o) for o in objs} if cfg.memory else {})
        touched.append(touches(d, c, lab, cfg) if len(objs) else {})  # measured once: memory and placement
    plane = fit_table(contacts, K, cfg) if plane is None else plane
    memory = held_memory(places, touched, cfg) if cfg.memory else [{} for _ in kept]
    info["table"] = plane.as_dict() if plane is not None else {"source": "none", "why": "no hand points in any "
                                                                "frame: nothing tells where the table is"}
    if plane is None:
        log.warning("depth.objects=table: no hand points in any frame, so no table plane; objects get no depth")
    else:
        log.info("table plane (%s): normal %s, %.3f m below the camera, rmse %.1f mm over %d frames", plane.source,
                 np.round(plane.normal, 3).tolist(), plane.offset, plane.rmse_m * 1000, plane.frames)
    total = {"standing": 0, "held": 0, "remembered": 0, "fused": 0}
    frames_with = 0
    used: dict[int, set[int]] = {}  # object -> frames of the contacts its remembered depths came from
    for k, (shape, idx, dv, cv) in enumerate(kept):
        d = np.full(shape, np.nan, np.float32)
        c = np.zeros(shape, np.float32)
        d.ravel()[idx], c.ravel()[idx] = dv, cv
        took: list[int] = []
        d, c, n = place_objects(d, c, labels_for_frame(k), K, plane, cfg, memory[k], took, touched[k])
        for key in total:
            total[key] += n[key]
        frames_with += int(sum(n.values()) > 0)
        for o in took:
            used.setdefault(o, set()).add(memory[k][o].contact)
        yield d, c
    info["objects_placed"] = {**total, "frames_with_objects": frames_with}
    if plane is not None:
        info["table"]["memory"] = memory_info(memory, used, total) if cfg.memory else "off"


def frame_runs(frames: Iterable[int]) -> list[list[int]]:
    """Sorted frame indices as [first, last] runs of consecutive frames."""
    out: list[list[int]] = []
    for f in sorted(frames):
        if out and f == out[-1][1] + 1:
            out[-1][1] = f
        else:
            out.append([f, f])
    return out


def memory_info(memory: list[dict[int, Memory]], used: dict[int, set[int]], total: dict[str, int]
                ) -> dict[str, Any]:
    """``depth.info.table.memory``: how many object-frames had a remembered depth, how many took it (alone or
    the surer, ``remembered``; fused with a standing placement, ``fused``) and, per object label, the frames
    (indices of the depth stage, as [first, last] runs) of the contacts they came from."""
    return {"object_frames": int(sum(len(m) for m in memory)), "remembered": total["remembered"],
            "fused": total["fused"], "contacts": {str(o): frame_runs(f) for o, f in sorted(used.items())}}


def place_on_table(frames: Iterable[tuple[np.ndarray, np.ndarray]],
                   labels_for_frame: Callable[[int], np.ndarray | None], K: np.ndarray, cam_from_world: np.ndarray,
                   cfg: TableConfig, info: dict[str, Any]) -> tuple[Iterable[tuple[np.ndarray, np.ndarray]], bool]:
    """The depth stage's step after hand-lift: :func:`with_table_objects` over ``frames`` when the camera is static
    (every posed ``cam_from_world`` [F, 4, 4] the same), with a progress line per frame of the hand pass; else
    ``frames`` unchanged and the reason in ``info['table']``. Returns (frames, whether objects are placed)."""
    from hoicap.log import progress
    from hoicap.reconstruct.depth.metric_fit import static_camera

    if not static_camera(cam_from_world):
        info["table"] = {"source": "none", "why": "the camera moves (or no frame is posed): the table plane is "
                         "fitted for a static camera only; objects get no depth from hand-lift"}
        log.warning("depth.objects=table: the camera moves, so no table plane; objects get no depth")
        return frames, False
    hands = progress(frames, "depth (hand-lift)", total=len(cam_from_world))
    return with_table_objects(hands, labels_for_frame, K, cfg, info), True
