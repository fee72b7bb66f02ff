"""Accuracy against ground truth (synthetic captures).

Example
-------
>>> import pandas as pd
>>> est = pd.DataFrame({"frame": [0], "strand": ["s00"], "stripe": [0], "x": [0.0], "y": [0.0],
...                     "z": [0.003], "status": ["measured"]})
>>> truth = est[["frame", "strand", "stripe", "x", "y"]].assign(z=0.0)
>>> round(compare_points3d(est, truth)["median_mm"], 3)
3.0
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = ["compare_points3d", "point_errors", "jitter", "error_over_time", "error_by_status", "STATUS_KINDS",
           "compare_tracks2d", "oracle_tracks", "compare_detections"]

KEY = ["frame", "strand", "stripe"]


def point_errors(points3d: pd.DataFrame, truth3d: pd.DataFrame) -> pd.DataFrame:
    """`points3d` joined with the truth, with column ``error_mm`` (NaN where not estimated)."""
    t = truth3d[KEY + ["x", "y", "z"]].rename(columns={"x": "tx", "y": "ty", "z": "tz"})
    m = t.merge(points3d, on=KEY, how="left")
    d = m[["x", "y", "z"]].to_numpy(dtype=float) - m[["tx", "ty", "tz"]].to_numpy(dtype=float)
    m["error_mm"] = 1000 * np.linalg.norm(d, axis=1)
    return m


def compare_points3d(points3d: pd.DataFrame, truth3d: pd.DataFrame, *, within_mm: float = 20.0) -> dict:
    """Summary of 3D error against the truth.

    Returns
    -------
    dict
        ``points`` (truth rows), ``covered`` (share with an estimate), ``within`` (share of all
        truth points within `within_mm`), ``median_mm``, ``rmse_mm``, ``p95_mm``, the same over
        measured points only (``measured_median_mm``, ``measured_rmse_mm``), the jitter
        (``jitter_p95_mm``, ``jitter_max_mm``: :func:`jitter`) and the error over time
        (``tenths_mm``: the mean error per tenth of the take, ``last_first``: the last tenth's
        over the first's; :func:`error_over_time`), and ``by_status``: :func:`error_by_status`.
    """
    m = point_errors(points3d, truth3d)
    e = m.error_mm.to_numpy()
    ok = np.isfinite(e)
    meas = ok & (m.get("status", pd.Series("", index=m.index)) == "measured").to_numpy()

    def stats(x):
        return (float(np.median(x)), float(np.sqrt(np.mean(x**2)))) if len(x) else (float("nan"),) * 2

    med, rmse = stats(e[ok])
    mmed, mrmse = stats(e[meas])
    jit = jitter(m)
    tenths = error_over_time(m)
    d2 = jit["d2_mm"]
    return {
        "points": int(len(m)), "covered": float(ok.mean()) if len(m) else float("nan"),
        "within": float((e[ok] <= within_mm).sum() / max(len(m), 1)), "within_mm": within_mm,
        "median_mm": med, "rmse_mm": rmse, "p95_mm": float(np.percentile(e[ok], 95)) if ok.any() else float("nan"),
        "measured": float(meas.mean()) if len(m) else float("nan"),
        "measured_median_mm": mmed, "measured_rmse_mm": mrmse,
        "jitter_p95_mm": float(np.percentile(d2, 95)) if len(d2) else float("nan"),
        "jitter_max_mm": float(d2.max()) if len(d2) else float("nan"),
        "tenths_mm": tenths.tolist(),
        "last_first": float(tenths[-1] / tenths[0]) if len(tenths) and tenths[0] > 0 else float("nan"),
        "by_status": error_by_status(m),
    }


#: the kinds of :func:`error_by_status`, in its order
STATUS_KINDS = ("measured 4+", "measured 3", "measured 2", "interpolated", "pattern", "held")


def error_by_status(errors: pd.DataFrame) -> dict:
    """Where the error is: the estimated points by how they were made.

    Measured points by how many cameras measured them (four or more, three, two), filled ones by
    how (``interpolated``, ``pattern``, ``held``).

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`point_errors`' table (``status`` and ``n_cameras`` from the estimates).

    Returns
    -------
    dict
        kind (:data:`STATUS_KINDS`) -> ``share`` (of the estimated points), ``rmse_mm``, ``p95_mm`` and
        ``squared`` (the kind's share of the summed squared error: what it adds to the RMSE); kinds with
        no point are left out.
    """
    e = errors.error_mm.to_numpy(dtype=float)
    ok = np.isfinite(e)
    if not ok.any() or "status" not in errors.columns:
        return {}
    status = errors.status.to_numpy(dtype=object)
    n = errors.n_cameras.to_numpy(dtype=float) if "n_cameras" in errors.columns else np.full(len(e), np.nan)
    measured = status == "measured"
    masks = {"measured 4+": measured & (n >= 4), "measured 3": measured & (n == 3), "measured 2": measured & (n <= 2),
             "interpolated": status == "interpolated", "pattern": status == "pattern", "held": status == "held"}
    if not np.isfinite(n).any():  # estimates without camera counts: measured points in one kind
        masks = {"measured": measured, **{k: v for k, v in masks.items() if not k.startswith("measured")}}
    total = float(np.sum(e[ok] ** 2))
    out = {}
    for kind, k in masks.items():
        x = e[k & ok]
        if len(x):
            out[kind] = {"share": float(len(x) / ok.sum()), "rmse_mm": float(np.sqrt(np.mean(x**2))),
                         "p95_mm": float(np.percentile(x, 95)),
                         "squared": float(np.sum(x**2) / total) if total > 0 else 0.0}
    return out


def jitter(errors: pd.DataFrame) -> dict:
    """The frame-to-frame second difference of the 3D error vector, per point track.

    A smooth error (a steady offset, a slow drift) gives none; popping from frame to frame
    gives a lot, whatever the error's size.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`point_errors`' table (``frame``, ``strand``, ``stripe``, ``x, y, z``, ``tx, ty, tz``).

    Returns
    -------
    dict
        ``d2_mm`` (N,) float: the norm of ``e[f+1] - 2 e[f] + e[f-1]`` (mm) wherever a track has
        estimates at three consecutive frames.
    """
    if not len(errors):
        return {"d2_mm": np.empty(0)}
    m = errors.sort_values(["strand", "stripe", "frame"])
    e = 1000 * (m[["x", "y", "z"]].to_numpy(dtype=float) - m[["tx", "ty", "tz"]].to_numpy(dtype=float))
    f = m.frame.to_numpy()
    track = m.groupby(["strand", "stripe"], sort=False).ngroup().to_numpy()
    same = (track[2:] == track[:-2]) & (f[2:] - f[:-2] == 2) & (track[1:-1] == track[:-2])
    d2 = np.linalg.norm(e[2:] - 2 * e[1:-1] + e[:-2], axis=1)
    good = same & np.isfinite(d2)
    return {"d2_mm": d2[good]}


def error_over_time(errors: pd.DataFrame, *, parts: int = 10) -> np.ndarray:
    """(parts,) mean 3D error (mm) of the estimated points in each of `parts` equal spans of the take.

    Parameters
    ----------
    errors : pandas.DataFrame
        :func:`point_errors`' table.
    parts : int
        Spans (10: tenths); a take shorter than that has one span per frame.
    """
    if parts < 1:
        raise ValueError(f"parts must be at least 1, got {parts}")
    frames = np.sort(errors.frame.unique())
    if not len(frames):
        return np.empty(0)
    mean = errors.groupby("frame").error_mm.mean().reindex(frames).to_numpy()
    return np.array([np.nanmean(c) if np.isfinite(c).any() else np.nan
                     for c in np.array_split(mean, min(parts, len(frames)))])


def compare_tracks2d(tracks2d: pd.DataFrame, truth2d: pd.DataFrame, *, tolerance: float = 3.0) -> dict:
    """How far the tracked 2D points are from their stripe's true centre.

    Returns
    -------
    dict
        ``tracked`` (rows with status ``tracked``), ``off``: the share of them more than
        `tolerance` pixels from the projected centre of the stripe they are named after,
        ``median_px``.
    """
    key = ["camera", "frame", "strand", "stripe"]
    t = tracks2d[tracks2d.status == "tracked"]
    m = t[key + ["x", "y"]].merge(truth2d[key + ["x", "y"]], on=key, how="left", suffixes=("", "_t"))
    d = np.hypot(m.x - m.x_t, m.y - m.y_t).to_numpy()
    d = np.where(np.isfinite(d), d, np.inf)
    return {"tracked": int(len(m)), "off": float((d > tolerance).mean()) if len(m) else float("nan"),
            "median_px": float(np.median(d)) if len(m) else float("nan"), "tolerance": tolerance}


def oracle_tracks(detections: pd.DataFrame, truth2d: pd.DataFrame, *, stripe_colors: dict[str, list[str]],
                  tolerance: float = 3.0, min_visible: float = 0.0) -> pd.DataFrame:
    """Tracks with every identity right: each detection named after the true stripe it belongs to.

    For judging the stages after tracking on their own (triangulation, filling,
    strands). Per camera and frame, detections and visible projected truth points of
    the same dye are matched one-to-one (Hungarian, on pixel distance) within
    `tolerance` pixels; the detection's own centroid is kept, so the detector's
    error stays in.

    Parameters
    ----------
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS`.
    truth2d : pandas.DataFrame
        :data:`~hairlab.tables.TRUTH2D`.
    stripe_colors : dict
        Strand -> dye per stripe.
    tolerance : float
        Pixels.
    min_visible : float
        Truth points less visible than this are not matched.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D` with status ``"tracked"``.
    """
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial import cKDTree

    from .tables import TRACKS2D, conform, empty

    t = truth2d[truth2d.in_frame & (truth2d.visible > min_visible)].copy()
    t["color"] = [stripe_colors[s][j] for s, j in zip(t.strand, t.stripe)]
    rows = []
    det_groups = dict(tuple(detections.groupby(["camera", "frame", "color"])))
    for key, tg in t.groupby(["camera", "frame", "color"]):
        dg = det_groups.get(key)
        if dg is None:
            continue
        tp, dp = tg[["x", "y"]].to_numpy(), dg[["x", "y"]].to_numpy()
        # sparse cost: pairs within the tolerance only
        pairs = cKDTree(tp).query_ball_point(dp, tolerance)
        cost = np.full((len(dp), len(tp)), 1e6)
        for i, js in enumerate(pairs):
            for j in js:
                cost[i, j] = np.hypot(*(dp[i] - tp[j]))
        r, c = linear_sum_assignment(cost)
        ok = cost[r, c] <= tolerance
        for i, j in zip(r[ok], c[ok]):
            rows.append((key[0], key[1], tg.strand.iat[j], int(tg.stripe.iat[j]), dp[i, 0], dp[i, 1], "tracked", 1.0))
    if not rows:
        return empty(TRACKS2D)
    return conform(pd.DataFrame(rows, columns=list(TRACKS2D)), TRACKS2D)


def compare_detections(detections: pd.DataFrame, truth2d: pd.DataFrame, *, stripe_colors: dict[str, list[str]],
                       tolerance: float = 3.0, min_visible: float = 0.5, false_tolerance: float | None = None) -> dict:
    """How well a detector finds the stripes of a synthetic capture.

    Detections and projected true stripe centres are matched one-to-one per camera,
    frame and dye within `tolerance` pixels (:func:`oracle_tracks`): first the stripes at
    least `min_visible` visible, then the less visible ones to the detections left. A
    detection on a visible stripe is that stripe's, not that of one hidden behind it whose
    centre happens to lie nearer.

    Returns
    -------
    dict
        ``recall``: share of in-frame stripes at least `min_visible` visible that got a
        detection; ``unmatched``: share of detections matched to no stripe (a fragment of a
        mostly hidden stripe counts here: its centroid is far from the stripe's centre);
        ``false``: share of detections with no stripe of their dye at all visible within
        `false_tolerance` px (default 2 x `tolerance`, about a stripe's length at 1920x1080
        with tolerance 10): detections of something that is no stripe;
        ``median_px`` / ``mean_px``: centroid error of the matched, fully visible stripes
        (visible >= 0.99); ``stripes``, ``detections``: the counts.
    """
    from scipy.spatial import cKDTree

    key = ["camera", "frame", "strand", "stripe"]
    where = ["camera", "frame", "x", "y"]
    first = oracle_tracks(detections, truth2d[truth2d.visible >= min_visible], stripe_colors=stripe_colors,
                          tolerance=tolerance)
    left = detections.merge(first[where], on=where, how="left", indicator=True)
    left = left[left["_merge"] == "left_only"].drop(columns="_merge")
    rest = oracle_tracks(left, truth2d[truth2d.visible < min_visible], stripe_colors=stripe_colors,
                         tolerance=tolerance)
    tracks = pd.concat([first, rest], ignore_index=True) if len(rest) else first
    t = truth2d[truth2d.in_frame].merge(tracks[key + ["x", "y"]], on=key, how="left", suffixes=("_t", ""))
    seen = t.visible >= min_visible
    found = t.x.notna()
    full = (t.visible >= 0.99) & found
    err = np.hypot(t.x - t.x_t, t.y - t.y_t)[full]
    reach = 2 * tolerance if false_tolerance is None else false_tolerance
    vis = truth2d[truth2d.in_frame & (truth2d.visible > 0)]
    vis = vis.assign(color=[stripe_colors[a][int(b)] for a, b in zip(vis.strand, vis.stripe)])
    near_any = np.zeros(len(detections), bool)
    det = detections.reset_index(drop=True)
    groups = dict(tuple(vis.groupby(["camera", "frame", "color"])))
    for key, g in det.groupby(["camera", "frame", "color"]):
        tg = groups.get(key)
        if tg is not None:
            d, _ = cKDTree(tg[["x", "y"]].to_numpy()).query(g[["x", "y"]].to_numpy())
            near_any[g.index.to_numpy()] = d <= reach
    return {
        "stripes": int(seen.sum()), "detections": int(len(detections)),
        "recall": float((found & seen).sum() / max(seen.sum(), 1)),
        "unmatched": float(1 - found.sum() / max(len(detections), 1)),
        "false": float(1 - near_any.mean()) if len(det) else 0.0,
        "median_px": float(np.median(err)) if len(err) else float("nan"),
        "mean_px": float(np.mean(err)) if len(err) else float("nan"),
    }
