"""Typed, frozen configurations of the reconstruct stage; unknown keys are rejected, not ignored.

Every stage records its resolved configuration (defaults included) in the scan manifest with
:func:`as_dict`, and :func:`from_dict` reads one back (a misspelt key is an :class:`InputError`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from hoicap.config import as_dict, from_dict, replace  # noqa: F401 - the stage's config API
from hoicap.conventions import CONFIDENCE_THRESHOLD, MAX_POINTS_PER_FRAME
from hoicap.errors import InputError

POSE_SOURCES = ("auto", "sfm", "rgbd-odometry", "rig", "session")
DEPTH_SOURCES = ("auto", "sensor", "rig-mvs", "video-mvs", "hand-lift", "learned", "import", "sfm-points", "none")
#: what imported / learned depth holds: metric depth (m), depth up to one scale, affine-invariant inverse depth
DEPTH_KINDS = ("metric", "relative", "inverse-relative")
#: where the per-clip metric fit takes its clues from (docs/reconstruct.md, "Learned and imported depth")
FIT_CLUES = ("sensor", "sfm", "hand-lift", "table-walls", "object-size")
FIT_MODELS = ("auto", "scale", "scale-shift", "none")
SFM_MATCHING = ("auto", "sequential", "exhaustive", "retrieval")
#: image-based depth (rig-mvs, video-mvs) runs with the long side at most this (pixels) by default
DEPTH_MAX_SIZE = 640



def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise InputError(f"{name} must be one of {', '.join(choices)}; got {value!r}")


@dataclass(frozen=True)
class FramesConfig:
    """Which frames the scan holds, and which of them SfM uses."""

    #: resample the reference camera to this rate by timestamps (Hz); None = keep every frame
    fps: float | None = None
    #: at most this many frames (after resampling); None = all
    max_frames: int | None = None
    #: SfM keyframes: at most this many (chosen by sharpness and motion); every frame is posed afterwards
    max_keyframes: int = 80
    #: long side of the images SfM matches on (pixels); depth and points keep full resolution
    match_size: int = 1024
    #: a frame whose variance of Laplacian is below this fraction of the clip's median is "blurry"
    blur_fraction: float = 0.35

    def __post_init__(self) -> None:
        if self.fps is not None and self.fps <= 0:
            raise InputError(f"--fps must be > 0, got {self.fps}")
        if self.max_frames is not None and self.max_frames < 1:
            raise InputError(f"max_frames must be >= 1, got {self.max_frames}")
        if self.max_keyframes < 2:
            raise InputError(f"max_keyframes must be >= 2, got {self.max_keyframes}")
        if self.match_size < 64:
            raise InputError(f"match_size must be >= 64 pixels, got {self.match_size}")


@dataclass(frozen=True)
class SfmConfig:
    """pycolmap SIFT SfM."""

    #: 'auto' (exhaustive up to ``exhaustive_max`` images; above, sequential for a video, retrieval for a photo
    #: collection), 'sequential' (video neighbours), 'exhaustive' (every pair), 'retrieval' (unordered photos: each
    #: with its ``retrieval_pairs`` most similar; pycolmap's vocabulary tree when ``vocab_tree`` is set, else a bag
    #: of words learnt on the photos' own SIFT)
    matching: str = "auto"
    exhaustive_max: int = 60
    #: retrieval matching: the most similar images matched per image
    retrieval_pairs: int = 20
    #: sequential matching: neighbours matched per image (quadratic overlap adds 2^k neighbours too)
    overlap: int = 10
    #: a vocabulary-tree file for loop detection in sequential matching and for retrieval ('' = none: none ships
    #: offline)
    vocab_tree: str = ""
    #: loop detection without a vocabulary file (sequential matching): per keyframe, match this many of the
    #: most similar keyframes farther apart in time (bag of words learnt on the clip's own SIFT); 0 = off
    loop_pairs: int = 3
    #: SIFT features per image
    max_features: int = 8192
    #: 'known' (the session's K, refined by BA), 'shared' (one unknown camera), 'fixed' (K held constant)
    intrinsics: str = "known"
    #: intrinsics 'known': a focal length refined by more than this fraction of the given one is suspect (a nearly
    #: planar scene lets bundle adjustment trade focal length for depth); mapping runs again with K fixed and the
    #: model with the lower reprojection error (and no fewer registered keyframes) is kept
    max_focal_change: float = 0.1
    #: exclude hand/object pixels from feature extraction (the label maps, or a cheap skin/motion mask)
    mask_dynamic: bool = True
    #: refuse when fewer than this fraction of the keyframes registered
    min_registered_fraction: float = 0.5
    #: refuse when the median baseline / median scene depth is below this (no parallax: a static camera)
    min_parallax: float = 0.02
    seed: int = 0
    #: CPU threads of feature extraction, matching and mapping; 0 = all cores. pycolmap's multi-threaded mapping
    #: is not repeatable run to run even with the seed; 1 thread is (same input, same poses), and slower
    threads: int = 0

    def __post_init__(self) -> None:
        _check_choice("--matching", self.matching, SFM_MATCHING)
        if self.retrieval_pairs < 1:
            raise InputError(f"sfm.retrieval_pairs must be >= 1, got {self.retrieval_pairs}")
        if self.threads < 0:
            raise InputError(f"sfm.threads must be >= 0 (0 = all cores), got {self.threads}")
        _check_choice("sfm.intrinsics", self.intrinsics, ("known", "shared", "fixed"))
        if self.max_focal_change <= 0:
            raise InputError(f"sfm.max_focal_change must be > 0, got {self.max_focal_change}")
        if not 0 < self.min_registered_fraction <= 1:
            raise InputError(f"sfm.min_registered_fraction must be in (0, 1], got {self.min_registered_fraction}")


@dataclass(frozen=True)
class OdometryConfig:
    """Open3D RGB-D odometry: frame-to-model tracking against a TSDF (default), or frame-to-frame and
    frame-to-keyframe edges with loop closures and a pose graph."""

    #: 'model': each frame is tracked (multi-scale point-to-plane ICP) against a depth map raycast from a TSDF
    #: of the frames tracked so far; 'keyframes': hybrid (depth + intensity) frame to frame + frame to keyframe +
    #: loops + pose graph; 'auto': 'model' unless the median frame is nearly one plane (min_normal_spread)
    tracker: str = "auto"
    #: tracker 'model': TSDF voxel size (m; the truncation is 8 voxels)
    voxel_size: float = 0.01
    #: tracker 'model': a frame whose ICP inliers cover less than this fraction of its valid depth pixels failed
    #: (it keeps the constant-velocity guess and is not fused into the model)
    min_track_fitness: float = 0.3
    #: a frame whose surface normals spread less than this (smallest eigenvalue of their mean n n^T; ~0.24 in a
    #: 7-Scenes room, ~0.03 on the synthetic table tops) is "nearly one plane", where point-to-plane ICP slides:
    #: tracker 'model' tracks it with depth + intensity (Open3D's hybrid term), 'auto' picks 'keyframes' when
    #: the median frame is
    min_normal_spread: float = 0.1
    #: a new keyframe when the motion since the last one exceeds these (m, degrees)
    keyframe_translation: float = 0.10
    keyframe_rotation_deg: float = 10.0
    #: loop closures: keyframes at least this many keyframes back, within this distance (m) and angle (deg)
    loop_min_gap: int = 3
    loop_radius: float = 0.5
    loop_angle_deg: float = 30.0
    #: at most this many loop closures tried per new keyframe (the nearest candidates)
    loop_max: int = 3
    #: a loop closure may move the odometry's estimate by at most this (m; and 3 degrees): larger is a false match
    loop_max_correction: float = 0.05
    #: a frame-to-keyframe edge may move the chained estimate by at most this (m; and 3 degrees): larger is a
    #: wrong basin (at full resolution the coarsest pyramid level is small and keyframe baselines are long)
    keyframe_max_correction: float = 0.05
    #: depth beyond this is ignored (m); correspondences whose depth differs more than depth_diff_max (m) too
    max_depth: float = 4.0
    depth_diff_max: float = 0.07
    #: a loop edge needs this fraction of pixels in correspondence
    min_fitness: float = 0.3
    #: an odometry result more than this (m; or 30 degrees) away from its initial guess counts as diverged
    max_jump: float = 0.25
    #: image scale for odometry (0.5 = half resolution)
    scale: float = 0.5
    #: ignore hand/object pixels of the label maps (when there are label maps)
    mask_dynamic: bool = True

    def __post_init__(self) -> None:
        if self.keyframe_translation <= 0 or self.keyframe_rotation_deg <= 0:
            raise InputError("odometry keyframe thresholds must be > 0")
        _check_choice("odometry.tracker", self.tracker, ("auto", "model", "keyframes"))
        if not 0.001 <= self.voxel_size <= 0.1:
            raise InputError(f"odometry.voxel_size must be in [0.001, 0.1] m, got {self.voxel_size}")
        if not 0 < self.scale <= 1:
            raise InputError(f"odometry.scale must be in (0, 1], got {self.scale}")


@dataclass(frozen=True)
class PoseConfig:
    """Where camera poses come from."""

    source: str = "auto"
    sfm: SfmConfig = field(default_factory=SfmConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)

    def __post_init__(self) -> None:
        _check_choice("--poses", self.source, POSE_SOURCES)


@dataclass(frozen=True)
class SweepConfig:
    """Multi-view stereo (rig-mvs and video-mvs): rectified SGBM (the default) or the plane sweep."""

    #: depth range (m) and number of planes (uniform in inverse depth)
    min_depth: float = 0.3
    max_depth: float = 2.0
    planes: int = 96
    #: matching cost window (pixels, odd)
    window: int = 7
    #: video-mvs: temporal neighbours on each side
    neighbours: int = 2
    #: confidence = exp(-cost / cost_scale) * peak ratio; cost is 1 - NCC in [0, 2]
    cost_scale: float = 0.25
    #: rig-mvs: geometric check against the nearest camera's own sweep (relative depth tolerance; 0 = off)
    consistency: float = 0.01
    #: rig-mvs' check with region 'masks': the nearest camera's region is where the reference's (already dilated)
    #: region lands in it, dilated by this many pixels (8 before; 3 measured as good and ~25 % faster)
    consistency_dilate: int = 3
    #: 'cpu', 'cuda' or 'auto' (cuda when present)
    device: str = "auto"
    #: refinement after the sweep: 'patchmatch' (slanted windows; needed across wide baselines) or 'none'
    refine: str = "patchmatch"
    #: PatchMatch: rounds (method 'fast': its fine rounds perturb at the scale of the last of these), window
    #: half-size (pixels; sampled every 2nd pixel), the cost at which confidence is 0.5
    pm_iterations: int = 4
    pm_half: int = 4
    pm_cost_half: float = 0.08
    #: PatchMatch uniqueness: compare with the plane moved by this many pixels of parallax
    pm_ambiguity_px: float = 1.5
    #: PatchMatch: propagation from the neighbours this many pixels away (4 directions each)
    pm_distances: tuple[int, ...] = (1, 3, 7)
    #: PatchMatch: bilateral window weights exp(-|colour difference|_1 / sigma) (colours in [0, 1]; 0 = off)
    pm_color_sigma: float = 0.15
    #: method 'fast' (PatchMatch coarse to fine): rounds at 1/2 resolution (window half-size pm_half // 2), then
    #: full-resolution rounds from those planes with propagation at these distances (pixels, 4 directions each)
    pm_coarse_rounds: int = 6
    pm_fine_rounds: int = 2
    pm_fine_distances: tuple[int, ...] = (1, 2)
    #: rig-mvs: source views are the cameras whose optical axis is within this angle of the reference's (the
    #: nearest one when none is)
    max_view_angle_deg: float = 70.0
    #: where the full-resolution sweep level and PatchMatch run: 'masks' (the hand/object pixels of the label
    #: maps dilated by ``mask_dilate`` pixels, every pixel of a frame without a label map) or 'all' (every pixel;
    #: the dense path, as before masks were used)
    region: str = "masks"
    mask_dilate: int = 8
    #: region 'masks', the pixels outside it: 'coarse' (the sweep's 1/2-resolution depth and confidence; the
    #: report and the exports show the scene around the hands) or 'none' (no depth: conditions use only
    #: labelled points)
    background: str = "coarse"
    #: 'sgbm' (rectified two-view semi-global matching per source view, fused; OpenCV, ~30x faster on a CPU),
    #: 'sweep' (the plane sweep at 1/4, 1/2 and full resolution + ``refine``; torch, CUDA when present), 'fast'
    #: (the sweep at 1/4 and 1/2 resolution, PatchMatch at 1/2 then full resolution: ~3x faster than 'sweep', the
    #: same Chamfer to GT, measured) or 'auto': sgbm for video-mvs (the Chamfer to GT holds, measured), fast for
    #: rig-mvs (SGBM finds far fewer hand and mug points across the rig's 35-60 degree baselines;
    #: docs/reconstruct.md)
    method: str = "auto"
    #: sgbm: matching block size (pixels, odd), uniqueness margin (percent)
    sgbm_block: int = 5
    sgbm_uniqueness: int = 5
    #: sgbm: SGBM's left-right check tolerance (pixels); votes agree when their disparities differ by at most
    #: sgbm_agree_px from the median depth's (pixels)
    sgbm_lr_px: int = 1
    sgbm_agree_px: float = 1.0
    #: sgbm: SGBM's speckle filter (disparity blobs smaller than this many pixels are dropped; 0 = off); no
    #: confidence within sgbm_block px of a depth jump larger than sgbm_edge (relative; 0 = off)
    sgbm_speckle: int = 100
    sgbm_edge: float = 0.1
    #: sgbm: a vote contradicts when the pixel's colour is farther than this (L1 over RGB in [0, 1]) from the
    #: colours around where its depth projects it in the source view (0 = off)
    sgbm_colour: float = 0.15
    #: sgbm: edge-preserving mean of the confident depths within this radius (pixels; 0 = off)
    sgbm_smooth: int = 2
    #: sgbm: Lucas-Kanade sub-pixel refinement rounds of each disparity map (0 = off)
    sgbm_refine: int = 3
    #: sgbm: the resolution of the coarse pass over the whole image and depth range (bounds the fine pass; the
    #: background with region 'masks')
    sgbm_coarse: float = 0.5

    def __post_init__(self) -> None:
        _check_choice("sweep.method", self.method, ("auto", "sgbm", "sweep", "fast"))
        if self.sgbm_block < 1 or self.sgbm_block % 2 == 0:
            raise InputError(f"sweep.sgbm_block must be odd and >= 1, got {self.sgbm_block}")
        if not 0 <= self.sgbm_uniqueness <= 100:
            raise InputError(f"sweep.sgbm_uniqueness must be in [0, 100] percent, got {self.sgbm_uniqueness}")
        if self.sgbm_speckle < 0 or self.sgbm_edge < 0 or self.sgbm_colour < 0 or self.sgbm_smooth < 0 \
                or self.sgbm_refine < 0:
            raise InputError("sweep.sgbm_speckle, sgbm_edge, sgbm_colour, sgbm_smooth and sgbm_refine must be >= 0")
        if self.sgbm_lr_px < 0 or self.sgbm_agree_px <= 0:
            raise InputError("sweep.sgbm_lr_px must be >= 0 pixels and sgbm_agree_px > 0")
        if not 0 < self.sgbm_coarse <= 1:
            raise InputError(f"sweep.sgbm_coarse must be in (0, 1], got {self.sgbm_coarse}")
        _check_choice("sweep.refine", self.refine, ("patchmatch", "none"))
        _check_choice("sweep.region", self.region, ("masks", "all"))
        _check_choice("sweep.background", self.background, ("coarse", "none"))
        if self.mask_dilate < 0 or self.consistency_dilate < 0:
            raise InputError(f"sweep.mask_dilate and consistency_dilate must be >= 0 pixels, got {self.mask_dilate} "
                             f"and {self.consistency_dilate}")
        if min(self.pm_iterations, self.pm_coarse_rounds, self.pm_fine_rounds) < 0 or self.pm_half < 1 \
                or self.pm_cost_half <= 0:
            raise InputError("sweep.pm_iterations, pm_coarse_rounds and pm_fine_rounds must be >= 0, pm_half >= 1 "
                             "and pm_cost_half > 0")
        if not self.pm_fine_distances or min((*self.pm_distances, *self.pm_fine_distances)) < 1:
            raise InputError("sweep.pm_distances and pm_fine_distances must be >= 1 pixel (pm_fine_distances: at "
                             "least one)")
        if not 0 < self.min_depth < self.max_depth:
            raise InputError(f"sweep depth range must satisfy 0 < min < max, got {self.min_depth}..{self.max_depth}")
        if self.planes < 4:
            raise InputError(f"sweep planes must be >= 4, got {self.planes}")
        if self.window < 3 or self.window % 2 == 0:
            raise InputError(f"sweep window must be odd and >= 3, got {self.window}")
        _check_choice("sweep.device", self.device, ("auto", "cpu", "cuda"))


@dataclass(frozen=True)
class LearnedConfig:
    """Learned depth backends (weights from a folder or the Hugging Face cache, fetched on first use when online)."""

    #: 'depth-anything', 'depth-pro' (metric depth and the focal length, transformers) or 'vggt'
    model: str = "depth-anything"
    #: a local folder with the weights (Hugging Face layout); '' = the standard caches, fetched when absent
    weights: str = ""
    #: the hub repository to use / fetch ('' = the model's default: Depth-Anything-V2-Small-hf, apple/DepthPro-hf,
    #: facebook/VGGT-1B)
    repo: str = ""
    #: never try the model hub (also with HF_HUB_OFFLINE=1): a missing model is an error naming the command
    offline: bool = False
    #: Depth Anything: 'clip' (one map per clip fitted to the scan's metric clues, ``depth.fit``), 'none'
    #: (relative depth: no points); VGGT: 'clip' = one scale per chunk fitted to the chunk's clues
    align: str = "clip"
    #: VGGT confidence (1 + exp(x), >= 1) onto [0, 1]: 'map' (1 - 1/conf = sigmoid(x); 0.5 at conf 2, 0.8 at
    #: VGGT's COLMAP-export threshold 5) or 'percentile' (the pixel's rank among the frame's confidences)
    confidence: str = "map"
    #: VGGT: frames per forward pass (VGGT reconstructs them jointly; memory grows with it)
    chunk: int = 16
    #: 'cpu', 'cuda' or 'auto'
    device: str = "auto"
    #: Depth Pro: the relative difference between its focal length (median over the clip) and the scan's K fx above
    #: which a warning names --intrinsics (K is not changed)
    focal_tol: float = 0.15

    def __post_init__(self) -> None:
        _check_choice("learned.model", self.model, ("depth-anything", "depth-pro", "vggt"))
        if not self.focal_tol > 0:
            raise InputError(f"learned.focal_tol must be > 0, got {self.focal_tol}")
        _check_choice("learned.align", self.align, ("clip", "none"))
        _check_choice("learned.confidence", self.confidence, ("map", "percentile"))
        _check_choice("learned.device", self.device, ("auto", "cpu", "cuda"))
        if self.chunk < 1:
            raise InputError(f"learned.chunk must be >= 1, got {self.chunk}")


def parse_object_sizes(items: tuple[str, ...] | list[str]) -> dict[str, float]:
    """``{name: height (m)}`` of ``--object-size NAME=METRES`` items; a bad item is one clear error."""
    out: dict[str, float] = {}
    for text in items:
        name, sep, value = str(text).partition("=")
        try:
            metres = float(value)
        except ValueError:
            metres = float("nan")
        if not sep or not name.strip() or not 0.005 <= metres <= 5.0:
            raise InputError(f"--object-size {text!r}: write NAME=METRES, the object's height standing on the table "
                             "in metres (0.005 to 5), e.g. mug=0.095")
        if name.strip() in out:
            raise InputError(f"--object-size: {name.strip()!r} is given twice")
        out[name.strip()] = metres
    return out


@dataclass(frozen=True)
class MetricFitConfig:
    """One scale (+ shift, for inverse-relative depth) per clip fitted to the scan's metric clues
    (:mod:`hoicap.reconstruct.depth.metric_fit`; imported and learned depth)."""

    #: 'auto' (inverse-relative: 'scale-shift'; relative, and metric when there are clues: 'scale'; metric without
    #: clues: 'none'), 'scale' (y = a p), 'scale-shift' (y = a p + b), 'none' (as given: metric depth only);
    #: y = 1/z for inverse-relative depth, z otherwise; p the model's value
    model: str = "auto"
    #: the clues used when the scan has them: the session's depth, the SfM points, hand-lift hand depth
    clues: tuple[str, ...] = FIT_CLUES
    #: per-frame correction of the clip's map (log depth ratio to the frame's clues), smoothed by a Gaussian of
    #: this sigma (seconds) and shrunk towards none by ``frame_prior`` frames' worth of evidence; 0 = one map
    smooth_s: float = 0.0
    frame_prior: float = 1.0
    #: the same per-frame correction, by default, when the map is fitted to SfM points (a moving camera, where
    #: ``align_frames`` cannot register the frames): every frame has its own points; this sigma (s) when
    #: ``smooth_s`` is 0 (0.001: each frame its own; bench: hand-held objects 4.1-8.5 -> 2.3-4.6 mm); 0 = off
    sfm_smooth_s: float = 0.001
    #: a static camera: register each frame's model values to the clip's static background first (an affine map
    #: per frame for inverse-relative depth, a scale otherwise; :func:`~hoicap.reconstruct.depth.metric_fit.
    #: align_frames`), which removes the model's frame-to-frame flicker before the one map per clip
    align_frames: bool = True
    #: scale-shift: a Gaussian prior b ~ N(0, (shift_prior_sd x the clues' median y)^2) on the shift, for fits
    #: that only hands determine (their depths span a narrow range; each clue counts as one observation); 0 = none
    shift_prior_sd: float = 0.5
    #: hand-lift pixels with at least this confidence are clues; each hand-frame weighs its confidence in total
    hand_min_confidence: float = 0.3
    #: at most this many clue samples per frame and source (a regular subsample)
    samples_per_frame: int = 1500
    #: confidence: exp(-ln2 x e / residual_half), e = the frame's median relative clue residual (else the clip's)
    residual_half: float = 0.07
    #: confidence 0 within ``edge_px`` pixels of a relative depth jump larger than this (0 = off): blurred model
    #: depth mixes foreground and background there
    edge_tol: float = 0.05
    edge_px: int = 2
    #: known object heights, 'NAME=METRES' (``--object-size mug=0.095``): the object standing on the table, from
    #: the table to its highest point; a clue on the frames where it stands clear of the hands (``object-size``)
    object_sizes: tuple[str, ...] = ()
    #: an object-size clue's total weight over its frames (one hand in one frame weighs its confidence, <= 1)
    object_size_weight: float = 10.0

    def __post_init__(self) -> None:
        parse_object_sizes(self.object_sizes)
        if self.object_size_weight <= 0:
            raise InputError(f"depth.fit.object_size_weight must be > 0, got {self.object_size_weight}")
        _check_choice("depth.fit.model", self.model, FIT_MODELS)
        for c in self.clues:
            _check_choice("depth.fit.clues", c, FIT_CLUES)
        if min(self.smooth_s, self.sfm_smooth_s, self.frame_prior, self.shift_prior_sd, self.edge_tol,
               self.edge_px) < 0:
            raise InputError("depth.fit.smooth_s, sfm_smooth_s, frame_prior, shift_prior_sd, edge_tol and edge_px must "
                             "be >= 0")
        if not 0 <= self.hand_min_confidence <= 1 or self.residual_half <= 0 or self.samples_per_frame < 10:
            raise InputError("depth.fit.hand_min_confidence must be in [0, 1], residual_half > 0, "
                             "samples_per_frame >= 10")


@dataclass(frozen=True)
class ImportDepthConfig:
    """``--depth import``: per-frame depth from another model's output (:mod:`hoicap.reconstruct.depth.imported`)."""

    #: the folder: <frame>.png (uint16 mm), .npy (float, m for metric) or .npz ('depth', optional 'confidence');
    #: optional confidence in FOLDER/confidence/<same name>; frames matched by the number in the name, else order
    folder: str = ""
    #: 'metric' (m), 'relative' (depth up to one scale) or 'inverse-relative' (affine-invariant inverse depth,
    #: e.g. Depth Anything V2's relative output)
    kind: str = "metric"

    def __post_init__(self) -> None:
        _check_choice("--depth-kind", self.kind, DEPTH_KINDS)


