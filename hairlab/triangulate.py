"""Named 2D tracks to 3D points, and filling frames a point was not measured in.

:func:`triangulate` is the stage: :func:`triangulate_tracks` triangulates each
frame x strand x stripe with the ``[triangulate] method`` (by default ``"robust"``:
N-view DLT on undistorted coordinates, views reprojecting beyond
``outlier_threshold`` rejected, then refined; ``"dlt"`` and the paper's
``"parallel"`` stereo are the others), then :func:`fill_gaps` fills the frames a
point was not measured in with the ``fill`` method (by default ``"spline"``:
Hermite curves over short gaps, the neighbours' motion over long ones; the
paper's ``"paper"``: linear under 5 frames, then hold, §4.4).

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

import inspect
import warnings

import numpy as np
import pandas as pd

from .camera import CameraGroup
from .config import HairConfig, TriangulateConfig
from .tables import POINTS3D, conform, empty

__all__ = ["tracks_to_array", "triangulate_points", "triangulate_tracks", "triangulate", "triangulate_blocks",
           "reject_chain_outliers",
           "gate_two_view", "fill_gaps", "fill_spline",
           "fill_paper", "triangulate_robust", "triangulate_dlt", "triangulate_stereo"]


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
        With the :data:`~hairlab.tables.TRACKS2D_QUALITY` columns, ``x + dx, y + dy``, NaN where
        ``weight`` is 0.
    """
    return _observations(tracks2d, cameras, points, n_frames)[0]


def _observations(tracks2d: pd.DataFrame, cameras: list[str], points: pd.MultiIndex, n_frames: int):
    """:func:`tracks_to_array` and the (C, F * M) weights (1 without a ``weight`` column, 0 where missing)."""
    C, M = len(cameras), len(points)
    out = np.full((C, n_frames * M, 2), np.nan)
    weights = np.zeros((C, n_frames * M))
    if "status" in tracks2d.columns:  # a predicted point is a reprojection, not a measurement
        tracks2d = tracks2d[tracks2d.status != "predicted"]
    if "weight" in tracks2d.columns:
        tracks2d = tracks2d[tracks2d.weight > 0]
    if not len(tracks2d):
        return out, weights
    cam_idx = pd.Index(cameras).get_indexer(tracks2d.camera)
    pt_idx = points.get_indexer(pd.MultiIndex.from_arrays([tracks2d.strand, tracks2d.stripe]))
    f = tracks2d.frame.to_numpy()
    ok = (cam_idx >= 0) & (pt_idx >= 0) & (f >= 0) & (f < n_frames)
    xy = tracks2d[["x", "y"]].to_numpy(dtype=np.float64)
    if "dx" in tracks2d.columns and "dy" in tracks2d.columns:
        xy = xy + np.nan_to_num(tracks2d[["dx", "dy"]].to_numpy(dtype=np.float64))
    w = tracks2d.weight.to_numpy(dtype=np.float64) if "weight" in tracks2d.columns else np.ones(len(tracks2d))
    out[cam_idx[ok], f[ok] * M + pt_idx[ok]] = xy[ok]
    weights[cam_idx[ok], f[ok] * M + pt_idx[ok]] = w[ok]
    weights[~np.isfinite(out).all(axis=-1)] = 0.0
    return out, weights


