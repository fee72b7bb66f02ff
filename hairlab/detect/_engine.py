"""Compiled per-pixel kernels of the detectors (Numba).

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


@njit(cache=True, inline="always")
def _subject(rgb, bg, use_bg, y, x, bg_threshold, min_brightness):
    """(R, G, R+G+B, max channel) of pixel (y, x); R+G+B is -1 unless the pixel is subject (by the
    background plate, or the white-backdrop model) and at least `min_brightness` bright."""
    # float32: exact for 8-bit frames (sums up to 765), and keeps a 16-bit or float frame's fractions
    r = np.float32(rgb[y, x, 0])
    g = np.float32(rgb[y, x, 1])
    b = np.float32(rgb[y, x, 2])
    total = r + g + b
    top = max(r, g, b)
    if total < min_brightness:
        return r, g, np.float32(-1), top
    if use_bg:
        d = max(abs(r - np.float32(bg[y, x, 0])), abs(g - np.float32(bg[y, x, 1])), abs(b - np.float32(bg[y, x, 2])))
        if d < bg_threshold:
            return r, g, np.float32(-1), top
    elif not (top < 255 - 2 * bg_threshold or top - min(r, g, b) >= bg_threshold):
        return r, g, np.float32(-1), top
    return r, g, total, top


@njit(cache=True, inline="always")
def _dye_cell(rgb, bg, use_bg, y, x, bg_threshold, min_brightness, levels):
    """Lookup-table cell of pixel (y, x)'s quantised chromaticity (r, g), or -1 when it cannot be dyed:
    not subject, too dark, or no channel holding 40 % of R+G+B (far looser than any colour model)."""
    r, g, total, top = _subject(rgb, bg, use_bg, y, x, bg_threshold, min_brightness)
    if total < 0 or top * 10 <= 4 * total:
        return -1
    scale = np.float32(levels) / np.float32(total)
    ri = min(np.int32(np.float32(r) * scale), levels - 1)
    gi = min(np.int32(np.float32(g) * scale), levels - 1)
    return ri * levels + gi


@njit(cache=True, inline="always")
def _add_moments(sums, L, w, x, y):
    """Add pixel (x, y) of weight w to region L's sums (7, n): weight, x, y, xx, yy, xy, count."""
    ww, fx, fy = np.float64(w), np.float64(x), np.float64(y)
    sums[0, L] += ww
    sums[1, L] += ww * fx
    sums[2, L] += ww * fy
    sums[3, L] += ww * fx * fx
    sums[4, L] += ww * fy * fy
    sums[5, L] += ww * fx * fy
    sums[6, L] += 1.0


@njit(cache=True, nogil=True)
def classify(rgb, bg, use_bg, bg_threshold, min_brightness, lut_code, lut_like, levels, core_like, code, like):
    """Fill `code` (uint8: 0, or dye + 1 with :data:`CORE_BIT` added in the core) and `like` (float32).

    `rgb` and `bg` are (H, W, 3) uint8, or float32 in 8-bit levels (views are fine); `bg` is ignored unless `use_bg`.
    """
    H, W = code.shape
    for y in range(H):
        for x in range(W):
            code[y, x] = 0
            like[y, x] = 0.0
            cell = _dye_cell(rgb, bg, use_bg, y, x, bg_threshold, min_brightness, levels)
            if cell < 0 or lut_code[cell] == 0:
                continue
            w = lut_like[cell]
            code[y, x] = lut_code[cell] + CORE_BIT if w >= core_like else lut_code[cell]
            like[y, x] = w


@njit(cache=True, nogil=True)
def region_moments(lab, w, n):
    """(7, n) sums per label 0..n-1: weight, weighted x, y, xx, yy, xy (float64) and pixel count."""
    sums = np.zeros((7, n))
    H, W = lab.shape
    for y in range(H):
        for x in range(W):
            if lab[y, x] != 0:
                _add_moments(sums, lab[y, x], w[y, x], x, y)
    return sums


