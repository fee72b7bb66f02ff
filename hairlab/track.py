"""2D identity: first-frame labels snapped to detections, then tracked through time.

The paper (§4.2.3) names every point in the first frame by hand and follows it
through later frames by the nearest detection in the next frame. That tracker
is ``method = "nearest"``.

Example
-------
>>> import pandas as pd
>>> det = pd.DataFrame({"camera": "c", "frame": [0, 1], "x": [10.0, 12.0], "y": [5.0, 6.0],
...                     "area": 50, "color": "red"})
>>> lab = pd.DataFrame({"camera": ["c"], "frame": [0], "strand": ["s00"], "stripe": [0],
...                     "x": [11.0], "y": [5.5]})
>>> t = track(det, lab, stripe_colors={"s00": ["red"]}, n_frames=2)
>>> t[["frame", "x", "y", "status"]].values.tolist()
[[0, 10.0, 5.0, 'labelled'], [1, 12.0, 6.0, 'tracked']]
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from .tables import DETECTIONS, LABELS, TRACKS2D, conform, empty

__all__ = ["snap_labels", "track", "track_nearest"]


def snap_labels(labels: pd.DataFrame, detections: pd.DataFrame, *, stripe_colors: dict[str, list[str]],
                tolerance: float = 12.0) -> pd.DataFrame:
    """Snap the user's clicks to detected stripe centroids.

    Each click moves to a detection of the stripe's dye in the same camera and
    frame, one click per detection (assignment by distance), if one lies within
    `tolerance` pixels; otherwise the click is kept as it is, with a warning.

    Parameters
    ----------
    labels : pandas.DataFrame
        :data:`~hairlab.tables.LABELS` rows.
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` rows.
    stripe_colors : dict
        Strand name -> dye per stripe, root to tip.
    tolerance : float
        Largest click-to-centroid distance in pixels.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D` rows with status ``"labelled"``.
    """
    if not len(labels):
        return empty(TRACKS2D)
    lab = conform(labels, LABELS)
    lab["color"] = [stripe_colors[s][j] for s, j in zip(lab.strand, lab.stripe)]
    out = lab.copy()
    unsnapped = 0
    det_groups = {k: g for k, g in detections.groupby(["camera", "frame", "color"], sort=False)}
    for key, g in lab.groupby(["camera", "frame", "color"], sort=False):
        d = det_groups.get(key)
        if d is None or not len(d):
            unsnapped += len(g)
            continue
        cost = np.hypot(g.x.values[:, None] - d.x.values[None], g.y.values[:, None] - d.y.values[None])
        big = 1e6
        r, c = linear_sum_assignment(np.where(cost <= tolerance, cost, big))
        ok = cost[r, c] <= tolerance
        idx = g.index.values[r[ok]]
        out.loc[idx, "x"] = d.x.values[c[ok]]
        out.loc[idx, "y"] = d.y.values[c[ok]]
        unsnapped += len(g) - int(ok.sum())
    if unsnapped:
        warnings.warn(f"{unsnapped} label(s) had no detection of their dye within {tolerance} px; "
                      "kept where they were clicked", stacklevel=2)
    out["status"] = "labelled"
    return conform(out, TRACKS2D)


def track_nearest(detections: pd.DataFrame, seeds: pd.DataFrame, *, n_frames: int,
                  max_distance: float = 30.0) -> pd.DataFrame:
    """The paper's tracker: each point takes the nearest detection of the next frame.

    A point with no detection within `max_distance` pixels of its last known
    position is ``"lost"`` in that frame (x, y NaN) and searched for again
    from its last known position in the next.

    Parameters
    ----------
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` of one or more cameras.
    seeds : pandas.DataFrame
        Snapped labels (:func:`snap_labels`), one row per camera and point, at the frame
        tracking starts from.
    n_frames : int
        Frames in the videos; tracks run up to ``n_frames - 1``.
    max_distance : float
        Gate in pixels.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`, one row per camera, frame from the seed on, and point.
    """
    if not len(seeds) or n_frames <= 0:
        return empty(TRACKS2D)
    det = conform(detections, DETECTIONS) if len(detections) else empty(DETECTIONS)
    parts = []
    for cam, s in seeds.groupby("camera", sort=False):
        d = det[det.camera == cam]
        by_frame = {f: g[["x", "y"]].to_numpy() for f, g in d.groupby("frame")}
        s = s.sort_values(["frame", "strand", "stripe"]).reset_index(drop=True)
        start = s.frame.to_numpy()
        pos = s[["x", "y"]].to_numpy(dtype=np.float64).copy()  # last known positions
        f0 = int(start.min())
        xs = np.full((n_frames - f0, len(s)), np.nan)
        ys = np.full_like(xs, np.nan)
        status = np.full(xs.shape, "", dtype=object)
        for f in range(f0, n_frames):
            i = f - f0
            seeded = start == f
            active = start < f
            xs[i, seeded], ys[i, seeded] = pos[seeded, 0], pos[seeded, 1]
            status[i, seeded] = "labelled"
            pts = by_frame.get(f)
            if active.any():
                status[i, active] = "lost"
                if pts is not None and len(pts):
                    dist, j = cKDTree(pts).query(pos[active], distance_upper_bound=max_distance)
                    hit = np.isfinite(dist)
                    rows = np.flatnonzero(active)[hit]
                    pos[rows] = pts[j[hit]]
                    xs[i, rows], ys[i, rows] = pos[rows, 0], pos[rows, 1]
                    status[i, rows] = "tracked"
        frames = np.arange(f0, n_frames)
        keep = frames[:, None] >= start[None, :]
        fi, pi = np.nonzero(keep)
        parts.append(pd.DataFrame({
            "camera": cam, "frame": frames[fi], "strand": s.strand.to_numpy()[pi],
            "stripe": s.stripe.to_numpy()[pi], "x": xs[fi, pi], "y": ys[fi, pi], "status": status[fi, pi],
        }))
    out = pd.concat(parts, ignore_index=True).sort_values(["camera", "frame", "strand", "stripe"])
    return conform(out, TRACKS2D)


def _assign(pred: np.ndarray, scale: np.ndarray, dets: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matching of predicted pixels to detections, cost in metres (px / (f / depth)).

    Returns (point index, detection index) pairs within `gate`.
    """
    if not len(pred) or not len(dets):
        return np.empty(0, int), np.empty(0, int)
    cost = np.hypot(pred[:, None, 0] - dets[None, :, 0], pred[:, None, 1] - dets[None, :, 1]) / scale[:, None]
    cost = np.where(np.isfinite(cost), cost, np.inf)
    big = 1e6
    r, c = linear_sum_assignment(np.where(cost <= gate, cost, big))
    ok = cost[r, c] <= gate
    return r[ok], c[ok]