@dataclass(frozen=True)
class TableConfig:
    """The table plane and object placement of ``depth.objects = 'table'`` (hand-lift; docs/reconstruct.md)."""

    #: hand pixels with at least this confidence are used as contact candidates (low: the plane fit is robust,
    #: and hand-lift's confidence is strict; on bench_tabletop 0.15 keeps standing objects in 11 of 15 runs,
    #: 0.3 in 6, with the same object error)
    min_hand_confidence: float = 0.15
    #: hand points sampled per hand and frame for the plane fit
    points_per_hand: int = 64
    #: a hand point within this of the plane touches it (m)
    contact_tol_m: float = 0.012
    #: the touches' readings of the table's height that agree lie within this window (m)
    touch_tol_m: float = 0.02
    #: RANSAC iterations (the vanishing point of the objects' side edges)
    iterations: int = 400
    #: the camera may roll at most this much against the table (degrees): the plane's up normal points between
    #: the camera's -y (a level camera) and -z (looking straight down), leaning sideways at most this
    max_roll_deg: float = 15.0
    #: ... and looks down at the table by a pitch in this range (degrees; 0 = level, 90 = straight down)
    pitch_range_deg: tuple[float, float] = (10.0, 90.0)
    #: prior plane: a camera pitched this far down (degrees) over a table at the hands' lowest points
    prior_pitch_deg: float = 45.0
    #: the vertical from object side edges: at least this many edges agreeing within edge_tol_deg (degrees)
    min_edges: int = 6
    edge_tol_deg: float = 1.5
    #: a hand touches an object within this many pixels (fraction of the image diagonal)
    touch_fraction: float = 0.01
    #: a touched object whose foot on the plane is farther than this from the hand's depth is held (m)
    held_tol_m: float = 0.08
    #: object shape: 'vertical' (a wall standing on its foot) or 'facing' (facing the camera at its foot's depth)
    shape: str = "vertical"
    #: a hand rests on the table when its points lie in a plane (smallest over middle spread of its 3D points at
    #: most ``rest_flatness``) within ``rest_angle_deg`` of the table's up normal (from the objects' edges, not
    #: from the hand's depth) and its image centre moves at most ``rest_move_fraction`` of the image diagonal
    #: per frame to its previous and next frames (real 03_blocks: a hand lying on the mat 8-19 degrees from the
    #: palms' median, 0.1-0.8 % of the diagonal per frame; 0.5 % and 1 % give the same height there within 5 mm)
    rest_angle_deg: float = 20.0
    rest_flatness: float = 0.5
    rest_move_fraction: float = 0.005
    #: the resting hands set the table's height when they rest on at least this many frames
    min_rest_frames: int = 4
    #: an object point should lie within this of its true place (m): a standing object's confidence carries the
    #: probability that the table height's uncertainty, propagated to the object's depth, keeps it within this
    object_tol_m: float = 0.04
    #: held memory: an object a hand touched keeps the hand's depth in the frames before and after while its mask
    #: stays still; off: only frames with a touch place it at the hand's depth
    memory: bool = True
    #: ... still = the mask's centroid column and foot row (95th percentile of its rows) within this fraction of
    #: its size (square root of its area) of where they are at the contact, on every frame in between (a moving
    #: camera: of where its place, carried by the poses at the remembered depth, falls, and its size too)
    memory_move_tol: float = 0.15
    #: ... the remembered confidence decays as exp(-frames since the contact / this) (frames of the depth stage)
    memory_tau_frames: float = 600.0
    seed: int = 0

    def __post_init__(self) -> None:
        _check_choice("depth.table.shape", self.shape, ("vertical", "facing"))
        if not 0 <= self.min_hand_confidence <= 1:
            raise InputError(f"depth.table.min_hand_confidence must be in [0, 1], got {self.min_hand_confidence}")
        if self.contact_tol_m <= 0 or self.touch_tol_m <= 0 or self.held_tol_m <= 0:
            raise InputError("depth.table.contact_tol_m, touch_tol_m and held_tol_m must be > 0 (m)")
        if not 0 < self.rest_angle_deg <= 90 or not 0 < self.rest_flatness <= 1 or self.rest_move_fraction <= 0:
            raise InputError("depth.table.rest_angle_deg must be in (0, 90] degrees, rest_flatness in (0, 1], "
                             "rest_move_fraction > 0")
        if self.memory_move_tol <= 0 or self.memory_tau_frames <= 0:
            raise InputError("depth.table.memory_move_tol (fraction of the object's size) and memory_tau_frames "
                             "must be > 0")
        if self.min_rest_frames < 1 or self.object_tol_m <= 0:
            raise InputError("depth.table.min_rest_frames must be >= 1 and object_tol_m > 0 (m)")
        if self.iterations < 1 or self.points_per_hand < 3 or self.min_edges < 2:
            raise InputError("depth.table.iterations must be >= 1, points_per_hand >= 3, min_edges >= 2")
        if not 0 < self.max_roll_deg <= 90 or not 0 <= self.prior_pitch_deg <= 90:
            raise InputError("depth.table.max_roll_deg must be in (0, 90], prior_pitch_deg in [0, 90] (degrees)")
        lo, hi = self.pitch_range_deg
        if not 0 <= lo < hi <= 90 or not lo <= self.prior_pitch_deg <= hi:
            raise InputError("depth.table.pitch_range_deg must be (low, high) with 0 <= low < high <= 90 degrees, "
                             "containing prior_pitch_deg")


