"""The detect stage over frames and videos: the configured detector's regions as a DETECTIONS table."""

from __future__ import annotations

import dataclasses
import os

import cv2
import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..config import DetectConfig
from ..tables import DETECTION_SHAPE, DETECTIONS, DYES, empty
from ..video import VideoReader
from .color import ColorModel
from .default import _is_coarse, _regions
from .paper import _cleaned_masks
from .pixels import _crop_to_hair
from .regions import Regions


def detect_frame(rgb: np.ndarray, *, background: np.ndarray | None = None,
                 options: DetectConfig = DetectConfig(), frame: int = 0, camera: str = "",
                 roi: bool = True, color_model: "ColorModel | None" = None) -> pd.DataFrame:
    """Detect dyed stripe regions in one RGB frame.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 array
        The frame, RGB order (or float32 in 8-bit levels: a 16-bit or float frame's
        :meth:`hairlab.video.VideoReader.frames` ``format="rgb"``).
    background : (H, W, 3) uint8 array, optional
        The empty backdrop as this camera sees it; without it a white-backdrop model is used.
    options : DetectConfig
        Thresholds and filter sizes (``[detect]`` in hairlab.toml).
    frame : int
        Frame index written to the table.
    camera : str
        Camera name written to the table.
    roi : bool
        Work only inside the box around the dyed pixels found on every k-th pixel (k the
        opening's size; see :func:`_hair_box`): the same regions, several times faster on
        a full-HD view. ``False`` runs on every pixel.
    color_model : ColorModel, optional
        This camera's dye colours (:func:`learn_color_model`), for ``method = "default"``;
        without one the default detector classifies dyes by the ratio test.

    Returns
    -------
    pandas.DataFrame
        One row per region: columns of :data:`hairlab.tables.DETECTIONS`
        (camera, frame, x, y, area, color; x is the column and y the row) and of
        :data:`hairlab.tables.DETECTION_SHAPE` (confidence, orientation, elongation;
        NaN for the paper's detector, which does not measure them).
    """
    r = _detect_regions(rgb, background, options, roi, color_model)
    return _table(camera, np.full(len(r), frame, np.int64), r)


def _table(camera, frame: np.ndarray, r: Regions) -> pd.DataFrame:
    """DETECTIONS from arrays, built once (pandas per frame would cost more than the detection)."""
    if not len(r):
        return empty({**DETECTIONS, **DETECTION_SHAPE})
    df = pd.DataFrame({"camera": pd.array(np.full(len(r), camera, dtype=object), dtype="str"), "frame": frame,
                       "x": r.x, "y": r.y, "area": r.area.astype(np.int64),
                       "color": pd.array(np.asarray(DYES, dtype=object)[r.dye], dtype="str"),
                       "confidence": r.confidence, "orientation": r.orientation, "elongation": r.elongation})
    return df


def dye_labels(rgb: np.ndarray, *, background: np.ndarray | None = None,
               options: DetectConfig = DetectConfig(), color_model: "ColorModel | None" = None) -> np.ndarray:
    """The detected stripe regions of one frame as an image: 0 none, 1 red, 2 green, 3 blue.

    The regions :func:`detect_frame` takes centroids of (regions under `min_area` left out),
    for display (the napari plugin's Labels layer).

    Returns
    -------
    (H, W) uint8 array
    """
    rgb = np.asarray(rgb)
    if background is not None and background.dtype != rgb.dtype:  # both in 8-bit levels
        background = background.astype(rgb.dtype)
    out = np.zeros(rgb.shape[:2], np.uint8)
    cropped = _crop_to_hair(rgb, background, options, _is_coarse(options, color_model))
    if cropped is None:
        return out
    crop, bg, (x0, y0) = cropped
    view = out[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]]
    if options.method != "paper":
        for k, lab, _, _, stats, _ in _regions(crop, bg, options, color_model):
            big = stats[:, cv2.CC_STAT_AREA] >= options.min_area
            big[0] = False
            view[big[lab]] = k + 1
        return out
    for ch, m in enumerate(_cleaned_masks(crop, bg, options)):
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        big = np.r_[False, stats[1:, cv2.CC_STAT_AREA] >= options.min_area]
        view[big[lab]] = ch + 1
    return out


def _detect_regions(rgb, background, options, roi, model=None) -> Regions:
    """The regions of `options.method`'s detector (:func:`hairlab.registry.method`)."""
    from .. import registry

    if background is not None and background.dtype != np.asarray(rgb).dtype:  # both in 8-bit levels
        background = background.astype(np.asarray(rgb).dtype)
    return registry.method("detector", options.method).load()(rgb, background, options, roi=roi, color_model=model)


#: the frames of an empty-backdrop video that make its plate (:func:`background_plate`)
BACKGROUND_FRAMES = 15


def background_plate(path: str | os.PathLike, *, max_frames: int = BACKGROUND_FRAMES) -> np.ndarray:
    """The per-pixel median of the first frames of an empty-backdrop video, (H, W, 3) uint8 (float32 in
    8-bit levels for 16-bit or float footage)."""
    with VideoReader(path) as video:
        frames = [img for _, img in video.frames(0, max_frames, format="rgb")]
    if not frames:
        from ..errors import HairlabError

        raise HairlabError(path, "background video has no frames")
    if frames[0].dtype == np.uint8 and len(frames) <= 3:
        return _median_few(frames)
    stack = np.stack(frames)
    if stack.dtype == np.uint8:
        from . import _engine

        return _engine.median_u8(stack)
    return np.median(stack, axis=0).astype(frames[0].dtype)


