"""Colour models: each camera's dye chromaticities, learnt from the user's first-frame names, and the
per-pixel classification by them (Mahalanobis distance, through a lookup table)."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd

from ..config import DetectConfig
from ..tables import DYES
from . import _engine
from .pixels import _bright_subject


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
        """The model as JSON-ready lists (``output/color_models.json``)."""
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
        """Inverse of :meth:`to_dict`."""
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
    from .default import default_regions  # (default imports this module)

    model = ColorModel(mean, icov)
    found = default_regions(rgb, background, options, roi=True, color_model=model)
    x, y, area = found.x, found.y, found.area
    if len(x):
        d = np.hypot(points.x.to_numpy()[:, None] - x[None], points.y.to_numpy()[:, None] - y[None])
        near = d.min(axis=1) <= max(3 * r, 5.0)
        if near.any():
            model = ColorModel(mean, icov, float(np.median(area[d.argmin(axis=1)[near]])))
    return model


def _distances(chroma, model, options):
    """(3, ...) squared colour distance of chromaticities to each dye (inf: not that dye)."""
    d2 = np.full((len(DYES), *chroma[0].shape), np.inf, np.float32)
    for k, dye in enumerate(DYES):
        if model is not None and dye in model.mean:
            m, a = np.asarray(model.mean[dye], np.float32), np.asarray(model.icov[dye], np.float32)
            u, v = chroma[0] - m[0], chroma[1] - m[1]
            d2[k] = a[0, 0] * u * u + 2 * a[0, 1] * u * v + a[1, 1] * v * v
        else:  # the ratio test, as a distance: 0 well inside, the threshold's distance at its edge
            excess = (chroma[k] - options.ratio_threshold) / 0.05
            top = options.color_distance ** 2
            d2[k] = np.where(excess > 0, np.maximum(top - excess * top, 0), np.inf)
    return d2


#: chromaticity steps of the lookup table (1/256: a third of the narrowest colour spread)
_LUT_LEVELS = 256
_LUTS: dict = {}


def _chroma_lut(model, options):
    """(dye code + 1, or 0) and likelihood for every quantised (r, g): the per-pixel work done once per model."""
    key = (model.key if model is not None else None, options.ratio_threshold, options.color_distance)
    lut = _LUTS.get(key)
    if lut is None:
        q = (np.arange(_LUT_LEVELS, dtype=np.float32) + 0.5) / _LUT_LEVELS
        r, g = np.meshgrid(q, q, indexing="ij")
        d2 = _distances([r, g, 1 - r - g], model, options)
        best = np.argmin(d2, axis=0)
        dmin = np.take_along_axis(d2, best[None], 0)[0]
        good = (dmin <= options.color_distance ** 2) & (r + g <= 1)
        like = np.exp(-0.5 * dmin / max(options.color_distance ** 2 / 4, 1e-6))
        code = np.where(good, best + 1, 0).astype(np.uint8).ravel()
        lut = (code, np.where(good, np.maximum(like, 1e-3), 0).astype(np.float32).ravel())
        if len(_LUTS) > 64:
            _LUTS.clear()
        _LUTS[key] = lut
    return lut


def _classified(rgb, background, options, model: ColorModel | None):
    """(uint8 code image: 0, or dye code + 1 with CORE_BIT in the core; float32 likelihood image).

    The colour model's, or the ratio test's, through its lookup table; pixels that are
    backdrop, too dark or unsaturated (the undyed hair, skin) are 0 (one compiled pass).
    """
    H, W = rgb.shape[:2]
    code, like = np.empty((H, W), np.uint8), np.empty((H, W), np.float32)
    code_lut, like_lut = _chroma_lut(model, options)
    bg = background if background is not None else rgb
    _engine.classify(rgb, bg, background is not None, int(options.background_threshold), int(options.min_brightness),
                     code_lut, like_lut, _LUT_LEVELS, np.float32(_CORE_LIKELIHOOD), code, like)
    return code, like


#: regions are found among pixels within this fraction of the colour distance, then measured over all of it
#: (a region's core is surely its dye, its edge is mixed with what lies beside; docs/tuning.md)
_CORE_FRACTION = 0.7
_CORE_LIKELIHOOD = float(np.exp(-2 * _CORE_FRACTION ** 2))  # the likelihood exp(-2 d^2 / D^2) there