@njit(cache=True, nogil=True)
def dyed_box(rgb, bg, use_bg, step, bg_threshold, min_brightness, ratio_permille):
    """(x0, y0, x1, y1) of the pixels on every `step`-th row and column that may be dyed; x1 < 0 if none.

    A pixel may be dyed when it is subject, bright enough, and either (``ratio_permille`` > 0,
    the paper's test) one channel holds more than that share (per mille) of R+G+B, or
    (``ratio_permille`` <= 0, the default detector's superset) 40 % of it.
    """
    H, W = rgb.shape[0], rgb.shape[1]
    x0, y0, x1, y1 = W, H, -1, -1
    for y in range(0, H, step):
        for x in range(0, W, step):
            _, _, total, top = _subject(rgb, bg, use_bg, y, x, bg_threshold, min_brightness)
            if total < 0:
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
    (3, H, W) uint16 and ``like`` (H, W) float32, which must come in zeroed, and adds each
    region's moments to ``sums`` (3, 7, n) (those of :func:`region_moments`). Pixels outside
    every coarse region are not classified at all.
    """
    H, W = like.shape
    Wh = min(anywhere.shape[1], (W + 1) >> 1)
    for y in range(H):
        yh = y >> 1
        fy = np.float64(y)
        for xh in range(Wh):  # each half-resolution pixel's two in this row (the same raster order)
            if anywhere[yh, xh] == 0:
                continue
            for x in range(2 * xh, min(2 * xh + 2, W)):
                cell = _dye_cell(rgb, bg, use_bg, y, x, bg_threshold, min_brightness, levels)
                if cell < 0 or lut_code[cell] == 0:
                    continue
                k = lut_code[cell] - 1
                L = coarse[k, yh, xh]
                if L == 0:
                    continue
                lab[k, y, x] = L
                w = lut_like[cell]
                like[y, x] = w
                # :func:`_add_moments` on sums[k], indexed in place (a view of it per pixel costs more)
                ww, fx = np.float64(w), np.float64(x)
                sums[k, 0, L] += ww
                sums[k, 1, L] += ww * fx
                sums[k, 2, L] += ww * fy
                sums[k, 3, L] += ww * fx * fx
                sums[k, 4, L] += ww * fy * fy
                sums[k, 5, L] += ww * fx * fy
                sums[k, 6, L] += 1.0


@njit(cache=True, inline="always")
def _halve(px, py, part, ox, oy, nx, ny, cut):
    """Put each pixel in part 1 if ((x, y) - (ox, oy)) . (nx, ny) > cut, else 0.

    Returns (pixels that changed part, part 0's sums x, y, count, part 1's sums x, y, count).
    """
    changed = 0
    sx0 = sy0 = c0 = sx1 = sy1 = c1 = 0.0
    for i in range(px.size):
        q = np.int32(1) if (px[i] - ox) * nx + (py[i] - oy) * ny > cut else np.int32(0)
        if q != part[i]:
            part[i] = q
            changed += 1
        if q == 1:
            sx1 += px[i]
            sy1 += py[i]
            c1 += 1.0
        else:
            sx0 += px[i]
            sy0 += py[i]
            c0 += 1.0
    return changed, sx0, sy0, c0, sx1, sy1, c1


@njit(cache=True, nogil=True)
def two_means(px, py, bright, ax, ay, iters):
    """Two-means of a region's pixels (float64 px, py), started from the halves across axis (ax, ay)
    on either side of the centroid.

    Returns (part (n,) int32 of 0 / 1, brightness contrast of the parts): the variance of the
    parts' mean brightness over the mean squared brightness deviation within them (plus 1 so
    that flat regions give 0). Lloyd's iterations stop when no pixel changes part.
    """
    n = px.size
    part = np.zeros(n, np.int32)
    _, sx0, sy0, c0, sx1, sy1, c1 = _halve(px, py, part, px.mean(), py.mean(), ax, ay, 0.0)
    for _ in range(iters):
        if c0 == 0 or c1 == 0:
            break
        mx0, my0, mx1, my1 = sx0 / c0, sy0 / c0, sx1 / c1, sy1 / c1
        # nearer centre 1 <=> on its side of the bisector: a linear test per pixel
        changed, sx0, sy0, c0, sx1, sy1, c1 = _halve(px, py, part, 0.0, 0.0, mx1 - mx0, my1 - my0,
                                                     0.5 * (mx1 * mx1 + my1 * my1 - mx0 * mx0 - my0 * my0))
        if changed == 0:
            break
    if c0 == 0 or c1 == 0:
        return part, 0.0
    b0 = b1 = 0.0
    for i in range(n):
        if part[i] == 1:
            b1 += bright[i]
        else:
            b0 += bright[i]
    m0, m1 = b0 / c0, b1 / c1
    within = 0.0
    for i in range(n):
        d = bright[i] - (m1 if part[i] == 1 else m0)
        within += d * d
    return part, ((m0 - m1) / 2) ** 2 / (within / n + 1.0)


@njit(cache=True, nogil=True)
def kmeans_labels(px, py, k, start, max_iter, eps2):
    """OpenCV's ``cv2.kmeans(pts, k, start, (EPS + MAX_ITER, max_iter, sqrt(eps2)), 1,
    KMEANS_USE_INITIAL_LABELS)`` labels, step for step in the same float32 arithmetic (the same labels).

    `px`, `py` (n,) float32 are the points, `start` (n,) int32 their first labels in [0, k).
    Lloyd's iterations: centres from the labels (summed in float32 in point order; an empty
    part takes the point of the largest part farthest from that part's centre), then each
    point to its nearest centre (the first of equals), until `max_iter` centre updates or no
    centre moving more than sqrt(`eps2`); the last centres relabel nothing (as in OpenCV).
    Without OpenCV's call per point and centre, a third of its time on the large regions of
    studio footage.
    """
    n = px.size
    labels = start.copy()
    cx, cy = np.zeros(k, np.float32), np.zeros(k, np.float32)
    ox, oy = np.zeros(k, np.float32), np.zeros(k, np.float32)
    counters = np.zeros(k, np.int64)
    max_count = min(max(max_iter, 2), 100)
    it = 0
    while True:
        shift = np.inf if it == 0 else 0.0
        ox[:] = cx
        oy[:] = cy
        cx[:] = 0
        cy[:] = 0
        counters[:] = 0
        for i in range(n):
            c = labels[i]
            cx[c] += px[i]
            cy[c] += py[i]
            counters[c] += 1
        for c in range(k):
            if counters[c] != 0:
                continue
            big = 0
            for c1 in range(1, k):
                if counters[big] < counters[c1]:
                    big = c1
            scale = np.float32(1.0) / np.float32(counters[big])
            bx, by = cx[big] * scale, cy[big] * scale
            far, far_d = -1, 0.0
            for i in range(n):
                if labels[i] == big:
                    tx, ty = px[i] - bx, py[i] - by
                    d = tx * tx + ty * ty
                    if far_d <= d:
                        far_d, far = d, i
            counters[big] -= 1
            counters[c] += 1
            labels[far] = c
            cx[big] -= px[far]
            cy[big] -= py[far]
            cx[c] += px[far]
            cy[c] += py[far]
        for c in range(k):
            scale = np.float32(1.0) / np.float32(counters[c])
            cx[c] *= scale
            cy[c] *= scale
            if it > 0:
                t0, t1 = np.float64(cx[c] - ox[c]), np.float64(cy[c] - oy[c])
                shift = max(shift, t0 * t0 + t1 * t1)
        it += 1
        if it == max_count or shift <= eps2:
            return labels
        for i in range(n):
            x, y = px[i], py[i]
            tx, ty = x - cx[0], y - cy[0]
            best_d, best = tx * tx + ty * ty, np.int32(0)
            for c in range(1, k):
                tx, ty = x - cx[c], y - cy[c]
                d = tx * tx + ty * ty
                if best_d > d:
                    best_d, best = d, np.int32(c)
            labels[i] = best


@njit(cache=True, nogil=True)
def region_pixels(lab, rgb, x0, y0, x1, y1, label):
    """Region `label`'s pixels inside the box [x0, x1) x [y0, y1): flat indices (row * width + column, int64),
    columns and rows (float64, what the parting works in) and R+G+B (float64)."""
    W = lab.shape[1]
    n = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if lab[y, x] == label:
                n += 1
    pix = np.empty(n, np.int64)
    xs = np.empty(n, np.float64)
    ys = np.empty(n, np.float64)
    bright = np.empty(n, np.float64)
    j = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            if lab[y, x] == label:
                pix[j] = y * W + x
                xs[j] = x
                ys[j] = y
                bright[j] = np.float64(rgb[y, x, 0]) + np.float64(rgb[y, x, 1]) + np.float64(rgb[y, x, 2])
                j += 1
    return pix, xs, ys, bright


@njit(cache=True, nogil=True)
def shade_parts(px, py, bright, ax0, ay0, ax1, ay1, iters, contrast):
    """(part, brightness contrast) of :func:`two_means` started across axis (ax0, ay0) (the long one), or
    across (ax1, ay1) when that contrast is over `contrast` times the first's."""
    best, best_score = two_means(px, py, bright, ax0, ay0, iters)
    part, score = two_means(px, py, bright, ax1, ay1, iters)
    if score > best_score * contrast:
        return part, score
    return best, best_score


@njit(cache=True, nogil=True)
def median_u8(stack):
    """``np.median(stack, axis=0).astype(np.uint8)`` of an (n, H, W, 3) uint8 stack (n >= 1), without the
    float64 copy and the partition of every pixel (the background plate: an eighth of the time)."""
    n, H, W, C = stack.shape
    out = np.empty((H, W, C), np.uint8)
    buf = np.empty(n, np.int32)
    for y in range(H):
        for x in range(W):
            for c in range(C):
                for i in range(n):  # insertion sort of the pixel's n values
                    v = np.int32(stack[i, y, x, c])
                    j = i
                    while j > 0 and buf[j - 1] > v:
                        buf[j] = buf[j - 1]
                        j -= 1
                    buf[j] = v
                # an even count: the mean of the middle two, truncated as astype(uint8) truncates it
                out[y, x, c] = buf[n // 2] if n % 2 else (buf[n // 2 - 1] + buf[n // 2]) // 2
    return out
