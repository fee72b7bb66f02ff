"""Stripe detection: dyed regions per frame and their centroids (paper §4.2).

The paper's detector, per frame:

1. per-pixel RGB ratios ``c / (R + G + B)`` thresholded for each dye (§4.2.1);
2. background subtraction against a plate of the empty backdrop, or, without
   one, a white-backdrop model (bright, unsaturated pixels are background);
3. erosion then dilation, and a median filter (§4.2.2);
4. connected-component labelling with an area threshold;
5. the centroid of each region (eq. 1).

Dyes are labelled separately, so regions of different dyes never merge.

Example
-------
>>> import numpy as np
>>> img = np.full((40, 40, 3), 235, np.uint8)
>>> img[10:20, 10:16] = (200, 30, 30)
>>> detect_frame(img)[["x", "y", "color"]].values.tolist()
[[12.5, 14.5, 'red']]
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .config import DetectConfig
from .tables import DETECTIONS, DYES, conform, empty
from .video import VideoReader

__all__ = ["detect_frame", "detect_video", "background_plate", "dye_labels"]


def _foreground(planes: list[np.ndarray], background: np.ndarray | None, threshold: int) -> np.ndarray:
    """Pixels that are not the backdrop; `planes` are the frame's R, G, B planes."""
    if background is not None:
        diff = [cv2.absdiff(p, b) for p, b in zip(planes, cv2.split(background))]
        return cv2.max(cv2.max(diff[0], diff[1]), diff[2]) >= threshold
    # white-backdrop model: the backdrop is bright and grey; anything darker or coloured is subject
    mx = cv2.max(cv2.max(planes[0], planes[1]), planes[2])
    mn = cv2.min(cv2.min(planes[0], planes[1]), planes[2])
    return (mx < 255 - threshold * 2) | (cv2.subtract(mx, mn) >= threshold)


def _dye_mask(planes, background, o) -> np.ndarray:
    """Pixels of any dye by the paper's ratio, brightness and background tests (bool)."""
    total = planes[0].astype(np.int32) + planes[1] + planes[2]
    fg = _foreground(planes, background, o.background_threshold) & (total >= o.min_brightness)
    scaled = int(round(o.ratio_threshold * 1000)) * total
    return fg & ((planes[0].astype(np.int32) * 1000 > scaled) | (planes[1].astype(np.int32) * 1000 > scaled)
                 | (planes[2].astype(np.int32) * 1000 > scaled))


def _hair_box(rgb, background, o, *, margin: int = 8):
    """(x0, y0, x1, y1) around every region the paper's steps can keep; None if there is none.

    A region that survives the opening (erosion by a k x k square) holds a whole k x k
    block of dye pixels, so testing every k-th pixel of every k-th row finds each one;
    the margin covers the dilation and the median filter. The steps are local, so
    inside this box they give the same regions as on the whole frame, for a fraction
    of the pixels (the hair fills a small part of a full-HD view).
    """
    H, W = rgb.shape[:2]
    k = max(int(o.morph_kernel), 1)
    small = np.ascontiguousarray(rgb[::k, ::k])
    bg = np.ascontiguousarray(background[::k, ::k]) if background is not None else None
    m = _dye_mask(cv2.split(small), bg, o)
    ys, xs = np.nonzero(m)
    if not len(xs):
        return None
    pad = margin + k + o.median_size
    return (max(int(xs.min()) * k - pad, 0), max(int(ys.min()) * k - pad, 0),
            min(int(xs.max()) * k + 1 + pad, W), min(int(ys.max()) * k + 1 + pad, H))


def detect_frame(rgb: np.ndarray, *, background: np.ndarray | None = None,
                 options: DetectConfig = DetectConfig(), frame: int = 0, camera: str = "",
                 roi: bool = True) -> pd.DataFrame:
    """Detect dyed stripe regions in one RGB frame (paper method).

    Parameters
    ----------
    rgb : (H, W, 3) uint8 array
        The frame, RGB order.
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

    Returns
    -------
    pandas.DataFrame
        One row per region: columns of :data:`hairlab.tables.DETECTIONS`
        (camera, frame, x, y, area, color); x is the column and y the row.
    """
    x, y, area, code = _detect_arrays(rgb, background, options, roi)
    return _table(camera, np.full(len(x), frame, np.int64), x, y, area, code)


def _table(camera, frame, x, y, area, code) -> pd.DataFrame:
    """DETECTIONS from arrays, built once (pandas per frame would cost more than the detection)."""
    if not len(x):
        return empty(DETECTIONS)
    df = pd.DataFrame({"camera": pd.array(np.full(len(x), camera, dtype=object), dtype="str"), "frame": frame,
                       "x": x, "y": y, "area": area.astype(np.int64),
                       "color": pd.array(np.asarray(DYES, dtype=object)[code], dtype="str")})
    return df


