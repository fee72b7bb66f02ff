"""Which pixels are the subject, and the box around the dyed ones: the first steps both detectors share."""

from __future__ import annotations

import cv2
import numpy as np

from . import _engine


def _foreground(planes: list[np.ndarray], background: np.ndarray | None, threshold: int) -> np.ndarray:
    """Pixels that are not the backdrop; `planes` are the frame's R, G, B planes."""
    if background is not None:
        diff = [cv2.absdiff(p, b) for p, b in zip(planes, cv2.split(background))]
        return cv2.max(cv2.max(diff[0], diff[1]), diff[2]) >= threshold
    # white-backdrop model: the backdrop is bright and grey; anything darker or coloured is subject
    mx = cv2.max(cv2.max(planes[0], planes[1]), planes[2])
    mn = cv2.min(cv2.min(planes[0], planes[1]), planes[2])
    return (mx < 255 - threshold * 2) | (cv2.subtract(mx, mn) >= threshold)


def _bright_subject(planes, background, options) -> tuple[np.ndarray, np.ndarray]:
    """(pixels of the subject bright enough to judge their colour, R+G+B as int32)."""
    total = planes[0].astype(np.int32) + planes[1] + planes[2]
    return _foreground(planes, background, options.background_threshold) & (total >= options.min_brightness), total


#: pixels around the dyed ones that :func:`_hair_box` keeps (beyond what the opening and median take)
_MARGIN = 8


def _hair_box(rgb, background, options, *, margin: int = _MARGIN, coarse: bool = False):
    """(x0, y0, x1, y1) around every region the paper's steps can keep; None if there is none.

    A region that survives the opening (erosion by a k x k square) holds a whole k x k
    block of dye pixels, so testing every k-th pixel of every k-th row finds each one;
    the margin covers the dilation and the median filter. The steps are local, so
    inside this box they give the same regions as on the whole frame, for a fraction
    of the pixels (the hair fills a small part of a full-HD view). With `coarse` (regions
    found at half resolution, :func:`_coarse_regions`) every 2k-th pixel is enough.
    """
    H, W = rgb.shape[:2]
    k = max(int(options.morph_kernel), 1)
    if coarse:  # an opening at half resolution keeps regions holding a 2k x 2k block
        k *= 2
    ratio = int(round(options.ratio_threshold * 1000)) if options.method == "paper" else 0
    x0, y0, x1, y1 = _engine.dyed_box(rgb, background if background is not None else rgb, background is not None,
                                      k, int(options.background_threshold), int(options.min_brightness), ratio)
    if x1 < 0:
        return None
    pad = margin + k + options.median_size
    x0, y0 = max(x0 - pad, 0), max(y0 - pad, 0)
    if coarse:  # on even pixels: the half-resolution grid is the frame's, wherever the box falls
        x0, y0 = x0 & ~1, y0 & ~1
    return x0, y0, min(x1 + 1 + pad, W), min(y1 + 1 + pad, H)


def _box_step(options, coarse: bool) -> int:
    """The pixel step of :func:`_hair_box`'s search."""
    return max(int(options.morph_kernel), 1) * (2 if coarse else 1)


def _sampled_plate(background, options, coarse: bool = False):
    """The background plate's pixels :func:`_hair_box_yuv` compares (None: no plate), once per video."""
    if background is None:
        return None
    k = _box_step(options, coarse)
    return np.ascontiguousarray(background[::k, ::k])


def _hair_box_yuv(planes, background, options, *, coarse: bool = False, sampled=None):
    """(x0, y0, x1, y1) of a 4:2:0 frame (:func:`hairlab.video.yuv420_planes`) that holds :func:`_hair_box`
    of its RGB frame and the margin that box's own search needs around it; None if nothing may be dyed.

    Found on the planes without converting them (:func:`_engine.dyed_box_yuv`, tests loosened
    by the conversion's error), so only this box is converted. Its corners are even and its
    top-left lies on the grid :func:`_hair_box` samples, so that :func:`_hair_box` of the box's
    RGB (padded as on the whole frame) is the frame's own box, the same pixels. `sampled` is
    :func:`_sampled_plate` of `background`, if the caller keeps it.
    """
    Y = planes[0]
    H, W = Y.shape
    k = _box_step(options, coarse)
    ratio = int(round(options.ratio_threshold * 1000)) if options.method == "paper" else 0
    if background is not None and sampled is None:
        sampled = _sampled_plate(background, options, coarse)
    bg = sampled if background is not None else np.zeros((1, 1, 3), np.uint8)
    x0, y0, x1, y1 = _engine.dyed_box_yuv(Y, planes[1], planes[2], bg, background is not None, k,
                                          int(options.background_threshold), int(options.min_brightness), ratio,
                                          _engine.YUV_ERROR)
    if x1 < 0:
        return None
    pad = _MARGIN + k + options.median_size
    grid = int(np.lcm(k, 2))
    x0, y0 = max(x0 - pad, 0) // grid * grid, max(y0 - pad, 0) // grid * grid
    x1, y1 = min(x1 + 1 + pad, W), min(y1 + 1 + pad, H)
    return x0, y0, min(x1 + (x1 & 1), W), min(y1 + (y1 & 1), H)


def _crop_to_hair(rgb, background, options, coarse: bool = False):
    """(frame crop, background crop, (x0, y0)) inside :func:`_hair_box`; None if nothing is dyed."""
    box = _hair_box(rgb, background, options, coarse=coarse)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    bg = background[y0:y1, x0:x1] if background is not None else None
    return rgb[y0:y1, x0:x1], bg, (x0, y0)


def _check_frame(rgb, background):
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype not in (np.uint8, np.float32):
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 (or float32, 8-bit levels) image, got {rgb.shape} "
                         f"{rgb.dtype}")
    if background is not None and background.shape != rgb.shape:
        raise ValueError(f"background: shape {background.shape} differs from the frame's {rgb.shape}")
