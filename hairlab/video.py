"""Streaming video input and H.264 output with PyAV; numbered image sequences as footage.

Frames stream through: a :class:`VideoReader` never holds more than the frame
being decoded. Frame indices are 0-based and derived from presentation
timestamps (``round(pts * fps)`` at the stream's nominal rate), so seeking is frame-accurate
and a frame the camera dropped is a gap in the indices (:meth:`VideoReader.frame_indices`,
:meth:`VideoReader.frame_times`, :attr:`VideoReader.frame_span`), never a shift of the frames
after it; :func:`write_video` writes such gaps (`indices`).

A camera's footage may also be a numbered image sequence (machine-vision cameras,
VFX pipelines): a printf pattern (``videos/cam0/cam0_%05d.png``) or a glob
(``videos/cam0/*.tif``). ``VideoReader(pattern)`` then gives an :class:`ImageSequence`
with the same interface, reading one image per frame when it is asked for; frame i
is the i-th number in order (the numbers may start anywhere, 1001 say), and its
time is ``i / fps`` at the capture's rate. PNG, TIFF and JPEG at 8 or 16 bits, and
EXR where the installed OpenCV reads it; :func:`sequence_problems` tells missing or
duplicate numbers and sizes that differ.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
from fractions import Fraction
from pathlib import Path
from typing import Iterable, Iterator

import av
import numpy as np

from .errors import HairlabError

__all__ = ["VideoReader", "ImageSequence", "write_video", "write_image_sequence", "fps_fraction", "is_sequence",
           "sequence_problems", "footage_stamp"]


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

    def __new__(cls, path: str | os.PathLike = "", *args, **kwargs):
        """A video's reader, or an :class:`ImageSequence` for a printf pattern or a glob."""
        if cls is VideoReader and is_sequence(path):
            return super().__new__(ImageSequence)
        return super().__new__(cls)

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
        self._indices: np.ndarray | None = None
        self._packet_count: int | None = None
        self._decoding = 0  # frames() generators under way (the container is theirs)

    # -- properties -------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self._stream.codec_context.width, self._stream.codec_context.height

    @property
    def _rate(self):
        # the nominal rate: a video with dropped frames has a lower average rate (frames / duration)
        return self._stream.guessed_rate or self._stream.average_rate

    @property
    def fps(self) -> float:
        """Frames per second the container states (its nominal rate; NaN if it states none)."""
        rate = self._rate
        return float(rate) if rate else float("nan")

    def frame_indices(self) -> np.ndarray:
        """(N,) int: the index of every frame the file holds, from its presentation timestamp, in order.

        Read from the packets without decoding. A dropped frame is a missing index:
        ``[0, 1, 2, 4, 5]`` is a video whose frame 3 was dropped.
        """
        if self._indices is None:
            self._scan_packets()
        return self._indices

    def _scan_packets(self) -> None:
        """One pass over the packets (no decoding): the frame indices and the count of packets with data."""
        start = self._stream.start_time or 0
        rate, tb = float(self._rate), self._stream.time_base
        pts, n = [], 0
        # this reader's own container unless frames() is reading it (every decode seeks first): opening
        # another costs as much as reading the packets of a short video
        with contextlib.nullcontext(self._container) if not self._decoding else av.open(str(self.path)) as c:
            for p in _packets(c):
                if p.size:
                    n += 1
                    if p.pts is not None:
                        pts.append(p.pts)
        t = (np.asarray(pts, dtype=np.int64) - start) * float(tb)
        self._indices = np.unique(np.rint(t * rate).astype(np.int64))
        self._packet_count = n

    def frame_times(self) -> np.ndarray:
        """(N,) float: the presentation time (seconds from the first frame) of every frame, in order."""
        return self.frame_indices() / float(self._rate)

    @property
    def frame_span(self) -> int:
        """Frame indices the video spans: its last frame's index + 1 (its frame count when none was dropped;
        never fewer than the frames its container promises, so a file cut short still says how long it was)."""
        idx = self.frame_indices()
        return max(int(idx[-1]) + 1 if len(idx) else 0, self.frame_count)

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
        return int(round(float(t) * float(self._rate)))

    def frames(self, start: int = 0, stop: int | None = None, *, format: str = "rgb24"
               ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, image)`` for frames ``start <= index < stop``.

        Parameters
        ----------
        start, stop : int
            Frame range; `stop` defaults to the end.
        format : str or None
            PyAV pixel format of the returned arrays (``"rgb24"`` gives (H, W, 3) uint8);
            ``"rgb"`` the frame at its full precision (a video's: uint8 RGB; an image
            sequence's 16-bit or float frames: float32 in 8-bit levels, see
            :class:`ImageSequence`); None yields the decoded ``av.VideoFrame`` itself,
            unconverted (for callers that skip most frames: conversion costs about as much
            as decoding).
        """
        if format == "rgb":
            format = "rgb24"
        i = None
        self._decoding += 1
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
                if stop is not None and i == stop - 1:  # the range's last frame: decode no frame past it
                    break
        except av.FFmpegError as exc:
            where = "" if i is None else f" after frame {i}"
            raise HairlabError(self.path, f"decoding failed{where} ({_reason(exc)})") from None
        finally:
            self._decoding -= 1

    def _seek(self, index: int) -> None:
        rate = self._rate
        start = self._stream.start_time or 0
        pts = start + int(round(index / float(rate) / float(self._stream.time_base)))
        # seek lands on the keyframe at or before pts; frames() decodes forward from there
        self._container.seek(pts, stream=self._stream, backward=True, any_frame=False)

    def read(self, index: int, *, format: str = "rgb24") -> np.ndarray:
        """The frame at `index` (frame-accurate; IndexError for a dropped frame)."""
        for i, img in self.frames(index, index + 1, format=format):
            if i == index:
                return img
        if 0 <= index < self.frame_span:
            raise IndexError(f"{self.path}: frame {index} was dropped (no frame has its timestamp)")
        raise IndexError(f"{self.path}: frame {index} out of range (0..{self.frame_span - 1})")

    def can_read(self, index: int) -> bool:
        """True if frame `index` decodes (the cheap check that a video is not cut short)."""
        # frames no other frame refers to are skipped on the way (the check's cost is most of a decode
        # of the video when its last keyframe is the first), all from the target frame on are decoded
        cc = self._stream.codec_context
        try:
            if not 0 <= index < self.frame_span:  # by timestamps: a dropped frame leaves a gap
                return False
            self._seek(index) if index > 0 else self._container.seek(0)
            cc.skip_frame = "NONREF"
            skipping = True
            for packet in self._container.demux(self._stream):
                if skipping and (packet.pts is None or self._index_of(packet) >= index):
                    cc.skip_frame, skipping = "DEFAULT", False
                for frame in packet.decode():
                    if self._index_of(frame) == index:
                        return True
            return False
        except (av.FFmpegError, HairlabError, IndexError):
            return False
        finally:
            cc.skip_frame = "DEFAULT"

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
        if self._packet_count is None:
            self._scan_packets()
        return self._packet_count

    def close(self) -> None:
        """Close the file."""
        self._container.close()

    def __enter__(self) -> "VideoReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------
# image sequences
# ---------------------------------------------------------------------------
_PRINTF = re.compile(r"%(0?)(\d*)d")
_GLOB = re.compile(r"[*?\[]")
#: image formats an image sequence may hold (EXR only where the installed OpenCV reads it)
SEQUENCE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".exr")


def is_sequence(path: str | os.PathLike) -> bool:
    """True if `path` names an image sequence: a printf pattern (``%05d``, ``%d``) or a glob (``*``, ``?``, ``[``)."""
    name = Path(path).name
    return bool(_PRINTF.search(name) or _GLOB.search(name))


def _sequence_files(pattern: Path) -> list[tuple[int, Path]]:
    """(frame number, file) of every file the pattern matches, in number order (duplicates kept)."""
    name = pattern.name
    m = _PRINTF.search(name)
    if m:
        width = m.group(2)
        digits = rf"\d{{{int(width)}}}" if m.group(1) and width else r"\d+"
        rx = re.compile(re.escape(name[:m.start()]) + f"({digits})" + re.escape(name[m.end():]) + "$")
        candidates = glob.glob(glob.escape(str(pattern.parent)) + "/" + glob.escape(name[:m.start()]) + "*"
                               + glob.escape(name[m.end():]))
        found = [(int(r.group(1)), Path(c)) for c in candidates if (r := rx.match(Path(c).name))]
    else:
        found = []
        for c in glob.glob(str(pattern)):
            digits = re.findall(r"\d+", Path(c).stem)
            if digits:
                found.append((int(digits[-1]), Path(c)))
    return sorted(found, key=lambda nf: (nf[0], nf[1].name))


def _to_rgb(img: np.ndarray, path: Path) -> np.ndarray:
    """An image as OpenCV reads it (BGR, BGRA, grey) -> (H, W, 3) RGB of the same dtype."""
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.shape[2] == 4:
        img = img[..., :3]
    elif img.shape[2] != 3:
        raise HairlabError(path, f"has {img.shape[2]} channels (expected 1, 3 or 4)")
    return np.ascontiguousarray(img[..., ::-1])


def to_levels(rgb: np.ndarray) -> np.ndarray:
    """A frame in 8-bit levels at its full precision: uint8 as it is, 16-bit and float as float32.

    16-bit frames are divided by 257 (65535 -> 255), float frames (EXR, float TIFF) scaled by
    255 (1.0 -> 255) without a transfer function: hairlab's thresholds are in 8-bit levels.
    """
    if rgb.dtype == np.uint8:
        return rgb
    if rgb.dtype == np.uint16:
        return rgb.astype(np.float32) * np.float32(1 / 257)
    return rgb.astype(np.float32) * np.float32(255)


class _SequenceFrame:
    """One frame of an image sequence, read when converted (the stand-in for ``av.VideoFrame``)."""

    def __init__(self, sequence: "ImageSequence", index: int):
        self.sequence, self.index = sequence, index

    def to_ndarray(self, format: str = "rgb24") -> np.ndarray:
        return self.sequence.read(self.index, format=format)


class ImageSequence(VideoReader):
    """A numbered image sequence read like a video (see the module's docstring).

    Parameters
    ----------
    path : path-like
        A printf pattern (``cam0_%05d.png``) or a glob (``cam0_*.png``).

    Frames are read one file at a time, on demand; nothing is held. ``read(i,
    format="rgb24")`` gives (H, W, 3) uint8 (16-bit rounded to 8, float clipped to
    [0, 1]); ``format="rgb"`` the full precision (:func:`to_levels`).

    Raises
    ------
    HairlabError
        If no file matches, or the images are not of a kind hairlab reads.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._files = _sequence_files(self.path)
        if not self._files:
            raise HairlabError(self.path, "image sequence: no file matches this pattern")
        suffix = self._files[0][1].suffix.lower()
        if suffix not in SEQUENCE_SUFFIXES:
            raise HairlabError(self.path, f"image sequence of {suffix or 'extensionless'} files "
                                          f"(hairlab reads {', '.join(SEQUENCE_SUFFIXES)})")
        if suffix == ".exr":
            os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
            import cv2

            if not cv2.haveImageReader(str(self._files[0][1])):
                raise HairlabError(self.path, "image sequence of EXR files, which the installed OpenCV cannot read "
                                              "(convert them to 16-bit TIFF or PNG)")
        first = self._imread(0)
        self._size = (int(first.shape[1]), int(first.shape[0]))
        self._dtype = first.dtype

    @property
    def numbers(self) -> list[int]:
        """The frame number of each file, in order (frame i is file i)."""
        return [n for n, _ in self._files]

    @property
    def files(self) -> list[Path]:
        """The image files, in frame order."""
        return [f for _, f in self._files]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the first image."""
        return self._size

    @property
    def dtype(self) -> np.dtype:
        """The first image's sample type (uint8, uint16 or float32)."""
        return self._dtype

    @property
    def fps(self) -> float:
        """An image sequence has no rate of its own: the capture's ``fps`` gives its timing."""
        return float("nan")

    @property
    def frame_count(self) -> int:
        """Number of frames: the image files."""
        return len(self._files)

    def frame_indices(self) -> np.ndarray:
        """(N,) int: ``0 .. N-1`` (frame i is the i-th file; missing numbers are problems, not gaps)."""
        return np.arange(self.frame_count)

    def frame_times(self) -> np.ndarray:
        """An image sequence has no timestamps: NaN for every frame (the capture's ``fps`` gives its timing)."""
        return np.full(self.frame_count, np.nan)

    @property
    def frame_span(self) -> int:
        """The number of frames."""
        return self.frame_count

    def _imread(self, index: int) -> np.ndarray:
        import cv2

        f = self._files[index][1]
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise HairlabError(f, "image cannot be read (damaged, empty, or not an image)")
        if img.dtype not in (np.uint8, np.uint16, np.float32, np.float16):
            raise HairlabError(f, f"image samples of type {img.dtype} (hairlab reads 8 and 16 bits and float)")
        return img

    def frames(self, start: int = 0, stop: int | None = None, *, format: str | None = "rgb24"
               ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(index, image)`` for frames ``start <= index < stop``, one file read per frame."""
        stop = self.frame_count if stop is None else min(stop, self.frame_count)
        for i in range(max(start, 0), stop):
            yield i, (_SequenceFrame(self, i) if format is None else self.read(i, format=format))

    def read(self, index: int, *, format: str | None = "rgb24") -> np.ndarray:
        """The frame at `index`; ``format``: ``"rgb24"`` (uint8), ``"rgb"`` (full precision) or None."""
        if not 0 <= index < self.frame_count:
            raise IndexError(f"{self.path}: frame {index} out of range (0..{self.frame_count - 1})")
        if format is None:
            return _SequenceFrame(self, index)
        rgb = _to_rgb(self._imread(index), self._files[index][1])
        if format == "rgb":
            return to_levels(rgb)
        if format != "rgb24":
            raise ValueError(f"format: an image sequence gives 'rgb24', 'rgb' or None, got {format!r}")
        if rgb.dtype == np.uint8:
            return rgb
        if rgb.dtype == np.uint16:
            return ((rgb.astype(np.uint32) + 128) // 257).astype(np.uint8)
        return np.clip(rgb.astype(np.float32) * 255 + 0.5, 0, 255).astype(np.uint8)

    def can_read(self, index: int) -> bool:
        """Whether frame `index`'s file reads as an image."""
        try:
            self._imread(index)
            return True
        except (HairlabError, IndexError):
            return False

    def count_decodable(self) -> int:
        """Files that read as images (``hairlab check --deep``)."""
        return sum(self.can_read(i) for i in range(self.frame_count))

    def count_packets(self) -> int:
        """The files (a sequence's "packets", as :meth:`VideoReader.count_packets`)."""
        return self.frame_count

    def close(self) -> None:
        """Nothing to close: each frame's file is read and closed on its own."""


def sequence_problems(seq: ImageSequence, *, deep: bool = False) -> list[str]:
    """Problems of an image sequence: missing or duplicate frame numbers, sizes or sample types that differ.

    The cheap check reads the header of every file (its size and type); `deep` decodes every image.
    """
    import cv2

    out = []
    nums = np.array(seq.numbers)
    dup = np.unique(nums[1:][np.diff(nums) == 0])
    if len(dup):
        names = [f.name for n, f in seq._files if n == dup[0]]
        out.append(f"frame number(s) {_ranges(dup)} appear more than once ({' and '.join(names)})")
    missing = np.setdiff1d(np.arange(nums.min(), nums.max() + 1), nums)
    if len(missing):
        out.append(f"frame number(s) {_ranges(missing)} missing between {nums.min()} and {nums.max()}")
    for _, f in seq._files:
        if deep:
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if img is None:
                out.append(f"{f.name}: cannot be read as an image")
                continue
            w, h, dtype = img.shape[1], img.shape[0], img.dtype
        else:
            hdr = _header(f)
            if hdr is None:
                out.append(f"{f.name}: cannot be read as an image")
                continue
            (w, h), dtype = hdr
        if (w, h) != seq.size:
            out.append(f"{f.name}: size {w}x{h} differs from the first image's {seq.size[0]}x{seq.size[1]}")
        elif dtype is not None and dtype != seq.dtype:
            out.append(f"{f.name}: {dtype} samples, the first image has {seq.dtype}")
    return out


def _header(f: Path):
    """((width, height), dtype or None) from a PNG's header without decoding it, else by reading the image."""
    import cv2

    if f.suffix.lower() == ".png":
        with open(f, "rb") as fh:
            head = fh.read(26)
        if len(head) == 26 and head[:8] == b"\x89PNG\r\n\x1a\n":
            w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
            return (w, h), {8: np.dtype(np.uint8), 16: np.dtype(np.uint16)}.get(head[24])
        return None
    img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
    return None if img is None else ((img.shape[1], img.shape[0]), img.dtype)


def _ranges(values) -> str:
    """[3, 4, 5, 9] -> '3-5, 9' (at most five runs shown)."""
    values = [int(v) for v in values]
    runs, start = [], values[0]
    for a, b in zip(values, values[1:] + [None]):
        if b != a + 1:
            runs.append(f"{start}" if start == a else f"{start}-{a}")
            start = b
    more = f" and {len(runs) - 5} more" if len(runs) > 5 else ""
    return ", ".join(runs[:5]) + more


def footage_stamp(path: str | os.PathLike) -> tuple[int, int, float]:
    """(files, bytes, newest modification time) of a video or an image sequence: what changes when it does."""
    if is_sequence(path):
        files = [f for _, f in _sequence_files(Path(path))]
        st = [f.stat() for f in files]
        return len(st), sum(x.st_size for x in st), max((x.st_mtime for x in st), default=0.0)
    st = Path(path).stat()
    return 1, st.st_size, st.st_mtime


def write_image_sequence(pattern: str | os.PathLike, frames: Iterable[np.ndarray], *, start: int = 0) -> int:
    """Write RGB frames as a numbered image sequence (PNG, TIFF, JPEG), each file atomically.

    Parameters
    ----------
    pattern : path-like
        A printf pattern, ``videos/cam0/cam0_%05d.png``; the folder is made.
    frames : iterable of (H, W, 3) uint8 or uint16 arrays
        Streamed; 16-bit frames need PNG or TIFF.
    start : int
        Number of the first file.

    Returns
    -------
    int
        Number of frames written.
    """
    import cv2

    from .io import atomic_path

    pattern = Path(pattern)
    if not _PRINTF.search(pattern.name):
        raise ValueError(f"pattern: expected a printf pattern such as cam0_%05d.png, got {pattern.name}")
    pattern.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    for img in frames:
        path = pattern.parent / (pattern.name % (start + n))
        with atomic_path(path, suffix=".tmp" + path.suffix) as tmp:  # OpenCV picks the format by extension
            if not cv2.imwrite(str(tmp), np.ascontiguousarray(img[..., ::-1])):
                raise ValueError(f"pattern: OpenCV cannot write {img.dtype} images as {path.suffix}")
        n += 1
    return n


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
                preset: str = "medium", indices: Iterable[int] | None = None) -> int:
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
    indices : iterable of int, optional
        Each frame's index (increasing), which sets its presentation timestamp: a missing
        index is a dropped frame, as a camera that dropped it would write (default 0, 1, 2, ...).

    Returns
    -------
    int
        Number of frames written.
    """
    from .io import atomic_path

    rate = fps_fraction(fps)
    index = iter(indices) if indices is not None else None
    last = -1
    n = 0
    with atomic_path(path) as tmp:
        with av.open(str(tmp), mode="w", format="mp4") as out:
            stream = out.add_stream("libx264", rate=rate)
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": str(crf), "preset": preset}
            for img in frames:
                if n == 0:
                    stream.height, stream.width = img.shape[:2]
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
                if index is not None:
                    i = int(next(index))
                    if i <= last:
                        raise ValueError(f"indices: must increase, got {i} after {last}")
                    frame.pts, frame.time_base, last = i, 1 / rate, i
                for packet in stream.encode(frame):
                    out.mux(packet)
                n += 1
            for packet in stream.encode():
                out.mux(packet)
    return n
