"""The default detector: regions found among the pixels surely of a dye, measured over their whole extent.

The paper's steps pick the pixels; the default detector then (1) classifies dye pixels by a
colour model learnt per camera from the user's first-frame names (:mod:`.color`:
chromaticity, so exposure does not matter, and per camera, so white balance does not
either), (2) measures each region by moments weighted by the colour likelihood over the
cleaned region grown back by the pixel the opening took from its edges (no morphological
bias), (3) splits regions that hold several stripes of one dye (crossing strands) and
merges fragments of one stripe cut by a strand in front of it (:mod:`.split`).
"""

from __future__ import annotations

import cv2
import numpy as np

from ..tables import DYES
from . import _engine
from .color import _LUT_LEVELS, _chroma_lut, _classified
from .pixels import _check_frame, _crop_to_hair
from .regions import Regions, _shape
from .split import RegionStats, _all_subject, _merge_fragments, _split_merged


def _default_regions(rgb, background, options, model):
    """Per dye with regions: (dye code, uint16 region labels, likelihood image, label count, region stats,
    None: the moments are not yet measured).

    Labels of regions under `min_area` stay in the image (removing them costs a pass over
    it); :func:`default_regions` leaves them out by their stats.
    """
    code, like = _classified(rgb, background, options, model)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (options.morph_kernel, options.morph_kernel))
    grow = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
    dye_of = cv2.bitwise_and(code, _engine.CORE_BIT - 1)
    per_dye = []
    for k in range(len(DYES)):
        # hysteresis: regions are found among pixels well inside the colour distance (the dye for
        # sure), then measured over everything within it (their edges, mixed with what is beside)
        raw = cv2.compare(dye_of, k + 1, cv2.CMP_EQ)  # 0 / 255
        core = cv2.compare(code, (k + 1) | _engine.CORE_BIT, cv2.CMP_EQ)
        m = cv2.dilate(cv2.erode(core, kernel), kernel) if options.morph_kernel > 1 else core
        if options.median_size > 1:
            m = cv2.medianBlur(m, options.median_size)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8, ltype=cv2.CV_16U)
        if n <= 1 or not (stats[1:, cv2.CC_STAT_AREA] >= options.min_area).any():
            continue
        # grow each region back by the pixel the opening and median took, within the dye's raw pixels
        grown = cv2.dilate(lab, grow)
        lab = np.zeros_like(grown)
        cv2.copyTo(grown, raw, lab)
        per_dye.append((k, lab, like, n, stats, None))
    return per_dye


def _is_coarse(options, model) -> bool:
    """Whether the default detector finds this camera's regions at half resolution (large stripes)."""
    return (options.method != "paper" and model is not None and model.stripe_area is not None
            and options.coarse_area > 0 and model.stripe_area >= options.coarse_area)


def _regions(rgb, background, options, model):
    """The default detector's regions: :func:`_coarse_regions` where the camera's stripes are large
    (``options.coarse_area``), else :func:`_default_regions`."""
    return (_coarse_regions if _is_coarse(options, model) else _default_regions)(rgb, background, options, model)