@dataclass(frozen=True)
class DepthConfig:
    """Where depth comes from."""

    source: str = "auto"
    #: rig-mvs and video-mvs run on the images resized to this long side (pixels) and the depth is brought back to
    #: the frame size (nearest pixel); 0 = full resolution (dense, slow on a CPU: minutes per 1080p frame)
    max_size: int = DEPTH_MAX_SIZE
    sweep: SweepConfig = field(default_factory=SweepConfig)
    learned: LearnedConfig = field(default_factory=LearnedConfig)
    #: hand-lift (static or moving camera, no depth stream): 'table' places the label maps' objects on a table
    #: plane found from the hands and the objects (or at the depth of the hand holding them; docs/reconstruct.md
    #: "Objects without depth"), 'none' gives depth to the hands only
    objects: str = "table"
    table: TableConfig = field(default_factory=TableConfig)
    #: --depth import: the folder and what it holds
    imported: ImportDepthConfig = field(default_factory=ImportDepthConfig)
    #: the per-clip metric fit of imported and learned depth
    fit: MetricFitConfig = field(default_factory=MetricFitConfig)

    def __post_init__(self) -> None:
        _check_choice("--depth", self.source, DEPTH_SOURCES)
        _check_choice("depth.objects", self.objects, ("table", "none"))
        if self.max_size != 0 and self.max_size < 64:
            raise InputError(f"--depth-size must be 0 (full resolution) or >= 64 pixels, got {self.max_size}")