def triangulate_points(cameras: CameraGroup, points2d: np.ndarray, *, robust: bool = True,
                       threshold: float = TriangulateConfig.outlier_threshold,
                       refine: bool = True, weights: np.ndarray | None = None,
                       min_weight: float = 0.0, scale: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """N-view triangulation, robust to wrong views, vectorised over all points.

    Per point: undistortion, DLT over every view; then, while the worst view
    reprojects farther than `threshold` pixels and more than two views remain,
    that view is rejected and the point re-triangulated; then Gauss-Newton
    refinement of the reprojection error over the views kept; finally a point
    whose kept views still disagree by more than `threshold` on average is
    rejected. Runs as one compiled pass over the points (Numba, on all cores).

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
    weights : (C, N) array, optional
        Each view's weight in the DLT and the refinement (default 1; 0 counts as missing). The
        outlier test stays in pixels, whatever a view's weight.
    min_weight : float
        A point whose views kept add up to less weight than this is not measured (NaN).
    scale : float
        Pixels; 0: off. A point that four views or more measured is solved again, twice, each view's
        weight times ``1 / (1 + (r / scale)^2)`` of its reprojection error ``r`` (Cauchy): a view a few
        pixels off, inside `threshold`, no longer pulls the point as much as the views that agree. With
        three views or two, one wrong view shares its error with the others, so their residuals do not
        say which it is; those points keep their solution.

    Returns
    -------
    X : (N, 3) array
        NaN where fewer than two views remain.
    used : (C, N) bool array
        The views each point was triangulated from.

    Examples
    --------
    >>> from hairlab.synth import make_cameras
    >>> group = make_cameras(4, (640, 360), np.random.default_rng(0))
    >>> truth = np.array([[0.0, 0.0, 1.5], [0.05, -0.02, 1.45]])
    >>> obs = group.project(truth)
    >>> obs[0, 1] += 50.0                       # a wrong view
    >>> X, used = triangulate_points(group, obs)
    >>> bool(np.abs(X - truth).max() < 1e-6), used[:, 1].tolist()
    (True, [False, True, True, True])
    """
    from ._triangulate_engine import triangulate_kernel

    p = np.asarray(points2d, dtype=np.float64)
    if p.ndim != 3 or p.shape[0] != len(cameras) or p.shape[2] != 2:
        raise ValueError(f"points2d: expected shape ({len(cameras)}, N, 2), got {p.shape}")
    if threshold <= 0:
        raise ValueError(f"threshold: expected a positive number of pixels, got {threshold}")
    C, N, _ = p.shape
    w = np.ones((C, N)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (C, N):
        raise ValueError(f"weights: expected shape ({C}, {N}), got {w.shape}")
    p = np.where((w > 0)[..., None], p, np.nan)
    cams = cameras.cameras
    # fisheye views: undistorted here, so the kernel (pinhole model) sees ideal normalised coordinates
    if cams:
        p = np.stack([c.undistort_points(p[i]) if c.model == "fisheye" else p[i] for i, c in enumerate(cams)])
    K = np.ascontiguousarray(np.stack([np.eye(3) if c.model == "fisheye" else c.matrix for c in cams])
                             if cams else np.zeros((0, 3, 3)))
    dist = np.ascontiguousarray(np.stack([np.zeros(5) if c.model == "fisheye" else c.dist for c in cams])
                                if cams else np.zeros((0, 5)))
    P = np.ascontiguousarray(np.stack([c.extrinsics for c in cams]) if cams else np.zeros((0, 3, 4)))
    f = np.array([0.5 * (c.matrix[0, 0] + c.matrix[1, 1]) for c in cams], dtype=np.float64)
    X = np.empty((N, 3))
    used = np.empty((C, N), dtype=bool)
    triangulate_kernel(np.ascontiguousarray(p), np.ascontiguousarray(np.where(w > 0, w, 0.0)), K, dist, P, f, robust,
                       float(threshold), refine, 20, float(min_weight), X, used)
    if scale < 0:
        raise ValueError(f"scale: expected >= 0 pixels, got {scale}")
    if scale > 0:
        obs = np.asarray(points2d, dtype=np.float64)
        for _ in range(2):
            sub = np.flatnonzero((used.sum(axis=0) >= 4) & np.isfinite(X).all(axis=1))
            if not len(sub):
                break
            r = cameras.reprojection_errors(X[sub], obs[:, sub])
            ws = np.where(used[:, sub], w[:, sub] / (1.0 + (np.nan_to_num(r) / scale) ** 2), 0.0)
            # the views kept stay kept (their weights say how much each counts): no second rejection
            X2 = triangulate_points(cameras, obs[:, sub], robust=False, threshold=threshold, refine=refine,
                                    weights=ws)[0]
            ok = np.isfinite(X2).all(axis=1)
            X[sub[ok]] = X2[ok]
    return X, used


def triangulate_tracks(tracks2d: pd.DataFrame, cameras: CameraGroup, *, hair: HairConfig, n_frames: int,
                       options: TriangulateConfig = TriangulateConfig()) -> pd.DataFrame:
    """Triangulate every frame x strand x stripe seen by at least two cameras.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`; rows with NaN x, y (lost) and ``predicted`` rows are ignored.
    cameras : CameraGroup
        Calibrated cameras; rows of cameras it lacks are ignored.
    hair : HairConfig
        ``[hair]``: the strands and their stripes.
    n_frames : int
    options : TriangulateConfig
        ``[triangulate]``: the method (``"robust"``: DLT, outlier views farther than
        ``outlier_threshold`` rejected, then refined, :func:`triangulate_points`; ``"dlt"``:
        linear N-view triangulation over every camera holding the point; ``"parallel"``:
        the paper's parallel stereo, eq. 2, on the rectified ``stereo_pair``, default the
        first two cameras; or one registered in :mod:`hairlab.registry`).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, one row per frame x strand x stripe; points seen
        by fewer than two cameras have NaN coordinates and status ``"missing"``;
        ``reprojection_error`` is the mean pixel distance over the cameras used, ``n_cameras``
        their number and ``cameras`` their names (comma-separated).
    """
    from . import registry

    triangulator = registry.method("triangulator", options.method).load()
    points = hair.points
    M = len(points)
    if n_frames <= 0 or M == 0:
        return empty(POINTS3D)
    obs, weights = _observations(tracks2d, cameras.names, points, n_frames)
    if "weights" in inspect.signature(triangulator).parameters:
        X, used = triangulator(obs, cameras, options, weights=weights)
    else:
        X, used = triangulator(obs, cameras, options)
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


# -- the triangulators (registered in hairlab.registry): (C, N, 2) observations -> X (N, 3), used (C, N)
def triangulate_robust(obs: np.ndarray, cameras: CameraGroup, options: TriangulateConfig, *,
                       weights: np.ndarray | None = None):
    """``"robust"``: :func:`triangulate_points` with outlier views rejected beyond ``outlier_threshold``,
    each view weighted by `weights` (C, N) (the tracks' ``weight``); a point whose kept views weigh less
    than ``min_weight`` in all is left to the filling; points of four views or more solved again with the
    views weighted by their residuals (``view_scale``)."""
    return triangulate_points(cameras, obs, robust=True, threshold=options.outlier_threshold, weights=weights,
                              min_weight=options.min_weight if weights is not None else 0.0,
                              scale=options.view_scale)


def triangulate_dlt(obs: np.ndarray, cameras: CameraGroup, options: TriangulateConfig):
    """``"dlt"``: linear N-view triangulation over every camera holding the point."""
    return cameras.triangulate(obs), np.isfinite(obs).all(axis=-1)


def triangulate_stereo(obs: np.ndarray, cameras: CameraGroup, options: TriangulateConfig):
    """``"parallel"``: the paper's parallel stereo (eq. 2) on the rectified ``stereo_pair``."""
    from .stereo import rectify_stereo, triangulate_parallel

    pair = list(options.stereo_pair or cameras.names[:2])
    if len(pair) != 2 or any(p not in cameras.names for p in pair):
        raise ValueError(f"stereo_pair: expected two calibrated cameras, got {pair}")
    a, b = (cameras.names.index(p) for p in pair)
    X = triangulate_parallel(obs[a], obs[b], rectify_stereo(cameras.cameras[a], cameras.cameras[b]))
    used = np.zeros(obs.shape[:2], bool)
    used[[a, b]] = np.isfinite(obs[[a, b]]).all(axis=-1)
    return X, used


def triangulate(tracks2d: pd.DataFrame, cameras: CameraGroup, *, hair: HairConfig, n_frames: int,
                options: TriangulateConfig = TriangulateConfig()) -> pd.DataFrame:
    """The ``triangulate`` stage: :func:`triangulate_tracks`, :func:`reject_chain_outliers`, :func:`gate_two_view`,
    then :func:`fill_gaps`.

    Parameters are those of :func:`triangulate_tracks`; ``options.fill`` and
    ``options.max_interpolated_gap`` choose the filling.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, filled.
    """
    pts = triangulate_tracks(tracks2d, cameras, hair=hair, n_frames=n_frames, options=options)
    pts = reject_chain_outliers(pts, tolerance=options.chain_tolerance, spacing=hair.stripe_spacing)
    pts = gate_two_view(pts, hair=hair, options=options)
    return fill_gaps(pts, hair=hair, options=options)



def triangulate_blocks(blocks, cameras: CameraGroup, *, hair: HairConfig, n_frames: int,
                       options: TriangulateConfig = TriangulateConfig()) -> pd.DataFrame:
    """:func:`triangulate` of a take whose 2D tracks are given in blocks of frames, one block held at a time.

    Each block is triangulated on its own (a frame's points need only that frame's views); the
    checks over time and the filling then see the whole take's 3D points, one row per frame and
    point (much smaller than its tracks: one row per camera too). The result equals
    :func:`triangulate` of the whole take.

    Parameters
    ----------
    blocks : iterable
        ``(a, b, tracks2d)``: the :data:`~hairlab.tables.TRACKS2D` rows of frames [a, b),
        consecutive blocks covering 0 .. `n_frames`.
    cameras, hair, n_frames, options
        As :func:`triangulate`.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, filled.
    """
    parts = []
    for a, b, tracks in blocks:
        b = min(b, n_frames)
        if b <= a:
            continue
        pts = triangulate_tracks(tracks.assign(frame=tracks.frame - a), cameras, hair=hair, n_frames=b - a,
                                 options=options)
        parts.append(pts.assign(frame=pts.frame + a))
        del tracks, pts
    if n_frames <= 0 or not len(hair.points) or not parts:  # what triangulate makes of no frames or points
        return fill_gaps(empty(POINTS3D), hair=hair, options=options)
    pts = pd.concat(parts, ignore_index=True)
    del parts
    pts = reject_chain_outliers(pts, tolerance=options.chain_tolerance, spacing=hair.stripe_spacing)
    pts = gate_two_view(pts, hair=hair, options=options)
    return fill_gaps(pts, hair=hair, options=options)

def gate_two_view(points3d: pd.DataFrame, *, hair: HairConfig | None = None,
                  options: TriangulateConfig = TriangulateConfig()) -> pd.DataFrame:
    """Points measured in two views only become ``"missing"`` unless the others put them there too.

    Two views have no view to spare: two wrong detections can agree. Each such point is
    compared with what :func:`fill_gaps` makes of the frame without any two-view point (its
    own track in time, its strand's neighbours); farther than ``options.two_view_gate``
    (metres) it is dropped, to be filled. Where nothing else puts it anywhere (a track seen
    by two cameras only all along), it is kept.

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D` before filling.
    hair : HairConfig, optional
    options : TriangulateConfig
        ``two_view_gate`` (0: off), and the filling's options.

    Returns
    -------
    pandas.DataFrame
        The same rows, the dropped ones with NaN coordinates and status ``"missing"``.
    """
    if options.two_view_gate <= 0 or not len(points3d):
        return points3d
    df = points3d.sort_values(["frame", "strand", "stripe"]).reset_index(drop=True)
    two = ((df.status == "measured") & (df.n_cameras == 2)).to_numpy()
    if not two.any():
        return points3d
    without = df.copy()
    without.loc[two, ["x", "y", "z"]] = np.nan
    without.loc[two, "status"] = "missing"
    ref = fill_gaps(without, hair=hair, options=options)
    d = np.linalg.norm(df[["x", "y", "z"]].to_numpy(dtype=np.float64) - ref[["x", "y", "z"]].to_numpy(dtype=np.float64),
                       axis=1)
    drop = two & (d > options.two_view_gate)  # nothing to compare with (NaN): kept
    df.loc[drop, ["x", "y", "z", "reprojection_error"]] = np.nan
    df.loc[drop, "status"] = "missing"
    return conform(df, POINTS3D)


def reject_chain_outliers(points3d: pd.DataFrame, *, tolerance: float = TriangulateConfig.chain_tolerance,
                          spacing: float | None = None, passes: int = 2) -> pd.DataFrame:
    """Measured points that break their strand's chain become ``"missing"`` (for the filling to bridge).

    Each segment between neighbouring stripes of a strand has the length the measurements
    give it (its median over the frames, not the nominal spacing; but never longer than the
    hair between two stripes, `spacing` plus `tolerance` of it, whatever a stripe tracked on the
    wrong strand for most of the take makes of the median). A point is wrong when
    the segments to both its neighbours are off that length by more than `tolerance` of
    it; a chain's end, or a point next to a gap, when its one segment is off and the
    neighbour's other segment is not (the neighbour is right, so the end is wrong). Two
    views that match the wrong detections can still agree with each other; they seldom
    agree with the strand. A point farther from most of its strand's stripes two or more away
    than the hair between them reaches (the segments' lengths in between, plus `tolerance`)
    is wrong too: this sees a point whose neighbours were not measured.

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, one row per frame x strand x stripe (before filling).
    tolerance : float
        Share of the segment's length (0: keep everything).
    spacing : float, optional
        The stripe spacing (metres, ``[hair] stripe_spacing``).
    passes : int
        Rounds (a rejection can make a neighbour an end).

    Returns
    -------
    pandas.DataFrame
        The same rows; the rejected ones with NaN coordinates, status ``"missing"``.
    """
    if tolerance <= 0 or not len(points3d):
        return points3d
    df = points3d.sort_values(["frame", "strand", "stripe"]).reset_index(drop=True)
    F = df.frame.nunique()
    S = df.strand.nunique()
    if F * S == 0 or len(df) % (F * S):
        return points3d
    J = len(df) // (F * S)
    X = df[["x", "y", "z"]].to_numpy(dtype=np.float64).reshape(F, S, J, 3).copy()
    X[(df.status != "measured").to_numpy().reshape(F, S, J)] = np.nan
    if J < 2:
        return points3d
    drop = np.zeros((F, S, J), bool)
    cams = df.n_cameras.to_numpy().reshape(F, S, J)
    two = cams <= 2
    for _ in range(passes):
        seg = np.linalg.norm(np.diff(X, axis=2), axis=-1)  # (F, S, J - 1), NaN where an end is unknown
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a segment never measured
            length = np.nanmedian(seg, axis=0)
        if spacing is not None:
            length = np.minimum(length, (1 + tolerance) * spacing)
        off = np.abs(seg - length) > tolerance * length  # False where unknown
        fit = np.abs(seg - length) <= tolerance * length  # False where unknown
        no = np.zeros((F, S, 1), bool)
        off_prev, off_next = np.concatenate([no, off], 2), np.concatenate([off, no], 2)
        # the neighbour's other segment fits: the neighbour is right
        nb_prev_ok = np.concatenate([no, no, fit[:, :, :-1]], 2)[:, :, :J]
        nb_next_ok = np.concatenate([fit[:, :, 1:], no, no], 2)[:, :, :J]
        known = np.isfinite(X).all(-1)
        has_prev = np.concatenate([no, known[:, :, :-1]], 2)
        has_next = np.concatenate([known[:, :, 1:], no], 2)
        both = off_prev & off_next
        end_prev = off_prev & ~has_next & nb_prev_ok
        end_next = off_next & ~has_prev & nb_next_ok
        # two views have no view to spare: they must fit the chain on one side at least
        fits = np.concatenate([no, fit], 2) | np.concatenate([fit, no], 2)
        weak = two & (has_prev | has_next) & ~fits
        new = known & (both | end_prev | end_next | weak | _out_of_reach(X, length, tolerance, cams))
        if not new.any():
            break
        drop |= new
        X[new] = np.nan
    if not drop.any():
        return points3d
    flat = drop.ravel()
    df.loc[flat, ["x", "y", "z", "reprojection_error"]] = np.nan
    df.loc[flat, "status"] = "missing"
    return conform(df, POINTS3D)


def _out_of_reach(X: np.ndarray, length: np.ndarray, tolerance: float, cams: np.ndarray) -> np.ndarray:
    """(F, S, J) points of `X` (F, S, J, 3; NaN unknown) farther from stripes of their strand two or more away
    than the hair between them reaches: the sum of the segments' `length` (S, J - 1) in between, plus
    `tolerance` of it (a hair does not stretch). Where a stripe's neighbours are unknown, the segment check
    cannot see it; this one still can (three views that agree on another strand's band, next to a gap).

    A point is blamed when it is out of reach of most of the other stripes it can be compared with (at least
    two); of a lone pair out of reach, the one fewer cameras measured (neither on a tie)."""
    F, S, J = X.shape[:3]
    if J < 3:
        return np.zeros((F, S, J), bool)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no segment measured anywhere
        fallback = np.nanmedian(length)
    L = np.where(np.isfinite(length), length, fallback if np.isfinite(fallback) else np.inf)
    cum = np.concatenate([np.zeros((S, 1)), np.cumsum(L, axis=1)], axis=1)  # (S, J): along the hair from stripe 0
    known = np.isfinite(X).all(-1)
    out = np.zeros((F, S, J), int)
    compared = np.zeros((F, S, J), int)
    pair_cams = np.zeros((F, S, J))  # a lone comparison: the other point's cameras
    for k in range(2, J):  # stripes k apart (k = 1 is the segment check)
        d = np.linalg.norm(X[:, :, k:] - X[:, :, :-k], axis=-1)  # (F, S, J - k)
        reach = (1 + tolerance) * (cum[:, k:] - cum[:, :-k])
        both = known[:, :, k:] & known[:, :, :-k]
        far = both & (d > reach[None])
        for a, b in ((slice(k, None), slice(None, -k)), (slice(None, -k), slice(k, None))):
            out[:, :, a] += far
            compared[:, :, a] += both
            pair_cams[:, :, a] = np.where(both, cams[:, :, b], pair_cams[:, :, a])
    most = (compared >= 2) & (2 * out > compared)
    lone = (compared == 1) & (out == 1) & (cams < pair_cams)
    return known & (most | lone)


def _camera_lists(used: np.ndarray, names: list[str]) -> np.ndarray:
    """(C, N) bool -> (N,) comma-separated camera names, through the few distinct combinations."""
    if not used.size:
        return np.array([], dtype=object)
    codes = (used.astype(np.int64) << np.arange(len(names))[:, None]).sum(axis=0)
    uniq, inv = np.unique(codes, return_inverse=True)
    labels = np.array([",".join(n for i, n in enumerate(names) if (u >> i) & 1) for u in uniq], dtype=object)
    return labels[inv]


def fill_gaps(points3d: pd.DataFrame, *, hair: HairConfig | None = None,
              options: TriangulateConfig = TriangulateConfig()) -> pd.DataFrame:
    """Fill frames in which a point was not measured, flagging how each was filled.

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, one row per frame x strand x stripe.
    hair : HairConfig, optional
        ``[hair]``: with ``"spline"``, a pattern-filled stripe is put back from its root-side
        neighbour at that segment's measured length (``stripe_spacing`` where never measured).
    options : TriangulateConfig
        ``[triangulate]``: ``fill`` (:func:`fill_spline`, :func:`fill_paper` or one registered
        in :mod:`hairlab.registry`) and ``max_interpolated_gap``.

    Returns
    -------
    pandas.DataFrame
        The same rows, filled; measured rows are unchanged.
    """
    from . import registry

    fill = registry.method("fill", options.fill).load()
    return fill(points3d, max_interpolated_gap=options.max_interpolated_gap,
                spacing=hair.stripe_spacing if hair is not None else None)


def fill_paper(points3d: pd.DataFrame, *, max_interpolated_gap: int = TriangulateConfig.max_interpolated_gap,
               spacing: float | None = None) -> pd.DataFrame:
    """``fill = "paper"`` (§4.4): a gap of at most `max_interpolated_gap` frames between two
    measurements is interpolated linearly (status ``"interpolated"``); a longer gap, or one
    at either end, holds the nearest measured value (``"held"``). `spacing` is not used."""
    return _fill(points3d, hermite=False, pattern=False, max_interpolated_gap=max_interpolated_gap, spacing=spacing)


def fill_spline(points3d: pd.DataFrame, *, max_interpolated_gap: int = TriangulateConfig.max_interpolated_gap,
                spacing: float | None = None) -> pd.DataFrame:
    """``fill = "spline"``: a gap of at most `max_interpolated_gap` frames is bridged by a cubic
    (Hermite) curve that matches the position and velocity of the measurements on either side
    (``"interpolated"``); a long or end gap follows the motion of the point's neighbours
    (``"pattern"``): from each side of the gap the point moves as the adjacent stripes of its
    strand moved since that side where its root-side one is known (a tip turning with the
    segment above it), else as those and the same stripe of the two nearest strands (a root
    moves with the head), stripes filled root side first; the two estimates are blended across
    the gap, each stripe put back from its root-side neighbour at that segment's measured length
    (median over the frames both were measured; `spacing`, metres, where never); where no
    neighbour is known, the nearest value is held (``"held"``). A point never measured stays
    ``"missing"``."""
    return _fill(points3d, hermite=True, pattern=True, max_interpolated_gap=max_interpolated_gap, spacing=spacing)


def _fill(points3d, *, hermite: bool, pattern: bool, max_interpolated_gap: int, spacing) -> pd.DataFrame:
    """The filling both methods share: short gaps in time (linear or Hermite), long ones by the pattern or held."""
    if max_interpolated_gap < 0:
        raise ValueError(f"max_interpolated_gap: expected >= 0, got {max_interpolated_gap}")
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
    out = xyz.copy()
    out[~valid] = np.nan
    prev, nxt = _gap_bounds(valid)
    gap = nxt - prev - 1
    short = ~valid & (prev >= 0) & (nxt < F) & (gap <= max_interpolated_gap)
    cols = np.broadcast_to(np.arange(M), (F, M))
    pv, nv = xyz[np.clip(prev, 0, F - 1), cols], xyz[np.clip(nxt, 0, F - 1), cols]
    t = ((np.arange(F)[:, None] - prev) / np.maximum(nxt - prev, 1))[..., None]
    if hermite:
        out[short] = _hermite(xyz, valid, prev, nxt, t)[short]
    else:
        out[short] = (pv + (nv - pv) * t)[short]
    status[short] = "interpolated"
    todo = ~valid & ~short & ((prev >= 0) | (nxt < F))
    if pattern and todo.any():
        strands = df.strand.to_numpy()[:M]
        stripes = df.stripe.to_numpy()[:M]
        filled = _pattern_fill(out, todo, strands, stripes, spacing, valid=valid)
        status[filled] = "pattern"
        todo &= ~filled
    hold_prev = todo & (prev >= 0)
    hold_next = todo & (prev < 0)
    out[hold_prev] = pv[hold_prev]
    out[hold_next] = nv[hold_next]
    status[hold_prev | hold_next] = "held"
    status[~valid & (prev < 0) & (nxt >= F)] = "missing"
    df[["x", "y", "z"]] = out.reshape(-1, 3)
    df["status"] = status.ravel()
    return conform(df, POINTS3D)


def _gap_bounds(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, M) bool -> index of the previous and next valid frame (-1 / F where none)."""
    F = len(valid)
    idx = np.broadcast_to(np.arange(F)[:, None], valid.shape)
    prev = np.maximum.accumulate(np.where(valid, idx, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(valid, idx, F)[::-1], axis=0)[::-1]
    return prev, nxt


def _hermite(xyz, valid, prev, nxt, t):
    """Cubic Hermite between the measurements bounding each gap, velocities by finite differences.

    The velocity at a bound comes from the measurement beyond it when that one is
    valid, else from the chord across the gap (which makes the curve linear).
    """
    F, M = valid.shape
    cols = np.broadcast_to(np.arange(M), (F, M))
    a, b = np.clip(prev, 0, F - 1), np.clip(nxt, 0, F - 1)
    pa, pb = xyz[a, cols], xyz[b, cols]
    span = np.maximum(b - a, 1)[..., None].astype(np.float64)
    chord = (pb - pa) / span  # per frame
    a1, b1 = np.clip(a - 1, 0, F - 1), np.clip(b + 1, 0, F - 1)
    va = np.where((valid[a1, cols] & (a >= 1))[..., None], pa - xyz[a1, cols], chord)
    vb = np.where((valid[b1, cols] & (b <= F - 2))[..., None], xyz[b1, cols] - pb, chord)
    ma, mb = va * span, vb * span  # tangents in units of the gap's parameter t in [0, 1]
    t2, t3 = t * t, t * t * t
    return ((2 * t3 - 3 * t2 + 1) * pa + (t3 - 2 * t2 + t) * ma + (-2 * t3 + 3 * t2) * pb + (t3 - t2) * mb)


def _nearest_strands(xyz: np.ndarray, strands: np.ndarray, stripes: np.ndarray, k: int = 2) -> dict:
    """Each strand's `k` nearest strands by the mean distance between their stripes over time."""
    names = list(dict.fromkeys(strands))
    if len(names) < 2:
        return {n: [] for n in names}
    J = int(stripes.max()) + 1
    mean = np.full((len(names), J, 3), np.nan)
    pos = {n: i for i, n in enumerate(names)}
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a stripe never measured: all-NaN mean
        mean[[pos[s] for s in strands], stripes] = np.nanmean(xyz, axis=0)
        d = np.nanmean(np.linalg.norm(mean[:, None] - mean[None], axis=-1), axis=-1)  # two strands never seen
    np.fill_diagonal(d, np.inf)
    d = np.where(np.isfinite(d), d, np.inf)
    return {n: [names[j] for j in np.argsort(d[i])[:k] if np.isfinite(d[i, j])] for i, n in enumerate(names)}


def _end_rotation(out, base, b, ok_b, chain, beyond, e):
    """`e` (F, M, 3) with each point that has one chain neighbour known (and the one beyond it) moved rigidly
    with that neighbour's segment: its offset from the neighbour at frame `b` turned as the segment turned
    since (a tip swings further than the stripe above it)."""
    F = ok_b.shape[0]
    known = np.isfinite(out).all(axis=-1)
    for k in (0,):  # a tip-side end turns with the segment above it (a root-side end moves with the head)
        n, n2 = chain[:, k], beyond[:, k]
        other = chain[:, 1 - k]
        nn, nn2, oo = np.where(n >= 0, n, 0), np.where(n2 >= 0, n2, 0), np.where(other >= 0, other, 0)
        alone = (other < 0)[None] | ~known[:, oo]
        ok = ((n >= 0) & (n2 >= 0))[None] & ok_b & alone & known[:, nn] & known[:, nn2]
        ok &= known[b, nn[None].repeat(F, 0)] & known[b, nn2[None].repeat(F, 0)]
        if not ok.any():
            continue
        u0 = out[b, nn[None].repeat(F, 0)] - out[b, nn2[None].repeat(F, 0)]
        u1 = out[:, nn] - out[:, nn2]
        with np.errstate(invalid="ignore", divide="ignore"):
            u0 = u0 / np.linalg.norm(u0, axis=-1, keepdims=True)
            u1 = u1 / np.linalg.norm(u1, axis=-1, keepdims=True)
        r = base - out[b, nn[None].repeat(F, 0)]
        v, c = np.cross(u0, u1), (u0 * u1).sum(-1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            turned = r * c + np.cross(v, r) + v * (v * r).sum(-1, keepdims=True) / (1 + c)
        rot = out[:, nn] + turned
        ok &= np.isfinite(rot).all(-1) & (c[..., 0] > -0.9) & np.isfinite(base).all(-1)
        e = np.where(ok[..., None], rot, e)
    return e


def _pattern_fill(out, todo, strands, stripes, spacing, passes: int = 2, valid=None):
    """Fill `todo` points of `out` (F, M, 3) in place from their neighbours' motion; returns what was filled.

    The point moves as the adjacent stripes of its own strand moved where they are known (they move with
    it), else as the same stripe of the nearest strands; each filled stripe is then put back from its
    root-side neighbour at its segment's measured length (median over the frames `valid` (F, M) at both
    ends; `spacing` where never measured): hand-dyed bands are not exactly `spacing` apart."""
    F, M = todo.shape
    col = {(s, j): m for m, (s, j) in enumerate(zip(strands, stripes))}
    near = _nearest_strands(out, strands, stripes)
    # neighbour columns: stripes j-1, j+1 of the strand, then stripe j of the nearest strands
    nb = np.full((M, 4), -1)
    for m, (s, j) in enumerate(zip(strands, stripes)):
        cand = [col.get((s, j - 1), -1), col.get((s, j + 1), -1)] + [col.get((n, j), -1) for n in near[s]]
        nb[m, :len(cand)] = cand[:4]
    beyond = np.array([[col.get((s, j - 2), -1), col.get((s, j + 2), -1)] for s, j in zip(strands, stripes)])
    filled = np.zeros_like(todo)
    fr = np.arange(F)[:, None]
    passes = max(passes, int(stripes.max()) + 2 if len(stripes) else passes)
    for p in range(passes):
        known = np.isfinite(out).all(axis=-1)
        target = todo & ~filled
        if not target.any():
            break
        prev, nxt = _gap_bounds(known)
        est, wsum = np.zeros((F, M, 3)), np.zeros((F, M))
        by_own = np.zeros((F, M), bool)
        for side, bound in ((0, prev), (1, nxt)):
            ok_b = (bound >= 0) & (bound < F)
            b = np.clip(bound, 0, F - 1)
            sums = []
            for ks in ((0, 1), (2, 3)):  # the strand's own neighbours, then the nearest strands'
                disp, cnt = np.zeros((F, M, 3)), np.zeros((F, M))
                for k in ks:
                    n = nb[:, k]
                    has = (n >= 0)[None] & ok_b
                    nn = np.where(n >= 0, n, 0)
                    q_now = out[:, nn]  # (F, M, 3)
                    q_then = out[b, nn[None].repeat(F, 0)]
                    d = q_now - q_then
                    good = has & np.isfinite(d).all(axis=-1)
                    disp += np.where(good[..., None], d, 0.0)
                    cnt += good
                sums.append((disp, cnt))
            # between two known neighbours, or below a known root-side one: the strand's own; a root-side end
            # (only the stripe below it known, which swings about it) moves with that and with the nearest
            # strands' same stripes
            n0 = nb[:, 0]
            above = (n0 >= 0)[None] & known[:, np.where(n0 >= 0, n0, 0)]
            own = (sums[0][1] > 0) & above
            by_own |= own & ok_b
            disp = np.where(own[..., None], sums[0][0], sums[1][0] + sums[0][0])
            cnt = np.where(own, sums[0][1], sums[1][1] + sums[0][1])
            base = out[b, np.broadcast_to(np.arange(M), (F, M))]
            e = base + disp / np.maximum(cnt, 1)[..., None]
            e = _end_rotation(out, base, b, ok_b, nb[:, :2], beyond, e)
            usable = (cnt > 0) & ok_b & np.isfinite(base).all(axis=-1)
            # weight each side by the other side's distance: the nearer bound counts more
            w = np.where(usable, np.where(side == 0, nxt - fr, fr - prev).astype(np.float64), 0.0)
            w = np.where(usable & (w <= 0), 1.0, w)
            est += np.where(usable[..., None], e * w[..., None], 0.0)
            wsum += w
        # a point whose own strand neighbour is still to be filled waits for it (root side first), until the
        # last pass
        waiting = np.zeros((F, M), bool)
        for k in (0, 1):
            n = nb[:, k]
            waiting |= (n >= 0)[None] & (todo & ~filled)[:, np.where(n >= 0, n, 0)]
        new = target & (wsum > 0) & (by_own | ~waiting | (p == passes - 1))
        out[new] = (est / np.maximum(wsum, 1e-12)[..., None])[new]
        filled |= new
    if spacing is not None and filled.any():
        # held to the stripe spacing from the root side outwards
        inner = np.array([col.get((s, j - 1), -1) for s, j in zip(strands, stripes)])
        length = np.full(M, float(spacing))
        if valid is not None:
            has = inner >= 0
            both = valid[:, has] & valid[:, inner[has]]
            seg = np.linalg.norm(out[:, has] - out[:, inner[has]], axis=-1)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a segment never measured
                med = np.nanmedian(np.where(both, seg, np.nan), axis=0)
            length[has] = np.where(np.isfinite(med), med, spacing)
        for j in np.unique(stripes):  # stripe by stripe: the inner one is final before the next
            cols_j = np.flatnonzero((stripes == j) & (inner >= 0))
            v = out[:, cols_j] - out[:, inner[cols_j]]
            L = np.linalg.norm(v, axis=-1, keepdims=True)
            fix = filled[:, cols_j] & np.isfinite(L[..., 0]) & (L[..., 0] > 1e-9)
            held = out[:, inner[cols_j]] + length[cols_j][:, None] * v / np.where(L > 1e-9, L, 1.0)
            out[:, cols_j] = np.where(fix[..., None], held, out[:, cols_j])
    return filled
