"""hoicap: capture-to-condition toolkit for hand-object-interaction video.

``hoicap.load(path)`` reads any of the three on-disk formats.
"""

from __future__ import annotations

__version__ = "0.1.0"

from hoicap.formats.load import load  # noqa: E402

__all__ = ["__version__", "load"]
