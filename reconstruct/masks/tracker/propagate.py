"""The sweeps: every instance carried through the clip from its anchors, forward and backward, frame by frame.

A forward sweep carries each instance from its first anchor to the end, a backward sweep from its first anchor to
the start. In each frame every instance's prior is its anchor or its warped previous mask; the priors are snapped
to the image jointly (``refine = colour``) or one by one with GrabCut while the other instances' cores and (with
depth) the table are background; a lost instance is looked for again by its colour.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from hoicap.conventions import HAND_LABELS
from hoicap.reconstruct.masks.tracker.colour import _bin_index, _hist, colour_hist, grabcut_refine, refine_joint
from hoicap.reconstruct.masks.tracker.flow import FlowCache
from hoicap.reconstruct.masks.tracker.plate import _PLATE_OWN, _on_plate, _search_region
from hoicap.reconstruct.masks.tracker.regions import _disc, _window, _within
from hoicap.reconstruct.masks.tracker.state import _Clip, _Instance, _Prior, _Reference, _Sweep, _TrackState

#: a tracked hand's area from one frame to the next, at least / at most this factor of the previous one
_HAND_SHRINK, _HAND_GROWTH = 0.8, 1.2
#: with depth, a re-detection may take the pixels of an instance that grew past this factor of its largest area
_TAKE_BACK = 1.25
#: a colour re-detection keeps a piece of at least this fraction of the instance's reference area: a hand coming
#: back from behind an object or the other hand shows its fingertips first, an object most of itself
_FOUND_HAND, _FOUND_OBJECT = 0.1, 0.3
#: a hand drawn from landmarks whose skeleton core lies more than this fraction under other instances' cores is
#: being swallowed by them (an object's warped mask slid over it), not partly hidden behind what it holds
_SWALLOWED = 0.2


def _taken(forbid: np.ndarray, priors: dict[int, np.ndarray], held: dict[int, np.ndarray],
           largest: dict[int, float], label: int, with_depth: bool, painted: np.ndarray | None = None
           ) -> np.ndarray:
    """What a re-detection of ``label`` may not take (bool [h, w]): ``forbid``, the pixels of other labels in
    ``painted`` (the frame's label map so far: instances tracked there already, e.g. in the forward sweep
    when this one is carried backward) and every other instance's prior and the pixels it holds (``held``),
    except, with depth, those of an instance that has grown past ``_TAKE_BACK`` times its ``largest`` area."""
    taken = forbid.copy() if painted is None else forbid | ((painted > 0) & (painted != label))
    for k, p in priors.items():
        if k != label and (not with_depth or held[k].sum() <= _TAKE_BACK * largest[k]):
            taken |= p | held[k]
    return taken


def _hand_area_limits(prev: float, largest: float | None = None) -> tuple[float, float]:
    """A tracked hand's (min, max) area (px) in the joint assignment from its previous area: it neither doubles
    nor halves in one frame; ``largest`` given (with depth), it may always grow back to that area."""
    lo, hi = _HAND_SHRINK * prev, _HAND_GROWTH * prev + 16
    return lo, hi if largest is None else max(hi, float(largest))


@dataclass
class _Frame:
    """One frame of a sweep: the priors of the instances tracked there and what their refinements share."""

    i: int
    rgb: np.ndarray
    #: what no instance may take: the base's labels and (with depth) table and walls, bool [h, w]
    bg: np.ndarray
    above: np.ndarray | None
    priors: dict[int, _Prior]
    #: per label: its prior eroded, which the others may not take
    cores: dict[int, np.ndarray]
    #: how far each pixel moves against the background towards the previous frame of the sweep (px [h, w])
    motion: Callable[[], np.ndarray]
    #: per label: pixels it may not take in the joint assignment (None = none)
    veto: dict[int, np.ndarray] | None = None
    #: the joint assignment's masks, per label
    joint: dict[int, np.ndarray] = field(default_factory=dict)
    #: the refined masks so far, per label
    results: dict[int, np.ndarray] = field(default_factory=dict)
    #: each instance's largest area: its reference area or, recently, more
    largest: dict[int, float] = field(default_factory=dict)
    #: the frame's off-plate pixels, computed on first use (:func:`_search_region`)
    plate_full: list[np.ndarray] = field(default_factory=list)

    def add_veto(self, label: int, mask: np.ndarray) -> None:
        """Forbid ``mask`` (bool [h, w]) to ``label`` in the joint assignment, on top of its other vetoes."""
        self.veto = dict(self.veto or {})
        self.veto[label] = mask | self.veto[label] if label in self.veto else mask


def track_all(clip: _Clip, instances: list[_Instance], base: np.ndarray) -> np.ndarray:
    """Track all instances jointly through the clip and paint them onto a copy of ``base`` (uint8 [F, h, w]; its
    labels win): a forward sweep, then a backward one (see the module docstring)."""
    out = base.copy()
    insts = [x for x in instances if x.anchors]
    if not insts:
        return out
    firsts = {x.label: min(x.anchors) for x in insts}
    sweep = _Sweep(clip, base, out, firsts, {x.label: _TrackState() for x in insts},
                   off_plate=_off_plate_hands(clip, insts, firsts))
    n = clip.frames.n
    for direction, order in ((1, range(n)), (-1, range(n - 1, -1, -1))):
        sweep.direction = direction
        for st in sweep.states.values():
            st.restart()
        for i in order:
            active = _active(sweep, insts, i)
            if active:
                _track_frame(sweep, active, i)
    return out


def _off_plate_hands(clip: _Clip, insts: list[_Instance], firsts: dict[int, int]) -> set[int]:
    """Static camera without depth: the hands that are not part of the background plate where first seen (they
    move); they never take pixels that look like the plate (their shadow, the table, a wall they passed)."""
    off_plate: set[int] = set()
    if clip.plate is not None:
        for x in insts:
            first = x.anchors[firsts[x.label]][0]
            if x.label in HAND_LABELS and first.any() and \
                    np.mean(_on_plate(clip.frames.rgb(firsts[x.label]), clip.plate)[first]) < _PLATE_OWN:
                off_plate.add(x.label)
    return off_plate


def _active(sweep: _Sweep, insts: list[_Instance], i: int) -> list[_Instance]:
    """The instances the sweep tracks on frame ``i``: forward from their first anchor on, backward before it
    (the backward sweep starts from the forward result at the first anchor)."""
    firsts, direction = sweep.firsts, sweep.direction
    active = [x for x in insts if (i >= firsts[x.label]) == (direction == 1)
              or (direction == -1 and i == firsts[x.label])]
    if direction == -1:
        for x in active:
            if i == firsts[x.label]:
                st = sweep.states[x.label]
                st.prev = sweep.out[i] == x.label
                st.lost = False
        active = [x for x in active if i < firsts[x.label]]
    return active


def _track_frame(sweep: _Sweep, active: list[_Instance], i: int) -> None:
    """Refine the ``active`` instances on frame ``i`` and paint them onto ``sweep.out[i]``."""
    clip = sweep.clip
    priors = _priors(sweep, active, i)
    rgb = clip.frames.rgb(i)
    motion = functools.partial(_motion, clip.flows, i, i - sweep.direction)
    cores = {k: cv2.erode(p.mask.astype(np.uint8), _disc(2)).astype(bool) for k, p in priors.items()}
    f = _Frame(i, rgb, clip.forbid(i, sweep.base), clip.above[i], priors, cores, motion,
               veto=_plate_veto(sweep, priors, rgb))
    _keep_swallowed_hands(f)
    drawings = {k: p.mask for k, p in priors.items() if k in HAND_LABELS and p.kind == "anchor"
                and p.sure is not None}
    _keep_seen_hands(f, drawings)
    _keep_auto_off_hands(f, active, drawings, clip.cfg.band)
    f.joint = _joint(sweep, f)
    f.largest = {k: max((sweep.states[k].ref_area, *sweep.states[k].areas)) for k in priors}
    for x in active:
        if x.label in priors:
            _refine_instance(sweep, f, x)
    _paint(sweep.out[i], f.results, priors)


def _priors(sweep: _Sweep, active: list[_Instance], i: int) -> dict[int, _Prior]:
    """Each active instance's prior on frame ``i``: its anchor there, its last mask when lost, else its previous
    mask carried by the flow; none past its reach (then it stops)."""
    priors: dict[int, _Prior] = {}
    for x in active:
        st = sweep.states[x.label]
        if i in x.anchors:
            prior, sure = x.anchors[i]
            priors[x.label] = _Prior(prior, sure, "anchor")
        elif st.prev is None or (x.reach is not None and st.since >= x.reach):
            st.prev = None
        elif st.lost:
            priors[x.label] = _Prior(st.prev, None, "lost")
        else:
            warped = sweep.clip.flows.warp(st.prev.astype(np.uint8), i - sweep.direction, i).astype(bool)
            priors[x.label] = _Prior(warped, None, "warp")
    return priors


def _plate_veto(sweep: _Sweep, priors: dict[int, _Prior], rgb: np.ndarray) -> dict[int, np.ndarray] | None:
    """The plate test where the refinement looks, as the veto of the off-plate hands tracked on this frame (the
    whole frame is tested only for a re-detection); None when there are none."""
    if not sweep.off_plate & set(priors):
        return None
    plate = sweep.clip.plate
    win = _window([p.mask for p in priors.values()], 3 * sweep.clip.cfg.band + 2)
    on_plate = np.zeros(rgb.shape[:2], bool)
    if win is not None:
        on_plate[win] = _on_plate(rgb[win], plate[win])  # type: ignore[index]
    return {k: on_plate for k in sweep.off_plate & set(priors)}


def _keep_swallowed_hands(f: _Frame) -> None:
    """A hand drawn from its landmarks on this frame that another instance's core swallows (an object whose
    warped mask slid over the hand) keeps its skeleton's core: the others may not take it. A hand only partly
    covered (fingers behind the object it holds) is left to the refinement."""
    drawn = []
    for k, p in f.priors.items():
        if k in HAND_LABELS and p.kind == "anchor" and p.sure is not None and p.sure.any():
            covered = np.zeros(f.rgb.shape[:2], bool)
            for k2, c in f.cores.items():
                if k2 != k:
                    covered |= c
            if np.mean(covered[p.sure]) > _SWALLOWED:
                drawn.append(k)
    if not drawn:
        return
    held_by_hand = np.zeros(f.rgb.shape[:2], bool)
    for k in drawn:
        held_by_hand |= f.priors[k].sure  # type: ignore[operator]
    for k in f.cores:
        if k not in drawn:
            f.cores[k] &= ~held_by_hand
    for k in f.priors:
        if k not in drawn:
            f.add_veto(k, held_by_hand)


def _keep_seen_hands(f: _Frame, drawings: dict[int, np.ndarray]) -> None:
    """A hand carried by the flow (its landmarks lost) never takes what another hand's landmark drawing covers
    on this frame (``drawings``): the drawing is this frame's evidence, the carried mask is stale (the two are
    the same colour, and a tie went to the carried hand, which then swallowed the seen one)."""
    for k, p in f.priors.items():
        others = [d for k2, d in drawings.items() if k2 != k]
        if k in HAND_LABELS and p.kind == "warp" and others:
            seen = np.logical_or.reduce(others)
            f.add_veto(k, seen)
            f.cores[k] &= ~seen


def _keep_auto_off_hands(f: _Frame, active: list[_Instance], drawings: dict[int, np.ndarray], band: int) -> None:
    """An object found automatically never takes what a hand's landmark drawing covers (grown by half a band):
    the hand's own edge the hand mask missed is skin, not the object."""
    guarded = [x.label for x in active if x.auto and x.label in f.priors]
    if guarded and drawings:
        near_hand = _within(np.logical_or.reduce(list(drawings.values())), max(2, band // 2))
        for k in guarded:
            f.add_veto(k, near_hand)
        for k in guarded:
            f.cores[k] &= ~near_hand


def _joint(sweep: _Sweep, f: _Frame) -> dict[int, np.ndarray]:
    """``refine = colour``: the warped priors and the hands drawn from landmarks, assigned jointly."""
    if sweep.clip.refine != "colour":
        return {}
    todo = {k: p.mask & ~f.bg for k, p in f.priors.items()
            if p.kind == "warp" or (p.kind == "anchor" and p.sure is not None)}
    todo = {k: v for k, v in todo.items() if k in sweep.models}
    # hands drawn from landmarks (without depth too) are assigned jointly with the others: their colour model is
    # refreshed from every landmark frame (half old, half new), so it follows the light; the joint assignment
    # keeps a hand's mask off the objects and the other hand, where GrabCut per hand (the previous choice without
    # depth) let them overlap (RGB-only hands J 0.784 -> 0.821 on the tuning seed 3)
    # a hand keeps near its last area: it cannot double in one frame (spill onto its shadow or a skin-coloured
    # surface), nor lose most of itself to the other, same-coloured hand (with depth, table and walls are
    # background already: a hand that comes out from behind the object it holds may grow back to its largest
    # area in the clip at once)
    states = sweep.states
    limits = {k: _hand_area_limits(a, max(states[k].ref_area, states[k].peak) if f.above is not None else None)
              for k in todo if k in HAND_LABELS and f.priors[k].kind == "warp"
              and (a := float(states[k].prev.sum())) > 0}  # type: ignore[union-attr]
    if not todo:
        return {}
    return refine_joint(f.rgb, todo, sweep.models, sweep.clip.cfg.band, sweep.clip.background[f.i], f.above,
                        limits=limits, veto=f.veto)


def _refine_instance(sweep: _Sweep, f: _Frame, x: _Instance) -> None:
    """Instance ``x`` on frame ``f``: its refined mask into ``f.results``, its state and colour model updated."""
    p, st = f.priors[x.label], sweep.states[x.label]
    forbid = f.bg.copy()
    for k, c in f.cores.items():
        if k != x.label:
            forbid |= c
    find = _finder(sweep, f, x, st, forbid)
    m = _refined(sweep, f, x, st, forbid, find)
    if m is None:
        return
    if x.auto and f.veto is not None and x.label in f.veto:
        m = m & ~f.veto[x.label]
    _learn(sweep, f, x, st, m)
    m = _checked(sweep.clip, x, p, st, forbid, m, find)
    if m.sum() < 8:
        st.lost = True
        return
    if m.sum() >= sweep.clip.cfg.objects.lost_ratio * st.ref_area:
        ys, xs = np.nonzero(m)
        st.centre = (float(xs.mean()), float(ys.mean()))
    if x.leash is not None:
        m &= _within(p.mask, x.leash)
    f.results[x.label] = m
    st.keep(m)


def _finder(sweep: _Sweep, f: _Frame, x: _Instance, st: _TrackState, forbid: np.ndarray
            ) -> Callable[[], np.ndarray | None]:
    """The colour re-detection of ``x`` on this frame (its model and state as they are when called).

    It takes nothing another instance holds, is about to hold or was given on this frame by the forward sweep (a
    hidden hand would otherwise come back as the fingers of the other hand, a hand carried backward as the other
    hand or the bottle), unless, with depth, that instance has grown well beyond its largest area (it took this
    one's pixels when they touched; without depth the same-coloured pixels a re-detection would take back from
    the other hand are as often that hand's own). Where it may be found again: with depth what stands on the
    table, with a background plate what is not the plate."""
    held = {k: f.joint.get(k, p.mask) | f.results.get(k, p.mask) for k, p in f.priors.items()}
    taken = _taken(forbid, {k: p.mask for k, p in f.priors.items()}, held, f.largest, x.label, f.above is not None,
                   sweep.out[f.i])
    fg = functools.partial(_search_region, f.above, x.label in (f.veto or {}), f.rgb, sweep.clip.plate, f.plate_full)
    found_frac = _FOUND_HAND if x.label in HAND_LABELS else _FOUND_OBJECT
    band = sweep.clip.cfg.band
    return lambda: redetect_colour(f.rgb, sweep.models.get(x.label), st, taken, band, fg(), f.motion, found_frac)


def _refined(sweep: _Sweep, f: _Frame, x: _Instance, st: _TrackState, forbid: np.ndarray,
             find: Callable[[], np.ndarray | None]) -> np.ndarray | None:
    """The prior of ``x`` snapped to the image (bool [h, w]): found again when lost (None: not found), a prompt's
    mask as it is, the joint assignment's mask, or GrabCut's."""
    cfg, p = sweep.clip.cfg, f.priors[x.label]
    if p.kind == "lost":
        m = None
        if x.redetect:
            m = find()
            if m is None:
                m = _redetect(f.rgb, st.ref, forbid, cfg.band, cfg.grabcut_iters,  # type: ignore[arg-type]
                              cfg.objects.redetect_max_distance)
        if m is not None:
            st.lost = False
        return m
    if p.kind == "anchor" and p.sure is None:
        return p.mask & ~forbid
    if x.label in f.joint:
        return f.joint[x.label] & ~f.bg
    return grabcut_refine(f.rgb, p.mask & ~forbid, cfg.band, cfg.grabcut_iters, p.sure, forbid, cfg.grabcut_pixels)


def _learn(sweep: _Sweep, f: _Frame, x: _Instance, st: _TrackState, m: np.ndarray) -> None:
    """What the mask ``m`` of ``x`` teaches: an anchor resets its reference and refreshes its colour model (half
    old, half new); a carried mask moves an object's model slowly."""
    models, k = sweep.models, x.label
    if f.priors[k].kind == "anchor":
        st.since = 0
        st.lost = False  # an anchor says where it is: carry it on from here
        st.ref = _Reference(max(int(m.sum()), 1), _hist(f.rgb, m))
        if m.any():
            models[k] = colour_hist(f.rgb, m) if k not in models else 0.5 * models[k] + 0.5 * colour_hist(f.rgb, m)
    else:
        st.since += 1
        # an object shows new faces as it turns: its model follows slowly; skin looks the same in every pose,
        # and a hand's model that followed its mask would learn its shadow and the surfaces it touches, and
        # creep onto them
        if m.any() and k in models and k not in HAND_LABELS:
            models[k] = 0.9 * models[k] + 0.1 * colour_hist(f.rgb, m)


def _checked(clip: _Clip, x: _Instance, p: _Prior, st: _TrackState, forbid: np.ndarray, m: np.ndarray,
             find: Callable[[], np.ndarray | None]) -> np.ndarray:
    """``m`` checked against the reference area: a refinement that spilled onto the surroundings gives way to
    the warped mask; an instance mostly hidden or lost is looked for again (the remainder kept meanwhile)."""
    oc = clip.cfg.objects
    if p.kind == "warp" and st.ref and m.sum() > oc.max_growth * st.ref.area:
        m = p.mask & ~forbid
    if st.ref and m.sum() < oc.lost_ratio * st.ref.area and x.redetect:
        found = find()
        if found is not None and found.sum() > m.sum():
            m = found
    return m


def _paint(out_i: np.ndarray, results: dict[int, np.ndarray], priors: dict[int, _Prior]) -> None:
    """Paint the refined masks onto the free pixels of the label map ``out_i`` (in place): a pixel claimed twice
    goes to the instance whose prior holds it."""
    for k, m in results.items():
        free = out_i == 0
        contested = np.zeros_like(m)
        for k2, m2 in results.items():
            if k2 != k:
                contested |= m2
        mine = m & (~contested | priors[k].mask)
        out_i[mine & free] = k


def _motion(flows: FlowCache, i: int, j: int) -> np.ndarray:
    """How far (px [h, w]) each pixel of frame ``i`` moves towards frame ``j`` against the background (the
    median flow), or zeros outside the clip."""
    if not 0 <= j < flows.frames.n:
        return np.zeros((flows.frames.h, flows.frames.w), np.float32)
    f = flows.flow(i, j)
    return np.linalg.norm(f - np.median(f.reshape(-1, 2), axis=0), axis=2)


def redetect_colour(rgb: np.ndarray, model: np.ndarray | None, st: _TrackState, forbid: np.ndarray, band: int,
                    above: np.ndarray | None = None, motion: Callable[[], np.ndarray] | None = None,
                    min_frac: float = _FOUND_OBJECT) -> np.ndarray | None:
    """Find a lost instance by its colour model: unclaimed pixels that it explains much better than the rest
    of the frame does (with ``above``, from depth what stands on the table or from a background plate what
    is not the plate: unclaimed pixels of it that it explains better than the whole frame does), as a
    component of at least ``min_frac`` of its reference area near where it was last seen (``st.centre``).
    Without ``above`` the component must also move against the background (``motion()``: px [h, w]) or lie
    within 2 ``band`` px of where the instance was last seen: a still, skin-coloured patch of wall is not a hand
    coming back. The component is refined jointly (``band`` px); bool [h, w], or None."""
    ref = st.ref
    if model is None or ref is None:
        return None
    idx = _bin_index(rgb)
    if above is not None:
        ratio = np.log(model[idx]) - np.log(colour_hist(rgb, np.ones(forbid.shape, bool))[idx])
        cand = (ratio > 0.5) & above & ~forbid
    else:
        ratio = np.log(model[idx]) - np.log(colour_hist(rgb, ~forbid)[idx])
        cand = (ratio > 1.5) & ~forbid
    cand = cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_OPEN, _disc(1))
    n, cc, stats, cents = cv2.connectedComponentsWithStats(cand, connectivity=8)
    h, w = forbid.shape
    centre = st.centre
    reach = 0.35 * max(h, w)
    best, moving = None, None
    for k in range(1, n):
        area = stats[k, cv2.CC_STAT_AREA]
        if not min_frac * ref.area <= area <= 3.0 * ref.area:
            continue
        dist = 0.0 if centre is None else float(np.hypot(*(cents[k] - np.asarray(centre))))
        if dist > reach:
            continue
        if above is None and motion is not None and dist > 2 * band:
            moving = motion() if moving is None else moving
            if float(np.median(moving[cc == k])) < 0.5:
                continue
        score = area / ref.area - dist / reach
        if best is None or score > best[0]:
            best = (score, k)
    if best is None:
        return None
    comp = cc == best[1]
    return refine_joint(rgb, {1: comp}, {1: model}, band)[1] & ~forbid


def _redetect(rgb: np.ndarray, ref: _Reference, forbid: np.ndarray, band: int, grabcut_iters: int,
              max_distance: float) -> np.ndarray | None:
    """Find a lost object again by its HSV histogram (back-projection; a component within Bhattacharyya distance
    ``max_distance`` of ``ref``'s, then GrabCut in ``band`` px); None if not found."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    bp = cv2.calcBackProject([hsv], [0, 1], ref.hist, [0, 180, 0, 256], 1)
    bp[forbid] = 0
    cand = cv2.morphologyEx((bp > 64).astype(np.uint8), cv2.MORPH_OPEN, _disc(1))
    n, cc, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=8)
    best = None
    for k in range(1, n):
        area = stats[k, cv2.CC_STAT_AREA]
        if not 0.3 * ref.area <= area <= 3.0 * ref.area:
            continue
        comp = cc == k
        d = cv2.compareHist(ref.hist, _hist(rgb, comp), cv2.HISTCMP_BHATTACHARYYA)
        if d <= max_distance and (best is None or d < best[0]):
            best = (d, comp)
    if best is None:
        return None
    return grabcut_refine(rgb, best[1], band, max(1, grabcut_iters), None, forbid)
