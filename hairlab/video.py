"""Streaming video input and H.264 output with PyAV.

Frames stream through: a :class:`VideoReader` never holds more than the frame
being decoded. Frame indices are 0-based and derived from presentation
timestamps, so seeking is frame-accurate.
"""

from __future__ import annotations

import os
from fractions import Fraction
from pathlib import Path
from typing import Iterable, Iterator

import av
import numpy as np

from .errors import HairlabError

__all__ = ["VideoReader", "write_video", "fps_fraction"]


def fps_fraction(fps: float) -> Fraction:
    """The exact rate for common NTSC rates (29.97 -> 30000/1001), else a close fraction."""
    for base in (24, 30, 60, 120):
        if abs(fps - base * 1000 / 1001) < 0.005:
            return Fraction(base * 1000, 1001)
    return Fraction(fps).limit_denominator(1001)


class VideoReader:
    """Read frames of one video, sequentially or by index.

    Parameters
    ----------
    path : path-like
        The video file.

    Raises
    ------
    HairlabError
        If the file is missing, unreadable or has no video stream.

    Examples
    --------
    >>> with VideoReader("videos/cam0.mp4") as video:           # doctest: +SKIP
    ...     for index, rgb in video.frames():
    ...         ...
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.is_file():
            raise HairlabError(self.path, "video file not found")
        try:
            self._container = av.open(str(self.path))
        except (av.FFmpegError, OSError, ValueError) as exc:
            raise HairlabError(self.path, f"not a readable video ({_reason(exc)})") from None
        if not self._container.streams.video:
            self._container.close()
            raise HairlabError(self.path, "contains no video stream")
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        self._frame_count: int | None = None

    # -- properties -------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self._stream.codec_context.width, self._stream.codec_context.height

    @property
    def fps(self) -> float:
        rate = self._stream.average_rate or self._stream.guessed_rate
        return float(rate) if rate else float("nan")

    @property
    def frame_count(self) -> int:
        """Number of frames (from the container, else by counting packets without decoding)."""
        if self._frame_count is None:
            n = int(self._stream.frames or 0)
            if n <= 0:
                with av.open(str(self.path)) as c:
                    n = sum(1 for p in c.demux(c.streams.video[0]) if p.size)
            self._frame_count = n
        return self._frame_count

    def __len__(self) -> int:
        return self.frame_count

    # -- decoding ---------------------------------------------------------
    def _index_of(self, frame: av.VideoFrame) -> int:
        start = self._stream.start_time or 0
        t = (frame.pts - start) * self._stream.time_base
        return int(round(float(t) * float(self._stream.average_rate or self._stream.guessed_rate)))

    def frames(self, start: int = 0, stop: int | None = None, *, format: str = "rgb24") -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, image)`` for frames ``start <= index < stop``.

        Parameters
        ----------
        start, stop : int
            Frame range; `stop` defaults to the end.
        format : str or None
            PyAV pixel format of the returned arrays (``"rgb24"`` gives (H, W, 3) uint8);
            None yields the decoded ``av.VideoFrame`` itself, unconverted (for callers that
            skip most frames: conversion costs about as much as decoding).
        """
        i = None
        try:
            if start > 0:
                self._seek(start)
            else:
                self._container.seek(0)
            for frame in self._container.decode(self._stream):
                i = self._index_of(frame)
                if i < start:
                    continue
                if stop is not None and i >= stop:
                    break
                yield i, (frame if format is None else frame.to_ndarray(format=format))
        except av.FFmpegError as exc:
            where = "" if i is None else f" after frame {i}"
            raise HairlabError(self.path, f"decoding failed{where} ({_reason(exc)})") from None

    def _seek(self, index: int) -> None:
        rate = self._stream.average_rate or self._stream.guessed_rate
        start = self._stream.start_time or 0
        pts = start + int(round(index / float(rate) / float(self._stream.time_base)))
        # seek lands on the keyframe at or before pts; frames() decodes forward from there
        self._container.seek(pts, stream=self._stream, backward=True, any_frame=False)

    def read(self, index: int, *, format: str = "rgb24") -> np.ndarray:
        """The frame at `index` (frame-accurate)."""
        for i, img in self.frames(index, index + 1, format=format):
            if i == index:
                return img
        raise IndexError(f"{self.path}: frame {index} out of range (0..{self.frame_count - 1})")

    def can_read(self, index: int) -> bool:
        """True if frame `index` decodes (the cheap check that a video is not cut short)."""
        try:
            self.read(index, format=None)
            return True
        except (HairlabError, IndexError):
            return False

    def count_decodable(self) -> int:
        """Frames that decode, counted by decoding every packet, past damaged ones (``hairlab check --deep``)."""
        n = 0
        with av.open(str(self.path)) as c:
            for packet in _packets(c):  # the last one (no data) flushes the decoder
                try:
                    n += len(packet.decode())
                except av.FFmpegError:
                    continue
        return n

    def count_packets(self) -> int:
        """Video packets with data that the file holds (without decoding them)."""
        with av.open(str(self.path)) as c:
            return sum(bool(p.size) for p in _packets(c))

    def close(self) -> None:
        self._container.close()

    def __enter__(self) -> "VideoReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _packets(container) -> Iterator:
    """The video packets of an open container, up to the first it cannot read."""
    packets = container.demux(container.streams.video[0])
    while True:
        try:
            yield next(packets)
        except (StopIteration, av.FFmpegError):
            return


def _reason(exc: Exception) -> str:
    """FFmpeg's words for an error, without its raw error number."""
    return getattr(exc, "strerror", None) or str(exc)


def write_video(path: str | os.PathLike, frames: Iterable[np.ndarray], fps: float, *, crf: int = 16,
                preset: str = "medium") -> int:
    """Encode RGB frames to an H.264 (yuv420p) MP4, atomically.

    Parameters
    ----------
    path : path-like
        Output ``.mp4``.
    frames : iterable of (H, W, 3) uint8 arrays
        Streamed; never held together.
    fps : float
        Frame rate (29.97 is stored exactly as 30000/1001).
    crf : int
        x264 constant rate factor (lower is better quality).

    Returns
    -------
    int
        Number of frames written.
    """
    from .io import atomic_path

    n = 0
    with atomic_path(path) as tmp:
        with av.open(str(tmp), mode="w", format="mp4") as out:
            stream = out.add_stream("libx264", rate=fps_fraction(fps))
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": str(crf), "preset": preset}
            for img in frames:
                if n == 0:
                    stream.height, stream.width = img.shape[:2]
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
                for packet in stream.encode(frame):
                    out.mux(packet)
                n += 1
            for packet in stream.encode():
                out.mux(packet)
    return n
