"""Compiled per-point engine behind :func:`hairlab.triangulate.triangulate_points`.

One pass over the points does, for each: undistortion of its views (OpenCV's
iterative model), inhomogeneous DLT, greedy rejection of the worst view while it
reprojects beyond the threshold, Gauss-Newton refinement, and a final agreement
check. Numba compiles it once (cached on disk); everything stays in registers,
which is what makes 780,000 points take well under a second.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _undistort(u, v, K, d, iterations):
    # OpenCV's fixed-point iteration (cv::undistortPoints), same model as camera.distort
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    y0 = (v - cy) / fy
    x0 = (u - cx - s * y0) / fx
    k1, k2, p1, p2, k3 = d[0], d[1], d[2], d[3], d[4]
    x, y = x0, y0
    for _ in range(iterations):
        r2 = x * x + y * y
        icdist = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        xn = (x0 - dx) * icdist
        yn = (y0 - dy) * icdist
        done = abs(xn - x) < 1e-13 and abs(yn - y) < 1e-13
        x, y = xn, yn
        if done:
            break
    return x, y


@njit(cache=True, inline="always")
def _solve3(H, g, out):
    """out = H^-1 g for a symmetric 3x3 H by cofactors; False if singular."""
    a, b, c = H[0, 0], H[0, 1], H[0, 2]
    e, f, i = H[1, 1], H[1, 2], H[2, 2]
    A = e * i - f * f
    B = c * f - b * i
    Cc = b * f - c * e
    det = a * A + b * B + c * Cc
    if not abs(det) > 1e-300:
        return False
    D = a * i - c * c
    E = b * c - a * f
    F = a * e - b * b
    out[0] = (A * g[0] + B * g[1] + Cc * g[2]) / det
    out[1] = (B * g[0] + D * g[1] + E * g[2]) / det
    out[2] = (Cc * g[0] + E * g[1] + F * g[2]) / det
    return True


@njit(cache=True, inline="always")
def _dlt(un, use, wt, P, X, H, g):
    H[:] = 0.0
    g[:] = 0.0
    for c in range(un.shape[0]):
        if not use[c]:
            continue
        u, v = un[c, 0], un[c, 1]
        k = wt[c]
        for r in range(2):
            w = u if r == 0 else v
            a0 = w * P[c, 2, 0] - P[c, r, 0]
            a1 = w * P[c, 2, 1] - P[c, r, 1]
            a2 = w * P[c, 2, 2] - P[c, r, 2]
            a3 = w * P[c, 2, 3] - P[c, r, 3]
            H[0, 0] += k * a0 * a0
            H[0, 1] += k * a0 * a1
            H[0, 2] += k * a0 * a2
            H[1, 1] += k * a1 * a1
            H[1, 2] += k * a1 * a2
            H[2, 2] += k * a2 * a2
            g[0] -= k * a0 * a3
            g[1] -= k * a1 * a3
            g[2] -= k * a2 * a3
    H[1, 0], H[2, 0], H[2, 1] = H[0, 1], H[0, 2], H[1, 2]
    return _solve3(H, g, X)


@njit(cache=True, inline="always")
def _view_error(X, P, c, un, f):
    zc = P[c, 2, 0] * X[0] + P[c, 2, 1] * X[1] + P[c, 2, 2] * X[2] + P[c, 2, 3]
    if not zc > 0:
        return np.inf  # behind the camera: certainly wrong
    xc = P[c, 0, 0] * X[0] + P[c, 0, 1] * X[1] + P[c, 0, 2] * X[2] + P[c, 0, 3]
    yc = P[c, 1, 0] * X[0] + P[c, 1, 1] * X[1] + P[c, 1, 2] * X[2] + P[c, 1, 3]
    dx = xc / zc - un[c, 0]
    dy = yc / zc - un[c, 1]
    return np.sqrt(dx * dx + dy * dy) * f[c]


@njit(cache=True, inline="always")
def _gauss_newton(X, un, use, wt, P, f, iterations, H, g, step):
    for _ in range(iterations):
        H[:] = 0.0
        g[:] = 0.0
        for c in range(un.shape[0]):
            if not use[c]:
                continue
            zc = P[c, 2, 0] * X[0] + P[c, 2, 1] * X[1] + P[c, 2, 2] * X[2] + P[c, 2, 3]
            xc = P[c, 0, 0] * X[0] + P[c, 0, 1] * X[1] + P[c, 0, 2] * X[2] + P[c, 0, 3]
            yc = P[c, 1, 0] * X[0] + P[c, 1, 1] * X[1] + P[c, 1, 2] * X[2] + P[c, 1, 3]
            if not abs(zc) > 1e-12:
                continue
            x, y = xc / zc, yc / zc
            w = wt[c] * f[c] * f[c]
            rx, ry = x - un[c, 0], y - un[c, 1]
            # Jacobian rows (R1 - x R3) / z and (R2 - y R3) / z
            jx0 = (P[c, 0, 0] - x * P[c, 2, 0]) / zc
            jx1 = (P[c, 0, 1] - x * P[c, 2, 1]) / zc
            jx2 = (P[c, 0, 2] - x * P[c, 2, 2]) / zc
            jy0 = (P[c, 1, 0] - y * P[c, 2, 0]) / zc
            jy1 = (P[c, 1, 1] - y * P[c, 2, 1]) / zc
            jy2 = (P[c, 1, 2] - y * P[c, 2, 2]) / zc
            H[0, 0] += w * (jx0 * jx0 + jy0 * jy0)
            H[0, 1] += w * (jx0 * jx1 + jy0 * jy1)
            H[0, 2] += w * (jx0 * jx2 + jy0 * jy2)
            H[1, 1] += w * (jx1 * jx1 + jy1 * jy1)
            H[1, 2] += w * (jx1 * jx2 + jy1 * jy2)
            H[2, 2] += w * (jx2 * jx2 + jy2 * jy2)
            g[0] += w * (jx0 * rx + jy0 * ry)
            g[1] += w * (jx1 * rx + jy1 * ry)
            g[2] += w * (jx2 * rx + jy2 * ry)
        H[1, 0], H[2, 0], H[2, 1] = H[0, 1], H[0, 2], H[1, 2]
        if not _solve3(H, g, step):
            return
        X[0] -= step[0]
        X[1] -= step[1]
        X[2] -= step[2]


@njit(cache=True, parallel=True, nogil=True)
def triangulate_kernel(p, weights, K, dist, P, f, robust, threshold, refine, undistort_iterations, min_weight, X_out,
                       used_out):
    """p (C, N, 2) distorted pixels, weights (C, N) -> X_out (N, 3), used_out (C, N); see triangulate_points."""
    C, N = p.shape[0], p.shape[1]
    for n in prange(N):
        un = np.empty((C, 2))
        use = np.zeros(C, dtype=np.bool_)
        H = np.empty((3, 3))
        g = np.empty(3)
        X = np.empty(3)
        step = np.empty(3)
        wt = np.empty(C)
        nuse = 0
        for c in range(C):
            u, v = p[c, n, 0], p[c, n, 1]
            wt[c] = weights[c, n]
            if np.isfinite(u) and np.isfinite(v) and wt[c] > 0:
                un[c, 0], un[c, 1] = _undistort(u, v, K[c], dist[c], undistort_iterations)
                use[c] = True
                nuse += 1
        ok = nuse >= 2 and _dlt(un, use, wt, P, X, H, g)
        if ok and robust:
            while nuse > 2:
                worst, werr = -1, -1.0
                for c in range(C):
                    if use[c]:
                        e = _view_error(X, P, c, un, f)
                        if e > werr:
                            worst, werr = c, e
                if not werr > threshold:
                    break
                use[worst] = False
                nuse -= 1
                if not _dlt(un, use, wt, P, X, H, g):
                    ok = False
                    break
        if ok and refine:
            _gauss_newton(X, un, use, wt, P, f, 3, H, g, step)
        if ok and robust:
            # views that still disagree beyond the threshold (two-view points have no view to
            # spare): a wrong measurement is worse than a gap the filler can bridge
            total = 0.0
            for c in range(C):
                if use[c]:
                    total += _view_error(X, P, c, un, f)
            if not total / nuse <= threshold:
                ok = False
        if ok and min_weight > 0:
            # views that count for little (partly hidden, merged): together they must add up to a measurement
            wsum = 0.0
            for c in range(C):
                if use[c]:
                    wsum += wt[c]
            if not wsum >= min_weight:
                ok = False
        if ok and not (np.isfinite(X[0]) and np.isfinite(X[1]) and np.isfinite(X[2])):
            ok = False
        for c in range(C):
            used_out[c, n] = use[c] and ok
        if ok:
            X_out[n, 0], X_out[n, 1], X_out[n, 2] = X[0], X[1], X[2]
        else:
            X_out[n, 0] = X_out[n, 1] = X_out[n, 2] = np.nan
