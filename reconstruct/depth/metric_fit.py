"""One metric map per clip for relative (or slightly wrong metric) depth, fitted robustly to the scan's clues.

A model's value ``p`` per pixel (imported maps, Depth Anything) becomes depth by one map for the whole clip:
``y = a p (+ b)``, ``y = 1/z`` for inverse-relative depth (affine-invariant, as Depth Anything V2 relative), ``y
= z`` for depth up to scale (and metric depth with a small scale error). The clues (:class:`Clue`) are metric
or scan-unit depth samples of some frames' pixels:

- ``sensor``: the session's depth (metric);
- ``sfm``: the SfM points projected into each posed frame (the scan's units: metric only when SfM was scaled
  by a sensor; samples on hand / object masks dropped: the points lie behind them);
- ``hand-lift``: the hand-lift depth on the hand masks (metric: MediaPipe's world landmarks + PnP,
  :mod:`hoicap.reconstruct.depth.handlift`), its pixels with confidence >= ``hand_min_confidence``;
- ``table-walls`` (inverse depth, no SfM clues; :func:`scene_clues`): the table's and the standing objects'
  front walls' affine inverse values; the walls are perpendicular to the table only under the right shift,
  which gives a Gaussian term on ``b / a``;
- ``object-size`` (``--object-size NAME=METRES``): an object's height standing on the table, measured through
  the current map on the frames where it stands clear; its pixels at the fitted depth x given / measured
  height, refitted to a fixed point (:func:`object_clues`).

On a static camera (``Scene.static``, ``align_frames``) each frame's values are first registered to the clip's
static background (:func:`align_frames`: per frame an affine map, a scale for depth kinds), which removes a
relative model's frame-to-frame flicker; the map below is fitted to, and applied on, the registered values.
Clue samples within ``edge_px`` of a jump in the model's depth are left out (a blurred map mixes a hand with the
table behind it there). Each clue (one source, one frame, one hand) weighs its confidence in total, however
many pixels it has, so a big hand does not outvote a small one. The fit minimises the relative residual
``(a p + b) / y - 1`` by iteratively reweighted least squares (Cauchy weights at 2.5 robust standard
deviations); a Gaussian prior ``b ~ N(0, (shift_prior_sd x median y)^2)`` keeps the shift finite where the
clues do not determine it. Units: the depth must be in the poses' units (the points stage puts it into the
world with them). With scan-unit clues (SfM of an RGB video: arbitrary scale) the map is fitted to them and the
metric clues only measure the factor from scan units to metres (recorded, not applied); otherwise the map is
fitted to the metric clues and the depth is metric.
Optionally (``smooth_s`` > 0) each frame gets a correction of the clip's map: its clues' median log depth
ratio, Gaussian-smoothed over time and shrunk towards none by ``frame_prior`` frames' worth of evidence.

Confidence of the fitted depth, per pixel (:meth:`ClipFit.confidence`): ``exp(-ln 2 x sqrt(e^2 + u^2) /
residual_half)``, ``e`` the frame's median relative clue residual after the fit (the clip's where the frame has
no clue; ``residual_half``, i.e. 0.5, for metric depth kept as given: unchecked), ``u`` the map's relative
standard error at the pixel's model value (from the fit's covariance, each
clue one observation: low where the clues are, growing away from their depths when only hands over a narrow
depth range determine the shift), 0 within ``edge_px`` pixels of a relative depth jump above ``edge_tol`` (a
blurred map mixes foreground and background).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.errors import InputError, MissingDependencyError
from hoicap.log import get_logger
from hoicap.reconstruct.config import MetricFitConfig, parse_object_sizes

log = get_logger("reconstruct")


@dataclass(frozen=True)
class Clue:
    """Depth samples of one frame from one source: pixel rows ``v`` and columns ``u`` [N] (int), depth ``z``
    [N] (m when ``metric``, else the scan's units) and the clue's total ``weight``."""

    source: str
    metric: bool
    k: int
    v: np.ndarray
    u: np.ndarray
    z: np.ndarray
    weight: float = 1.0


def resolve_model(kind: str, cfg: MetricFitConfig, has_clues: bool) -> str:
    """The fit model ('scale', 'scale-shift' or 'none') for depth of ``kind`` under ``cfg.model``."""
    if cfg.model != "auto":
        if cfg.model == "none" and kind != "metric":
            raise InputError(f"depth.fit.model=none keeps the depth as given: only for metric depth, not {kind!r}")
        return cfg.model
    if kind == "inverse-relative":
        return "scale-shift"
    if kind == "relative":
        return "scale"
    return "scale" if has_clues else "none"


def _subsample(n: int, m: int) -> np.ndarray:
    return np.arange(n) if n <= m else np.linspace(0, n - 1, m).astype(int)


def sensor_clues(depths: Callable[[int], np.ndarray], F: int, m: int) -> list[Clue]:
    """``sensor``: every frame's valid depth pixels (m), a regular subsample of at most ``m``."""
    out = []
    for k in range(F):
        d = depths(k)
        v, u = np.nonzero(np.isfinite(d) & (d > 0))
        s = _subsample(len(v), m)
        if len(s) >= 10:
            out.append(Clue("sensor", True, k, v[s], u[s], d[v[s], u[s]].astype(np.float64)))
    return out


def sfm_clues(points: np.ndarray, cam_from_world: np.ndarray, K: np.ndarray, size: tuple[int, int],
              labels: Callable[[int], np.ndarray | None], metric: bool, m: int) -> list[Clue]:
    """``sfm``: the SfM points [P, 3] projected into each posed frame (``size`` = (W, H)); samples on labelled
    pixels (hands, objects: in front of the static points) dropped."""
    from hoicap.geometry import project_points

    W, H = size
    out = []
    for k, T in enumerate(cam_from_world):
        if not np.isfinite(T).all():
            continue
        uv, z = project_points(np.asarray(K), T, points)
        u, v = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
        ok = (z > 0) & (u >= 0) & (v >= 0) & (u < W) & (v < H)
        u, v, z = u[ok], v[ok], z[ok]
        lab = labels(k)
        if lab is not None:
            free = lab[v, u] == 0
            u, v, z = u[free], v[free], z[free]
        s = _subsample(len(z), m)
        if len(s) >= 10:
            out.append(Clue("sfm", metric, k, v[s], u[s], z[s].astype(np.float64)))
    return out


def hand_clues(frames_depth: Sequence[tuple[np.ndarray, np.ndarray]], labels: Callable[[int], np.ndarray | None],
               min_confidence: float, m: int) -> list[Clue]:
    """``hand-lift``: per frame and hand, the hand-lift pixels with confidence >= ``min_confidence`` (the hand's
    confidence is its clue's weight). Without label maps the frame's lifted pixels are one clue."""
    out = []
    for k, (d, c) in enumerate(frames_depth):
        ok = np.isfinite(d) & (c >= min_confidence)
        lab = labels(k)
        parts = [(ok & (lab == h)) for h in HAND_LABELS] if lab is not None else [ok]
        for part in parts:
            v, u = np.nonzero(part)
            s = _subsample(len(v), m)
            if len(s) >= 10:
                out.append(Clue("hand-lift", True, k, v[s], u[s], d[v[s], u[s]].astype(np.float64),
                                float(np.median(c[v[s], u[s]]))))
    return out


def scan_clues(session: Any, camera: str, frames: list[int], writer: Any, labels: Any, cfg: MetricFitConfig
               ) -> tuple[list[Clue], dict[str, str]]:
    """Every clue ``cfg.clues`` names that the scan has, and per source why it is missing where it is."""
    W, H = writer.doc.image_size
    lab = labels.labels_for_frame
    clues: list[Clue] = []
    why: dict[str, str] = {}
    m = cfg.samples_per_frame
    if "sensor" in cfg.clues:
        if session.camera(camera).has_depth:
            clues += sensor_clues(lambda k: session.depth(camera, frames[k]), len(frames), m)
        else:
            why["sensor"] = "the session has no depth stream"
    if "sfm" in cfg.clues:
        model = writer.root / "sfm" / "model"
        if (model / "points3D.bin").is_file():
            import pycolmap

            rec = pycolmap.Reconstruction(str(model))
            pts = np.array([p.xyz for p in rec.points3D.values()]).reshape(-1, 3)
            scale = str(writer.doc.stages["poses"].info.get("scale", "")) if "poses" in writer.doc.stages else ""
            clues += sfm_clues(pts, writer.cam_from_world, np.asarray(writer.doc.K), (W, H), lab,
                               scale.startswith("metric"), m)
        else:
            why["sfm"] = "no SfM model (a static camera, or poses not from SfM)"
    if "hand-lift" in cfg.clues:
        from hoicap.reconstruct.depth.handlift import hand_lift_depth

        try:
            lifted = list(hand_lift_depth(session, camera, frames, np.asarray(writer.doc.K), labels=lab,
                                          landmarks=getattr(labels, "root", writer.root / "masks"),
                                          frame_names=writer.doc.frame_names))
        except MissingDependencyError as e:
            why["hand-lift"] = f"no hand landmarks in the masks and {e}"
        else:
            hc = hand_clues(lifted, lab, cfg.hand_min_confidence, m)
            clues += hc
            if not hc:
                why["hand-lift"] = "no hand lifted with enough confidence"
    return clues, why


@dataclass
class ClipFit:
    """The clip's map ``y = a p + b`` (``inverse``: y = 1/z), per-frame log-depth corrections and residuals."""

    model: str
    inverse: bool
    a: float = 1.0
    b: float = 0.0
    #: per scan frame: log depth correction (0 = the clip's map), median relative clue residual (NaN: none)
    correction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residual: np.ndarray = field(default_factory=lambda: np.zeros(0))
    clip_residual: float = float("nan")
    #: metres per scan unit measured by the metric clues (1 when the depth is metric)
    metric_factor: float = 1.0
    #: covariance of (a[, b]) (each clue one observation); empty: no fit
    cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    #: per scan frame: the registration ``p = s_k q + t_k`` of its model values p to the clip's common values q
    #: (:func:`align_frames`; empty: none, every frame as given)
    frame_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame_shift: np.ndarray = field(default_factory=lambda: np.zeros(0))
    info: dict[str, Any] = field(default_factory=dict)

    def aligned(self, k: int, p: np.ndarray) -> np.ndarray:
        """Frame ``k``'s model values ``p`` [H, W] in the clip's common values, ``(p - t_k) / s_k`` (float64)."""
        p = p.astype(np.float64)
        if not len(self.frame_scale):
            return p
        return (p - self.frame_shift[k]) / self.frame_scale[k]

    def apply(self, k: int, p: np.ndarray) -> np.ndarray:
        """Depth [H, W] (scan units, NaN where the map gives none) of frame ``k``'s model values ``p`` [H, W]."""
        if self.model == "none":
            return np.where(np.isfinite(p) & (p > 0), p, np.nan).astype(np.float32)
        y = self.a * self.aligned(k, p) + self.b
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (1.0 / y if self.inverse else y) * np.exp(self.correction[k] if len(self.correction) else 0.0)
        return np.where(np.isfinite(z) & (y > 1e-9), z, np.nan).astype(np.float32)

    def map_uncertainty(self, p: np.ndarray) -> np.ndarray:
        """Relative standard error of the fitted depth at model values ``p`` (from :attr:`cov`): small where the
        clues are, growing away from them when the shift is poorly determined (hands over a narrow depth range)."""
        if self.cov.size == 0:
            return np.zeros(p.shape, np.float32)
        p = p.astype(np.float64)
        y = np.maximum(np.abs(self.a * p + self.b), 1e-9)
        v = self.cov[0, 0] * (p / y) ** 2
        if self.cov.shape[0] == 2:
            v = v + 2 * self.cov[0, 1] * p / y ** 2 + self.cov[1, 1] / y ** 2
        return np.sqrt(np.maximum(v, 0)).astype(np.float32)

    def confidence(self, k: int, depth: np.ndarray, cfg: MetricFitConfig, p: np.ndarray | None = None
                   ) -> np.ndarray:
        """[H, W] in [0, 1]: ``exp(-ln2 x sqrt(e^2 + u^2) / residual_half)`` (e: frame ``k``'s residual, else the
        clip's; u: :meth:`map_uncertainty` of the model values ``p``), 0 near depth jumps and where no depth."""
        e = self.residual[k] if len(self.residual) and np.isfinite(self.residual[k]) else self.clip_residual
        if self.model == "none":  # metric depth kept as given: nothing checked it
            e = cfg.residual_half
        elif not np.isfinite(e):
            e = np.inf
        u = self.map_uncertainty(self.aligned(k, p)) if p is not None else np.zeros(depth.shape, np.float32)
        base = np.exp(-np.log(2) * np.sqrt(e ** 2 + u.astype(np.float64) ** 2) / cfg.residual_half)
        c = np.where(np.isfinite(depth), base, 0.0).astype(np.float32)
        if cfg.edge_tol > 0 and cfg.edge_px > 0:
            c[depth_edges(depth, cfg.edge_tol, cfg.edge_px)] = 0.0
        return c


def depth_edges(depth: np.ndarray, tol: float, px: int) -> np.ndarray:
    """Pixels within ``px`` of a relative depth jump larger than ``tol``: local max / local min - 1 > tol."""
    import cv2

    big = np.float32(1e6)
    d = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    ker = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    mx = cv2.dilate(np.nan_to_num(d, nan=0.0), ker)
    mn = cv2.erode(np.nan_to_num(d, nan=big), ker)
    with np.errstate(invalid="ignore", divide="ignore"):
        jump = (mx / np.maximum(mn, 1e-9) - 1.0 > tol) & (mn < big)
    return jump & np.isfinite(d)


def _robust_fit(p: np.ndarray, y: np.ndarray, w: np.ndarray, shift: bool, shift_sd: float,
                ratio: tuple[float, float] | None = None, groups: np.ndarray | None = None
                ) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(a, b, relative residuals, covariance of (a[, b])) minimising sum w rho((a p + b) / y - 1), Cauchy rho,
    IRLS; a scale alone (no shift) is the weighted median of y / p. The covariance counts each clue as one
    observation (``w`` sums to the clues' weights): its pixels' errors are one error (a hand's size).
    ``ratio`` = (c, sd): with a shift, a Gaussian term ``b / a ~ N(c, sd^2)`` (the ``table-walls`` clue).
    ``groups`` [N] (int, e.g. the clue source): the Cauchy weights measure each sample against its group's
    median and spread, so a source that disagrees with another as a whole (a known height vs the hands) is
    weighed by its weight, not rejected as an outlier of the other."""
    X = np.stack([p / y, 1.0 / y], 1) if shift else (p / y)[:, None]
    ybar = float(np.median(y))
    rw = np.ones_like(w)
    coef = np.zeros(X.shape[1])
    sig = 0.05
    for _ in range(10):
        ww = w * rw
        A = X.T @ (X * ww[:, None])
        rhs = X.T @ ww
        if shift and shift_sd > 0:  # the prior in the data's units: (residual sd / prior sd)^2
            A[1, 1] += (sig / (shift_sd * ybar)) ** 2
        if shift and ratio is not None:  # b - c a ~ N(0, (a sd)^2), a from the last iteration
            c, sd = ratio
            a_now = coef[0] if coef[0] > 0 else _wmedian(y / np.maximum(p + c, 1e-12), w)
            g = np.array([-c, 1.0])
            A += (sig / (a_now * sd)) ** 2 * np.outer(g, g)
        coef = np.linalg.solve(A + 1e-12 * np.eye(len(A)), rhs)
        r = X @ coef - 1.0
        sig = max(1.4826 * _wmedian(np.abs(r - _wmedian(r, w)), w), 0.003)
        if groups is None or len(np.unique(groups)) < 2:
            rw = 1.0 / (1.0 + (r / (2.5 * sig)) ** 2)
        else:
            for g in np.unique(groups):
                s = groups == g
                med = _wmedian(r[s], w[s])
                sg = max(1.4826 * _wmedian(np.abs(r[s] - med), w[s]), 0.003)
                rw[s] = 1.0 / (1.0 + ((r[s] - med) / (2.5 * sg)) ** 2)
    if not shift and (p > 0).any():  # the weighted median ratio: unbiased for symmetric noise in the clues
        pos = p > 0                  # (least squares on (a p) / y - 1 is biased low by their variance)
        coef = np.array([_wmedian(y[pos] / p[pos], w[pos])])
    a = float(coef[0])
    b = float(coef[1]) if shift else 0.0
    cov = sig ** 2 * np.linalg.inv(A + 1e-12 * np.eye(len(A)))
    return a, b, X @ coef - 1.0, cov


def _wmedian(x: np.ndarray, w: np.ndarray) -> float:
    o = np.argsort(x)
    cw = np.cumsum(w[o])
    return float(x[o][np.searchsorted(cw, 0.5 * cw[-1])]) if len(x) else float("nan")


#: align_frames: the background is sampled on at most this many pixels (a regular subsample of the image)
ALIGN_SAMPLES = 6000
#: align_frames: background pixels at least this far (px) from a labelled pixel (a blurred map mixes them)
ALIGN_MARGIN_PX = 3
#: align_frames: a frame with fewer background samples keeps its values as given
ALIGN_MIN_SAMPLES = 200


def _line_fit(x: np.ndarray, y: np.ndarray, shift: bool, iters: int = 6) -> tuple[float, float, float]:
    """(s, t, robust sd of the residuals) of ``y ~ s x + t`` (``t`` = 0 without ``shift``), Cauchy IRLS."""
    X = np.stack([x, np.ones_like(x)], 1) if shift else x[:, None]
    w = np.ones(len(x))
    coef = np.zeros(X.shape[1])
    sd = 0.0
    for _ in range(iters):
        sw = np.sqrt(w)
        coef = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
        r = y - X @ coef
        sd = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 1e-9 * float(np.median(np.abs(y))) + 1e-12)
        w = 1.0 / (1.0 + (r / (2.5 * sd)) ** 2)
    return float(coef[0]), float(coef[1]) if shift else 0.0, sd


def _background_samples(values: Callable[[int], np.ndarray], F: int, labels: Callable[[int], np.ndarray | None],
                        positive: bool) -> np.ndarray:
    """[F, N] the frames' values on a regular subsample of the pixels; NaN where a pixel is not background
    (label 0, ``ALIGN_MARGIN_PX`` from any label), has no value, or (``positive``) a value <= 0."""
    import cv2

    idx: np.ndarray | None = None
    P = np.zeros(0)
    ker = np.ones((2 * ALIGN_MARGIN_PX + 1,) * 2, np.uint8)
    for k in range(F):
        v = values(k)
        if idx is None:
            idx = _subsample(v.size, ALIGN_SAMPLES)
            P = np.full((F, len(idx)), np.nan)
        q = v.ravel()[idx].astype(np.float64)
        ok = np.isfinite(q) & ((q > 0) if positive else True)
        lab = labels(k)
        if lab is not None:
            ok &= cv2.dilate((lab > 0).astype(np.uint8), ker).ravel()[idx] == 0
        P[k, ok] = q[ok]
    return P


def align_frames(values: Callable[[int], np.ndarray], F: int, labels: Callable[[int], np.ndarray | None],
                 shift: bool, rounds: int = 3) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """A static camera's per-frame registration of the model values: ``(s [F], t [F], info)`` with frame k's
    values ``p_k ~ s_k q + t_k`` over the static background (label 0, away from the labels), ``q`` the clip's
    common values (per pixel the median over frames of the registered values; ``rounds`` times). A relative
    model's map flickers from frame to frame (per-frame affine invariance: scale and, with ``shift``, inverse
    depth's offset), which one map per clip cannot follow; the background's true depth does not change, so each
    frame's map to it is measured there. Gauge: the median frame (median s = 1, median t = 0). Frames with fewer
    than ``ALIGN_MIN_SAMPLES`` background samples, or whose fit is degenerate (a scale <= 0: a map flat or 0 on
    the background), keep their values (s = 1, t = 0)."""
    P = _background_samples(values, F, labels, not shift)
    s, t, sd = np.ones(F), np.zeros(F), np.full(F, np.nan)
    for _ in range(rounds):
        with warnings.catch_warnings():  # all-NaN columns: pixels never background
            warnings.simplefilter("ignore", RuntimeWarning)
            q = np.nanmedian((P - t[:, None]) / s[:, None], axis=0)
        for k in range(F):
            ok = np.isfinite(P[k]) & np.isfinite(q)
            if ok.sum() >= ALIGN_MIN_SAMPLES:
                sk, tk, sdk = _line_fit(q[ok], P[k, ok], shift)
                if np.isfinite(sk) and sk > 0:  # else degenerate (a map flat or 0 there): the values as given
                    s[k], t[k], sd[k] = sk, tk, sdk
        ms = float(np.median(s))  # q' = ms q + mt: p = (s / ms) q' + t - (s / ms) mt
        mt = ms * float(np.median(t / s))
        s = s / ms
        t = t - s * mt
    fitted = np.isfinite(sd)
    info: dict[str, Any] = {"frames": int(fitted.sum()), "samples": int(np.isfinite(P).sum(1).max())}
    pm = float(np.nanmedian(np.abs(P))) if np.isfinite(P).any() else 0.0
    if fitted.any() and pm > 0:  # relative to the median value: the scale's and the shift's spread, the residual
        info.update({"scale_sd": round(float(np.std(np.log(s[fitted]))), 5),
                     "shift_sd_rel": round(float(np.std(t[fitted])) / pm, 5),
                     "residual_rel": round(float(np.median(sd[fitted])) / pm, 5)})
    return s, t, info


def fit_clip(values: Callable[[int], np.ndarray], clues: list[Clue], F: int, kind: str, cfg: MetricFitConfig,
             t_s: np.ndarray, scene: Scene | None = None) -> ClipFit:
    """Fit the clip's map of model values (``values(k)`` [H, W] of scan frame k of F) to ``clues``.

    ``kind``: 'metric', 'relative' or 'inverse-relative'; ``t_s`` [F] the frames' times (s, for the per-frame
    smoothing); ``scene``: the label maps and K for the scene clues (``table-walls``, ``object-size``; metric
    fits only). Raises :class:`InputError` when relative depth has no clue to fit to.
    """
    model = resolve_model(kind, cfg, bool(clues))
    inverse = kind == "inverse-relative"
    fit = ClipFit(model, inverse, correction=np.zeros(F), residual=np.full(F, np.nan))
    fit.info = {"kind": kind, "model": model, "clues": _clue_summary(clues)}
    if model == "none":
        fit.info["why"] = "metric depth kept as given (no clues to fit to)" if not clues else "depth.fit.model=none"
        return fit
    if not clues:
        raise InputError(f"--depth-kind {kind}: no metric clue to fit the depth's scale to (no sensor depth, SfM "
                         "points or lifted hands); give a masks folder with hand landmarks (hoicap masks), record "
                         "with depth, move the camera (SfM), or import metric depth (--depth-kind metric)")
    values, frame_scale, frame_shift = _aligned(values, F, scene, cfg, fit)
    pv = _sample_clues(values, clues, cfg, inverse)
    scan_units = [j for j, c in enumerate(clues) if not c.metric]
    fit_on = scan_units if scan_units else list(range(len(clues)))
    missing: dict[str, str] = {}
    sc = None
    if scene is not None and not scan_units:
        sc = scene_clues(values, F, scene, cfg, model, inverse)
        missing.update(sc.why)
    elif scene is not None and (cfg.object_sizes or model == "scale-shift"):
        missing["scene"] = "the SfM points fit the map (scan units): table-walls and object-size are not used"
    ratio = sc.shift_ratio() if sc is not None and model == "scale-shift" else None
    p, y, w, kk, js = _stack(clues, pv, fit_on, inverse)
    if len(p) < (2 if model == "scale-shift" else 1):
        raise InputError(f"depth fit: {len(p)} usable clue samples: the model gives no value where the clues are")
    a, b, r, fit.cov = _robust_fit(p, y, w, model == "scale-shift", cfg.shift_prior_sd, ratio)
    fit.a, fit.b = a, b
    sizes: dict[str, dict[str, Any]] = {}
    if sc is not None and sc.standing and model == "scale-shift" and ratio is None:
        # a height measured through the map depends on its shift, which hands over a narrow depth band leave
        # loose: with an error of a few % in the height, the shift goes wrong (bench: objects 13-32 mm off)
        missing["object-size"] = ("not used: inverse depth's shift is not fixed (no table-walls clue), and a "
                                  "height measured through the map depends on it")
        sc.standing.clear()
    if sc is not None and sc.standing:  # object heights: a fixed point (the measured height follows the map)
        base = len(clues)
        for _ in range(OBJECT_ITERATIONS):
            oc, sizes = object_clues(sc, fit, values, scene.K, cfg, cfg.samples_per_frame)  # type: ignore[union-attr]
            if not oc:
                break
            clues_all, pv_all = clues[:base] + oc, pv[:base] + _sample_clues(values, oc, cfg, inverse)
            p, y, w, kk, js = _stack(clues_all, pv_all, list(range(len(clues_all))), inverse)
            src = np.array([clues_all[j].source == "object-size" for j in js], int)
            a, b, r, fit.cov = _robust_fit(p, y, w, model == "scale-shift", cfg.shift_prior_sd, ratio, src)
            fit.a, fit.b = a, b
            clues, pv = clues_all, pv_all
        _, sizes = object_clues(sc, fit, values, scene.K, cfg, 10)  # type: ignore[union-attr]
        fit.info["clues"] = _clue_summary(clues)
    smooth = cfg.smooth_s if cfg.smooth_s > 0 else cfg.sfm_smooth_s if scan_units else 0.0
    if smooth > 0:  # per-frame corrections of the clip's map, smoothed over time
        fit.correction = _smoothed_corrections(r, w, kk, inverse, t_s, smooth, cfg.frame_prior)
    _residuals(fit, clues, p, y, w, kk, js)
    if sizes:
        fit.info["clues"]["object-size"].update({"weight": cfg.object_size_weight, "objects": sizes})
    if ratio is not None and sc is not None:
        fit.info["clues"]["table-walls"] = _walls_info(sc, ratio, a, b)
    if missing:
        fit.info["missing_clues"] = missing
    _units(fit, clues, pv, scan_units)
    fit.info.update({"map": f"{'1/z' if inverse else 'z'} = a p{' + b' if model == 'scale-shift' else ''}",
                     "a": a, "b": b, "residual_median_rel": round(fit.clip_residual, 5),
                     "metric_factor": fit.metric_factor, "smooth_s": smooth,
                     "correction_std": round(float(np.std(fit.correction)), 5),
                     "frames_with_clues": int(np.isfinite(fit.residual).sum())})
    if kind == "metric" and not 0.67 < a * fit.metric_factor < 1.5:
        log.warning("the 'metric' depth is %.3g x the clues' depth (the fit rescales it): relative depth given as "
                    "metric? (--depth import: --depth-kind relative or inverse-relative)", a * fit.metric_factor)
    fit.frame_scale, fit.frame_shift = frame_scale, frame_shift  # fitted on the aligned values: apply aligns
    return fit


def _aligned(values: Callable[[int], np.ndarray], F: int, scene: Scene | None, cfg: MetricFitConfig, fit: ClipFit
             ) -> tuple[Callable[[int], np.ndarray], np.ndarray, np.ndarray]:
    """The values the clip's map is fitted to: on a static camera (``scene.static``, ``cfg.align_frames``) each
    frame's registered to the clip's background (:func:`align_frames`; ``fit.info['align_frames']``), else as
    given; and the registration's (s [F], t [F]) (empty: none)."""
    if scene is None or not scene.static or not cfg.align_frames or F < 2:
        if scene is not None and cfg.align_frames:
            why = "one frame" if F < 2 else "the camera moves" if scene.static is False else "camera motion unknown"
            fit.info["align_frames"] = {"frames": 0, "why": why}
        return values, np.zeros(0), np.zeros(0)
    s, t, info = align_frames(values, F, scene.labels, fit.model == "scale-shift")
    fit.info["align_frames"] = {**info, "scale": [round(float(x), 6) for x in s],
                                "shift": [round(float(x), 8) for x in t]}

    def aligned(k: int) -> np.ndarray:
        return ((values(k).astype(np.float64) - t[k]) / s[k]).astype(np.float32)

    return aligned, s, t


def _walls_info(sc: SceneClues, ratio: tuple[float, float], a: float, b: float) -> dict[str, Any]:
    """``clues.table-walls`` of the manifest: the walls' shift ratio and how the fit kept it."""
    return {"metric": True, "frames": len(sc.tables), "estimates": len(sc.walls), "objects": sc.wall_objects,
            "shift_ratio": round(ratio[0], 6), "sd": round(ratio[1], 6),
            "fitted_ratio": round(b / a, 6) if a else None,
            "residual_sd": round(abs(b / a - ratio[0]) / ratio[1], 3) if a else None}


def _smoothed_corrections(r: np.ndarray, w: np.ndarray, kk: np.ndarray, inverse: bool, t_s: np.ndarray,
                          smooth_s: float, frame_prior: float) -> np.ndarray:
    """Per-frame log corrections [F] of the clip's map: each frame's weighted median log ratio clue / fit
    (``r`` the samples' residuals, ``kk`` their frames), smoothed with a Gaussian of ``smooth_s`` seconds and
    pulled to 0 by ``frame_prior`` (frames of evidence)."""
    F = len(t_s)
    # the log depth ratio clue / fit: (a p + b) / y = 1 + r is z / zhat for inverse depth, zhat / z otherwise
    lr = np.log1p(np.clip(r, -0.9, 10)) * (1.0 if inverse else -1.0)
    m, Wk = np.zeros(F), np.zeros(F)
    for k in np.unique(kk):
        s = kk == k
        m[k], Wk[k] = _wmedian(lr[s], w[s]), float(w[s].sum())
    G = np.exp(-0.5 * ((t_s[:, None] - t_s[None]) / smooth_s) ** 2)
    return (G @ (Wk * m)) / (G @ Wk + frame_prior)


def _residuals(fit: ClipFit, clues: list[Clue], p: np.ndarray, y: np.ndarray, w: np.ndarray, kk: np.ndarray,
               js: np.ndarray) -> None:
    """The relative depth error of every clue sample after the corrections: per frame (``fit.residual``), over
    the clip (``fit.clip_residual``) and per clue source (``fit.info['clues'][src]``)."""
    a, b, inverse = fit.a, fit.b, fit.inverse
    zhat = (1.0 / np.maximum(a * p + b, 1e-12) if inverse else a * p + b) * np.exp(fit.correction[kk])
    zc = 1.0 / y if inverse else y
    rel = np.abs(zhat / zc - 1.0)
    for k in np.unique(kk):
        s = kk == k
        fit.residual[k] = _wmedian(rel[s], w[s])
    fit.clip_residual = _wmedian(rel, w)
    srcs = np.array([clues[j].source for j in js])
    for src in fit.info["clues"]:
        s = srcs == src
        if s.any():
            fit.info["clues"][src]["residual_median_rel"] = round(_wmedian(rel[s], w[s]), 5)


def _units(fit: ClipFit, clues: list[Clue], pv: list[np.ndarray], scan_units: list[int]) -> None:
    """What the fitted depth's unit is; when the fit is in scan units (SfM) and metric clues are there too, the
    metres per scan unit they measure (``fit.metric_factor``, not applied)."""
    a, b, inverse = fit.a, fit.b, fit.inverse
    if scan_units and len(scan_units) < len(clues):  # metric clues measure metres per scan unit
        mi = [j for j in range(len(clues)) if clues[j].metric]
        pm, ym, wm, km, _ = _stack(clues, pv, mi, inverse)
        zm = (1.0 / np.maximum(a * pm + b, 1e-12) if inverse else a * pm + b) * np.exp(fit.correction[km])
        ratio_m = (1.0 / ym if inverse else ym) / zm
        fit.metric_factor = _wmedian(ratio_m, wm)
        fit.info["units"] = (f"the scan's (SfM, arbitrary scale): the depth follows the poses; the metric clues "
                             f"measure {fit.metric_factor:.4g} m per scan unit (not applied)")
    elif scan_units:
        fit.info["units"] = "the scan's (SfM, arbitrary scale): no metric clue to measure metres"
    else:
        fit.info["units"] = "metric (m)"


#: object-size: refits of the fixed point (fit -> measured heights -> clues -> fit)
OBJECT_ITERATIONS = 4


def _clue_summary(clues: list[Clue]) -> dict[str, dict[str, Any]]:
    """Per source: frames with a clue, samples, whether metric."""
    by_src: dict[str, dict[str, Any]] = {}
    for c in clues:
        s = by_src.setdefault(c.source, {"frames": set(), "samples": 0, "metric": c.metric})
        s["frames"].add(c.k)
        s["samples"] += len(c.z)
    return {k: {**v, "frames": len(v["frames"])} for k, v in by_src.items()}


def _sample_clues(values: Callable[[int], np.ndarray], clues: list[Clue], cfg: MetricFitConfig, inverse: bool
                  ) -> list[np.ndarray]:
    """The model's values at every clue's pixels (float64, one array per clue; one read of each frame); NaN
    (not used) within ``cfg.edge_px`` of a jump above ``cfg.edge_tol`` in the model's depth (``1 / p`` for
    inverse values): a blurred map mixes a hand's values with the table's behind it there, which biased the
    scale (bench: hands' and objects' scale -0.6 .. -2 % with a 1 px blur, docs/reconstruct.md)."""
    by_k: dict[int, list[int]] = {}
    for j, c in enumerate(clues):
        by_k.setdefault(c.k, []).append(j)
    pv: list[np.ndarray] = [np.zeros(0)] * len(clues)
    for k, js in by_k.items():
        vals = values(k)
        if cfg.edge_tol > 0 and cfg.edge_px > 0:
            with np.errstate(divide="ignore", invalid="ignore"):
                z = 1.0 / vals.astype(np.float64) if inverse else vals
            vals = np.where(depth_edges(z, cfg.edge_tol, cfg.edge_px), np.nan, vals)
        for j in js:
            pv[j] = vals[clues[j].v, clues[j].u].astype(np.float64)
    return pv


def _stack(clues: list[Clue], pv: list[np.ndarray], idx: list[int], inverse: bool
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(model values p, targets y, per-sample weights, frames, clue indices) of the clues ``idx`` where p is
    finite (and positive for depth)."""
    ps, ys, ws, ks, js = [], [], [], [], []
    for j in idx:
        c, p = clues[j], pv[j]
        ok = np.isfinite(p) & np.isfinite(c.z) & (c.z > 0)
        if not inverse:
            ok &= p > 0
        if not ok.any():
            continue
        pj, zj = p[ok], c.z[ok]
        ps.append(pj)
        ys.append(1.0 / zj if inverse else zj)
        ws.append(np.full(len(pj), c.weight / len(pj)))
        ks.append(np.full(len(pj), c.k))
        js.append(np.full(len(pj), j))
    if not ps:
        return np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, int), np.zeros(0, int)
    return (np.concatenate(ps), np.concatenate(ys), np.concatenate(ws), np.concatenate(ks), np.concatenate(js))



# -- clues from the scene's geometry: the table plane, standing objects' walls, known object heights ----------
@dataclass(frozen=True)
class Scene:
    """What the scene clues need: scan frame ``k``'s label map (``labels(k)``: uint8 [H, W] or None), the labels'
    names ``{label: name}`` and the pinhole K [3, 3] (pixels)."""

    labels: Callable[[int], np.ndarray | None]
    names: dict[int, str]
    K: np.ndarray
    #: the camera does not move (every posed frame has the same pose): the background is pixel-aligned across
    #: frames, and :func:`align_frames` registers the frames' values on it; None: not known (not registered)
    static: bool | None = None


def static_camera(cam_from_world: np.ndarray | None) -> bool:
    """Whether the posed frames [F, 4, 4] all have one pose (frames without a pose: NaN, skipped)."""
    if cam_from_world is None:
        return False
    poses = np.asarray(cam_from_world, np.float64)
    posed = poses[np.isfinite(poses).all(axis=(1, 2))]
    return len(posed) > 0 and bool(np.allclose(posed, posed[0], atol=1e-6))


#: the scene clues look at this many scan frames (evenly spaced)
SCENE_FRAMES = 25
#: a table pixel fits the frame's plane within this share of the median inverse value (RANSAC inlier)
TABLE_TOL = 0.01
#: the scene clues' table: a plane seen from above, its inverse depth growing down the image, rolled at most this
TABLE_MAX_ROLL_DEG = 30.0


def _affine(X: np.ndarray, q: np.ndarray, iters: int = 5) -> np.ndarray:
    """(A, B, C) minimising the Cauchy-weighted residuals of ``X @ coef - q`` (X [N, 3] = x, y, 1)."""
    w = np.ones(len(q))
    coef = np.zeros(3)
    for _ in range(iters):
        coef = np.linalg.lstsq(X * w[:, None], q * w, rcond=None)[0]
        r = X @ coef - q
        s = max(1.4826 * float(np.median(np.abs(r))), 1e-12)
        w = np.sqrt(1.0 / (1.0 + (r / (2.5 * s)) ** 2))
    return coef


def table_affine(q: np.ndarray, lab: np.ndarray, xy: tuple[np.ndarray, np.ndarray], rng: np.random.Generator,
                 iterations: int = 200) -> np.ndarray | None:
    """(A, B, C) of the table's inverse values ``q ~ A x + B y + C`` [H, W] (x, y normalised image coordinates
    ``xy``) over the background (label 0), or None. A plane's inverse depth is affine in (x, y) whatever the
    map's scale and shift; RANSAC keeps the dominant plane whose inverse depth grows down the image (a table
    seen from above; a wall facing the camera falls away upwards), and at least 30 % of the background."""
    x, y = xy
    ok = (lab == 0) & np.isfinite(q)
    idx = np.flatnonzero(ok.ravel())
    if len(idx) < 300:
        return None
    idx = idx[_subsample(len(idx), 4000)]
    X = np.stack([x.ravel()[idx], y.ravel()[idx], np.ones(len(idx))], 1)
    qq = q.ravel()[idx].astype(np.float64)
    tol = TABLE_TOL * float(np.median(np.abs(qq)))
    tan = np.tan(np.radians(TABLE_MAX_ROLL_DEG))
    best: np.ndarray | None = None
    for _ in range(iterations):
        i = rng.choice(len(qq), 3, replace=False)
        try:
            co = np.linalg.solve(X[i], qq[i])
        except np.linalg.LinAlgError:
            continue
        if co[1] <= 0 or abs(co[0]) > tan * co[1]:
            continue
        inl = np.abs(X @ co - qq) < tol
        if best is None or inl.sum() > best.sum():
            best = inl
    if best is None or best.mean() < 0.3:
        return None
    return _affine(X[best], qq[best])


def _standing(lab: np.ndarray, o: int, min_px: int = 60) -> np.ndarray | None:
    """Object ``o``'s mask when it stands clear: >= ``min_px`` pixels, no hand within 3 px, off the image border."""
    import cv2

    m = lab == o
    if m.sum() < min_px or m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any():
        return None
    hand = cv2.dilate(np.isin(lab, list(HAND_LABELS)).astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    return None if (m & hand).any() else m


def _erode(m: np.ndarray, px: int) -> np.ndarray:
    import cv2

    return cv2.erode(m.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)


def wall_shift(q: np.ndarray, m: np.ndarray, xy: tuple[np.ndarray, np.ndarray], T: np.ndarray) -> float | None:
    """The shift ``c`` (true inverse depth = alpha (q + c)) that makes a standing object's front wall
    perpendicular to the table: the wall's affine inverse values ``(Aw, Bw, Cw)`` (the mask's middle 40 % of
    columns, its lower half, 2 px in from its outline) and the table's ``T = (At, Bt, Ct)`` are the planes'
    normals over their distances once ``c`` is added to the third: ``Aw At + Bw Bt + (Cw + c)(Ct + c) = 0``, the
    root that puts both planes in front of the camera. None: no such root, or too few wall pixels."""
    x, y = xy
    rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
    if len(rows) < 10 or len(cols) < 6:
        return None
    c0, c1 = np.percentile(cols, [30, 70])
    H, W = m.shape
    vv, uu = np.mgrid[0:H, 0:W]
    strip = _erode(m, 2) & (uu >= c0) & (uu <= c1) & (vv >= 0.5 * (rows[0] + rows[-1])) & np.isfinite(q)
    if strip.sum() < 20:
        return None
    Wc = _affine(np.stack([x[strip], y[strip], np.ones(int(strip.sum()))], 1), q[strip].astype(np.float64))
    roots = np.roots([1.0, Wc[2] + T[2], Wc[2] * T[2] + Wc[0] * T[0] + Wc[1] * T[1]])
    ok = [float(r.real) for r in roots if abs(r.imag) < 1e-12 and T[2] + r.real > 0 and Wc[2] + r.real > 0]
    return ok[0] if len(ok) == 1 else None


def _top_height(z: np.ndarray, m: np.ndarray, K: np.ndarray, n: np.ndarray, d: float) -> float:
    """Height (m) of the object's highest point above the table plane ``n . X + d = 0``: the 99.5th percentile of
    ``n . X + d`` over the mask's pixels 1 px inside its outline (a blurred map mixes the background into the
    outline), each at its depth ``z`` [H, W] (m) on the ray through its centre. At 320x240: within 0.1 % of the
    height of a mug, bottle, box or cylinder on noise-free depth; 0.5-4 % off through a map with 1 % noise and a
    1 px blur (a mug's thin rim: 4 % low); a flat bowl: 6-13 % high."""
    v, u = np.nonzero(_erode(m, 1) & np.isfinite(z))
    if len(v) < 10:
        return float("nan")
    r = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], 1)
    return float(np.percentile((r * z[v, u].astype(np.float64)[:, None]) @ n, 99.5) + d)


