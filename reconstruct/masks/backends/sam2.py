"""``sam2``: the ``sam2`` package's video predictor with the user's checkpoint (prompts: boxes and points;
hands are prompted from MediaPipe landmarks on their first detected frame)."""

from __future__ import annotations

import importlib.util
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hoicap import io as hio
from hoicap.conventions import FIRST_OBJECT_LABEL, HAND_LABELS, LABEL_LEFT_HAND, LABEL_RIGHT_HAND
from hoicap.env import hoicap_weights_dir
from hoicap.errors import InputError, MissingDependencyError
from hoicap.reconstruct.masks.backends.base import Clip, MaskBackend, register
from hoicap.reconstruct.masks.prompts import Prompt

#: checkpoint file name -> model config of the sam2 package
CONFIGS = {"sam2.1_hiera_tiny": "configs/sam2.1/sam2.1_hiera_t.yaml",
           "sam2.1_hiera_small": "configs/sam2.1/sam2.1_hiera_s.yaml",
           "sam2.1_hiera_base_plus": "configs/sam2.1/sam2.1_hiera_b+.yaml",
           "sam2.1_hiera_large": "configs/sam2.1/sam2.1_hiera_l.yaml",
           "sam2_hiera_tiny": "configs/sam2/sam2_hiera_t.yaml", "sam2_hiera_small": "configs/sam2/sam2_hiera_s.yaml",
           "sam2_hiera_base_plus": "configs/sam2/sam2_hiera_b+.yaml",
           "sam2_hiera_large": "configs/sam2/sam2_hiera_l.yaml"}


def find_checkpoint(path: str | None = None) -> Path | None:
    """The checkpoint named by ``path``, else the first ``sam2*.pt`` in the hoicap weights folder."""
    if path:
        return Path(path) if Path(path).is_file() else None
    d = hoicap_weights_dir()
    found = sorted(d.glob("sam2*.pt")) if d.is_dir() else []
    return found[0] if found else None


def sam2_status() -> dict[str, Any]:
    has_pkg = importlib.util.find_spec("sam2") is not None
    ckpt = find_checkpoint()
    steps = [] if has_pkg else ["pip install sam2"]
    if ckpt is None:
        steps.append(f"copy a SAM2 checkpoint (e.g. sam2.1_hiera_tiny.pt) into {hoicap_weights_dir()} "
                     "or pass --sam2-checkpoint")
    return {"name": "SAM2 video predictor", "used_by": "masks --backend sam2", "available": has_pkg and bool(ckpt),
            "where": str(ckpt or ""), "enable": "; ".join(steps)}


@register
class Sam2Backend(MaskBackend):
    name = "sam2"
    default_conf: dict[str, Any] = {"checkpoint": None, "model_config": None, "device": "auto",
                                    "predictor": None}
    required_inputs = ()

    def _predictor(self) -> Any:
        if self.options["predictor"] is not None:  # an already built predictor (tests, notebooks)
            return self.options["predictor"]
        if importlib.util.find_spec("sam2") is None:
            raise MissingDependencyError("the sam2 package", "pip install sam2")
        ckpt = find_checkpoint(self.options["checkpoint"])
        if ckpt is None:
            raise MissingDependencyError("a SAM2 checkpoint", sam2_status()["enable"] or "a checkpoint file")
        cfg_name = self.options["model_config"] or CONFIGS.get(ckpt.stem)
        if cfg_name is None:
            raise InputError(f"cannot tell the model config of checkpoint {ckpt.name}; pass options.model_config "
                             f"(one of {', '.join(sorted(set(CONFIGS.values())))})")
        import torch
        from sam2.build_sam import build_sam2_video_predictor

        device = self.options["device"]
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        return build_sam2_video_predictor(cfg_name, str(ckpt), device=device)

    def run(self, clip: Clip, prompts: list[Prompt]) -> dict[str, Any]:
        from hoicap.reconstruct.masks.classical import ClassicalTracker, Frames
        from hoicap.reconstruct.masks.result import empty_landmarks

        predictor = self._predictor()
        frames = Frames(clip.read, clip.num_frames, (clip.width, clip.height), 10**6)
        l2, l3, sc, hand_info = ClassicalTracker(self.cfg).detect_hands(frames)
        names: dict[int, str] = {}
        ids: dict[str, int] = {}
        label = FIRST_OBJECT_LABEL
        for p in prompts:
            if p.name in ids:
                continue
            if p.is_hand:
                ids[p.name] = LABEL_LEFT_HAND if p.name == HAND_LABELS[LABEL_LEFT_HAND] else LABEL_RIGHT_HAND
            else:
                ids[p.name], label = label, label + 1
            names[ids[p.name]] = p.name
        hand_prompts = []
        for s, k in ((0, LABEL_LEFT_HAND), (1, LABEL_RIGHT_HAND)):
            seen = np.nonzero(~np.isnan(l2[:, s, 0, 0]))[0]
            if k not in names and len(seen):
                f = int(seen[0])
                hand_prompts.append((k, f, l2[f, s][[0, 5, 9, 13, 17, 8, 12]]))
                names[k] = HAND_LABELS[k]
        if not names:
            raise InputError("sam2 needs a prompt (--object name:x0,y0,x1,y1@F) or a hand MediaPipe can see")
        maps = np.zeros((clip.num_frames, clip.height, clip.width), np.uint8)
        with tempfile.TemporaryDirectory(prefix="hoicap-sam2-") as tmp:
            for i in range(clip.num_frames):  # the predictor reads a folder of JPEG frames
                hio.write_rgb(Path(tmp) / f"{i:05d}.jpg", clip.read(i))
            state = predictor.init_state(video_path=tmp)
            for p in prompts:
                kw: dict[str, Any] = {}
                if p.box is not None:
                    kw["box"] = np.asarray(p.box, np.float32)
                else:
                    kw["points"] = np.asarray(p.points, np.float32)
                    kw["labels"] = np.ones(len(p.points), np.int32)
                predictor.add_new_points_or_box(state, frame_idx=p.frame, obj_id=ids[p.name], **kw)
            for k, f, pts in hand_prompts:
                predictor.add_new_points_or_box(state, frame_idx=f, obj_id=k, points=pts.astype(np.float32),
                                                labels=np.ones(len(pts), np.int32))
            for reverse in (False, True):
                for fi, obj_ids, logits in predictor.propagate_in_video(state, reverse=reverse):
                    m = maps[fi]
                    for oid, lg in zip(obj_ids, logits, strict=True):
                        fg = np.asarray(lg.detach().cpu().numpy() if hasattr(lg, "detach") else lg)[0] > 0.0
                        m[fg & (m == 0)] = int(oid)
        if hand_info.get("detector") == "none":
            l2, l3, sc = empty_landmarks(clip.num_frames)
        return {"label_maps": maps, "label_names": names, "landmarks_2d": l2, "landmarks_3d": l3,
                "hand_scores": sc, "info": {"hands": hand_info, "sam2": {"prompted_hands": len(hand_prompts)}}}
