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

import functools
import json
import os
from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from . import _detect_engine as _engine
from .config import DetectConfig
from .tables import DETECTION_SHAPE, DETECTIONS, DYES, empty
from .video import VideoReader

__all__ = ["detect_frame", "detect_video", "background_plate", "dye_labels", "ColorModel", "learn_color_model"]


def _foreground(planes: list[np.ndarray], background: np.ndarray | None, threshold: int) -> np.ndarray:
    """Pixels that are not the backdrop; `planes` are the frame's R, G, B planes."""
    if background is not None:
        diff = [cv2.absdiff(p, b) for p, b in zip(planes, cv2.split(background))]
        return cv2.max(cv2.max(diff[0], diff[1]), diff[2]) >= threshold
    # white-backdrop model: the backdrop is bright and grey; anything darker or coloured is subject
    mx = cv2.max(cv2.max(planes[0], planes[1]), planes[2])
    mn = cv2.min(cv2.min(planes[0], planes[1]), planes[2])
    return (mx < 255 - threshold * 2) | (cv2.subtract(mx, mn) >= threshold)


def _bright_subject(planes, background, o) -> tuple[np.ndarray, np.ndarray]:
    """(pixels of the subject bright enough to judge their colour, R+G+B as int32)."""
    total = planes[0].astype(np.int32) + planes[1] + planes[2]
    return _foreground(planes, background, o.background_threshold) & (total >= o.min_brightness), total


def _hair_box(rgb, background, o, *, margin: int = 8, coarse: bool = False):
    """(x0, y0, x1, y1) around every region the paper's steps can keep; None if there is none.

    A region that survives the opening (erosion by a k x k square) holds a whole k x k
    block of dye pixels, so testing every k-th pixel of every k-th row finds each one;
    the margin covers the dilation and the median filter. The steps are local, so
    inside this box they give the same regions as on the whole frame, for a fraction
    of the pixels (the hair fills a small part of a full-HD view). With `coarse` (regions
    found at half resolution, :func:`_coarse_regions`) every 2k-th pixel is enough.
    """
    H, W = rgb.shape[:2]
    k = max(int(o.morph_kernel), 1)
    if coarse:  # an opening at half resolution keeps regions holding a 2k x 2k block
        k *= 2
    ratio = int(round(o.ratio_threshold * 1000)) if o.method == "paper" else 0
    x0, y0, x1, y1 = _engine.dyed_box(rgb, background if background is not None else rgb, background is not None,
                                      k, int(o.background_threshold), int(o.min_brightness), ratio)
    if x1 < 0:
        return None
    pad = margin + k + o.median_size
    x0, y0 = max(x0 - pad, 0), max(y0 - pad, 0)
    if coarse:  # on even pixels: the half-resolution grid is the frame's, wherever the box falls
        x0, y0 = x0 & ~1, y0 & ~1
    return x0, y0, min(x1 + 1 + pad, W), min(y1 + 1 + pad, H)