@dataclass
class SceneClues:
    """Per scene frame: the table's affine inverse values; the walls' shift estimates; the standing objects."""

    inverse: bool
    xy: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))
    tables: dict[int, np.ndarray] = field(default_factory=dict)
    #: per (frame, label): the mask of an object standing clear
    standing: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    walls: list[float] = field(default_factory=list)
    wall_objects: int = 0
    sizes: dict[int, tuple[str, float]] = field(default_factory=dict)
    why: dict[str, str] = field(default_factory=dict)

    def shift_ratio(self, min_estimates: int = 3) -> tuple[float, float] | None:
        """(c, its standard error) from the walls (median, 1.4826 MAD / sqrt(n)); None with fewer estimates."""
        if len(self.walls) < min_estimates:
            return None
        c = np.asarray(self.walls)
        med = float(np.median(c))
        return med, max(1.4826 * float(np.median(np.abs(c - med))), 1e-6 * abs(med) + 1e-12) / np.sqrt(len(c))


def _inverse_values(p: np.ndarray, inverse: bool) -> np.ndarray:
    """Values whose affine map is the true inverse depth: ``p`` itself for inverse depth, else 1 / p."""
    p = p.astype(np.float64)
    if inverse:
        return np.where(np.isfinite(p), p, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.isfinite(p) & (p > 0), 1.0 / p, np.nan)


