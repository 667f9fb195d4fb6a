"""Exceptions of hoicap.

Every error a user can cause is one of these: the message names what is wrong
and how to fix it, in one line. They subclass the builtin exception a caller
would expect (``ValueError``, ``FileNotFoundError``, ``ImportError``), so code
that does not know hoicap can still catch them.
"""

from __future__ import annotations

from pathlib import Path


class HoicapError(Exception):
    """Base class: an error with a one-line, user-facing message."""


class FormatError(HoicapError, ValueError):
    """A file on disk does not hold a valid hoicap format.

    The message names the file and the field, e.g.
    ``clip.npz: field 'points': expected shape [T, 8192, 3], got (4, 100, 3)``.
    """

    def __init__(self, path: str | Path, message: str, field: str | None = None) -> None:
        self.path = Path(path)
        self.field = field
        where = f"{self.path}: field '{field}': " if field else f"{self.path}: "
        super().__init__(where + message)


class SchemaVersionError(FormatError):
    """A file was written by a newer hoicap than this reader knows."""


class InputError(HoicapError, ValueError):
    """A command-line or API argument is invalid."""


class NotFoundError(HoicapError, FileNotFoundError):
    """A path the user named does not exist."""

    def __init__(self, path: str | Path, what: str = "path", hint: str = "") -> None:
        self.path = Path(path)
        msg = f"{what} not found: {self.path}"
        super().__init__(msg + (f" ({hint})" if hint else ""))

    def __str__(self) -> str:  # FileNotFoundError's own __str__ would print errno fields
        return self.args[0]


class MissingDependencyError(HoicapError, ImportError):
    """An optional package or weight file is not installed; the message says how to get it."""

    def __init__(self, what: str, install: str) -> None:
        self.what = what
        self.install = install
        super().__init__(f"{what} is not available here; it needs `{install}`")


class DeviceError(HoicapError, RuntimeError):
    """A capture device is missing, busy or failed."""


def one_line(e: BaseException) -> str:
    """The error as one line for a user: a hoicap error's own message, another's prefixed by its type; a full
    disk says what to do (``hoicap`` prints this; a batch runner records it per item)."""
    import errno

    if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
        where = f" writing {e.filename}" if e.filename else ""
        return (f"the disk is full{where} ({e.strerror}); free some space and rerun the same command: finished "
                "work is kept (writes are atomic) and the run resumes")
    text = str(e).strip() or type(e).__name__
    first = text.splitlines()[0]
    return first if isinstance(e, HoicapError) else f"{type(e).__name__}: {first}"
