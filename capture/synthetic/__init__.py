"""Synthetic hand-object captures with full ground truth (``hoicap capture synthetic``).

A preset (:mod:`.presets`) scripts hands and objects; :mod:`.renderer` ray-casts
every camera with Open3D on the CPU; :mod:`.record` writes a Session plus ``gt/``.
docs/capture-synthetic.md describes the options, the ground truth and the sensor model.
"""

from __future__ import annotations

from hoicap.capture.synthetic.config import SyntheticConfig, parse_distortion, parse_size
from hoicap.capture.synthetic.presets import PRESETS
from hoicap.capture.synthetic.recorder import record

__all__ = ["PRESETS", "SyntheticConfig", "parse_distortion", "parse_size", "record"]