def scene_clues(values: Callable[[int], np.ndarray], F: int, scene: Scene, cfg: MetricFitConfig, model: str,
                inverse: bool) -> SceneClues:
    """The table (per scene frame), the walls' shift estimates (``table-walls``, scale-shift fits only) and the
    standing objects whose height ``--object-size`` gives (``object-size``); why each is missing where it is."""
    sizes = parse_object_sizes(cfg.object_sizes) if "object-size" in cfg.clues else {}
    by_name = {v: k for k, v in scene.names.items() if k >= FIRST_OBJECT_LABEL}
    unknown = sorted(set(sizes) - set(by_name))
    if unknown:
        raise InputError(f"--object-size {unknown[0]}: the scan has no object of that name (its objects: "
                         f"{', '.join(sorted(by_name)) or 'none'}); name it with --object {unknown[0]}:x0,y0,x1,y1@F")
    out = SceneClues(inverse, sizes={by_name[n]: (n, s) for n, s in sizes.items()})
    walls = model == "scale-shift" and "table-walls" in cfg.clues
    if not walls and not sizes:
        return out
    rng = np.random.default_rng(0)
    seen_wall: set[int] = set()
    K = np.asarray(scene.K, np.float64)
    for k in _subsample(F, SCENE_FRAMES):
        lab = scene.labels(int(k))
        if lab is None:
            continue
        if not out.xy[0].size:
            H, W = lab.shape
            vv, uu = np.mgrid[0:H, 0:W]
            out.xy = ((uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1])
        q = _inverse_values(values(int(k)), inverse)
        T = table_affine(q, lab, out.xy, rng)
        if T is None:
            continue
        out.tables[int(k)] = T
        for o in np.unique(lab[lab >= FIRST_OBJECT_LABEL]):
            m = _standing(lab, int(o))
            if m is None:
                continue
            if int(o) in out.sizes:
                out.standing[(int(k), int(o))] = m
            if walls and (c := wall_shift(q, m, out.xy, T)) is not None:
                out.walls.append(c)
                seen_wall.add(int(o))
    out.wall_objects = len(seen_wall)
    no_table = "no table plane in the background (no dominant plane whose inverse depth grows down the image)"
    if walls and out.shift_ratio() is None:
        out.why["table-walls"] = no_table if not out.tables else (
            f"{len(out.walls)} wall estimates (standing objects clear of the hands, with a table), fewer than 3")
    for o, (name, _) in out.sizes.items():
        if not any(lo == o for _, lo in out.standing):
            out.why[f"object-size {name}"] = no_table if not out.tables else (
                f"{name} never stands clear of the hands and the image border on a frame with the table")
    return out