def detect_frame(rgb: np.ndarray, *, background: np.ndarray | None = None,
                 options: DetectConfig = DetectConfig(), frame: int = 0, camera: str = "",
                 roi: bool = True, color_model: "ColorModel | None" = None) -> pd.DataFrame:
    """Detect dyed stripe regions in one RGB frame.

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
    cols = _detect_arrays(rgb, background, options, roi, color_model)
    return _table(camera, np.full(len(cols[0]), frame, np.int64), *cols)


def _table(camera, frame, x, y, area, code, confidence, orientation, elongation) -> pd.DataFrame:
    """DETECTIONS from arrays, built once (pandas per frame would cost more than the detection)."""
    if not len(x):
        return empty({**DETECTIONS, **DETECTION_SHAPE})
    df = pd.DataFrame({"camera": pd.array(np.full(len(x), camera, dtype=object), dtype="str"), "frame": frame,
                       "x": x, "y": y, "area": area.astype(np.int64),
                       "color": pd.array(np.asarray(DYES, dtype=object)[code], dtype="str"),
                       "confidence": confidence, "orientation": orientation, "elongation": elongation})
    return df


def _crop_to_hair(rgb, background, o, coarse: bool = False):
    """(frame crop, background crop, (x0, y0)) inside :func:`_hair_box`; None if nothing is dyed."""
    box = _hair_box(rgb, background, o, coarse=coarse)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    bg = background[y0:y1, x0:x1] if background is not None else None
    return rgb[y0:y1, x0:x1], bg, (x0, y0)


def _cleaned_masks(rgb, background, o) -> list[np.ndarray]:
    """Per dye, the (H, W) uint8 0/1 mask after ratio, brightness, background, opening and median (§4.2)."""
    planes = cv2.split(rgb)  # contiguous planes: per-channel work without strided reductions
    fg, total = _bright_subject(planes, background, o)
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


def _check_frame(rgb, background):
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype not in (np.uint8, np.float32):
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 (or float32, 8-bit levels) image, got {rgb.shape} {rgb.dtype}")
    if background is not None and background.shape != rgb.shape:
        raise ValueError(f"background: shape {background.shape} differs from the frame's {rgb.shape}")


def _no_regions():
    e = np.empty(0)
    return e, e, np.empty(0, np.int64), np.empty(0, np.int64), e, e, e


def _detect_arrays(rgb, background, o, roi, model=None):
    """(x, y, area, dye code, confidence, orientation, elongation) arrays of `o.method`'s detector."""
    if background is not None and background.dtype != np.asarray(rgb).dtype:  # both in 8-bit levels
        background = background.astype(np.asarray(rgb).dtype)
    if o.method == "paper":
        x, y, area, code = _paper_arrays(rgb, background, o, roi)
        nan = np.full(len(x), np.nan)
        return x, y, area, code, nan, nan, nan
    return _default_arrays(rgb, background, o, model, roi)


def _paper_arrays(rgb, background, o, roi):
    """The paper's detector: (x, y, area, dye code) arrays, ordered by dye, then row, then column."""
    rgb = np.asarray(rgb)
    _check_frame(rgb, background)
    none = _no_regions()[:4]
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


# -- the default detector -----------------------------------------------------------------------
#
# The paper's steps pick the pixels; the default detector then (1) classifies dye pixels by a
# colour model learnt per camera from the user's first-frame names (chromaticity, so exposure
# does not matter, and per camera, so white balance does not either), (2) measures each region
# by moments weighted by the colour likelihood over the cleaned region grown back by the pixel
# the opening took from its edges (no morphological bias), (3) splits regions that hold several
# stripes of one dye (crossing strands) and merges fragments of one stripe cut by a strand in
# front of it.

