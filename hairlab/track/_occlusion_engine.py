"""Compiled kernels behind :mod:`hairlab.track.occlusion`: which samples of each projected band are hidden.

Each band is sampled on a grid in 3D and projected; a sample is hidden when it lies
outside the image or inside the projected ribbon piece of another strand that is
nearer the camera (the painter's rule the renderer of a real camera obeys). Numba
compiles them once (cached on disk).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _inside_quad(x, y, q):
    """Is (x, y) inside the (4, 2) quad `q` (convex, either orientation)?"""
    pos = False
    neg = False
    for i in range(4):
        j = (i + 1) % 4
        c = (q[j, 0] - q[i, 0]) * (y - q[i, 1]) - (q[j, 1] - q[i, 1]) * (x - q[i, 0])
        if c > 0:
            pos = True
        elif c < 0:
            neg = True
        if pos and neg:
            return False
    return True


@njit(cache=True, parallel=True, nogil=True)
def visible_samples(spx, sdepth, need, qpx, qlo, qhi, qdepth, qstrand, pstrand, width, height, out):
    """spx (F, M, K, 2) band samples in pixels, sdepth (F, M) band distance, need (F, M);
    qpx (F, Q, 4, 2) occluder quads with bounding boxes qlo, qhi (F, Q, 2) and distance qdepth (F, Q),
    qstrand (Q,) and pstrand (M,) strand codes -> out (F, M, K) True where the sample is seen."""
    F, M, K = spx.shape[0], spx.shape[1], spx.shape[2]
    Q = qpx.shape[1]
    for fm in prange(F * M):
        f = fm // M
        m = fm % M
        for k in range(K):
            out[f, m, k] = False
        if not need[f, m]:
            continue
        x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
        for k in range(K):
            x0 = min(x0, spx[f, m, k, 0])
            x1 = max(x1, spx[f, m, k, 0])
            y0 = min(y0, spx[f, m, k, 1])
            y1 = max(y1, spx[f, m, k, 1])
        if not (np.isfinite(x0) and np.isfinite(x1) and np.isfinite(y0) and np.isfinite(y1)):
            continue
        cand = np.empty(Q, np.int64)
        nc = 0
        for q in range(Q):
            if qstrand[q] == pstrand[m] or not qdepth[f, q] < sdepth[f, m]:
                continue
            if qlo[f, q, 0] > x1 or qhi[f, q, 0] < x0 or qlo[f, q, 1] > y1 or qhi[f, q, 1] < y0:
                continue
            cand[nc] = q
            nc += 1
        for k in range(K):
            x, y = spx[f, m, k, 0], spx[f, m, k, 1]
            seen = x >= -0.5 and x <= width - 0.5 and y >= -0.5 and y <= height - 0.5
            if seen:
                for i in range(nc):
                    if _inside_quad(x, y, qpx[f, cand[i]]):
                        seen = False
                        break
            out[f, m, k] = seen


@njit(cache=True, parallel=True, nogil=True)
def touching_same_dye(spx, vis, vlo, vhi, need, dye, pstrand, reach, out):
    """out (F, M) True where a visible sample of band m lies within `reach` pixels of a visible
    sample of another strand's band of the same dye (the detector sees one region); vlo, vhi
    (F, M, 2) bound each band's visible samples."""
    F, M, K = spx.shape[0], spx.shape[1], spx.shape[2]
    r2 = reach * reach
    for fm in prange(F * M):
        f = fm // M
        m = fm % M
        out[f, m] = False
        if not need[f, m]:
            continue
        for m2 in range(M):
            if m2 == m or dye[m2] != dye[m] or pstrand[m2] == pstrand[m]:
                continue
            if not (vlo[f, m2, 0] <= vhi[f, m, 0] + reach and vhi[f, m2, 0] >= vlo[f, m, 0] - reach
                    and vlo[f, m2, 1] <= vhi[f, m, 1] + reach and vhi[f, m2, 1] >= vlo[f, m, 1] - reach):
                continue  # also skips bands with nothing visible (NaN bounds)
            hit = False
            for k in range(K):
                if not vis[f, m, k]:
                    continue
                for k2 in range(K):
                    if not vis[f, m2, k2]:
                        continue
                    dx = spx[f, m, k, 0] - spx[f, m2, k2, 0]
                    dy = spx[f, m, k, 1] - spx[f, m2, k2, 1]
                    if dx * dx + dy * dy <= r2:
                        hit = True
                        break
                if hit:
                    break
            if hit:
                out[f, m] = True
                break
