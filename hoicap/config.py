"""Typed stage configurations: frozen dataclasses built from (nested) dicts that reject unknown keys.

hloc's presets are plain dicts that silently ignore a misspelt key; hoicap's are
frozen dataclasses, and these helpers turn JSON / CLI input into them with an
error that names the unknown key and lists the known ones. Nested configs are
found from the field's default (or default factory), so no registry is needed.
:func:`parse_size` is the one ``WxH`` parser. How CLI options map onto these
configs (and keep their defaults) is :mod:`hoicap.cli.options`.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any, TypeVar

from hoicap.errors import InputError

C = TypeVar("C")


def _nested_type(field: dataclasses.Field) -> type | None:
    default = field.default_factory() if field.default_factory is not dataclasses.MISSING else field.default
    return type(default) if dataclasses.is_dataclass(default) else None


def from_dict(cls: type[C], data: dict[str, Any] | None, where: str = "") -> C:
    """Build the dataclass ``cls`` from ``data``; nested dicts fill nested configs; unknown keys raise.

    ``where`` prefixes key names in messages (``"depth."`` gives ``depth.sweep_planes``).
    """
    data = dict(data or {})
    known = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise InputError(f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(where + k for k in unknown)}; "
                         f"known: {', '.join(where + k for k in known)}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        sub = _nested_type(known[name])
        kwargs[name] = from_dict(sub, value, f"{where}{name}.") if sub is not None and isinstance(value, dict) \
            else value
    return cls(**kwargs)


def as_dict(cfg: Any) -> dict[str, Any]:
    """Every field (defaults included), nested configs as dicts: what a manifest records."""
    return dataclasses.asdict(cfg)


def replace(cfg: C, **changes: Any) -> C:
    """``dataclasses.replace`` with dotted keys for nested configs: ``replace(cfg, **{"depth.source": "sensor"})``."""
    top: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        head, _, rest = key.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            top[head] = value
    names = {f.name for f in dataclasses.fields(cfg)}  # type: ignore[arg-type]
    for head in [*top, *nested]:
        if head not in names:
            raise InputError(f"unknown option {head!r}; known: {', '.join(sorted(names))}")
    for head, sub in nested.items():
        top[head] = replace(getattr(cfg, head), **sub)
    return dataclasses.replace(cfg, **top)  # type: ignore[type-var]


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """``"720x480"`` (``WIDTHxHEIGHT``, pixels, ``x`` or ``X``) -> (720, 480); each side > 0.

    The one parser of image sizes; ``option`` names the option in the error.
    """
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m:
        raise InputError(f"{option} must be WIDTHxHEIGHT (two whole numbers, e.g. 720x480); got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if w <= 0 or h <= 0:
        raise InputError(f"{option} {text!r}: width and height must be positive")
    return w, h


def format_size(width: int, height: int) -> str:
    """(720, 480) -> ``"720x480"`` (what :func:`parse_size` reads)."""
    return f"{width}x{height}"
