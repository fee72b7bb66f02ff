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


def _hair_box(rgb, background, options, *, margin: int = 8, coarse: bool = False):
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
