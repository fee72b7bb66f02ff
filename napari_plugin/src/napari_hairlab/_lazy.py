"""Array-likes napari reads frame by frame: a video decoded on demand, and its stripe regions.

napari asks a layer for one time point at a time (``data[t]``); these objects
decode (or detect) just that frame, keep the last few in a small cache, and
decode forward without seeking while frames come in order (playback).
"""

from __future__ import annotations

from collections import OrderedDict

import cv2
import numpy as np

from hairlab.config import DetectConfig
from hairlab.detect import background_plate, dye_labels
from hairlab.video import VideoReader

__all__ = ["VideoArray", "StripeLabels", "Mosaic", "mosaic_levels", "full_resolution", "outline_codes"]


def outline_codes(codes: np.ndarray, thickness: int) -> np.ndarray:
    """The borders of the regions of a code image, `thickness` px thick inside each region.

    The same outlines napari's ``Labels.contour`` draws, made once per cached tile instead of
    on every slice of the view (at 1920x1080 that was a fifth of a time-slider move).

    Parameters
    ----------
    codes : (H, W) uint8 array
        Region codes, 0 the background.
    thickness : int
        Border thickness in pixels (at least 1).

    Returns
    -------
    (H, W) uint8 array
        `codes` where another code is within `thickness` px (4-connected), else 0.
    """
    if not codes.size:
        return codes.copy()
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    # as napari: a pixel is a border if a higher code touches it or a lower one is within `thickness`
    # (4-connected); at the image's edge OpenCV pads with the extreme value, so the edge is no border
    hi = cv2.dilate(codes, cross)
    lo = cv2.erode(codes, cross, iterations=max(int(thickness), 1))
    return np.where(hi != lo, codes, 0).astype(codes.dtype, copy=False)


class _LRU(OrderedDict):
    """The last `size` items made, by key."""

    def __init__(self, size: int):
        super().__init__()
        self.size = size

    def get_or_make(self, key, make):
        if key in self:
            self.move_to_end(key)
            return self[key]
        value = self[key] = make()
        while len(self) > self.size:
            self.popitem(last=False)
        return value


