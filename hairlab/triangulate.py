"""Named 2D tracks to 3D points, and filling frames a point was not measured in.

``triangulate_tracks`` runs linear N-view DLT (on undistorted coordinates)
over every camera that holds the point in that frame; ``fill_gaps`` with
``method="paper"`` interpolates gaps shorter than 5 frames linearly and holds
the last value over longer ones (§4.4).

Example
-------
>>> import pandas as pd
>>> pts = pd.DataFrame({"frame": [0, 1, 2], "strand": "s00", "stripe": 0,
...                     "x": [0.0, float("nan"), 2.0], "y": 0.0, "z": 0.0,
...                     "reprojection_error": 0.1, "n_cameras": [2, 0, 2], "status": "measured"})
>>> fill_gaps(pts).x.tolist(), fill_gaps(pts).status.tolist()
([0.0, 1.0, 2.0], ['measured', 'interpolated', 'measured'])
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .camera import CameraGroup, dlt_blocks, dlt_solve
from .tables import POINTS3D, conform, empty

__all__ = ["tracks_to_array", "triangulate_points", "triangulate_tracks", "fill_gaps"]


def tracks_to_array(tracks2d: pd.DataFrame, cameras: list[str], points: pd.MultiIndex,
                    n_frames: int) -> np.ndarray:
    """Pivot a TRACKS2D table into a (C, F * M, 2) array with NaN for missing views.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
    cameras : list of str
        Camera order of the first axis.
    points : pandas.MultiIndex
        (strand, stripe) pairs, M of them; the second axis is frame-major: ``f * M + m``.
    n_frames : int

    Returns
    -------
    (C, F * M, 2) array
    """
    C, M = len(cameras), len(points)
    out = np.full((C, n_frames * M, 2), np.nan)
    if not len(tracks2d):
        return out
    cam_idx = pd.Index(cameras).get_indexer(tracks2d.camera)
    pt_idx = points.get_indexer(pd.MultiIndex.from_arrays([tracks2d.strand, tracks2d.stripe]))
    f = tracks2d.frame.to_numpy()
    ok = (cam_idx >= 0) & (pt_idx >= 0) & (f >= 0) & (f < n_frames)
    out[cam_idx[ok], f[ok] * M + pt_idx[ok]] = tracks2d[["x", "y"]].to_numpy(dtype=np.float64)[ok]
    return out


def _view_errors(X: np.ndarray, und: np.ndarray, E: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(C, N) distances in normalised coordinates scaled by each camera's focal length (about pixels)."""
    err = np.empty(und.shape[:2])
    for c in range(len(E)):
        Xc = X @ E[c, :, :3].T + E[c, :, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            d = Xc[:, :2] / Xc[:, 2:3] - und[c]
            err[c] = np.sqrt(np.sum(d * d, axis=1)) * f[c]
        err[c, ~(Xc[:, 2] > 0)] = np.inf  # behind the camera: certainly wrong
    return err


def _gauss_newton(X, und, E, f, use, iterations=3):
    """Refine points to minimise the focal-scaled reprojection error over the used views.

    With Xc = R X + t, x = Xc1/Xc3, y = Xc2/Xc3, the Jacobian rows are (R1 - x R3)/z and
    (R2 - y R3)/z, so the normal matrix and gradient are weighted sums of constant
    per-camera blocks, formed (like the DLT) as matrix products over all points at once.
    """
    C = len(E)
    R = E[:, :, :3]
    HQ = np.stack([np.stack([np.outer(r[0], r[0]) + np.outer(r[1], r[1]),
                             -(np.outer(r[0], r[2]) + np.outer(r[2], r[0])),
                             -(np.outer(r[1], r[2]) + np.outer(r[2], r[1])),
                             np.outer(r[2], r[2])]) for r in R]).reshape(4 * C, 9)
    GQ = R.reshape(3 * C, 3)  # rows R1, R2, R3 of each camera
    X = X.copy()
    ok = np.isfinite(X).all(axis=1) & (use.sum(axis=0) >= 2)
    un = np.nan_to_num(und)
    N = len(X)
    for _ in range(iterations):
        WH = np.empty((N, C, 4))
        WG = np.empty((N, C, 3))
        for c in range(C):
            Xc = X @ R[c].T + E[c, :, 3]
            z = np.where(np.abs(Xc[:, 2]) > 1e-12, Xc[:, 2], 1e-12)
            x, y = Xc[:, 0] / z, Xc[:, 1] / z
            w = np.where(use[c] & ok, f[c] ** 2, 0.0)
            rx, ry = x - un[c, :, 0], y - un[c, :, 1]
            wz2, wz = w / (z * z), w / z
            WH[:, c] = np.stack([wz2, wz2 * x, wz2 * y, wz2 * (x * x + y * y)], axis=1)
            WG[:, c] = np.stack([wz * rx, wz * ry, -wz * (x * rx + y * ry)], axis=1)
        H = (WH.reshape(N, 4 * C) @ HQ).reshape(N, 3, 3)
        g = WG.reshape(N, 3 * C) @ GQ
        H[~ok] = np.eye(3)
        g[~ok] = 0.0
        X -= np.linalg.solve(H, g[..., None])[..., 0]
    return X


def triangulate_points(cameras: CameraGroup, points2d: np.ndarray, *, robust: bool = True, threshold: float = 3.0,
                       refine: bool = True, chunk: int = 200_000) -> tuple[np.ndarray, np.ndarray]:
    """N-view triangulation, robust to wrong views, vectorised over all points.

    DLT over every view; then, while a point's worst view reprojects farther than
    `threshold` pixels and more than two views remain, that view is rejected and
    the point re-triangulated; finally Gauss-Newton refinement of the reprojection
    error over the views kept.

    Parameters
    ----------
    cameras : CameraGroup
    points2d : (C, N, 2) array
        Distorted pixels; NaN for a missing view.
    robust : bool
        Reject outlier views (else plain DLT over all views, then refinement).
    threshold : float
        Pixels.
    refine : bool
        Non-linear refinement after the linear solution.
    chunk : int
        Points per block (bounds memory).

    Returns
    -------
    X : (N, 3) array
        NaN where fewer than two views remain.
    used : (C, N) bool array
        The views each point was triangulated from.
    """
    p = np.asarray(points2d, dtype=np.float64)
    if p.ndim != 3 or p.shape[0] != len(cameras) or p.shape[2] != 2:
        raise ValueError(f"points2d: expected shape ({len(cameras)}, N, 2), got {p.shape}")
    C, N, _ = p.shape
    E = np.stack([c.extrinsics for c in cameras.cameras])
    Q = dlt_blocks(E)
    f = np.array([0.5 * (c.matrix[0, 0] + c.matrix[1, 1]) for c in cameras.cameras])
    X = np.full((N, 3), np.nan)
    used = np.zeros((C, N), bool)
    for s in range(0, N, chunk):
        sl = slice(s, min(N, s + chunk))
        und = cameras.undistort_points(p[:, sl])
        use = np.isfinite(und).all(axis=-1)
        Xs = dlt_solve(und, Q, use)
        if robust:
            active = np.flatnonzero(use.sum(axis=0) > 2)  # only these have a view to spare
            for _ in range(max(C - 2, 0)):
                if not len(active):
                    break
                err = np.where(use[:, active], _view_errors(Xs[active], und[:, active], E, f), -np.inf)
                worst = np.argmax(err, axis=0)
                bad = (err[worst, np.arange(len(active))] > threshold) & (use[:, active].sum(axis=0) > 2)
                idx = active[bad]
                use[worst[bad], idx] = False
                Xs[idx] = dlt_solve(und[:, idx], Q, use[:, idx])
                active = idx[use[:, idx].sum(axis=0) > 2]
        if refine:
            Xs = _gauss_newton(Xs, und, E, f, use)
        if robust:
            # views that still disagree beyond the threshold (two-view points have no view to
            # spare): a wrong measurement is worse than a gap the filler can bridge
            err = np.where(use, _view_errors(Xs, und, E, f), 0.0)
            mean = err.sum(axis=0) / np.maximum(use.sum(axis=0), 1)
            use[:, mean > threshold] = False
        Xs[use.sum(axis=0) < 2] = np.nan
        X[sl], used[:, sl] = Xs, use
    return X, used


def triangulate_tracks(tracks2d: pd.DataFrame, cameras: CameraGroup, *, strands: list[str],
                       stripes_per_strand: int, n_frames: int, method: str = "dlt",
                       stereo_pair: tuple[str, str] | None = None, threshold: float = 3.0) -> pd.DataFrame:
    """Triangulate every frame x strand x stripe seen by at least two cameras.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`; rows with NaN x, y (lost) are ignored.
    cameras : CameraGroup
        Calibrated cameras; rows of cameras it lacks are ignored.
    strands : list of str
    stripes_per_strand : int
    n_frames : int
    method : {"robust", "dlt", "parallel"}
        ``"robust"``: DLT, outlier views rejected, then refined (:func:`triangulate_points`);
        ``"dlt"``: linear N-view triangulation over every camera holding the point;
        ``"parallel"``: the paper's parallel stereo (eq. 2) on the rectified `stereo_pair`.
    stereo_pair : (str, str), optional
        The cameras of ``"parallel"`` (default: the first two).
    threshold : float
        Outlier-view threshold of ``"robust"`` (pixels).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, one row per frame x strand x stripe; points seen
        by fewer than two cameras have NaN coordinates and status ``"missing"``;
        ``reprojection_error`` is the mean pixel distance over the cameras used, ``n_cameras``
        their number and ``cameras`` their names (comma-separated).
    """
    if method not in ("robust", "dlt", "parallel"):
        raise ValueError(f"method: unknown triangulation method {method!r} (known: 'robust', 'dlt', 'parallel')")
    points = pd.MultiIndex.from_product([strands, range(stripes_per_strand)], names=["strand", "stripe"])
    M = len(points)
    if n_frames <= 0 or M == 0:
        return empty(POINTS3D)
    if method == "parallel":
        from .calibration import rectify_stereo, triangulate_parallel

        pair = list(stereo_pair or cameras.names[:2])
        if len(pair) != 2 or any(p not in cameras.names for p in pair):
            raise ValueError(f"stereo_pair: expected two calibrated cameras, got {pair}")
        cameras = cameras.subset(pair)
        obs = tracks_to_array(tracks2d, cameras.names, points, n_frames)
        X = triangulate_parallel(obs[0], obs[1], rectify_stereo(cameras.cameras[0], cameras.cameras[1]))
        used = np.isfinite(obs).all(axis=-1)
    elif method == "dlt":
        obs = tracks_to_array(tracks2d, cameras.names, points, n_frames)
        X = cameras.triangulate(obs)
        used = np.isfinite(obs).all(axis=-1)
    else:
        obs = tracks_to_array(tracks2d, cameras.names, points, n_frames)
        X, used = triangulate_points(cameras, obs, robust=True, threshold=threshold)
    err = cameras.reprojection_errors(X, obs)  # (C, N), NaN where not observed
    n_cam = used.sum(axis=0)
    seen = np.isfinite(err) & used
    with np.errstate(invalid="ignore", divide="ignore"):
        reproj = np.where(seen, err, 0.0).sum(axis=0) / seen.sum(axis=0)
    reproj[n_cam < 2] = np.nan
    measured = np.isfinite(X).all(axis=1)
    frame = np.repeat(np.arange(n_frames), M)
    df = pd.DataFrame({
        "frame": frame,
        "strand": np.tile(points.get_level_values(0).to_numpy(), n_frames),
        "stripe": np.tile(points.get_level_values(1).to_numpy(), n_frames),
        "x": X[:, 0], "y": X[:, 1], "z": X[:, 2],
        "reprojection_error": reproj, "n_cameras": n_cam,
        "status": np.where(measured, "measured", "missing"),
        "cameras": _camera_lists(used, cameras.names),
    })
    return conform(df, POINTS3D)


def _camera_lists(used: np.ndarray, names: list[str]) -> np.ndarray:
    """(C, N) bool -> (N,) comma-separated camera names, through the few distinct combinations."""
    if not used.size:
        return np.array([], dtype=object)
    codes = (used.astype(np.int64) << np.arange(len(names))[:, None]).sum(axis=0)
    uniq, inv = np.unique(codes, return_inverse=True)
    labels = np.array([",".join(n for i, n in enumerate(names) if (u >> i) & 1) for u in uniq], dtype=object)
    return labels[inv]


def fill_gaps(points3d: pd.DataFrame, *, method: str = "paper", max_interpolated_gap: int = 4) -> pd.DataFrame:
    """Fill frames in which a point was not measured.

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, one row per frame x strand x stripe.
    method : {"paper"}
        ``"paper"`` (§4.4): a gap of at most `max_interpolated_gap` frames between two
        measurements is interpolated linearly (status ``"interpolated"``); a longer gap,
        or one at the end, holds the last measured value (``"held"``); frames before the
        first measurement hold the first one (``"held"``). A point never measured stays
        ``"missing"``.
    max_interpolated_gap : int
        The paper's "under 5 frames".

    Returns
    -------
    pandas.DataFrame
        The same rows, filled; measured rows are unchanged.
    """
    if method != "paper":
        raise ValueError(f"method: unknown fill method {method!r} (known: 'paper')")
    if not len(points3d):
        return conform(points3d, POINTS3D) if set(POINTS3D) <= set(points3d.columns) else empty(POINTS3D)
    df = points3d.sort_values(["frame", "strand", "stripe"]).reset_index(drop=True)
    if "cameras" not in df.columns:  # tables written before the column existed
        df["cameras"] = ""
    frames = np.sort(df.frame.unique())
    F = len(frames)
    M = len(df) // F
    if M * F != len(df):
        raise ValueError("points3d: expected one row per frame x strand x stripe")
    xyz = df[["x", "y", "z"]].to_numpy(dtype=np.float64).reshape(F, M, 3)
    status = df.status.to_numpy(dtype=object).reshape(F, M).copy()
    valid = np.isfinite(xyz).all(axis=-1) & (status == "measured")
    idx = np.arange(F)[:, None].repeat(M, axis=1)
    prev = np.maximum.accumulate(np.where(valid, idx, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(valid, idx, F)[::-1], axis=0)[::-1]
    has_prev, has_next = prev >= 0, nxt < F
    gap = nxt - prev - 1
    cols = np.arange(M)[None].repeat(F, axis=0)
    pv = xyz[np.clip(prev, 0, F - 1), cols]
    nv = xyz[np.clip(nxt, 0, F - 1), cols]
    missing = ~valid
    interp = missing & has_prev & has_next & (gap <= max_interpolated_gap)
    t = ((idx - prev) / np.maximum(nxt - prev, 1))[..., None]
    out = xyz.copy()
    out[interp] = (pv + (nv - pv) * t)[interp]
    hold_prev = missing & has_prev & ~interp
    out[hold_prev] = pv[hold_prev]
    hold_next = missing & ~has_prev & has_next
    out[hold_next] = nv[hold_next]
    status[interp] = "interpolated"
    status[hold_prev | hold_next] = "held"
    status[missing & ~has_prev & ~has_next] = "missing"
    df[["x", "y", "z"]] = out.reshape(-1, 3)
    df["status"] = status.ravel()
    return conform(df, POINTS3D)