@dataclass(frozen=True)
class ColorModel:
    """The chromaticity of each dye as one camera sees it: ``(r, g) = (R, G) / (R + G + B)``.

    ``mean[dye]`` is the mean (r, g), ``icov[dye]`` the inverse covariance (2 x 2), learnt by
    :func:`learn_color_model`; a pixel is of the dye whose Mahalanobis distance is smallest,
    if that is at most ``DetectConfig.color_distance``.
    """

    mean: dict
    icov: dict
    #: median area (pixels) of the named stripes' regions in the frame the model was learnt from
    stripe_area: float | None = None

    def to_dict(self) -> dict:
        d = {"mean": {k: list(map(float, v)) for k, v in self.mean.items()},
             "icov": {k: [list(map(float, r)) for r in v] for k, v in self.icov.items()}}
        if self.stripe_area is not None:
            d["stripe_area"] = float(self.stripe_area)
        return d

    @functools.cached_property
    def key(self) -> str:
        """The model's numbers as one string (its lookup table's cache key)."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "ColorModel":
        return cls({k: tuple(v) for k, v in d["mean"].items()},
                   {k: tuple(tuple(r) for r in v) for k, v in d["icov"].items()}, d.get("stripe_area"))


def learn_color_model(rgb: np.ndarray, points: pd.DataFrame, *, background: np.ndarray | None = None,
                      options: DetectConfig = DetectConfig(), radius: float | None = None,
                      min_samples: int = 12) -> ColorModel | None:
    """Learn one camera's dye colours from named points in one of its frames.

    Parameters
    ----------
    rgb : (H, W, 3) uint8 array
        The frame the points were named in.
    points : pandas.DataFrame
        Columns x, y, color: the named stripes (the user's first-frame labels, with their dye).
    background : (H, W, 3) uint8 array, optional
    options : DetectConfig
    radius : float, optional
        Pixels around each point that are sampled (default: 2 px per 1000 px of image width, at least 1).
    min_samples : int
        A dye with fewer sampled pixels is left out (those pixels fall back to the ratio test).

    Returns
    -------
    ColorModel or None
        None if no dye had enough samples.
    """
    H, W = rgb.shape[:2]
    r = radius if radius is not None else max(1.0, 2.0 * W / 1000)
    planes = cv2.split(np.ascontiguousarray(rgb))
    ok, total = _bright_subject(planes, background, options)
    ri = int(np.ceil(r))
    dy, dx = np.mgrid[-ri:ri + 1, -ri:ri + 1]
    disk = (dx ** 2 + dy ** 2) <= r * r
    dx, dy = dx[disk], dy[disk]
    mean, icov = {}, {}
    for dye, g in points.groupby("color"):
        xs = (np.rint(g.x.to_numpy())[:, None] + dx[None]).ravel().astype(int)
        ys = (np.rint(g.y.to_numpy())[:, None] + dy[None]).ravel().astype(int)
        inside = (xs >= 0) & (xs < W) & (ys >= 0) & (ys < H)
        xs, ys = xs[inside], ys[inside]
        keep = ok[ys, xs]
        xs, ys = xs[keep], ys[keep]
        t = total[ys, xs].astype(np.float64)
        v = np.column_stack([planes[0][ys, xs] / t, planes[1][ys, xs] / t])
        if dye not in DYES or len(v) < min_samples:
            continue
        # the dye's own pixels only: drop samples far from the bulk (edges, a neighbouring strand)
        med = np.median(v, axis=0)
        spread = np.median(np.abs(v - med), axis=0) * 1.4826 + 1e-3
        v = v[(np.abs(v - med) <= 4 * spread).all(axis=1)]
        if len(v) < min_samples:
            continue
        cov = np.cov(v.T) + np.eye(2) * (0.012 ** 2)  # floor: shading and noise the frame did not show
        mean[dye] = tuple(v.mean(axis=0))
        icov[dye] = tuple(map(tuple, np.linalg.inv(cov)))
    if not mean:
        return None
    # how large this camera's stripes are: the regions (full resolution) nearest the named points
    model = ColorModel(mean, icov)
    x, y, area, code, *_ = _default_arrays(rgb, background, options, model, True)
    if len(x):
        d = np.hypot(points.x.to_numpy()[:, None] - x[None], points.y.to_numpy()[:, None] - y[None])
        near = d.min(axis=1) <= max(3 * r, 5.0)
        if near.any():
            model = ColorModel(mean, icov, float(np.median(area[d.argmin(axis=1)[near]])))
    return model


def _distances(chroma, model, o):
    """(3, ...) squared colour distance of chromaticities to each dye (inf: not that dye)."""
    d2 = np.full((len(DYES), *chroma[0].shape), np.inf, np.float32)
    for k, dye in enumerate(DYES):
        if model is not None and dye in model.mean:
            m, a = np.asarray(model.mean[dye], np.float32), np.asarray(model.icov[dye], np.float32)
            u, v = chroma[0] - m[0], chroma[1] - m[1]
            d2[k] = a[0, 0] * u * u + 2 * a[0, 1] * u * v + a[1, 1] * v * v
        else:  # the ratio test, as a distance: 0 well inside, the threshold's distance at its edge
            excess = (chroma[k] - o.ratio_threshold) / 0.05
            d2[k] = np.where(excess > 0, np.maximum(o.color_distance ** 2 - excess * o.color_distance ** 2, 0),
                             np.inf)
    return d2


#: chromaticity steps of the lookup table (1/256: a third of the narrowest colour spread)
_LUT_LEVELS = 256
_LUTS: dict = {}


def _chroma_lut(model, o):
    """(dye code + 1, or 0) and likelihood for every quantised (r, g): the per-pixel work done once per model."""
    key = (model.key if model is not None else None, o.ratio_threshold, o.color_distance)
    lut = _LUTS.get(key)
    if lut is None:
        q = (np.arange(_LUT_LEVELS, dtype=np.float32) + 0.5) / _LUT_LEVELS
        r, g = np.meshgrid(q, q, indexing="ij")
        d2 = _distances([r, g, 1 - r - g], model, o)
        best = np.argmin(d2, axis=0)
        dmin = np.take_along_axis(d2, best[None], 0)[0]
        good = (dmin <= o.color_distance ** 2) & (r + g <= 1)
        like = np.exp(-0.5 * dmin / max(o.color_distance ** 2 / 4, 1e-6))
        code = np.where(good, best + 1, 0).astype(np.uint8).ravel()
        lut = (code, np.where(good, np.maximum(like, 1e-3), 0).astype(np.float32).ravel())
        if len(_LUTS) > 64:
            _LUTS.clear()
        _LUTS[key] = lut
    return lut


def _classified(rgb, background, o, model: ColorModel | None):
    """(uint8 code image: 0, or dye code + 1 with CORE_BIT in the core; float32 likelihood image).

    The colour model's, or the ratio test's, through its lookup table; pixels that are
    backdrop, too dark or unsaturated (the undyed hair, skin) are 0 (one compiled pass).
    """
    H, W = rgb.shape[:2]
    code, like = np.empty((H, W), np.uint8), np.empty((H, W), np.float32)
    code_lut, like_lut = _chroma_lut(model, o)
    bg = background if background is not None else rgb
    _engine.classify(rgb, bg, background is not None, int(o.background_threshold), int(o.min_brightness),
                     code_lut, like_lut, _LUT_LEVELS, np.float32(_CORE_LIKELIHOOD), code, like)
    return code, like


#: regions are found among pixels within this fraction of the colour distance (measured over all of it);
#: 0.7 balanced recall and centroid error over two full-HD captures (0.5 and 0 each lost on one)
_CORE_FRACTION = 0.7
_CORE_LIKELIHOOD = float(np.exp(-2 * _CORE_FRACTION ** 2))  # the likelihood exp(-2 d^2 / D^2) there


def _default_regions(rgb, background, o, model):
    """Per dye with regions: (dye code, uint16 region labels, likelihood image, label count, region stats,
    None: the moments are not yet measured).

    Labels of regions under `min_area` stay in the image (removing them costs a pass over
    it); :func:`_default_arrays` leaves them out by their stats.
    """
    code, like = _classified(rgb, background, o, model)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (o.morph_kernel, o.morph_kernel))
    grow = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
    dye_of = cv2.bitwise_and(code, _engine.CORE_BIT - 1)
    per_dye = []
    for k in range(len(DYES)):
        # hysteresis: regions are found among pixels well inside the colour distance (the dye for
        # sure), then measured over everything within it (their edges, mixed with what is beside)
        raw = cv2.compare(dye_of, k + 1, cv2.CMP_EQ)  # 0 / 255
        core = cv2.compare(code, (k + 1) | _engine.CORE_BIT, cv2.CMP_EQ)
        m = cv2.dilate(cv2.erode(core, kernel), kernel) if o.morph_kernel > 1 else core
        if o.median_size > 1:
            m = cv2.medianBlur(m, o.median_size)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8, ltype=cv2.CV_16U)
        if n <= 1 or not (stats[1:, cv2.CC_STAT_AREA] >= o.min_area).any():
            continue
        # grow each region back by the pixel the opening and median took, within the dye's raw pixels
        grown = cv2.dilate(lab, grow)
        lab = np.zeros_like(grown)
        cv2.copyTo(grown, raw, lab)
        per_dye.append((k, lab, like, n, stats, None))
    return per_dye


def _is_coarse(o, model) -> bool:
    """Whether the default detector finds this camera's regions at half resolution (large stripes)."""
    return (o.method != "paper" and model is not None and model.stripe_area is not None and o.coarse_area > 0
            and model.stripe_area >= o.coarse_area)


def _regions(rgb, background, o, model):
    """The default detector's regions: :func:`_coarse_regions` where the camera's stripes are large
    (``o.coarse_area``), else :func:`_default_regions`."""
    return (_coarse_regions if _is_coarse(o, model) else _default_regions)(rgb, background, o, model)


def _coarse_regions(rgb, background, o, model):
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
    code, _ = _classified(small, bsmall, o, model)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (o.morph_kernel, o.morph_kernel))
    grow = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
    coarse = np.zeros((len(DYES), *code.shape), np.uint16)
    found = []
    for k in range(len(DYES)):
        core = cv2.compare(code, (k + 1) | _engine.CORE_BIT, cv2.CMP_EQ)
        m = cv2.dilate(cv2.erode(core, kernel), kernel) if o.morph_kernel > 1 else core
        if o.median_size > 1:
            m = cv2.medianBlur(m, o.median_size)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8, ltype=cv2.CV_16U)
        if n <= 1 or not (4 * stats[1:, cv2.CC_STAT_AREA] >= o.min_area).any():
            continue
        coarse[k] = cv2.dilate(lab, grow)
        found.append((k, n, stats))
    if not found:
        return []
    labs, like = np.zeros((len(DYES), H, W), np.uint16), np.zeros((H, W), np.float32)
    sums = np.zeros((len(DYES), 7, max(n for _, n, _ in found)))
    anywhere = cv2.compare(coarse.max(axis=0), 0, cv2.CMP_GT)
    code_lut, like_lut = _chroma_lut(model, o)
    _engine.refine(rgb, background if background is not None else rgb, background is not None,
                   int(o.background_threshold), int(o.min_brightness), code_lut, like_lut, _LUT_LEVELS, coarse,
                   anywhere, labs, like, sums)
    per_dye = []
    for k, n, stats in found:
        st = stats.copy()
        # the full-resolution box of the grown region (the callers add one pixel around it)
        st[:, 0], st[:, 1] = 2 * stats[:, 0] - 1, 2 * stats[:, 1] - 1
        st[:, 2], st[:, 3] = 2 * stats[:, 2] + 2, 2 * stats[:, 3] + 2
        st[:, cv2.CC_STAT_AREA] = 4 * stats[:, cv2.CC_STAT_AREA]
        sm = sums[k, :, :n]
        per_dye.append((k, labs[k], like, n, st, _moments(*sm[:6], sm[6].astype(np.int64))))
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