def _median_few(frames: list[np.ndarray]) -> np.ndarray:
    """``np.median(np.stack(frames), axis=0).astype(np.uint8)`` of one to three uint8 frames, by minima and
    maxima (a short empty-backdrop video: no stack, no sort)."""
    if len(frames) == 1:
        return frames[0].copy()
    if len(frames) == 2:  # the mean of the two, truncated as astype(uint8) truncates it
        a, b = frames
        return (a >> 1) + (b >> 1) + (a & b & 1)
    a, b, c = frames
    return cv2.max(cv2.min(a, b), cv2.min(cv2.max(a, b), c))


def detect_video(path: str | os.PathLike, *, camera: str, background: np.ndarray | None = None,
                 options: DetectConfig = DetectConfig(), start: int = 0, stop: int | None = None,
                 progress: bool = False, color_model: "ColorModel | None" = None) -> pd.DataFrame:
    """Detect stripes in every frame of one video, streaming.

    Parameters
    ----------
    path : path-like
        The camera's video.
    camera : str
        Camera name for the table.
    background : (H, W, 3) uint8 array, optional
        Background plate (see :func:`background_plate`).
    options : DetectConfig
    start, stop : int
        Frame range.
    progress : bool
        Show a tqdm bar.
    color_model : ColorModel, optional
        This camera's dye colours, for ``method = "default"`` (see :func:`detect_frame`).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` (+ :data:`~hairlab.tables.DETECTION_SHAPE`) rows for all frames.
    """
    with VideoReader(path) as video:
        for _, table in _detect_ranges(video, camera, [(start, stop)], background, options, color_model, progress):
            return table


def detect_ranges(path: str | os.PathLike, ranges: list[tuple[int, int]], *, camera: str,
                  background: np.ndarray | None = None, options: DetectConfig = DetectConfig(),
                  progress: bool = False, color_model: "ColorModel | None" = None):
    """Detect stripes in consecutive frame ranges of one video with one decoder, streaming.

    What :func:`detect_video` gives for each range, without opening a decoder per range and
    decoding again the frames from the keyframe before it (a chunk of a long take starts,
    on average, half a keyframe interval after its keyframe).

    Parameters
    ----------
    path : path-like
        The camera's video.
    ranges : list of (start, stop)
        Frame ranges, each starting where the one before stops (the last `stop` may be None: to the end).
    camera, background, options, progress, color_model
        As for :func:`detect_video`.

    Yields
    ------
    ((start, stop), pandas.DataFrame)
        Each range and its table, as soon as its last frame is detected.
    """
    if (any(b[0] != a[1] for a, b in zip(ranges, ranges[1:]))
            or any(b is not None and a > b for a, b in ranges) or any(b is None for _, b in ranges[:-1])):
        raise ValueError(f"ranges: expected consecutive (start, stop) ranges, got {ranges}")
    with VideoReader(path) as video:
        yield from _detect_ranges(video, camera, ranges, background, options, color_model, progress)


def _expected(video, start: int, stop: int | None) -> int:
    """The frames of [start, stop) the video holds (a dropped frame is not one; `stop` None: to the end)."""
    n = (stop if stop is not None else video.frame_count) - start
    if n > 0 and video.frame_count < video.frame_span:  # dropped frames (gaps in the timestamps)
        idx = video.frame_indices()
        n = int(np.count_nonzero((idx >= start) & (idx < (stop if stop is not None else idx[-1] + 1))))
    return n


def _detect_ranges(video, camera, ranges, background, options, color_model, progress):
    """(range, table) of each of `ranges` (consecutive) of an open video, decoding it once from the first's start."""
    if not ranges:
        return
    expected = [_expected(video, a, b) for a, b in ranges]
    fields = [f.name for f in dataclasses.fields(Regions)]
    frames = video.frames(ranges[0][0], ranges[-1][1], format="rgb")
    bar = tqdm(frames, total=sum(expected), desc=f"detect {camera}", unit="frame", disable=not progress, leave=False)
    j, parts = 0, []

    def table(j, parts):
        a, b = ranges[j]
        if len(parts) < expected[j]:
            from ..errors import HairlabError

            raise HairlabError(video.path, f"decoded {len(parts)} of {expected[j]} frames from {a} on: the video "
                                           f"ends early (hairlab check --deep tells more)")
        if not parts:
            return empty({**DETECTIONS, **DETECTION_SHAPE})
        frame = np.concatenate([np.full(len(r), i, np.int64) for i, r in parts])
        return _table(camera, frame, Regions(*(np.concatenate([getattr(r, f) for _, r in parts]) for f in fields)))

    for i, img in bar:
        while ranges[j][1] is not None and i >= ranges[j][1]:  # the ranges before this frame are done
            yield ranges[j], table(j, parts)
            j, parts = j + 1, []
        if background is not None and background.dtype != img.dtype:  # 16-bit or float footage: 8-bit levels
            background = background.astype(img.dtype)
        parts.append((i, _detect_regions(img, background, options, True, color_model)))
    for k in range(j, len(ranges)):
        yield ranges[k], table(k, parts)
        parts = []