def track_multiview(detections: pd.DataFrame, seeds: pd.DataFrame, cameras, *, points: pd.MultiIndex,
                    stripe_colors: dict[str, list[str]], n_frames: int, gate: float = 0.02,
                    refine_gate: float = 0.008, threshold: float = 3.0, progress: bool = False) -> pd.DataFrame:
    """Track every point in 3D and name it in every camera.

    The labelled points are triangulated in their first frame; each later frame
    predicts every point with constant velocity, projects the prediction into
    every camera, matches detections of the stripe's dye one-to-one
    (``linear_sum_assignment``) within `gate` metres at the point's depth,
    triangulates robustly (wrong views rejected), and matches again around the
    reprojection of the result within `refine_gate`. Cameras without labels are
    named by that reprojection, so labels in two cameras suffice.

    Parameters
    ----------
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` of all cameras.
    seeds : pandas.DataFrame
        Snapped labels (:func:`snap_labels`).
    cameras : CameraGroup
        Calibrated cameras, in the order of the output.
    points : pandas.MultiIndex
        (strand, stripe) of every point.
    stripe_colors : dict
    n_frames : int
    gate, refine_gate : float
        Matching gates in metres.
    threshold : float
        Outlier-view threshold of the triangulation (pixels).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D` for every camera, frame and point; status
        ``labelled`` (a snapped label), ``tracked`` (matched) or ``lost``.
    """
    from tqdm.auto import tqdm

    from .triangulate import tracks_to_array, triangulate_points

    C, M = len(cameras), len(points)
    names = cameras.names
    dye = np.array([stripe_colors[s][j] for s, j in points])
    f_px = np.array([c.matrix[0, 0] for c in cameras.cameras])
    det = detections[detections.camera.isin(names)]
    by_key = {k: g[["x", "y"]].to_numpy() for k, g in det.groupby(["camera", "frame", "color"], sort=False)}
    xs = np.full((n_frames, C, M, 2), np.nan)
    status = np.full((n_frames, C, M), "lost", dtype=object)
    start = int(seeds.frame.min()) if len(seeds) else n_frames

    seed_obs = tracks_to_array(seeds[seeds.frame == start], names, points, 1)[:, :M]  # (C, M, 2)
    X0, _ = triangulate_points(cameras, seed_obs, threshold=threshold)

    def match(Xp, f, g):
        """Match projections of Xp into every camera: (C, M, 2) pixels and (C, M) status."""
        out_xy = np.full((C, M, 2), np.nan)
        out_status = np.full((C, M), "lost", dtype=object)
        for ci, cam in enumerate(cameras.cameras):
            pred = cam.project(Xp)
            depth = cam.world_to_camera(Xp)[:, 2]
            scale = f_px[ci] / np.where(depth > 0, depth, np.nan)
            for d in np.unique(dye):
                sel = np.flatnonzero(dye == d)
                dets = by_key.get((names[ci], f, d))
                if dets is None:
                    continue
                ok = np.isfinite(pred[sel]).all(axis=1) & np.isfinite(scale[sel])
                r, c = _assign(pred[sel][ok], scale[sel][ok], dets, g)
                idx = sel[ok][r]
                out_xy[ci, idx] = dets[c]
                out_status[ci, idx] = "tracked"
        return out_xy, out_status

    prev = X0
    prev2 = np.full_like(X0, np.nan)
    strand_of = pd.factorize(points.get_level_values(0))[0]
    for f in tqdm(range(start, n_frames), desc="track", unit="frame", disable=not progress, leave=False):
        if f == start:
            Xp = X0
        else:
            vel = np.where(np.isfinite(prev2), prev - prev2, 0.0)
            Xp = prev + vel
        obs, _ = match(Xp, f, gate)
        if f == start:  # the user's labels hold in their frame
            lab = np.isfinite(seed_obs).all(axis=-1)
            obs[lab] = seed_obs[lab]
        Xf, _ = triangulate_points(cameras, obs, threshold=threshold)
        lost = ~np.isfinite(Xf).all(axis=1)
        # a lost point moves with the measured neighbours on its own strand (chain structure)
        moved = np.where(np.isfinite(Xf).all(axis=1)[:, None] & np.isfinite(prev), Xf - prev, np.nan)
        follow = np.full((M, 3), np.nan)
        for k in (-1, 1, -2, 2):
            nb = np.clip(np.arange(M) + k, 0, M - 1)
            same = (strand_of[nb] == strand_of) & (np.arange(M) + k >= 0) & (np.arange(M) + k < M)
            cand = np.where(same[:, None], moved[nb], np.nan)
            follow = np.where(np.isnan(follow), cand, follow)
        base = np.where(np.isfinite(prev), prev, Xp)
        Xf[lost] = np.where(np.isfinite(follow[lost]), base[lost] + follow[lost], base[lost])
        # second pass around the reprojection: recovers views the first pass missed or got wrong
        obs2, st2 = match(Xf, f, refine_gate)
        if f == start:
            obs2[lab] = seed_obs[lab]
            st2[lab] = "labelled"
        X3, _ = triangulate_points(cameras, obs2, threshold=threshold)
        good = np.isfinite(X3).all(axis=1)
        Xf[good] = X3[good]
        xs[f], status[f] = obs2, st2
        # a point measured this frame keeps its velocity; one still lost holds (no extrapolation)
        prev2 = np.where(good[:, None], prev, Xf)
        prev = Xf

    frames = np.arange(start, n_frames)
    fi, ci, mi = np.meshgrid(frames, np.arange(C), np.arange(M), indexing="ij")
    out = pd.DataFrame({
        "camera": np.asarray(names)[ci.ravel()], "frame": fi.ravel(),
        "strand": points.get_level_values(0).to_numpy()[mi.ravel()],
        "stripe": points.get_level_values(1).to_numpy()[mi.ravel()],
        "x": xs[start:, :, :, 0].ravel(), "y": xs[start:, :, :, 1].ravel(), "status": status[start:].ravel(),
    })
    return conform(out.sort_values(["camera", "frame", "strand", "stripe"]), TRACKS2D)