def _shape(cxx, cyy, cxy):
    """Orientation (radians, of the long axis from the x axis) and elongation (long / short axis)."""
    half = np.sqrt(np.maximum(((cxx - cyy) / 2) ** 2 + cxy ** 2, 0))
    l1, l2 = (cxx + cyy) / 2 + half, np.maximum((cxx + cyy) / 2 - half, 1e-6)
    return 0.5 * np.arctan2(2 * cxy, cxx - cyy), np.sqrt(np.maximum(l1, 1e-6) / l2)


def _default_arrays(rgb, background, o, model, roi):
    """The default detector: columns x, y, area, dye code, confidence, orientation, elongation."""
    rgb = np.asarray(rgb)
    _check_frame(rgb, background)
    ox = oy = 0
    if roi:
        cropped = _crop_to_hair(rgb, background, o, _is_coarse(o, model))
        if cropped is None:
            return _no_regions()
        rgb, background, (ox, oy) = cropped
    per_dye = _regions(rgb, background, o, model)
    if not per_dye:
        return _no_regions()
    measured = []
    for k, lab, like, n, stats, mo in per_dye:
        mo = mo if mo is not None else _region_moments(lab, like, n)
        keep = (mo[6] > 0) & (stats[1:, cv2.CC_STAT_AREA] >= o.min_area)
        measured.append((k, lab, like, stats, keep, mo))
    areas = np.concatenate([mo[6][keep] for *_, keep, mo in measured])
    # a stripe's size: the median region, and, for "several stripes", the upper quartile (the
    # fragments of hidden stripes pull the median down, most where much is hidden)
    typical, upper = (float(v) for v in np.percentile(areas, [50, 75])) if len(areas) else (0.0, 0.0)
    cols = []
    for k, lab, like, stats, keep, (s, mx, my, cxx, cyy, cxy, cnt) in measured:
        ids = np.flatnonzero(keep) + 1
        x, y, area = mx[keep], my[keep], cnt[keep].astype(np.int64)
        conf = s[keep] / cnt[keep]
        c_xx, c_yy, c_xy = cxx[keep], cyy[keep], cxy[keep]
        if typical > 0 and o.split_factor > 0:
            x, y, area, conf, c_xx, c_yy, c_xy = _split_merged(rgb, lab, like, stats, ids, x, y, area, conf, c_xx, c_yy,
                                                               c_xy, typical, upper, o.split_factor)
            x, y, area, conf, c_xx, c_yy, c_xy = _merge_fragments(x, y, area, conf, c_xx, c_yy, c_xy, typical,
                                                                   lambda p, q: _all_subject(rgb, background, o, p, q))
        ang, elong = _shape(c_xx, c_yy, c_xy)
        cols.append((x + ox, y + oy, area, np.full(len(x), k), conf, ang, elong))
    return tuple(np.concatenate(c) for c in zip(*cols))