def object_clues(scene: SceneClues, fit: ClipFit, values: Callable[[int], np.ndarray], K: np.ndarray,
                 cfg: MetricFitConfig, m: int) -> tuple[list[Clue], dict[str, dict[str, Any]]]:
    """``object-size``: per frame where an object of known height stands clear, its interior pixels at the
    fitted depth times given / measured height (the table plane and the object's top from the current map
    ``fit``); each object's clues weigh ``object_size_weight`` in total. Also, per object, the heights measured."""
    K = np.asarray(K, np.float64)
    per: dict[int, list[tuple[int, float]]] = {}
    clues: list[Clue] = []
    for (k, o), mask in scene.standing.items():
        T = scene.tables[k]
        if fit.inverse:
            alpha, c = fit.a, fit.b / fit.a if fit.a else 0.0
        else:
            alpha, c = 1.0 / fit.a, 0.0
        v3 = np.array([T[0], T[1], T[2] + c])
        if alpha <= 0 or v3[2] <= 0:
            continue
        n, d = -v3 / np.linalg.norm(v3), 1.0 / (alpha * float(np.linalg.norm(v3)))
        p = values(k)
        z = fit.apply(k, p)
        h = _top_height(z, mask, K, n, d)
        if not np.isfinite(h) or h <= 0:
            continue
        per.setdefault(o, []).append((k, h))
    info: dict[str, dict[str, Any]] = {}
    for o, hs in per.items():
        name, size = scene.sizes[o]
        for k, h in hs:
            vv, uu = np.nonzero(_erode(scene.standing[(k, o)], 1))
            s = _subsample(len(vv), m)
            z = fit.apply(k, values(k))[vv[s], uu[s]].astype(np.float64)
            ok = np.isfinite(z)
            if ok.sum() >= 10:
                clues.append(Clue("object-size", True, k, vv[s][ok], uu[s][ok], z[ok] * size / h,
                                  cfg.object_size_weight / len(hs)))
        med = float(np.median([h for _, h in hs]))
        info[name] = {"given_m": size, "measured_m": round(med, 5), "frames": len(hs),
                      "residual_rel": round(abs(med / size - 1), 5)}
    return clues, info