class _FrameSource:
    """Frames of something, by index, with an LRU cache; subclasses say how to make one."""

    def __init__(self, n_frames: int, frame_shape: tuple, dtype, cache: int):
        self.shape = (n_frames, *frame_shape)
        self.dtype = np.dtype(dtype)
        self.ndim = len(self.shape)
        self._cache = _LRU(cache)

    def __len__(self) -> int:
        return self.shape[0]

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def clear(self) -> None:
        """Forget the cached frames (what they show changed, e.g. new colour models)."""
        self._cache.clear()

    def cached(self) -> list[int]:
        """The frames in the cache."""
        return list(self._cache)

    def _make(self, index: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def frame(self, index: int) -> np.ndarray:
        index = int(index)
        if index < 0:
            index += self.shape[0]
        if not 0 <= index < self.shape[0]:
            raise IndexError(f"frame {index} out of range (0..{self.shape[0] - 1})")
        return self._cache.get_or_make(index, lambda: self._make(index))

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
        super().__init__(video.shape[0], (h, w), np.uint8, cache or max(video._cache.size, 4))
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


class Mosaic:
    """Every camera's frame of one kind side by side, as one lazy (F, H, W[, 3]) array at 1/`factor` scale.

    napari shows all cameras as one layer per kind (one slice, one texture, one
    thumbnail instead of one per camera), and as a multiscale pyramid of these:
    at grid zoom it asks for the small levels, zoomed in for the visible part of the
    full one. Only the cameras a request overlaps are decoded (or detected).

    Parameters
    ----------
    sources : list of _FrameSource
        Per camera, its frames at full resolution ((F, h, w[, 3]) each).
    offsets : (C, 2) int array
        Row, column of each camera's top-left corner in the full-resolution mosaic;
        multiples of `factor`.
    shape : (int, int)
        Height, width of the full-resolution mosaic.
    factor : int
        Downsampling of this level (1 = full resolution).
    fill : int
        Value between the cameras.
    cache : int
        Downsampled camera frames kept.
    outline : int
        For region codes: show only the regions' borders, this many pixels of this level
        thick (:func:`outline_codes`); 0 shows the regions filled.
    """

    def __init__(self, sources, offsets, shape, *, factor: int = 1, fill: int = 0, cache: int = 64,
                 preview: bool = False, outline: int = 0):
        self.sources, self.factor, self.fill, self.preview = list(sources), int(factor), fill, preview
        self.outline = int(outline)
        self.offsets = np.asarray(offsets, int) // self.factor
        first = self.sources[0]
        self.dtype = first.dtype
        tail = tuple(first.shape[3:])
        h, w = (-(-int(v) // self.factor) for v in shape)
        self.shape = (first.shape[0], h, w, *tail)
        self.ndim = len(self.shape)
        self._tiles = _LRU(cache)

    __len__, size = _FrameSource.__len__, _FrameSource.size

    def clear(self) -> None:
        """Forget the cached tiles."""
        self._tiles.clear()

    def tile(self, camera: int, frame: int) -> np.ndarray | None:
        """Camera `camera`'s frame `frame` at this level's scale (cached); a preview level shows the nearest
        frame already decoded instead, or nothing (None), and never decodes."""
        if self.preview:
            cached = self.sources[camera].cached()
            if not cached:
                return None
            frame = min(cached, key=lambda i: abs(i - frame))
        return self._tiles.get_or_make((camera, int(frame)), lambda: self._scaled(self.sources[camera].frame(frame)))

    def _scaled(self, img: np.ndarray) -> np.ndarray:
        f = self.factor
        if img.ndim == 3:  # a picture: average, as a screen would show it
            return img if f == 1 else cv2.resize(img, (-(-img.shape[1] // f), -(-img.shape[0] // f)),
                                                 interpolation=cv2.INTER_AREA)
        codes = np.ascontiguousarray(img[::f, ::f]) if f > 1 else img  # region codes: no averaging of codes
        return outline_codes(codes, self.outline) if self.outline else codes

    def compose(self, frame: int, rows: slice = slice(None), cols: slice = slice(None)) -> np.ndarray:
        """The mosaic of `frame` in the box `rows` x `cols` (step 1)."""
        y0, y1, _ = rows.indices(self.shape[1])
        x0, x1, _ = cols.indices(self.shape[2])
        out = np.full((max(y1 - y0, 0), max(x1 - x0, 0), *self.shape[3:]), self.fill, self.dtype)
        for c, (ty, tx) in enumerate(self.offsets):
            th, tw = (-(-int(v) // self.factor) for v in self.sources[c].shape[1:3])
            a0, a1, b0, b1 = max(y0, ty), min(y1, ty + th), max(x0, tx), min(x1, tx + tw)
            if a0 < a1 and b0 < b1:  # only the cameras the box shows are decoded
                tile = self.tile(c, frame)
                if tile is not None:
                    out[a0 - y0:a1 - y0, b0 - x0:b1 - x0] = tile[a0 - ty:a1 - ty, b0 - tx:b1 - tx]
        return out

    def __getitem__(self, key):
        key = key if isinstance(key, tuple) else (key,)
        key = key + (slice(None),) * (self.ndim - len(key))
        first, rows, cols, rest = key[0], key[1], key[2], key[3:]
        if isinstance(first, (int, np.integer)) and isinstance(rows, slice) and isinstance(cols, slice) \
                and rows.step in (None, 1) and cols.step in (None, 1):
            return self.compose(int(first), rows, cols)[(slice(None), slice(None), *rest)]
        if isinstance(first, slice) and first == slice(None) and not any(_cuts(r) for r in rest):
            return _Crop(self, rows, cols)  # napari crops to the view first, then picks the frame
        frames = [int(first)] if isinstance(first, (int, np.integer)) else \
            (range(*first.indices(self.shape[0])) if isinstance(first, slice) else np.asarray(first).ravel())
        stack = np.stack([self.compose(f) for f in frames]) if len(frames) else \
            np.empty((0, *self.shape[1:]), self.dtype)
        return stack[(slice(None), rows, cols, *rest)][0 if isinstance(first, (int, np.integer)) else slice(None)]

    def __array__(self, dtype=None, copy=None):
        raise TypeError("a lazily composed mosaic has no whole-array form; index it by frame")


def _cuts(s) -> bool:
    return not (isinstance(s, slice) and s == slice(None))


class _Crop:
    """A box of a :class:`Mosaic`, still lazy in time: indexing a frame composes just that box."""

    def __init__(self, mosaic: Mosaic, rows: slice, cols: slice):
        self.mosaic = mosaic
        y0, y1, _ = rows.indices(mosaic.shape[1])
        x0, x1, _ = cols.indices(mosaic.shape[2])
        self.rows, self.cols = slice(y0, max(y0, y1)), slice(x0, max(x0, x1))
        self.dtype = mosaic.dtype
        self.shape = (mosaic.shape[0], self.rows.stop - y0, self.cols.stop - x0, *mosaic.shape[3:])
        self.ndim = len(self.shape)

    def __getitem__(self, key):
        key = key if isinstance(key, tuple) else (key,)
        key = key + (slice(None),) * (self.ndim - len(key))
        first = key[0]
        if isinstance(first, (int, np.integer)):
            return self.mosaic.compose(int(first), self.rows, self.cols)[key[1:]]
        frames = range(*first.indices(self.shape[0])) if isinstance(first, slice) else np.asarray(first).ravel()
        return np.stack([self.mosaic.compose(int(f), self.rows, self.cols) for f in frames])[(slice(None), *key[1:])]

    def __array__(self, dtype=None, copy=None):
        raise TypeError("a lazily composed mosaic has no whole-array form; index it by frame")


def mosaic_levels(sources, offsets, shape, *, fill: int = 0, smallest: int = 2048, outline: int = 0) -> list[Mosaic]:
    """A multiscale pyramid of :class:`Mosaic` levels (factors 1, 2, 4, ...) down to `smallest` px wide
    (`outline`: see :class:`Mosaic`).

    napari crops a multiscale layer to the view (so only the cameras on screen are
    decoded) but makes the layer's thumbnail from the whole smallest level: that one is a
    preview, which shows the frames already decoded and decodes none.
    """
    levels = [Mosaic(sources, offsets, shape, fill=fill, outline=outline)]
    while levels[-1].shape[2] > smallest and levels[-1].factor < 8:
        levels.append(Mosaic(sources, offsets, shape, factor=levels[-1].factor * 2, fill=fill, outline=outline))
    levels.append(Mosaic(sources, offsets, shape, factor=levels[-1].factor * 2, fill=fill, preview=True,
                         outline=outline))
    return levels


def levels(layer) -> list:
    """The levels of a layer's data (one if it is not multiscale)."""
    return list(layer.data) if getattr(layer, "multiscale", False) else [layer.data]


def full_resolution(layer):
    """The full-resolution data of a layer, multiscale or not."""
    return layer.data[0] if getattr(layer, "multiscale", False) else layer.data
