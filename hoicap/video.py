"""Video files through PyAV (FFmpeg): frame-accurate reading with container timestamps, and writing.

Reading keeps one decoder open and decodes forward; asking for an earlier frame
re-opens the file. Timestamps come from the container (``pts * time_base``), so
variable frame rate is reported as it is, not assumed constant.
"""

from __future__ import annotations

from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from hoicap.errors import FormatError, InputError, NotFoundError


def _open(path: Path) -> Any:
    import av

    if not path.is_file():
        raise NotFoundError(path, "video file")
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, UnicodeDecodeError) as e:  # UnicodeDecodeError: corrupt metadata strings
        raise FormatError(path, f"cannot be opened as a video ({e})") from None
    if not container.streams.video:
        container.close()
        raise FormatError(path, "has no video stream")
    ctx = container.streams.video[0].codec_context
    if ctx is None or ctx.width * ctx.height > _max_pixels():
        container.close()
        raise FormatError(path, "has no decodable video stream" if ctx is None else
                          f"declares {ctx.width}x{ctx.height} frames, more than the {_max_pixels()} pixels "
                          "(8192x8192) a frame may have; corrupt, or resize it")
    return container


def _max_pixels() -> int:
    from hoicap.io import MAX_IMAGE_PIXELS

    return MAX_IMAGE_PIXELS


class VideoReader:
    """Sequential, frame-indexed reader of one video file (RGB uint8 frames)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._container: Any = None
        self._iter: Iterator[Any] | None = None
        self._next = 0
        c = _open(self.path)
        stream = c.streams.video[0]
        self.width = int(stream.codec_context.width)
        self.height = int(stream.codec_context.height)
        self.fps = float(stream.average_rate) if stream.average_rate else None
        c.close()

    def _restart(self) -> None:
        self.close()
        self._container = _open(self.path)
        stream = self._container.streams.video[0]
        stream.thread_type = "AUTO"
        self._iter = self._container.decode(stream)
        self._next = 0

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(timestamp_ns, rgb [H, W, 3] uint8)`` for every frame, in order."""
        import av

        c = _open(self.path)
        try:
            stream = c.streams.video[0]
            stream.thread_type = "AUTO"
            try:
                for frame in c.decode(stream):
                    yield _timestamp_ns(frame), frame.to_ndarray(format="rgb24")
            except av.error.FFmpegError as e:
                raise FormatError(self.path, f"decoding failed ({e}); the file is truncated or corrupt") from None
        finally:
            c.close()

    def timestamps_ns(self) -> np.ndarray:
        """Container timestamps of every frame, int64 ns [F] (demuxes without decoding images)."""
        c = _open(self.path)
        try:
            stream = c.streams.video[0]
            ts = [int(p.pts * p.time_base * 1_000_000_000) for p in c.demux(stream)
                  if p.pts is not None and p.size > 0]
        finally:
            c.close()
        return np.sort(np.asarray(ts, dtype=np.int64))

    def frame(self, index: int) -> np.ndarray:
        """RGB uint8 [H, W, 3] of the ``index``-th decoded frame."""
        import av

        if index < 0:
            raise InputError(f"frame index must be >= 0, got {index}")
        if self._iter is None or index < self._next:
            self._restart()
        assert self._iter is not None
        try:
            while True:
                frame = next(self._iter)
                self._next += 1
                if self._next - 1 == index:
                    return frame.to_ndarray(format="rgb24")
        except StopIteration:
            raise InputError(f"{self.path} has only {self._next} frames; frame {index} does not exist") from None
        except av.error.FFmpegError as e:
            raise FormatError(self.path, f"decoding failed ({e}); the file is truncated or corrupt") from None

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = None
            self._iter = None

    def __del__(self) -> None:
        self.close()


def _timestamp_ns(frame: Any) -> int:
    if frame.pts is None or frame.time_base is None:
        return -1
    return int(Fraction(frame.pts) * frame.time_base * 1_000_000_000)


def write_video(path: str | Path, frames: np.ndarray | list[np.ndarray], fps: float, crf: int = 18) -> None:
    """Encode RGB uint8 frames [T, H, W, 3] as H.264 MP4 (yuv420p; odd sizes are padded by one pixel).

    Written to a temporary file and renamed, so a crash leaves no half-written video.
    """
    import os
    import tempfile

    import av

    path = Path(path)
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise InputError("no frames to write")
    H, W = frames[0].shape[:2]
    for f in frames:
        if f.shape != (H, W, 3) or f.dtype != np.uint8:
            raise InputError(f"every frame must be uint8 [{H}, {W}, 3], got {f.dtype} {f.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix or ".mp4", dir=path.parent)
    os.close(fd)
    try:
        with av.open(tmp, mode="w") as c:
            stream = c.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
            stream.width, stream.height = W + W % 2, H + H % 2
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": str(crf), "preset": "medium"}
            for f in frames:
                if W % 2 or H % 2:
                    f = np.pad(f, ((0, H % 2), (0, W % 2), (0, 0)), mode="edge")
                f = np.ascontiguousarray(f)  # from_ndarray gets C order, not a strided view (torch's permute)
                for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                    c.mux(packet)
            for packet in stream.encode():
                c.mux(packet)
        from hoicap.io import _FILE_MODE

        os.chmod(tmp, _FILE_MODE)  # mkstemp's 0600 would hide the video from the rest of a lab's group
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_video(path: str | Path) -> np.ndarray:
    """All frames of a video as RGB uint8 [T, H, W, 3]."""
    frames = [f for _, f in VideoReader(path).frames()]
    if not frames:
        raise FormatError(path, "holds no frames")
    return np.stack(frames)
