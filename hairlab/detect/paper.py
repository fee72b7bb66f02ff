"""The paper's detector (§4.2): RGB ratios per dye, background subtraction, opening, median,
connected regions over an area threshold, their centroids (eq. 1)."""

from __future__ import annotations

import cv2
import numpy as np

from ..tables import DYES
from .pixels import _bright_subject, _check_frame, _crop_to_hair
from .regions import Regions


def _cleaned_masks(rgb, background, options) -> list[np.ndarray]:
    """Per dye, the (H, W) uint8 0/1 mask after ratio, brightness, background, opening and median (§4.2)."""
    planes = cv2.split(rgb)  # contiguous planes: per-channel work without strided reductions
    fg, total = _bright_subject(planes, background, options)
    scaled_total = int(round(options.ratio_threshold * 1000)) * total
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (options.morph_kernel, options.morph_kernel))
    out = []
    for ch in range(len(DYES)):
        # c / (R+G+B) > t  <=>  c > t * (R+G+B), in integers: no float image
        m = ((planes[ch].astype(np.int32) * 1000 > scaled_total) & fg).astype(np.uint8)
        if options.morph_kernel > 1:
            m = cv2.dilate(cv2.erode(m, kernel), kernel)
        if options.median_size > 1:
            m = cv2.medianBlur(m * 255, options.median_size) // 255
        out.append(m)
    return out


def paper_regions(rgb, background, options, *, roi: bool = True, color_model=None) -> Regions:
    """The paper's detector (§4.2): regions ordered by dye, then row, then column; no shape measured."""
    x, y, area, code = _paper_arrays(rgb, background, options, roi)
    return Regions.centroids(x, y, area, code)


def _paper_arrays(rgb, background, options, roi):
    """The paper's detector: (x, y, area, dye code) arrays, ordered by dye, then row, then column."""
    rgb = np.asarray(rgb)
    _check_frame(rgb, background)
    e = np.empty(0)
    none = e, e, np.empty(0, np.int64), np.empty(0, np.int64)
    ox = oy = 0
    if roi:
        cropped = _crop_to_hair(rgb, background, options)
        if cropped is None:
            return none
        rgb, background, (ox, oy) = cropped
    xs, ys, areas, codes = [], [], [], []
    for ch, m in enumerate(_cleaned_masks(rgb, background, options)):
        n, _, stats, centroids = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n <= 1:
            continue
        area = stats[1:, cv2.CC_STAT_AREA]
        keep = area >= options.min_area
        c = np.asarray(centroids, dtype=np.float64).reshape(-1, 2)[1:][keep]
        order = np.lexsort((c[:, 0], c[:, 1]))
        xs.append(c[order, 0] + ox)
        ys.append(c[order, 1] + oy)
        areas.append(area[keep][order])
        codes.append(np.full(len(order), ch))
    if not xs:
        return none
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(areas), np.concatenate(codes)
