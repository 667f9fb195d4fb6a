"""Pydantic base for the JSON parts of the formats: unknown keys are errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from hoicap.errors import FormatError

M = TypeVar("M", bound="Strict")


class Strict(BaseModel):
    """A JSON object whose keys are all known (a misspelt key is an error, not ignored)."""

    model_config = ConfigDict(extra="forbid", frozen=False, validate_assignment=True)


def parse_model(cls: type[M], path: Path, data: Any) -> M:
    """Validate ``data`` as ``cls``; the first problem becomes a :class:`FormatError` naming the field."""
    try:
        return cls.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        field = ".".join(str(p) for p in err["loc"]) or None
        msg = err["msg"]
        if err["type"] == "missing":
            msg = "missing"
        elif err["type"] == "extra_forbidden":
            msg = "unknown field (misspelt, or written by another tool)"
        raise FormatError(path, msg, field) from None
