"""Mask backends by name (hloc ``base_model`` style): each declares ``default_conf`` and ``required_inputs``."""

from __future__ import annotations

from hoicap.reconstruct.masks.backends.base import BACKENDS, MaskBackend, get_backend

__all__ = ["BACKENDS", "MaskBackend", "get_backend"]
