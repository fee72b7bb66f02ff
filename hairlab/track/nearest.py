"""The paper's tracker (§4.2.3): each point takes the nearest detection of the next frame."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from ..config import TrackConfig
from ..tables import DETECTIONS, TRACKS2D, conform, empty


def track_nearest(detections: pd.DataFrame, seeds: pd.DataFrame, *, n_frames: int,
                  max_distance: float = TrackConfig.max_distance,
                  corrections: pd.DataFrame | None = None) -> pd.DataFrame:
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
    corrections : pandas.DataFrame, optional
        :data:`~hairlab.tables.CORRECTIONS`: in its camera and frame a correction replaces
        the match (status ``"corrected"``), and tracking goes on from it.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`, one row per camera, frame from the seed on, and point;
        confidence 1 for the user's points, ``1 - distance / max_distance`` for tracked ones.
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
        conf = np.zeros_like(xs)
        status = np.full(xs.shape, "", dtype=object)
        fix = {}
        if corrections is not None and len(corrections):
            key = {(a, int(b)): i for i, (a, b) in enumerate(zip(s.strand, s.stripe))}
            for r in corrections[corrections.camera == cam].itertuples(index=False):
                i = key.get((r.strand, int(r.stripe)))
                if i is not None:
                    fix.setdefault(int(r.frame), []).append((i, bool(r.lost), r.x, r.y))
        for f in range(f0, n_frames):
            i = f - f0
            seeded = start == f
            active = start < f
            xs[i, seeded], ys[i, seeded] = pos[seeded, 0], pos[seeded, 1]
            status[i, seeded] = "labelled"
            conf[i, seeded] = 1.0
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
                    conf[i, rows] = 1.0 - dist[hit] / max_distance
            for k, lost, x, y in fix.get(f, []):
                if start[k] > f:
                    continue
                if lost:  # the user says it is not visible: searched for again from where it was
                    xs[i, k] = ys[i, k] = np.nan
                else:
                    pos[k] = (x, y)
                    xs[i, k], ys[i, k] = x, y
                status[i, k], conf[i, k] = "corrected", 1.0
        frames = np.arange(f0, n_frames)
        keep = frames[:, None] >= start[None, :]
        fi, pi = np.nonzero(keep)
        parts.append(pd.DataFrame({
            "camera": cam, "frame": frames[fi], "strand": s.strand.to_numpy()[pi],
            "stripe": s.stripe.to_numpy()[pi], "x": xs[fi, pi], "y": ys[fi, pi], "status": status[fi, pi],
            "confidence": conf[fi, pi],
        }))
    out = pd.concat(parts, ignore_index=True).sort_values(["camera", "frame", "strand", "stripe"])
    return conform(out, TRACKS2D)


def _nearest_tracker(detections, seeds, *, hair, n_frames, cameras, options, outlier_threshold, corrections,
                     progress):
    """The ``"nearest"`` tracker (registered in :mod:`hairlab.registry`): :func:`track_nearest`."""
    return track_nearest(detections, seeds, n_frames=n_frames, max_distance=options.max_distance,
                         corrections=corrections)