def track(detections: pd.DataFrame, labels: pd.DataFrame, *, stripe_colors: dict[str, list[str]],
          n_frames: int, method: str = "nearest", snap_tolerance: float = 12.0,
          max_distance: float = 30.0, cameras=None, gate: float = 0.02, refine_gate: float = 0.008,
          progress: bool = False) -> pd.DataFrame:
    """Name and track stripe points in every camera.

    Parameters
    ----------
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS`.
    labels : pandas.DataFrame
        The user's clicks, :data:`~hairlab.tables.LABELS`.
    stripe_colors : dict
        Strand -> dye per stripe.
    n_frames : int
        Frames per video.
    method : {"multiview", "nearest"}
        ``"multiview"``: 3D prediction, one-to-one matching by dye in every camera
        (:func:`track_multiview`, needs `cameras`); ``"nearest"``: the paper's tracker.
    snap_tolerance, max_distance : float
        Pixels; see :func:`snap_labels` and :func:`track_nearest`.
    cameras : CameraGroup, optional
        Calibration, for ``"multiview"``.
    gate, refine_gate : float
        Metres; see :func:`track_multiview`.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`.
    """
    if method not in ("multiview", "nearest"):
        raise ValueError(f"method: unknown tracking method {method!r} (known: 'multiview', 'nearest')")
    seeds = snap_labels(labels, detections, stripe_colors=stripe_colors, tolerance=snap_tolerance)
    # several labels of one point in one camera: tracking starts from the earliest
    seeds = seeds.sort_values("frame").drop_duplicates(["camera", "strand", "stripe"], keep="first")
    if method == "nearest":
        return track_nearest(detections, seeds, n_frames=n_frames, max_distance=max_distance)
    if cameras is None:
        raise ValueError("cameras: method 'multiview' needs the calibrated cameras")
    points = pd.MultiIndex.from_tuples(
        [(s, j) for s in stripe_colors for j in range(len(stripe_colors[s]))], names=["strand", "stripe"])
    return track_multiview(detections, seeds, cameras, points=points, stripe_colors=stripe_colors,
                           n_frames=n_frames, gate=gate, refine_gate=refine_gate, progress=progress)
