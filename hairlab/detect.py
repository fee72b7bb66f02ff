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

__all__ = ["detect_frame", "detect_video", "background_plate"]


def _foreground(planes: list[np.ndarray], background: np.ndarray | None, threshold: int) -> np.ndarray:
    """Pixels that are not the backdrop; `planes` are the frame's R, G, B planes."""
    if background is not None:
        diff = [cv2.absdiff(p, b) for p, b in zip(planes, cv2.split(background))]
        return cv2.max(cv2.max(diff[0], diff[1]), diff[2]) >= threshold
    # white-backdrop model: the backdrop is bright and grey; anything darker or coloured is subject
    mx = cv2.max(cv2.max(planes[0], planes[1]), planes[2])
    mn = cv2.min(cv2.min(planes[0], planes[1]), planes[2])
    return (mx < 255 - threshold * 2) | (cv2.subtract(mx, mn) >= threshold)


def detect_frame(rgb: np.ndarray, *, background: np.ndarray | None = None,
                 options: DetectConfig = DetectConfig(), frame: int = 0, camera: str = "") -> pd.DataFrame:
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

    Returns
    -------
    pandas.DataFrame
        One row per region: columns of :data:`hairlab.tables.DETECTIONS`
        (camera, frame, x, y, area, color); x is the column and y the row.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    if background is not None and background.shape != rgb.shape:
        raise ValueError(f"background: shape {background.shape} differs from the frame's {rgb.shape}")
    o = options
    planes = cv2.split(rgb)  # contiguous planes: per-channel work without strided reductions
    total = planes[0].astype(np.int32) + planes[1] + planes[2]
    fg = _foreground(planes, background, o.background_threshold) & (total >= o.min_brightness)
    scaled_total = int(round(o.ratio_threshold * 1000)) * total
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (o.morph_kernel, o.morph_kernel))
    rows = []
    for ch, dye in enumerate(DYES):
        # c / (R+G+B) > t  <=>  c > t * (R+G+B), in integers: no float image
        mask = (planes[ch].astype(np.int32) * 1000 > scaled_total) & fg
        m = mask.astype(np.uint8)
        if o.morph_kernel > 1:
            m = cv2.dilate(cv2.erode(m, kernel), kernel)
        if o.median_size > 1:
            m = cv2.medianBlur(m * 255, o.median_size) // 255
        n, _, stats, centroids = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n <= 1:
            continue
        area = stats[1:, cv2.CC_STAT_AREA]
        keep = area >= o.min_area
        c = np.asarray(centroids, dtype=np.float64).reshape(-1, 2)[1:][keep]
        rows.append(pd.DataFrame({"x": c[:, 0], "y": c[:, 1], "area": area[keep], "color": dye}))
    if not rows:
        return empty(DETECTIONS)
    df = pd.concat(rows, ignore_index=True)
    df.insert(0, "frame", frame)
    df.insert(0, "camera", camera)
    return conform(df, DETECTIONS)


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
            parts.append(detect_frame(img, background=background, options=options, frame=i, camera=camera))
    if not parts:
        return empty(DETECTIONS)
    return conform(pd.concat(parts, ignore_index=True), DETECTIONS)
