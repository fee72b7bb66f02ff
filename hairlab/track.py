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


def track(detections: pd.DataFrame, labels: pd.DataFrame, *, stripe_colors: dict[str, list[str]],
          n_frames: int, method: str = "nearest", snap_tolerance: float = 12.0,
          max_distance: float = 30.0) -> pd.DataFrame:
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
    method : {"nearest"}
        ``"nearest"``: the paper's nearest-neighbour tracker.
    snap_tolerance, max_distance : float
        Pixels; see :func:`snap_labels` and :func:`track_nearest`.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`.
    """
    if method != "nearest":
        raise ValueError(f"method: unknown tracking method {method!r} (known: 'nearest')")
    seeds = snap_labels(labels, detections, stripe_colors=stripe_colors, tolerance=snap_tolerance)
    # several labels of one point in one camera: tracking starts from the earliest
    seeds = seeds.sort_values("frame").drop_duplicates(["camera", "strand", "stripe"], keep="first")
    return track_nearest(detections, seeds, n_frames=n_frames, max_distance=max_distance)
