"""Regions of several stripes split apart, fragments of one stripe merged (the default detector's step 3).

A region much larger than its frame's typical stripe holds several stripes of one dye: two
crossing (it fills little of its convex hull), or lying side by side (its two halves differ
in shade); a large, elongated rectangle of one shade is one near stripe. It is split into
parts by two-means on its pixels (:func:`_best_partition`). Fragments of one stripe that a
strand in front cut in two are merged when only subject lies between them
(:func:`_merge_fragments`). The thresholds' history: ``docs/tuning.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from . import _engine
from .pixels import _foreground
from .regions import _shape


@dataclass(frozen=True)
class RegionStats:
    """One dye's regions as the default detector measures them: arrays of one entry per region.

    The centre (x, y) and covariance (cxx, cyy, cxy) are weighted by the colour likelihood;
    `area` is the pixel count (int64), `confidence` the mean likelihood.
    """

    x: np.ndarray
    y: np.ndarray
    area: np.ndarray
    confidence: np.ndarray
    cxx: np.ndarray
    cyy: np.ndarray
    cxy: np.ndarray

    def __len__(self) -> int:
        return len(self.x)

    def columns(self) -> list[list]:
        """The fields as lists, to append regions to (:meth:`from_columns`)."""
        return [list(getattr(self, f.name)) for f in dataclasses.fields(self)]

    @classmethod
    def from_columns(cls, cols: list[list], gone: set) -> "RegionStats":
        """From :meth:`columns` with rows appended, without the rows in `gone` (the regions replaced)."""
        keep = [j for j in range(len(cols[0])) if j not in gone]
        return cls(*(np.asarray([col[j] for j in keep], dtype=np.int64 if c == 2 else np.float64)
                     for c, col in enumerate(cols)))


#: a region over 1.15 times a typical stripe's area (up to the size rule, :func:`_split_merged`),
#: filling less of its convex hull than this, is two overlapping stripes (crossing)
SOLIDITY = 0.85
#: a region of at least `_SHADE_PIXELS` pixels, over 1.05 times a typical stripe's area (up to
#: the size rule), whose two parts differ in brightness by more than `_TWO_SHADES`, is two stripes side by
#: side (:func:`_best_partition`); smaller regions are too few pixels, mostly edges, to tell.
_SHADE_PIXELS = 400
_TWO_SHADES = 0.03
#: a region large for its frame (the size rule) that fills this much of its minimum-area rectangle,
#: is at least `_ELONGATED` times longer than wide and is of one shade (judged in regions of
#: `_SHADE_PIXELS` and more) is one near stripe, not two (docs/tuning.md: how these were chosen).
_RECTANGLE = 0.88
_ELONGATED = 1.35
#: such a region's parts are taken across its short axis when they differ this many times more in
#: brightness than the parts across its long axis
_CONTRAST = 2.0


def _split_merged(rgb: np.ndarray, lab: np.ndarray, like: np.ndarray, stats: np.ndarray, ids: np.ndarray,
                  regions: RegionStats, *, typical: float, upper: float, factor: float) -> RegionStats:
    """Regions that hold several stripes of one dye, parted into them (:func:`_best_partition`).

    `lab` and `like` are the dye's region labels and colour likelihood, `stats` OpenCV's
    statistics of the labels, `ids` the label of each of `regions`.

    A region over `factor` times the `upper` quartile of the frame's region areas holds about
    area / `typical` (the median) stripes, unless it is an elongated rectangle of one shade
    about two typical stripes large (`_RECTANGLE`). One up to that size but a little larger than a
    typical stripe holds two if it is far from convex (`SOLIDITY`), or, if large, its two parts
    differ in brightness (`_TWO_SHADES`); else it is one stripe near the camera.
    """
    area, cxx, cyy, cxy = regions.area, regions.cxx, regions.cyy, regions.cxy
    H_, W_ = lab.shape

    def pixels(i):  # inside the region's box (grown by the pixel the growth may add), with their R+G+B
        bx, by, bw, bh = stats[ids[i], :4]
        x0, y0 = max(bx - 1, 0), max(by - 1, 0)
        x1, y1 = min(bx + bw + 1, W_), min(by + bh + 1, H_)
        return _engine.region_pixels(lab, rgb, x0, y0, x1, y1, ids[i])

    def outline(i):  # the region's boundary pixels: the same convex hull as all its pixels, far fewer
        bx, by, bw, bh = stats[ids[i], :4]
        x0, y0 = max(bx - 1, 0), max(by - 1, 0)
        sub = (lab[y0:min(by + bh + 1, H_), x0:min(bx + bw + 1, W_)] == ids[i]).astype(np.uint8)
        contours, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(int(x0), int(y0)))
        return np.concatenate(contours).astype(np.float32)

    def partition(i, k):  # (pixel indices, pixel columns, rows, part of each, brightness contrast of the parts)
        pix, px, py, bright = pixels(i)
        return (pix, px, py, *_best_partition(px, py, bright if len(px) >= _SHADE_PIXELS else None, k,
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
        if (k == 2 and area[i] >= _SHADE_PIXELS and p[4] <= _TWO_SHADES and elong[i] >= _ELONGATED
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
            if p[4] > _TWO_SHADES:
                parts[int(i)] = p
    if not parts:
        return regions
    out = regions.columns()
    for pix, px, py, part, _ in parts.values():
        k = int(part.max()) + 1
        w = like.ravel()[pix].astype(np.float64)
        # every part's weighted moments at once
        sums = [np.bincount(part, v, k) for v in (w, w * px, w * py, w * px * px, w * py * py, w * px * py)]
        cnt = np.bincount(part, None, k)
        for c in np.flatnonzero(cnt >= 3):
            sw, sx, sy, sxx, syy, sxy = (v[c] for v in sums)
            mx_, my_ = sx / sw, sy / sw
            vals = (mx_, my_, int(cnt[c]), sw / cnt[c], sxx / sw - mx_ ** 2, syy / sw - my_ ** 2, sxy / sw - mx_ * my_)
            for col, v in zip(out, vals):
                col.append(v)
    return RegionStats.from_columns(out, set(parts))


def _best_partition(px: np.ndarray, py: np.ndarray, bright: np.ndarray | None, k: int,
                    cov: tuple) -> tuple[np.ndarray, float]:
    """(part of each pixel, brightness contrast of the parts) of a region holding `k` stripes.

    Its pixel centres, columns `px` and rows `py` (n,) float64, are parted by k-means started from k slices across the
    region's long axis (from its moments `cov`: xx, yy, xy), or, for two parts, across its
    short axis when those parts differ clearly more in brightness. `bright` (n,), the pixels'
    R+G+B, is given for regions of `_SHADE_PIXELS` and more; smaller ones, and more parts,
    go to OpenCV's k-means from the long axis only.

    Two stripes end to end part across the long axis; two side by side (neighbouring strands,
    one in front of the other) part across the short one, though their union is often longer
    than wide. Two strands lie at two angles to the light, so their stripes differ in
    brightness, and one stripe's halves do not. The contrast is the variance of the parts' mean
    brightness over that within them (NaN where it is not measured). The starts are
    deterministic (the same in every worker process); more than two parts are OpenCV's k-means
    (:func:`_engine.kmeans_labels`, its labels compiled).
    """
    if k == 2 and bright is not None:
        cxx, cyy, cxy = cov
        angle = 0.5 * np.arctan2(2 * cxy, cxx - cyy)
        # the long axis's slices unless the other's are clearly more unlike in brightness (one compiled call)
        part, score = _engine.shade_parts(px, py, bright, np.cos(angle), np.sin(angle), -np.sin(angle),
                                          np.cos(angle), 20, _CONTRAST)
        return part, float(score)
    # OpenCV's k-means takes float32 (the pixel centres are exact in it)
    pts = np.column_stack([px, py]).astype(np.float32)
    axis = np.linalg.eigh(np.cov(pts.T))[1][:, -1]
    rank = np.empty(len(pts), np.int64)
    rank[np.argsort(pts @ axis.astype(np.float32))] = np.arange(len(pts))
    start = np.minimum((rank * k) // len(pts), k - 1).astype(np.int32)
    # cv2.kmeans(pts, k, start, (EPS + MAX_ITER, 20, 0.1), 1, KMEANS_USE_INITIAL_LABELS), compiled
    part = _engine.kmeans_labels(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), k, start,
                                 _KMEANS_ITERATIONS, _KMEANS_EPS ** 2)
    return part, float("nan")


#: OpenCV's k-means criteria the parts of a region of several stripes were chosen with (20 iterations, 0.1 px)
_KMEANS_ITERATIONS, _KMEANS_EPS = 20, 0.1


def _all_subject(rgb, background, options, p, q, n: int = 12) -> bool:
    """Whether every point of the segment from p to q (pixel x, y) is subject, not backdrop."""
    t = np.linspace(0, 1, n)[:, None]
    xy = np.rint(np.asarray(p) * (1 - t) + np.asarray(q) * t).astype(int)
    H, W = rgb.shape[:2]
    xs, ys = np.clip(xy[:, 0], 0, W - 1), np.clip(xy[:, 1], 0, H - 1)
    planes = [np.ascontiguousarray(rgb[ys, xs, c])[None] for c in range(3)]
    bg = background[ys, xs][None] if background is not None else None
    return bool(_foreground(planes, bg, options.background_threshold).all())


def _merge_fragments(regions: RegionStats, typical: float, joined=None) -> RegionStats:
    """Two small regions of one dye close together are one stripe cut by a strand in front of it.

    ``joined(p, q)``, if given, says whether the two fragments' centres (x, y) are joined by
    the subject: two small stripes with backdrop between them are not one.
    """
    x, y, area, conf = regions.x, regions.y, regions.area, regions.confidence
    cxx, cyy, cxy = regions.cxx, regions.cyy, regions.cxy
    small = np.flatnonzero(area < 0.6 * typical)
    if len(small) < 2:
        return regions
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
        return regions
    cols = regions.columns()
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
    return RegionStats.from_columns(cols, {i for pair in merged for i in pair})