def _columns(cols: list[list], gone: set) -> tuple:
    """The region columns (x, y, area, conf, cxx, cyy, cxy) as arrays, without the rows in `gone`
    (regions replaced by the rows appended after them)."""
    keep = [j for j in range(len(cols[0])) if j not in gone]
    return tuple(np.asarray([col[j] for j in keep], dtype=np.int64 if c == 2 else np.float64)
                 for c, col in enumerate(cols))


#: a region over 1.15 times a typical stripe's area (up to the size rule, :func:`_split_merged`),
#: filling less of its convex hull than this, is two overlapping stripes (crossing)
SOLIDITY = 0.85
#: a region of at least `_SHADE_PIXELS` pixels, over 1.05 times a typical stripe's area (up to
#: the size rule), whose two parts differ in brightness by more than `_TWO_SHADES`, is two stripes side by
#: side (:func:`_best_partition`); smaller regions are too few pixels, mostly edges, to tell.
#: Chosen on three full-HD captures (recall of stripes at least half visible).
_SHADE_PIXELS = 400
_TWO_SHADES = 0.03
#: a region large for its frame (the size rule) that fills this much of its minimum-area rectangle,
#: is at least `_ELONGATED` times longer than wide and is of one shade (judged in regions of
#: `_SHADE_PIXELS` and more) is one near stripe, not two. Chosen on five full-HD captures.
_RECTANGLE = 0.88
_ELONGATED = 1.35
#: such a region's parts are taken across its short axis when they differ this many times more in
#: brightness than the parts across its long axis
_CONTRAST = 2.0