def _coarse_regions(rgb, background, options, model):
    """:func:`_default_regions` found at half resolution, measured at full resolution.

    The hysteresis, opening, median and labelling run on every other pixel of every other
    row (a quarter of the work); each region, grown by one half-resolution pixel, then takes
    the full-resolution pixels of its dye inside it (:func:`_engine.refine`), which are all
    that is measured. For stripes of hundreds of pixels (full-HD views) the regions are the
    same stripes; small ones would not survive the coarse opening, so this runs only when the
    camera's colour model says its stripes are large (``ColorModel.stripe_area``).
    """
    H, W = rgb.shape[:2]
    small = rgb[::2, ::2]
    bsmall = background[::2, ::2] if background is not None else None
    code, _ = _classified(small, bsmall, options, model)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (options.morph_kernel, options.morph_kernel))
    grow = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
    coarse = np.zeros((len(DYES), *code.shape), np.uint16)
    found = []
    for k in range(len(DYES)):
        core = cv2.compare(code, (k + 1) | _engine.CORE_BIT, cv2.CMP_EQ)
        m = cv2.dilate(cv2.erode(core, kernel), kernel) if options.morph_kernel > 1 else core
        if options.median_size > 1:
            m = cv2.medianBlur(m, options.median_size)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8, ltype=cv2.CV_16U)
        if n <= 1 or not (4 * stats[1:, cv2.CC_STAT_AREA] >= options.min_area).any():
            continue
        coarse[k] = cv2.dilate(lab, grow)
        found.append((k, n, stats))
    if not found:
        return []
    labs, like = np.zeros((len(DYES), H, W), np.uint16), np.zeros((H, W), np.float32)
    sums = np.zeros((len(DYES), 7, max(n for _, n, _ in found)))
    anywhere = cv2.compare(coarse.max(axis=0), 0, cv2.CMP_GT)
    code_lut, like_lut = _chroma_lut(model, options)
    _engine.refine(rgb, background if background is not None else rgb, background is not None,
                   int(options.background_threshold), int(options.min_brightness), code_lut, like_lut, _LUT_LEVELS,
                   coarse, anywhere, labs, like, sums)
    per_dye = []
    for k, n, stats in found:
        full = stats.copy()
        # the full-resolution box of the grown region (the callers add one pixel around it)
        full[:, 0], full[:, 1] = 2 * stats[:, 0] - 1, 2 * stats[:, 1] - 1
        full[:, 2], full[:, 3] = 2 * stats[:, 2] + 2, 2 * stats[:, 3] + 2
        full[:, cv2.CC_STAT_AREA] = 4 * stats[:, cv2.CC_STAT_AREA]
        sm = sums[k, :, :n]
        per_dye.append((k, labs[k], like, n, full, _moments(*sm[:6], sm[6].astype(np.int64))))
    return per_dye


def _region_moments(lab: np.ndarray, w: np.ndarray, n: int):
    """Per label 1..n-1: weight sum, weighted mean (x, y), weighted covariance (xx, yy, xy), pixel count."""
    sums = _engine.region_moments(lab, w, n)
    return _moments(*sums[:6], sums[6].astype(np.int64))


def _moments(s, sx, sy, sxx, syy, sxy, cnt):
    """Region sums (label 0 first) to: weight, mean x, y, covariance xx, yy, xy, pixel count (labels 1..)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        mx, my = sx / s, sy / s
        cxx, cyy, cxy = sxx / s - mx * mx, syy / s - my * my, sxy / s - mx * my
    return s[1:], mx[1:], my[1:], cxx[1:], cyy[1:], cxy[1:], cnt[1:]


def default_regions(rgb, background, options, *, roi: bool = True, color_model=None) -> Regions:
    """The default detector: colour models, weighted moments, split and merged stripes."""
    model = color_model
    rgb = np.asarray(rgb)
    _check_frame(rgb, background)
    ox = oy = 0
    if roi:
        cropped = _crop_to_hair(rgb, background, options, _is_coarse(options, model))
        if cropped is None:
            return Regions.empty()
        rgb, background, (ox, oy) = cropped
    per_dye = _regions(rgb, background, options, model)
    if not per_dye:
        return Regions.empty()
    measured = []
    for k, lab, like, n, stats, mo in per_dye:
        mo = mo if mo is not None else _region_moments(lab, like, n)
        keep = (mo[6] > 0) & (stats[1:, cv2.CC_STAT_AREA] >= options.min_area)
        measured.append((k, lab, like, stats, keep, mo))
    areas = np.concatenate([mo[6][keep] for *_, keep, mo in measured])
    # a stripe's size: the median region, and, for "several stripes", the upper quartile (the
    # fragments of hidden stripes pull the median down, most where much is hidden)
    typical, upper = (float(v) for v in np.percentile(areas, [50, 75])) if len(areas) else (0.0, 0.0)
    cols = []
    for k, lab, like, stats, keep, (s, mx, my, cxx, cyy, cxy, cnt) in measured:
        ids = np.flatnonzero(keep) + 1
        r = RegionStats(mx[keep], my[keep], cnt[keep].astype(np.int64), s[keep] / cnt[keep], cxx[keep], cyy[keep],
                        cxy[keep])
        if typical > 0 and options.split_factor > 0:
            r = _split_merged(rgb, lab, like, stats, ids, r, typical=typical, upper=upper, factor=options.split_factor)
            r = _merge_fragments(r, typical, lambda p, q: _all_subject(rgb, background, options, p, q))
        ang, elong = _shape(r.cxx, r.cyy, r.cxy)
        cols.append((r.x + ox, r.y + oy, r.area, np.full(len(r), k), r.confidence, ang, elong))
    return Regions(*(np.concatenate(c) for c in zip(*cols)))
