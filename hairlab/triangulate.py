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

from .camera import CameraGroup
from .tables import POINTS3D, TRACKS2D, conform, empty

__all__ = ["tracks_to_array", "triangulate_tracks", "fill_gaps"]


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


def triangulate_tracks(tracks2d: pd.DataFrame, cameras: CameraGroup, *, strands: list[str],
                       stripes_per_strand: int, n_frames: int, method: str = "dlt",
                       stereo_pair: tuple[str, str] | None = None) -> pd.DataFrame:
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
    method : {"dlt", "parallel"}
        ``"dlt"``: linear N-view triangulation over every camera holding the point;
        ``"parallel"``: the paper's parallel stereo (eq. 2) on the rectified `stereo_pair`.
    stereo_pair : (str, str), optional
        The cameras of ``"parallel"`` (default: the first two).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, one row per frame x strand x stripe; points seen
        by fewer than two cameras have NaN coordinates and status ``"missing"``;
        ``reprojection_error`` is the mean pixel distance over the cameras used.
    """
    if method not in ("dlt", "parallel"):
        raise ValueError(f"method: unknown triangulation method {method!r} (known: 'dlt', 'parallel')")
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
    else:
        obs = tracks_to_array(tracks2d, cameras.names, points, n_frames)
        X = cameras.triangulate(obs)
    err = cameras.reprojection_errors(X, obs)  # (C, N), NaN where not observed
    n_cam = np.isfinite(obs).all(axis=-1).sum(axis=0)
    seen = np.isfinite(err)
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
    })
    return conform(df, POINTS3D)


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
