"""What ``hoicap scan`` chooses beyond the stage configs (light to import: the CLI reads its defaults)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hoicap.errors import InputError

MASK_TRACKERS = ("auto", "classical", "sam2")


@dataclass(frozen=True)
class ScanOptions:
    """What ``hoicap scan`` chooses beyond the stage configs."""

    #: auto (= classical), classical, sam2, gt (a synthetic session's ground truth: evaluation only), none,
    #: or a folder of <frame>.png label maps from another tool
    masks: str = "auto"
    #: prompts for the mask stage, "name:x0,y0,x1,y1@F" or "name:x,y;x,y@F" (F = scan frame index)
    prompts: tuple[str, ...] = ()
    #: objects: "auto" (the prompts plus automatic discovery), "prompt" (only the prompts), "none" (hands only)
    objects: str = "auto"
    #: hands: "mediapipe" (the hand landmarker), "prompt" (only hands given as prompts), "off"
    hands: str = "mediapipe"
    #: mirrored (selfie) video for MediaPipe's handedness
    mirrored: bool = False
    #: sam2 checkpoint (default: the first sam2*.pt in ~/.cache/hoicap/weights)
    sam2_checkpoint: str | None = None
    report: bool = True

    def __post_init__(self) -> None:
        """Check every option before any work (a bad prompt must not wait for the video to be recorded)."""
        from hoicap.reconstruct.masks.prompts import parse_prompt

        if self.objects not in ("auto", "prompt", "none"):
            raise InputError(f"--objects must be auto, prompt or none, got {self.objects!r}")
        if self.hands not in ("mediapipe", "prompt", "off"):
            raise InputError(f"--hands must be mediapipe, prompt or off, got {self.hands!r}")
        if self.masks not in (*MASK_TRACKERS, "gt", "none") and not Path(self.masks).is_dir():
            raise InputError(f"--masks must be auto, classical, sam2, none, gt or a folder of <frame>.png label "
                             f"maps; {self.masks!r} is none of these (no such folder)")
        if self.prompts and self.masks not in MASK_TRACKERS:
            raise InputError(f"--object prompts need a mask tracker (--masks auto, classical or sam2), not "
                             f"--masks {self.masks}")
        for text in self.prompts:
            p = parse_prompt(text)
            if p.frame < 0:
                raise InputError(f"prompt {text!r}: the frame index @{p.frame} is negative; @F counts scan frames "
                                 "from 0")
            if p.box is not None and (p.box[2] <= p.box[0] or p.box[3] <= p.box[1]):
                raise InputError(f"prompt {text!r}: the box needs x1 > x0 and y1 > y0 (name:x0,y0,x1,y1@F, "
                                 "pixels, top-left then bottom-right)")
            if any(v < 0 for v in (p.box or ()) + tuple(c for pt in p.points for c in pt)):
                raise InputError(f"prompt {text!r}: pixel coordinates must be >= 0")


def check_object_sizes(sizes: tuple[str, ...], opts: ScanOptions) -> tuple[str, ...]:
    """``--object-size NAME=METRES`` items, checked before anything runs: the format, and that NAME is an object
    the scan will know (an ``--object`` prompt's name, or the names of a ``--masks`` folder that has them; ``gt``
    masks are checked when the depth is fitted)."""
    from hoicap.reconstruct.config import parse_object_sizes
    from hoicap.reconstruct.labels import FolderLabels
    from hoicap.reconstruct.masks.prompts import parse_prompt

    names = parse_object_sizes(sizes)
    if opts.masks == "none":
        raise InputError("--object-size needs object masks (--masks auto, classical, sam2, a folder or gt), not "
                         "--masks none")
    if opts.masks in MASK_TRACKERS:
        known = {parse_prompt(t).name for t in opts.prompts}
        where = f"the --object prompts name {', '.join(sorted(known))}" if known else "no --object prompt names it"
    elif opts.masks != "gt":
        folder = FolderLabels(opts.masks, [], (0, 0))
        known = {n for k, n in folder.label_names.items() if k >= 3}
        where = f"the masks in {opts.masks} name {', '.join(sorted(known)) or 'no object'}"
        if not known:
            return sizes  # a bare folder of label maps: its objects are label_<k>, checked at the fit
    else:
        return sizes
    for name in names:
        if name not in known:
            raise InputError(f"--object-size {name}: no object of that name ({where}); give the name of an "
                             f"object the scan will have, e.g. --object {name}:x0,y0,x1,y1@0")
    return sizes