def _crop_to_hair(rgb, background, o):
    """(frame crop, background crop, (x0, y0)) inside :func:`_hair_box`; None if nothing is dyed."""
    box = _hair_box(rgb, background, o)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    bg = background[y0:y1, x0:x1] if background is not None else None
    return rgb[y0:y1, x0:x1], bg, (x0, y0)


def _cleaned_masks(rgb, background, o) -> list[np.ndarray]:
    """Per dye, the (H, W) uint8 0/1 mask after ratio, brightness, background, opening and median (§4.2)."""
    planes = cv2.split(rgb)  # contiguous planes: per-channel work without strided reductions
    total = planes[0].astype(np.int32) + planes[1] + planes[2]
    fg = _foreground(planes, background, o.background_threshold) & (total >= o.min_brightness)
    scaled_total = int(round(o.ratio_threshold * 1000)) * total
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (o.morph_kernel, o.morph_kernel))
    out = []
    for ch in range(len(DYES)):
        # c / (R+G+B) > t  <=>  c > t * (R+G+B), in integers: no float image
        m = ((planes[ch].astype(np.int32) * 1000 > scaled_total) & fg).astype(np.uint8)
        if o.morph_kernel > 1:
            m = cv2.dilate(cv2.erode(m, kernel), kernel)
        if o.median_size > 1:
            m = cv2.medianBlur(m * 255, o.median_size) // 255
        out.append(m)
    return out


def dye_labels(rgb: np.ndarray, *, background: np.ndarray | None = None,
               options: DetectConfig = DetectConfig()) -> np.ndarray:
    """The detected stripe regions of one frame as an image: 0 none, 1 red, 2 green, 3 blue.

    The regions :func:`detect_frame` takes centroids of (regions under `min_area` left out),
    for display (the napari plugin's Labels layer).

    Returns
    -------
    (H, W) uint8 array
    """
    rgb = np.asarray(rgb)
    out = np.zeros(rgb.shape[:2], np.uint8)
    cropped = _crop_to_hair(rgb, background, options)
    if cropped is None:
        return out
    crop, bg, (x0, y0) = cropped
    view = out[y0:y0 + crop.shape[0], x0:x0 + crop.shape[1]]
    for ch, m in enumerate(_cleaned_masks(crop, bg, options)):
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        big = np.r_[False, stats[1:, cv2.CC_STAT_AREA] >= options.min_area]
        view[big[lab]] = ch + 1
    return out


def _detect_arrays(rgb, background, o, roi):
    """The detector proper: (x, y, area, dye code) arrays, ordered by dye, then row, then column."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    if background is not None and background.shape != rgb.shape:
        raise ValueError(f"background: shape {background.shape} differs from the frame's {rgb.shape}")
    none = (np.empty(0), np.empty(0), np.empty(0, np.int64), np.empty(0, np.int64))
    ox = oy = 0
    if roi:
        cropped = _crop_to_hair(rgb, background, o)
        if cropped is None:
            return none
        rgb, background, (ox, oy) = cropped
    xs, ys, areas, codes = [], [], [], []
    for ch, m in enumerate(_cleaned_masks(rgb, background, o)):
        n, _, stats, centroids = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n <= 1:
            continue
        area = stats[1:, cv2.CC_STAT_AREA]
        keep = area >= o.min_area
        c = np.asarray(centroids, dtype=np.float64).reshape(-1, 2)[1:][keep]
        order = np.lexsort((c[:, 0], c[:, 1]))
        xs.append(c[order, 0] + ox)
        ys.append(c[order, 1] + oy)
        areas.append(area[keep][order])
        codes.append(np.full(len(order), ch))
    if not xs:
        return none
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(areas), np.concatenate(codes)


def background_plate(path: str | os.PathLike, *, max_frames: int = 15) -> np.ndarray:
    """The per-pixel median of the first frames of an empty-backdrop video, (H, W, 3) uint8."""
    with VideoReader(path) as video:
        frames = [img for _, img in video.frames(0, max_frames)]
    if not frames:
        from .errors import HairlabError

        raise HairlabError(path, "background video has no frames")
    return np.median(np.stack(frames), axis=0).astype(np.uint8)


def detect_video(path: str | os.PathLike, *, camera: str, background: np.ndarray | None = None,
                 options: DetectConfig = DetectConfig(), start: int = 0, stop: int | None = None,
                 progress: bool = False) -> pd.DataFrame:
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

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` rows for all frames.
    """
    parts = []
    with VideoReader(path) as video:
        n = (stop if stop is not None else video.frame_count) - start
        for i, img in tqdm(video.frames(start, stop), total=n, desc=f"detect {camera}", unit="frame",
                           disable=not progress, leave=False):
            x, y, area, code = _detect_arrays(img, background, options, True)
            parts.append((np.full(len(x), i, np.int64), x, y, area, code))
    if not parts:
        return empty(DETECTIONS)
    return _table(camera, *(np.concatenate(col) for col in zip(*parts)))
