"""Array-likes napari reads frame by frame: a video decoded on demand, and its stripe regions.

napari asks a layer for one time point at a time (``data[t]``); these objects
decode (or detect) just that frame, keep the last few in a small cache, and
decode forward without seeking while frames come in order (playback).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from hairlab.config import DetectConfig
from hairlab.detect import background_plate, dye_labels
from hairlab.video import VideoReader

__all__ = ["VideoArray", "StripeLabels", "full_resolution"]


class _FrameSource:
    """Frames of something, by index, with an LRU cache; subclasses say how to make one."""

    def __init__(self, n_frames: int, frame_shape: tuple, dtype, cache: int):
        self.shape = (n_frames, *frame_shape)
        self.dtype = np.dtype(dtype)
        self.ndim = len(self.shape)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_size = cache

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def _make(self, index: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def frame(self, index: int) -> np.ndarray:
        index = int(index)
        if index < 0:
            index += self.shape[0]
        if not 0 <= index < self.shape[0]:
            raise IndexError(f"frame {index} out of range (0..{self.shape[0] - 1})")
        if index in self._cache:
            self._cache.move_to_end(index)
            return self._cache[index]
        img = self._make(index)
        self._cache[index] = img
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return img

    def __getitem__(self, key):
        key = key if isinstance(key, tuple) else (key,)
        first, rest = key[0], key[1:]
        if isinstance(first, (int, np.integer)):
            return self.frame(first)[rest] if rest else self.frame(first)
        idx = range(*first.indices(self.shape[0])) if isinstance(first, slice) else np.asarray(first).ravel()
        stack = np.stack([self.frame(i) for i in idx]) if len(idx) else np.empty((0, *self.shape[1:]), self.dtype)
        return stack[(slice(None), *rest)]

    def __array__(self, dtype=None, copy=None):
        # napari never needs the whole video; refusing keeps a stray np.asarray from decoding it all
        raise TypeError("a lazily decoded video has no whole-array form; index it by frame")


def _frames_for(nbytes: int, budget: int, lo: int = 4, hi: int = 64) -> int:
    return int(np.clip(budget // max(nbytes, 1), lo, hi))


class VideoArray(_FrameSource):
    """A video as a read-only (F, H, W, 3) uint8 array; frames decoded on demand (PyAV, frame-accurate).

    Keeps the last frames up to `cache_mb` (at least 4; 15 frames at 1920x1080). A
    frame up to `skip_ahead` frames past the last one decoded is reached by decoding
    forward (no seek back to the keyframe; frames in between are not converted).
    """

    def __init__(self, path, *, cache: int | None = None, cache_mb: float = 96, skip_ahead: int = 48):
        self.path = path
        self._reader = VideoReader(path)
        w, h = self._reader.size
        cache = cache if cache is not None else _frames_for(w * h * 3, int(cache_mb * 2**20))
        super().__init__(self._reader.frame_count, (h, w, 3), np.uint8, cache)
        self.skip_ahead = skip_ahead
        self._gen = None
        self._gen_next = -1

    def _make(self, index: int) -> np.ndarray:
        if self._gen is None or not self._gen_next <= index <= self._gen_next + self.skip_ahead:
            self._gen = self._reader.frames(index, format=None)  # seek once, then decode forward
        try:
            while True:
                i, frame = next(self._gen)
                if i >= index:
                    break
        except StopIteration:
            self._gen = None
            raise IndexError(f"{self.path}: frame {index} could not be decoded") from None
        self._gen_next = i + 1
        return frame.to_ndarray(format="rgb24")


class StripeLabels(_FrameSource):
    """The detected stripe regions of a video, (F, H, W) uint8: 0 none, 1 red, 2 green, 3 blue."""

    def __init__(self, video: VideoArray, *, background=None, options: DetectConfig = DetectConfig(),
                 cache: int | None = None, color_model=None):
        """`background`: a plate, or the path of an empty-backdrop video (read on first use);
        `color_model`: the camera's :class:`hairlab.detect.ColorModel`, as detection used it."""
        h, w = video.shape[1:3]
        super().__init__(video.shape[0], (h, w), np.uint8, cache or max(video._cache_size, 4))
        self.video, self.options, self.color_model = video, options, color_model
        self._background = background

    @property
    def background(self) -> np.ndarray | None:
        if self._background is not None and not isinstance(self._background, np.ndarray):
            self._background = background_plate(self._background)
        return self._background

    def _make(self, index: int) -> np.ndarray:
        return dye_labels(self.video.frame(index), background=self.background, options=self.options,
                          color_model=self.color_model)


def full_resolution(layer):
    """The full-resolution data of a layer, multiscale or not."""
    return layer.data[0] if getattr(layer, "multiscale", False) else layer.data
