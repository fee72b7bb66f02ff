"""Temporal smoothing of the 3D stripe points, bounded by each point's measurement error.

Each point track (one stripe of one strand over the frames) is smoothed by a
constant-acceleration Kalman filter and a Rauch-Tung-Striebel smoother: no fixed window,
no lag. The measurement noise of a point comes from its own triangulation: its
reprojection error (pixels, corrected for the residual's degrees of freedom, with a floor)
times the size of a pixel at the point's distance, over the square root of its cameras
beyond the first. The process noise (white
jerk) is chosen per track by likelihood from a ladder of strengths, so a track that a gust
whips around keeps its speed and a calm one is smoothed more. Finally no point moves more
than `bound` standard deviations of its measurement error from where it was measured
(3D Mahalanobis distance), so smoothing never rounds off real motion that the cameras saw.

Example
-------
>>> import pandas as pd
>>> from hairlab.config import SmoothConfig
>>> pts = pd.DataFrame({"frame": range(5), "strand": "s00", "stripe": 0, "x": [0.0, 1e-3, 0, 1e-3, 0],
...                     "y": 0.0, "z": 1.5, "reprojection_error": 0.5, "n_cameras": 4, "status": "measured",
...                     "cameras": "cam0,cam1,cam2,cam3"})
>>> out = smooth_kalman(pts, None, fps=30.0, options=SmoothConfig())
>>> bool(out.x.std() < pts.x.std())
True
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .tables import POINTS3D, conform

__all__ = ["smooth_kalman", "smooth_none", "measurement_sigma", "smooth_tracks"]


def smooth_none(points3d: pd.DataFrame, cameras, *, fps: float, options) -> pd.DataFrame:
    """No smoothing: the triangulated points as they are."""
    return points3d


def measurement_sigma(points3d: pd.DataFrame, cameras, *, floor_px: float, fill_noise: float,
                      pixel_size: float = 1e-3) -> np.ndarray:
    """(N,) standard deviation (metres, per axis) of each point's measurement.

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`.
    cameras : CameraGroup or None
        The calibration: a pixel's size at the point is its distance over the focal length,
        averaged over the cameras (None: `pixel_size`).
    floor_px : float
        Smallest pixel error assumed (a reprojection error of two views is near 0 whatever the error).
    fill_noise : float
        Standard deviation of a point that was not measured (filled, interpolated) or was seen by
        fewer than two cameras.
    pixel_size : float
        Metres per pixel when `cameras` is None.
    """
    xyz = points3d[["x", "y", "z"]].to_numpy(float)
    if cameras is not None and len(cameras.cameras):
        centers = np.stack([c.center for c in cameras.cameras])
        focal = np.array([c.matrix[0, 0] for c in cameras.cameras])
        dist = np.linalg.norm(xyz[:, None] - centers[None], axis=-1)
        px = np.mean(dist / focal, axis=1)
    else:
        px = np.full(len(xyz), pixel_size)
    rep = points3d.reprojection_error.to_numpy(float)
    rep = np.where(np.isfinite(rep), rep, 0.0)
    n = points3d.n_cameras.to_numpy(float)
    # the RMS residual of n views has 2n - 3 degrees of freedom of 2n: two views' residual is half the error
    dof = np.maximum(2 * n - 3, 1) / np.maximum(2 * n, 1)
    sigma = px * np.sqrt(rep**2 / dof + floor_px**2) * 2.0 / np.sqrt(np.maximum(n - 1, 1))
    measured = (points3d.status.to_numpy() == "measured") & (n >= 2)
    return np.where(measured, sigma, fill_noise)


def smooth_tracks(z: np.ndarray, sigma: np.ndarray, *, q: np.ndarray, bound: float) -> np.ndarray:
    """Constant-acceleration RTS smoothing of tracks, the process noise chosen per track by likelihood.

    Parameters
    ----------
    z : (N, F, 3) float
        Measured positions, NaN where a track has none.
    sigma : (N, F) float
        Their standard deviations (per axis).
    q : (K,) float
        Process-noise strengths to try (white-jerk spectral density in units of ``z`` squared per
        frame^5); each track keeps the most likely.
    bound : float
        A smoothed point stays within this many standard deviations of its measurement (0 = no bound).

    Returns
    -------
    (N, F, 3) float
        Smoothed positions (NaN where the track has no measurement at all).
    """
    N, F, _ = z.shape
    if N == 0 or F == 0:
        return z.copy()
    has = np.isfinite(z).all(axis=2) & np.isfinite(sigma)
    A = np.array([[1.0, 1.0, 0.5], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    Q1 = np.array([[1 / 20, 1 / 8, 1 / 6], [1 / 8, 1 / 3, 1 / 2], [1 / 6, 1 / 2, 1.0]])
    # start from the first measurement of each track, still, with a wide spread of speeds
    first = np.argmax(has, axis=1)
    z0 = np.where(has.any(axis=1)[:, None], z[np.arange(N), first], 0.0)
    z0 = np.nan_to_num(z0)
    # each track's most likely strength first (passes that keep only the likelihood: the first of equal ones),
    # then one pass that keeps the filtered states: two (N, F, 3, 3) arrays, not eight, for a long take
    qs = np.atleast_1d(np.asarray(q, dtype=np.float64))
    pick = np.argmax(np.stack([_filter(z, sigma, has, z0, A, qk * Q1, keep=False)[2] for qk in qs]), axis=0)
    Q = qs[pick][:, None, None] * Q1  # (N, 3, 3)
    xs, Pf = _filter(z, sigma, has, z0, A, Q)[:2]
    for t in range(F - 2, -1, -1):  # Rauch-Tung-Striebel, in place: xs[t] needs xf[t] and xs[t + 1]
        xp = xs[:, t] @ A.T  # the prediction of t + 1, as the forward pass made it
        Pp = A @ Pf[:, t] @ A.T + Q
        C = Pf[:, t] @ A.T @ np.linalg.inv(Pp)  # (N, 3, 3)
        xs[:, t] = xs[:, t] + np.einsum("nij,naj->nai", C, xs[:, t + 1] - xp)
    out = xs[..., 0]
    if bound > 0:
        d = out - z
        lim = bound * sigma
        norm = np.linalg.norm(d, axis=-1)
        scale = np.where(norm > lim, lim / np.maximum(norm, 1e-18), 1.0)
        out = np.where(has[..., None], z + d * scale[..., None], out)
    out[~has.any(axis=1)] = np.nan
    return out


def _filter(z, sigma, has, z0, A, Q, keep: bool = True):
    """Forward Kalman pass: filtered states (N, F, 3 axes, 3) and covariances (N, F, 3, 3) (None without
    `keep`), and each track's log-likelihood (N,). `Q` is (3, 3) or one per track (N, 3, 3)."""
    N, F, _ = z.shape
    x = np.zeros((N, 3, 3))
    x[:, :, 0] = z0
    P = np.broadcast_to(np.diag([1.0, 1e-2, 1e-3]), (N, 3, 3)).copy()  # m, m/frame, m/frame^2: uninformed
    xf = np.empty((N, F, 3, 3)) if keep else None
    Pf = np.empty((N, F, 3, 3)) if keep else None
    ll = np.zeros(N)
    for t in range(F):
        if t > 0:
            x = x @ A.T
            P = A @ P @ A.T + Q
        m = has[:, t]
        if m.any():
            R = sigma[m, t] ** 2
            S = P[m, 0, 0] + R  # (M,)
            y = z[m, t] - x[m, :, 0]  # (M, 3)
            ll[m] -= 0.5 * (3 * np.log(S) + np.sum(y * y, axis=1) / S)
            K = P[m, :, 0] / S[:, None]  # (M, 3)
            x[m] = x[m] + y[:, :, None] * K[:, None, :]
            P[m] = P[m] - K[:, :, None] * P[m, 0, :][:, None, :]
        if keep:
            xf[:, t], Pf[:, t] = x, P
    return xf, Pf, ll


def smooth_kalman(points3d: pd.DataFrame, cameras, *, fps: float, options) -> pd.DataFrame:
    """Constant-acceleration Kalman/RTS smoothing of every point track, bounded by its measurement error.

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`.
    cameras : CameraGroup or None
        The calibration (a pixel's size at each point).
    fps : float
        Frame rate (the process noise is in physical units).
    options : SmoothConfig
        ``[smooth]``: ``process_noise`` (smallest white-jerk density tried, m^2/s^5), ``levels``
        (strengths tried, each 4x the last), ``floor_px``, ``fill_noise``, ``bound``.

    Returns
    -------
    pandas.DataFrame
        The same rows with ``x, y, z`` smoothed.
    """
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if not len(points3d):
        return conform(points3d, POINTS3D)
    df = points3d.reset_index(drop=True)
    sigma = measurement_sigma(df, cameras, floor_px=options.floor_px, fill_noise=options.fill_noise)
    keys = df.groupby(["strand", "stripe"], sort=False).ngroup().to_numpy()
    f0 = int(df.frame.min())
    fi = df.frame.to_numpy() - f0
    N, F = int(keys.max()) + 1, int(fi.max()) + 1
    z = np.full((N, F, 3), np.nan)
    s = np.full((N, F), np.nan)
    z[keys, fi] = df[["x", "y", "z"]].to_numpy(float)
    s[keys, fi] = sigma
    q = options.process_noise / fps**5 * 4.0 ** np.arange(options.levels)
    out = smooth_tracks(z, s, q=q, bound=options.bound)
    res = df.copy()
    xyz = out[keys, fi]
    keep = np.isfinite(df[["x", "y", "z"]].to_numpy(float)).all(axis=1)
    res.loc[keep, ["x", "y", "z"]] = xyz[keep]
    return conform(res, POINTS3D)