@dataclass(frozen=True)
class PointsConfig:
    """Per-frame world points."""

    #: keep pixels with confidence >= this (the [0, 1] contract; 0.5 as HVG-3D)
    min_confidence: float = CONFIDENCE_THRESHOLD
    #: at most this many points per frame (labelled points are kept first)
    max_points: int = MAX_POINTS_PER_FRAME
    #: Open3D statistical outlier removal: neighbours and std ratio; 0 neighbours = off
    outlier_neighbors: int = 16
    outlier_std: float = 2.0
    #: multi-view consistency check: 'auto' ('frames' for video-mvs, 'views' for sensor depth on a rig whose
    #: other cameras have depth, else 'off'), 'views' (the rig's other cameras at the same time, sensor
    #: depth), 'frames' (the scan's neighbouring frames; a static part agrees, a moving one does not), 'off'
    consistency: str = "auto"
    #: relative depth tolerance of the check (0.01 = 1 % of the depth)
    consistency_tol: float = 0.01
    #: 'frames': this many neighbouring frames on each side
    consistency_neighbours: int = 2
    #: a point passes when this many of the views that see it agree ('frames': it must be seen and agree)
    consistency_min_agree: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.min_confidence <= 1:
            raise InputError(f"min_confidence must be in [0, 1], got {self.min_confidence}")
        if self.max_points < 1:
            raise InputError(f"max_points must be >= 1, got {self.max_points}")
        _check_choice("points.consistency", self.consistency, ("auto", "off", "views", "frames"))
        if self.consistency_tol <= 0 or self.consistency_neighbours < 1 or self.consistency_min_agree < 1:
            raise InputError("points.consistency_tol must be > 0, consistency_neighbours and consistency_min_agree "
                             ">= 1")


@dataclass(frozen=True)
class ReconstructConfig:
    """The whole stage."""

    frames: FramesConfig = field(default_factory=FramesConfig)
    poses: PoseConfig = field(default_factory=PoseConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    points: PointsConfig = field(default_factory=PointsConfig)
    #: label maps: 'none', 'gt' (synthetic ground truth, for evaluation only), or a folder of <frame>.png /
    #: a scan folder whose masks/ the mask stage wrote
    masks: str = "none"
    #: camera of the session whose frames the scan holds (default: the first, the rig's reference)
    camera: str | None = None
