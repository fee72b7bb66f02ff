"""Where tracking starts: the user's first-frame clicks snapped to detected stripe centroids."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from ..config import LabelsConfig
from ..tables import LABELS, TRACKS2D, conform, empty


def snap_labels(labels: pd.DataFrame, detections: pd.DataFrame, *, stripe_colors: dict[str, list[str]],
                tolerance: float = LabelsConfig.snap_tolerance) -> pd.DataFrame:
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
    unsnapped = []  # label indices
    det_groups = {k: g for k, g in detections.groupby(["camera", "frame", "color"], sort=False)}
    for key, g in lab.groupby(["camera", "frame", "color"], sort=False):
        d = det_groups.get(key)
        if d is None or not len(d):
            unsnapped += list(g.index)
            continue
        cost = np.hypot(g.x.values[:, None] - d.x.values[None], g.y.values[:, None] - d.y.values[None])
        big = 1e6
        r, c = linear_sum_assignment(np.where(cost <= tolerance, cost, big))
        ok = cost[r, c] <= tolerance
        idx = g.index.values[r[ok]]
        out.loc[idx, "x"] = d.x.values[c[ok]]
        out.loc[idx, "y"] = d.y.values[c[ok]]
        unsnapped += list(np.setdiff1d(g.index.values, idx))
    if unsnapped:
        rows = lab.loc[sorted(unsnapped), ["camera", "strand", "stripe", "frame"]].itertuples(index=False)
        which = [f"{c} {s}:{j}" + (f" frame {f}" if f else "") for c, s, j, f in rows]
        more = f", and {len(which) - 4} more" if len(which) > 4 else ""
        warnings.warn(f"{len(which)} label(s) had no detection of their dye within {tolerance} px "
                      f"({', '.join(which[:4])}{more}); kept where they were clicked", stacklevel=2)
    out["status"] = "labelled"
    out["confidence"] = 1.0
    return conform(out, TRACKS2D)


def seeds_from_labels(labels: pd.DataFrame, detections: pd.DataFrame, stripe_colors: dict[str, list[str]],
                      snap_tolerance: float) -> pd.DataFrame:
    """:func:`snap_labels`, one per camera and point: where tracking starts (the earliest label)."""
    seeds = snap_labels(labels, detections, stripe_colors=stripe_colors, tolerance=snap_tolerance)
    # several labels of one point in one camera: tracking starts from the earliest
    return seeds.sort_values("frame").drop_duplicates(["camera", "strand", "stripe"], keep="first")
