"""Compiled per-pixel kernels of the default detector (Numba).

One pass over the frame's hair box classifies every pixel (subject, bright enough,
saturated, then its dye and likelihood from the colour model's lookup table), and one
pass over a label image sums each region's weighted moments. Each replaces a dozen
whole-image NumPy passes and their temporary arrays; the results are the same, in
the same float32 arithmetic.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: bit set in the code image where a pixel lies within the core fraction of the colour distance
CORE_BIT = 4


@njit(cache=True, nogil=True)
def classify(rgb, bg, use_bg, bg_threshold, min_brightness, lut_code, lut_like, levels, core_like, code, like):
    """Fill `code` (uint8: 0, or dye + 1 with :data:`CORE_BIT` added in the core) and `like` (float32).

    `rgb` and `bg` are (H, W, 3) uint8 (views are fine); `bg` is ignored unless `use_bg`.
    The tests are those of ``detect._bright_subject`` and ``detect._saturated``.
    """
    H, W = code.shape
    lv = np.float32(levels)
    for y in range(H):
        for x in range(W):
            r = np.int32(rgb[y, x, 0])
            g = np.int32(rgb[y, x, 1])
            b = np.int32(rgb[y, x, 2])
            total = r + g + b
            code[y, x] = 0
            like[y, x] = 0.0
            if total < min_brightness:
                continue
            top = max(r, g, b)
            if use_bg:
                d = max(abs(r - np.int32(bg[y, x, 0])), abs(g - np.int32(bg[y, x, 1])),
                        abs(b - np.int32(bg[y, x, 2])))
                if d < bg_threshold:
                    continue
            else:
                if not (top < 255 - 2 * bg_threshold or top - min(r, g, b) >= bg_threshold):
                    continue
            if top * 10 <= 4 * total:
                continue
            scale = lv / np.float32(total)
            ri = min(np.int32(np.float32(r) * scale), levels - 1)
            gi = min(np.int32(np.float32(g) * scale), levels - 1)
            cell = ri * levels + gi
            c = lut_code[cell]
            if c == 0:
                continue
            w = lut_like[cell]
            code[y, x] = c + CORE_BIT if w >= core_like else c
            like[y, x] = w


@njit(cache=True, nogil=True)
def region_moments(lab, w, n):
    """Per label 0..n-1: weight sum, weighted sums of x, y, xx, yy, xy (float64) and pixel count."""
    s = np.zeros(n)
    sx = np.zeros(n)
    sy = np.zeros(n)
    sxx = np.zeros(n)
    syy = np.zeros(n)
    sxy = np.zeros(n)
    cnt = np.zeros(n, np.int64)
    H, W = lab.shape
    for y in range(H):
        fy = np.float64(y)
        for x in range(W):
            L = lab[y, x]
            if L == 0:
                continue
            ww = np.float64(w[y, x])
            fx = np.float64(x)
            s[L] += ww
            sx[L] += ww * fx
            sy[L] += ww * fy
            sxx[L] += ww * fx * fx
            syy[L] += ww * fy * fy
            sxy[L] += ww * fx * fy
            cnt[L] += 1
    return s, sx, sy, sxx, syy, sxy, cnt


@njit(cache=True, nogil=True)
def dyed_box(rgb, bg, use_bg, step, bg_threshold, min_brightness, ratio_permille):
    """(x0, y0, x1, y1) of the pixels on every `step`-th row and column that may be dyed; x1 < 0 if none.

    A pixel may be dyed when it is subject (by the background plate, or the white-backdrop
    model), bright enough, and either (``ratio_permille`` > 0, the paper's test) one channel
    holds more than that share (per mille) of R+G+B, or (``ratio_permille`` <= 0, the default
    detector's superset) 40 % of it.
    """
    H, W = rgb.shape[0], rgb.shape[1]
    x0, y0, x1, y1 = W, H, -1, -1
    for y in range(0, H, step):
        for x in range(0, W, step):
            r = np.int32(rgb[y, x, 0])
            g = np.int32(rgb[y, x, 1])
            b = np.int32(rgb[y, x, 2])
            total = r + g + b
            if total < min_brightness:
                continue
            top = max(r, g, b)
            if use_bg:
                d = max(abs(r - np.int32(bg[y, x, 0])), abs(g - np.int32(bg[y, x, 1])),
                        abs(b - np.int32(bg[y, x, 2])))
                if d < bg_threshold:
                    continue
            elif not (top < 255 - 2 * bg_threshold or top - min(r, g, b) >= bg_threshold):
                continue
            if ratio_permille > 0:
                if top * 1000 <= ratio_permille * total:
                    continue
            elif top * 10 <= 4 * total:
                continue
            x0, y0 = min(x0, x), min(y0, y)
            x1, y1 = max(x1, x), max(y1, y)
    return x0, y0, x1, y1


@njit(cache=True, nogil=True)
def refine(rgb, bg, use_bg, bg_threshold, min_brightness, lut_code, lut_like, levels, coarse, anywhere, lab, like,
           sums):
    """Full-resolution regions from half-resolution ones.

    ``coarse`` (3, H // 2 + 1, W // 2 + 1) uint16 holds each dye's regions found at half
    resolution (grown); a full-resolution pixel joins region L of dye k when its half-resolution
    parent is in L and the pixel itself classifies as dye k (the tests of :func:`classify`);
    ``anywhere`` (uint8, half resolution) is nonzero where any dye has a region. Sets ``lab``
    (3, H, W) uint16 and ``like`` (H, W) float32, which must come in zeroed, and adds each region's moments
    to ``sums`` (3, 7, n) float64: weight, weighted x, y, xx, yy, xy, and pixel count (the sums of
    :func:`region_moments`, in the same order). Pixels outside every coarse region are not
    classified at all.
    """
    H, W = like.shape
    lv = np.float32(levels)
    for y in range(H):
        yh = y >> 1
        for x in range(W):
            xh = x >> 1
            if anywhere[yh, xh] == 0:
                continue
            r = np.int32(rgb[y, x, 0])
            g = np.int32(rgb[y, x, 1])
            b = np.int32(rgb[y, x, 2])
            total = r + g + b
            if total < min_brightness:
                continue
            top = max(r, g, b)
            if use_bg:
                d = max(abs(r - np.int32(bg[y, x, 0])), abs(g - np.int32(bg[y, x, 1])),
                        abs(b - np.int32(bg[y, x, 2])))
                if d < bg_threshold:
                    continue
            elif not (top < 255 - 2 * bg_threshold or top - min(r, g, b) >= bg_threshold):
                continue
            if top * 10 <= 4 * total:
                continue
            scale = lv / np.float32(total)
            ri = min(np.int32(np.float32(r) * scale), levels - 1)
            gi = min(np.int32(np.float32(g) * scale), levels - 1)
            c = lut_code[ri * levels + gi]
            if c == 0:
                continue
            L = coarse[c - 1, yh, xh]
            if L == 0:
                continue
            w = lut_like[ri * levels + gi]
            lab[c - 1, y, x] = L
            like[y, x] = w
            ww, fx, fy = np.float64(w), np.float64(x), np.float64(y)
            k = c - 1
            sums[k, 0, L] += ww
            sums[k, 1, L] += ww * fx
            sums[k, 2, L] += ww * fy
            sums[k, 3, L] += ww * fx * fx
            sums[k, 4, L] += ww * fy * fy
            sums[k, 5, L] += ww * fx * fy
            sums[k, 6, L] += 1.0