def _split_merged(rgb, lab, like, stats, ids, x, y, area, conf, cxx, cyy, cxy, typical, upper, factor):
    """Regions that hold several stripes of one dye, parted into them (:func:`_best_partition`).

    A region over `factor` times the `upper` quartile of the frame's region areas holds about
    area / `typical` (the median) stripes, unless it is an elongated rectangle of one shade
    about two typical stripes large (`_RECTANGLE`). One up to that size but a little larger than a
    typical stripe holds two if it is far from convex (`SOLIDITY`), or, if large, its two parts
    differ in brightness (`_TWO_SHADES`); else it is one stripe near the camera.
    """
    H_, W_ = lab.shape

    def pixels(i):  # inside the region's box (grown by the pixel the growth may add), with their R+G+B
        bx, by, bw, bh = stats[ids[i], :4]
        x0, y0 = max(bx - 1, 0), max(by - 1, 0)
        x1, y1 = min(bx + bw + 1, W_), min(by + bh + 1, H_)
        xs, ys, bright = _engine.region_pixels(lab, rgb, x0, y0, x1, y1, ids[i])
        return ys * W_ + xs, np.column_stack([xs, ys]).astype(np.float64), bright

    def outline(i):  # the region's boundary pixels: the same convex hull as all its pixels, far fewer
        bx, by, bw, bh = stats[ids[i], :4]
        x0, y0 = max(bx - 1, 0), max(by - 1, 0)
        sub = (lab[y0:min(by + bh + 1, H_), x0:min(bx + bw + 1, W_)] == ids[i]).astype(np.uint8)
        contours, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(int(x0), int(y0)))
        return np.concatenate(contours).astype(np.float32)

    def partition(i, k):  # (pixel indices, pixel centres (n, 2), part of each, brightness contrast of the parts)
        pix, pts, bright = pixels(i)
        return (pix, pts, *_best_partition(pts, bright if len(pts) >= _SHADE_PIXELS else None, k,
                                           (cxx[i], cyy[i], cxy[i])))

    def solidity(i):
        hull = cv2.convexHull(outline(i))
        return area[i] / (cv2.contourArea(hull) + cv2.arcLength(hull, True) / 2 + 1)  # pixel centres -> area

    def rectangular(i):  # share of its minimum-area rectangle the region fills
        (_, _), (w, h), _ = cv2.minAreaRect(outline(i))
        return area[i] / ((w + 1) * (h + 1))  # pixel centres -> area

    elong = _shape(cxx, cyy, cxy)[1]
    parts = {}
    for i in np.flatnonzero(area > factor * upper):
        k = int(np.clip(np.rint(area[i] / typical), 2, 4))
        p = partition(i, k)
        # a large, elongated rectangle of one shade is one stripe near the camera: a stripe is a
        # band across its strand, longer than the strand is wide; two of one dye overlapping
        # seldom make one rectangle, and two side by side make a squarer one
        if (k == 2 and area[i] >= _SHADE_PIXELS and p[3] <= _TWO_SHADES and elong[i] >= _ELONGATED
                and rectangular(i) >= _RECTANGLE):
            continue
        parts[int(i)] = p
    # a little larger than one stripe, and far from convex, or in two parts of two brightnesses:
    # two stripes of one dye overlapping (crossing, or side by side)
    for i in np.flatnonzero((area > 1.05 * typical) & (area <= factor * upper)):
        if area[i] > 1.15 * typical and solidity(i) < SOLIDITY:
            parts[int(i)] = partition(i, 2)
        elif area[i] >= _SHADE_PIXELS:
            p = partition(i, 2)
            if p[3] > _TWO_SHADES:
                parts[int(i)] = p
    if not parts:
        return x, y, area, conf, cxx, cyy, cxy
    out = [list(a) for a in (x, y, area, conf, cxx, cyy, cxy)]
    for pix, pts, part, _ in parts.values():
        k = int(part.max()) + 1
        w = like.ravel()[pix].astype(np.float64)
        # every part's weighted moments at once
        px, py = pts[:, 0], pts[:, 1]
        sums = [np.bincount(part, v, k) for v in (w, w * px, w * py, w * px * px, w * py * py, w * px * py)]
        cnt = np.bincount(part, None, k)
        for c in np.flatnonzero(cnt >= 3):
            sw, sx, sy, sxx, syy, sxy = (v[c] for v in sums)
            mx_, my_ = sx / sw, sy / sw
            vals = (mx_, my_, int(cnt[c]), sw / cnt[c], sxx / sw - mx_ ** 2, syy / sw - my_ ** 2, sxy / sw - mx_ * my_)
            for col, v in zip(out, vals):
                col.append(v)
    return _columns(out, set(parts))


