"""The options of a synthetic capture, validated: every bad value is one :class:`InputError` line."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from hoicap.capture.synthetic.camera import DISTORTION
from hoicap.capture.synthetic.presets import PRESETS
from hoicap.config import parse_size  # noqa: F401 - the one WxH parser, re-exported for the synthetic API
from hoicap.errors import InputError


def parse_distortion(text: str) -> list[float]:
    """A named model (none, mild, strong) or comma-separated OpenCV coefficients k1,k2,p1,p2[,k3]."""
    if text in DISTORTION:
        return list(DISTORTION[text])
    try:
        coeffs = [float(c) for c in text.split(",")]
    except ValueError:
        raise InputError(f"--distortion must be one of {', '.join(DISTORTION)} or k1,k2,p1,p2[,k3]; got {text!r}"
                         ) from None
    if len(coeffs) not in (4, 5) or max(abs(c) for c in coeffs) > 1.0:
        raise InputError(f"--distortion needs 4 or 5 OpenCV coefficients with |value| <= 1, got {text!r}")
    return coeffs


@dataclass(frozen=True)
class SyntheticConfig:
    """A synthetic capture: scene preset, rig, clip timing, image size, sensor options and seed."""

    scene: str = "pour"
    cameras: int = 1
    camera_path: str = "static"
    frames: int = 49
    fps: float = 20.0
    width: int = 320
    height: int = 240
    depth: bool = False
    distortion: list[float] = field(default_factory=list)
    hfov_deg: float = 62.0
    shadows: bool = True
    seed: int = 0
    motion: int = 0  #: motion variant: 0 = the preset's script; k >= 1 = same scene and frame 0, odd k: other
    #: destinations of the held object, even k: no grasp, the hands wander over the table
    follow: str = ""  #: "SCENE:SEED": this scene's hands move as that capture's hands do, seen from camera 0
    #: (same image positions and grasps; objects keep their frame-0 pose); "" = off
    gt_points: int = 2000
    rgb_format: str = "png"

    def __post_init__(self) -> None:
        if self.scene not in PRESETS:
            raise InputError(f"unknown scene {self.scene!r}; choose one of: {', '.join(PRESETS)}")
        if self.camera_path not in ("static", "handheld"):
            raise InputError(f"--camera-path must be 'static' or 'handheld', got {self.camera_path!r}")
        if self.cameras < 1 or self.cameras > 16:
            raise InputError(f"--cameras must be 1..16, got {self.cameras}")
        if self.camera_path == "handheld" and self.cameras != 1:
            raise InputError("--camera-path handheld records one moving camera; use --cameras 1")
        if self.frames < 1 or self.frames > 100_000:
            raise InputError(f"--frames must be at least 1, got {self.frames}")
        if not 0 < self.fps <= 1000:
            raise InputError(f"--fps must be in (0, 1000], got {self.fps}")
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise InputError(f"--size {self.width}x{self.height} is out of range; each side must be 16..4096")
        if not 20.0 <= self.hfov_deg <= 120.0:
            raise InputError(f"--fov must be 20..120 degrees, got {self.hfov_deg}")
        if self.gt_points < 16:
            raise InputError(f"--gt-points must be at least 16 per instance, got {self.gt_points}")
        if self.rgb_format not in ("png", "jpg"):
            raise InputError(f"--rgb-format must be png or jpg, got {self.rgb_format!r}")
        if self.seed < 0:
            raise InputError(f"--seed must be >= 0, got {self.seed}")
        if self.motion < 0:
            raise InputError(f"--motion must be >= 0 (0: the preset's own motion), got {self.motion}")
        if self.follow:
            self.follow_source()  # validates
            if self.motion:
                raise InputError("--follow and --motion are exclusive: --follow replaces the hands' motion")

    def follow_source(self) -> tuple[str, int]:
        """``follow`` as (scene, seed); one clear error when it is not ``SCENE:SEED``."""
        scene, _, seed = self.follow.partition(":")
        if scene not in PRESETS or scene == "charuco" or not seed.isdigit():
            raise InputError(f"--follow must be SCENE:SEED with a hand scene "
                             f"({', '.join(p for p in PRESETS if p != 'charuco')}), got {self.follow!r}")
        if self.scene == "charuco":
            raise InputError("--follow needs a scene with hands; charuco has none")
        return scene, int(seed)

    def as_source(self) -> dict[str, Any]:
        """Every parameter, for the session's ``source`` record (kind ``synthetic``)."""
        from hoicap import __version__

        return {"kind": "synthetic", **asdict(self), "size": f"{self.width}x{self.height}",
                "generator": f"hoicap.capture.synthetic {__version__}"}
