"""The summary of a scan (what ``hoicap scan`` prints, what a batch runner gathers per item)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS
from hoicap.formats.scan import Scan


@dataclass
class ScanSummary:
    """What ``hoicap scan`` prints at the end."""

    root: Path
    frames: int
    posed: int
    #: median number of hand/object points (label > 0) over the frames that have any (None when none has)
    points_per_frame: int | None
    clips: list[Path]
    warnings: list[str]
    seconds: dict[str, float]
    #: frames with any point (background included)
    frames_with_points: int = 0
    #: frames with hand points (labels 1, 2) and with object points (labels >= 3)
    frames_with_hands: int = 0
    frames_with_objects: int = 0
    #: median number of background points (label 0) over the frames with points files (None: none)
    background_per_frame: int | None = None
    #: the pose path the poses stage took and why (its ``inputs["why"]``), when it says
    pose_path: str = ""
    #: the depth source the depth stage used and why (``inputs["source"]``, ``inputs["why"]``)
    depth_path: str = ""

    def lines(self) -> list[str]:
        ppf = "-" if self.points_per_frame is None else f"{self.points_per_frame:,}"
        bg = "" if not self.background_per_frame else f" (background, not in clips: {self.background_per_frame:,})"
        out = [f"scan: {self.root}",
               f"  frames {self.frames}, posed {self.posed}, with points {self.frames_with_points}, with hand points "
               f"{self.frames_with_hands}, with object points {self.frames_with_objects}",
               f"  median hand/object points per frame with points {ppf}{bg}"]
        if self.pose_path:
            out.append(f"  poses: {self.pose_path}")
        if self.depth_path:
            out.append(f"  depth: {self.depth_path}")
        out += [f"  condition clips {len(self.clips)}: " + (", ".join(p.name for p in self.clips) or "none"),
                "  seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in self.seconds.items())]
        if (self.root / "report.html").is_file():
            out.append(f"  report: {self.root / 'report.html'}")
        out += [f"  warning: {w}" for w in self.warnings]
        return out



def summarise(root: Path, clips: list[Path], seconds: dict[str, float]) -> ScanSummary:
    """The summary of a finished scan: frames, poses, hand/object points per frame (not the background's)."""
    scan = Scan.read(root)
    posed = int(np.isfinite(scan.cam_from_world[:, 0, 0]).sum())
    counts, background = [], []
    hands = objects = with_points = 0
    for i, n in enumerate(scan.frame_names):
        if (root / "points" / f"{n}.npz").is_file():
            lab = scan.points(i).labels
            k = int((lab > 0).sum())
            with_points += bool(len(lab))
            background.append(int((lab == 0).sum()))
            hands += bool(np.isin(lab, list(HAND_LABELS)).any())
            objects += bool((lab >= FIRST_OBJECT_LABEL).any())
            if k:
                counts.append(k)
    warnings = [f"input: {w}" for w in scan.doc.input.get("warnings", [])]
    if posed < len(scan):
        warnings.append(f"{len(scan) - posed} of {len(scan)} frames have no camera pose")
    if scan.doc.flags:
        warnings.append(f"{len(scan.doc.flags)} frames flagged ({flag_breakdown(scan.doc.flags)}; see manifest.json "
                        "'flags')")
    rec = scan.stages.get("condition")
    for name, flags in (rec.info.get("flagged_clips", {}) if rec else {}).items():
        warnings.append(f"{name}: {', '.join(sorted(flags))}")
    for s in (rec.info.get("skipped", []) if rec else []):
        if isinstance(s, dict) and s.get("scan_frames"):
            warnings.append(f"not in any clip: scan frames {s['scan_frames'][0]}..{s['scan_frames'][1]} "
                            f"({s.get('reason', '?')})")
    if len(counts) < len(scan):
        warnings.append(f"{len(scan) - len(counts)} of {len(scan)} frames have no hand or object point")
    return ScanSummary(root, len(scan), posed, int(np.median(counts)) if counts else None, clips, warnings,
                       {k: round(v, 2) for k, v in seconds.items()}, with_points, hands, objects,
                       int(np.median(background)) if background else None, _pose_path(scan),
                       _depth_path(scan))


#: the mask stage's flag kinds (reconstruct/masks/quality.py), as the summary names them
_MASK_KINDS = (("iou", "low IoU with the previous frame"), ("area jump", "area jumps"), ("empty", "lost"))
#: the stage behind a flag that does not start with ``stage:`` (reconstruct/pipeline.py's points and poses flags)
_FLAG_STAGES = (("no points", "points"), ("not posed by", "poses"), ("camera moving", "poses"))


def _flag_stage(reason: str) -> str:
    """The stage that wrote a frame flag."""
    return next((s for p, s in _FLAG_STAGES if reason.startswith(p)), reason.split(":", 1)[0].strip())


def flag_breakdown(flags: dict[str, list[str]]) -> str:
    """What a scan's frame flags (``{frame: ["stage: ...", ...]}``) are, in a few words: frames per stage that
    flagged them (``masks 52, condition 26``), and for the mask stage its label-frames by kind (a fast hand's
    low IoU with the previous frame is common and harmless; a lost label is not)."""
    stages: dict[str, int] = {}
    kinds = dict.fromkeys((k for k, _ in _MASK_KINDS), 0)
    for reasons in flags.values():
        for stage in dict.fromkeys(_flag_stage(r) for r in reasons):
            stages[stage] = stages.get(stage, 0) + 1
        for r in reasons:
            if r.startswith("masks:"):
                kind = next((k for k, _ in _MASK_KINDS if k in r.rsplit(":", 1)[-1]), None)
                if kind is not None:
                    kinds[kind] += 1
    parts = []
    for stage, n in sorted(stages.items(), key=lambda x: -x[1]):
        detail = [f"{kinds[k]} {words}" for k, words in _MASK_KINDS if kinds[k]] if stage == "masks" else []
        parts.append(f"{stage} {n}" + (f" (per label and frame: {', '.join(detail)})" if detail else ""))
    return "; ".join(parts)


def _depth_path(scan: Scan) -> str:
    """One line on the depth source: which, and why (e.g. the learned model's weights auto found)."""
    rec = scan.stages.get("depth")
    if rec is None or not rec.inputs.get("source"):
        return ""
    return f"{rec.inputs['source']} ({rec.inputs.get('why', '')})"


def _pose_path(scan: Scan) -> str:
    """One line on the pose path: the poses stage's source and its ``why`` (and the camera-motion decision)."""
    rec = scan.stages.get("poses")
    if rec is None:
        return ""
    source = rec.inputs.get("source") or rec.config.get("source", "")
    why = rec.inputs.get("why", "")
    motion = rec.info.get("camera_motion")
    decision = motion.get("decision") if isinstance(motion, dict) else None
    text = str(source) + (f", camera motion: {decision}" if decision else "")
    return text + (f" ({why})" if why else "")