def _best_partition(pts: np.ndarray, bright: np.ndarray | None, k: int, cov: tuple) -> tuple[np.ndarray, float]:
    """(part of each pixel, brightness contrast of the parts) of a region holding `k` stripes.

    Its pixel centres `pts` (n, 2) float64 are parted by k-means started from k slices across the
    region's long axis (from its moments `cov`: xx, yy, xy), or, for two parts, across its
    short axis when those parts differ clearly more in brightness. `bright` (n,), the pixels'
    R+G+B, is given for regions of `_SHADE_PIXELS` and more; smaller ones, and more parts,
    go to OpenCV's k-means from the long axis only.

    Two stripes end to end part across the long axis; two side by side (neighbouring strands,
    one in front of the other) part across the short one, though their union is often longer
    than wide. Two strands lie at two angles to the light, so their stripes differ in
    brightness, and one stripe's halves do not. The contrast is the variance of the parts' mean
    brightness over that within them (NaN where it is not measured). The starts are
    deterministic (the same in every worker process).
    """
    if k == 2 and bright is not None:
        cxx, cyy, cxy = cov
        angle = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
        px, py = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
        best, best_score = None, -1.0
        for ax, ay in ((np.cos(angle), np.sin(angle)), (-np.sin(angle), np.cos(angle))):  # long axis first
            part, score = _engine.two_means(px, py, bright, ax, ay, 20)
            if score > best_score * _CONTRAST:  # the long axis's slices unless the other is clearly better
                best, best_score = part, score
        return best, best_score
    pts = pts.astype(np.float32)  # OpenCV's k-means takes float32 (the pixel centres are exact in it)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.1)
    axis = np.linalg.eigh(np.cov(pts.T))[1][:, -1]
    rank = np.empty(len(pts), np.int64)
    rank[np.argsort(pts @ axis.astype(np.float32))] = np.arange(len(pts))
    start = np.minimum((rank * k) // len(pts), k - 1).astype(np.int32)
    _, part, _ = cv2.kmeans(pts, k, start.reshape(-1, 1), crit, 1, cv2.KMEANS_USE_INITIAL_LABELS)
    return part.ravel(), float("nan")


def _all_subject(rgb, background, o, p, q, n: int = 12) -> bool:
    """Whether every point of the segment from p to q (pixel x, y) is subject, not backdrop."""
    t = np.linspace(0, 1, n)[:, None]
    xy = np.rint(np.asarray(p) * (1 - t) + np.asarray(q) * t).astype(int)
    H, W = rgb.shape[:2]
    xs, ys = np.clip(xy[:, 0], 0, W - 1), np.clip(xy[:, 1], 0, H - 1)
    planes = [np.ascontiguousarray(rgb[ys, xs, c])[None] for c in range(3)]
    bg = background[ys, xs][None] if background is not None else None
    return bool(_foreground(planes, bg, o.background_threshold).all())


def _merge_fragments(x, y, area, conf, cxx, cyy, cxy, typical, joined=None):
    """Two small regions of one dye close together are one stripe cut by a strand in front of it.

    ``joined(p, q)``, if given, says whether the two fragments' centres (x, y) are joined by
    the subject: two small stripes with backdrop between them are not one.
    """
    small = np.flatnonzero(area < 0.6 * typical)
    if len(small) < 2:
        return x, y, area, conf, cxx, cyy, cxy
    reach = 1.3 * np.sqrt(typical)
    d = np.hypot(x[small, None] - x[None, small], y[small, None] - y[None, small])
    pairs = [(d[a, b], small[a], small[b]) for a in range(len(small)) for b in range(a + 1, len(small))
             if d[a, b] <= reach and area[small[a]] + area[small[b]] <= 1.2 * typical
             and (joined is None or joined((x[small[a]], y[small[a]]), (x[small[b]], y[small[b]])))]
    used, merged = set(), []
    for _, i, j in sorted(pairs):
        if i in used or j in used:
            continue
        used.update((i, j))
        merged.append((i, j))
    if not merged:
        return x, y, area, conf, cxx, cyy, cxy
    cols = [list(a) for a in (x, y, area, conf, cxx, cyy, cxy)]
    for i, j in merged:
        wi, wj = area[i] * conf[i], area[j] * conf[j]
        t = wi + wj
        mx_, my_ = (wi * x[i] + wj * x[j]) / t, (wi * y[i] + wj * y[j]) / t
        # covariance of the union: the parts' own plus the spread of their centres
        vxx = (wi * (cxx[i] + (x[i] - mx_) ** 2) + wj * (cxx[j] + (x[j] - mx_) ** 2)) / t
        vyy = (wi * (cyy[i] + (y[i] - my_) ** 2) + wj * (cyy[j] + (y[j] - my_) ** 2)) / t
        vxy = (wi * (cxy[i] + (x[i] - mx_) * (y[i] - my_)) + wj * (cxy[j] + (x[j] - mx_) * (y[j] - my_))) / t
        for col, v in zip(cols, (mx_, my_, area[i] + area[j], t / (area[i] + area[j]), vxx, vyy, vxy)):
            col.append(v)
    return _columns(cols, {i for pair in merged for i in pair})


#: the frames of an empty-backdrop video that make its plate (:func:`background_plate`)
BACKGROUND_FRAMES = 15


def background_plate(path: str | os.PathLike, *, max_frames: int = BACKGROUND_FRAMES) -> np.ndarray:
    """The per-pixel median of the first frames of an empty-backdrop video, (H, W, 3) uint8."""
    with VideoReader(path) as video:
        frames = [img for _, img in video.frames(0, max_frames, format="rgb")]
    if not frames:
        from .errors import HairlabError

        raise HairlabError(path, "background video has no frames")
    return np.median(np.stack(frames), axis=0).astype(frames[0].dtype)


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
    parts = []
    with VideoReader(path) as video:
        n = (stop if stop is not None else video.frame_count) - start
        for i, img in tqdm(video.frames(start, stop, format="rgb"), total=n, desc=f"detect {camera}", unit="frame",
                           disable=not progress, leave=False):
            if background is not None and background.dtype != img.dtype:  # 16-bit or float footage: 8-bit levels
                background = background.astype(img.dtype)
            cols = _detect_arrays(img, background, options, True, color_model)
            parts.append((np.full(len(cols[0]), i, np.int64), *cols))
    if len(parts) < n:
        from .errors import HairlabError

        raise HairlabError(path, f"decoded {len(parts)} of frames {start}..{start + n - 1}: the video ends early "
                                 f"(hairlab check --deep tells more)")
    if not parts:
        return empty({**DETECTIONS, **DETECTION_SHAPE})
    return _table(camera, *(np.concatenate(col) for col in zip(*parts)))
