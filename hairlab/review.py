"""Where to look first: a ranked list of the 2D points most likely wrong.

Every tracked 2D point gets a score from four checks, each scaled so that 1
means "worth a look":

- ``reprojection``: its distance (px) from the reprojection of its 3D point,
  over `reprojection_px`; a wrong identity in one camera shows here, since the
  robust triangulation leaves that view out;
- ``jump``: how far it lands from where its own motion would have taken it
  (``|x_t - 2 x_(t-1) + x_(t-2)|``, px), over `jump_factor` times the median of that
  in its camera (and at least `min_jump_px`);
- ``spacing``: the 3D distance to its neighbours along the strand, off the
  stripe spacing by more than `spacing_tolerance` (a fraction of the spacing);
  a swap between strands breaks the chain;
- ``lost``: a point the tracker lost although a detection of its dye that no
  track took lies within `reprojection_px` of where its 3D point (measured from
  the other cameras) projects: probably visible, and missed (score 1 + how close;
  needs `detections` and `stripe_colors`);
- ``agreement``: a camera-frame where the 3D stripes, reprojected, agree with the detected dye
  regions less than in the camera's other frames (:func:`hairlab.agreement.agreement_problems`,
  ``[agreement]``): one row, at the stripe farthest off its dye, scoring the drop over
  `drop` (needs the ``agreement`` table). It finds a 3D result that is wrong in every camera
  alike, which the reprojection check cannot see.

The list holds one row per camera x frame x strand x stripe whose score is at
least `min_score`, worst first, with the check that scored highest as
``reason``. :func:`review_list` is pure; ``hairlab run`` writes it to
``output/review.csv``.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .camera import CameraGroup
from .config import AgreementConfig, HairConfig, TriangulateConfig
from .tables import REVIEW, conform, empty

__all__ = ["review_list"]


def review_list(tracks2d: pd.DataFrame, points3d: pd.DataFrame, cameras: CameraGroup, *, hair: HairConfig,
                detections: pd.DataFrame | None = None,
                reprojection_px: float = TriangulateConfig.outlier_threshold, jump_factor: float = 4.0,
                min_jump_px: float = 12.0, spacing_tolerance: float = 0.25, min_score: float = 1.0,
                agreement: pd.DataFrame | None = None, options: AgreementConfig | None = None) -> pd.DataFrame:
    """Rank the 2D points most likely wrong: the ``review`` stage.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`.
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D` triangulated from them.
    cameras : CameraGroup
    hair : HairConfig
        ``[hair]``: the stripe spacing (metres) and each stripe's dye (for the ``lost`` check).
    detections : pandas.DataFrame, optional
        :data:`~hairlab.tables.DETECTIONS`, for the ``lost`` check.
    reprojection_px : float
        ``[triangulate] outlier_threshold``: the scale of the reprojection check (pixels).
    jump_factor, min_jump_px, spacing_tolerance : float
        The scale of each other check (see the module docstring).
    min_score : float
        Rows scoring below this are left out.
    agreement : pandas.DataFrame, optional
        :data:`~hairlab.agreement.AGREEMENT` (``output/agreement.csv``), for the ``agreement`` check.
    options : AgreementConfig, optional
        ``[agreement]``: which measure, and how far it drops before a camera-frame is listed.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.REVIEW`, worst first: camera, frame, strand, stripe, x, y,
        score, reason, reprojection_error (px), jump (px), spacing_error (fraction).
    """
    if not len(tracks2d):
        return empty(REVIEW)
    options = options if options is not None else AgreementConfig()
    spacing, stripe_colors = hair.stripe_spacing, hair.stripe_colors
    t = tracks2d[tracks2d.camera.isin(cameras.names)].sort_values(["camera", "strand", "stripe", "frame"])
    t = t.reset_index(drop=True)
    key = ["frame", "strand", "stripe"]
    p = points3d.set_index(key)
    m = t.join(p[["x", "y", "z", "status"]].rename(columns={"x": "X", "y": "Y", "z": "Z", "status": "status3d"}),
               on=key)
    # reprojection of the 3D point into this point's camera
    XYZ = m[["X", "Y", "Z"]].to_numpy(dtype=np.float64)
    xy = m[["x", "y"]].to_numpy(dtype=np.float64)
    proj = np.full((len(m), 2), np.nan)
    for cam in cameras.cameras:
        sel = (m.camera == cam.name).to_numpy()
        if sel.any():
            proj[sel] = cam.project(XYZ[sel])
    reproj = np.linalg.norm(proj - xy, axis=1)
    # frame-to-frame jumps per camera track (rows are sorted by track, then frame)
    same = ((m.camera.to_numpy()[1:] == m.camera.to_numpy()[:-1])
            & (m.strand.to_numpy()[1:] == m.strand.to_numpy()[:-1])
            & (m.stripe.to_numpy()[1:] == m.stripe.to_numpy()[:-1])
            & (m.frame.to_numpy()[1:] == m.frame.to_numpy()[:-1] + 1))
    # the jump: how far the point lands from where its own motion would have taken it
    # (x_t - 2 x_{t-1} + x_{t-2}); fast hair tips move far but smoothly, a swap does not
    vel = np.full((len(m), 2), np.nan)
    vel[1:] = np.where(same[:, None], xy[1:] - xy[:-1], np.nan)
    jump = np.full(len(m), np.nan)
    jump[1:] = np.where(same, np.linalg.norm(vel[1:] - vel[:-1], axis=1), np.nan)
    med = pd.Series(jump).groupby(m.camera.to_numpy()).transform("median").to_numpy()
    jump_scale = np.maximum(jump_factor * np.nan_to_num(med, nan=min_jump_px), min_jump_px)
    # spacing along the chain, in 3D
    pts = points3d.sort_values(["frame", "strand", "stripe"])
    P = pts.set_index(key)[["x", "y", "z"]]
    nxt = P.copy()
    nxt.index = pd.MultiIndex.from_arrays([P.index.get_level_values(0), P.index.get_level_values(1),
                                           P.index.get_level_values(2) - 1])
    d_next = np.linalg.norm(P.to_numpy() - nxt.reindex(P.index).to_numpy(), axis=1)  # to stripe j + 1
    d_next = pd.Series(d_next, index=P.index)
    prev_idx = pd.MultiIndex.from_arrays([P.index.get_level_values(0), P.index.get_level_values(1),
                                          P.index.get_level_values(2) - 1])
    d_prev = pd.Series(d_next.reindex(prev_idx).to_numpy(), index=P.index)  # to stripe j - 1
    dev = np.fmax(np.abs(d_next - spacing), np.abs(d_prev - spacing)) / spacing
    # a point whose both neighbours are off blames itself; a single bad segment blames both ends
    spacing_err = dev.reindex(pd.MultiIndex.from_frame(m[key])).to_numpy()
    lost = _missed(m, proj, tracks2d, detections, stripe_colors, reprojection_px)
    scores = np.stack([
        np.nan_to_num(reproj / reprojection_px),
        np.nan_to_num(jump / jump_scale),
        # a broken chain is seen by every camera of the point: those that disagree with it rank first
        np.nan_to_num(spacing_err / spacing_tolerance)
        * (0.5 + 0.5 * np.clip(np.nan_to_num(reproj) / reprojection_px, 0, 1)),
        lost.astype(np.float64),
    ], axis=1)
    # a lost point has no position to judge, a predicted one only the 3D point's own
    scores[m.status.isin(["lost", "predicted"]).to_numpy(), :3] = 0.0
    reasons = np.array(["reprojection", "jump", "spacing", "lost"])
    best = np.argmax(scores, axis=1)
    out = pd.DataFrame({
        "camera": m.camera, "frame": m.frame, "strand": m.strand, "stripe": m.stripe, "x": m.x, "y": m.y,
        "score": scores[np.arange(len(m)), best], "reason": reasons[best],
        "reprojection_error": reproj, "jump": jump, "spacing_error": spacing_err,
    })
    out = out[out.score >= min_score]
    if agreement is not None and len(agreement):
        out = pd.concat([out, _agreement_rows(agreement, out, m, reproj, jump, spacing_err, options)],
                        ignore_index=True)
        out = out[out.score >= min_score].sort_values("score", ascending=False, kind="stable")
        out = out.drop_duplicates(["camera", "frame", "strand", "stripe"])  # one row per point: its worst
    out = out.sort_values(["score", "camera", "frame"], ascending=[False, True, True])
    return conform(out, REVIEW)


def _agreement_rows(agreement, out, m, reproj, jump, spacing_err, options) -> pd.DataFrame:
    """One review row per camera-frame where the agreement drops, at its stripe farthest off its dye."""
    from .agreement import agreement_problems

    bad = agreement_problems(agreement, column=options.column, drop=options.drop, floor=options.floor)
    bad = bad[bad.stripe >= 0]
    if not len(bad):
        return out.iloc[:0]
    key = ["camera", "frame", "strand", "stripe"]
    point = pd.DataFrame({"camera": m.camera.to_numpy(), "frame": m.frame.to_numpy(), "strand": m.strand.to_numpy(),
                          "stripe": m.stripe.to_numpy(), "tx": m.x.to_numpy(), "ty": m.y.to_numpy(),
                          "reprojection_error": reproj, "jump": jump, "spacing_error": spacing_err})
    rows = bad[key + ["x", "y", "shortfall"]].merge(point, on=key, how="left")
    # the tracked point where there is one (N selects it), else where the 3D stripe projects
    rows["x"] = rows.tx.where(rows.tx.notna(), rows.x)
    rows["y"] = rows.ty.where(rows.ty.notna(), rows.y)
    rows["score"] = np.maximum(rows.shortfall.to_numpy() / max(options.drop, 1e-9), 1.0)
    rows["reason"] = "agreement"
    return rows[list(out.columns)]


def _missed(m, proj, tracks2d, detections, stripe_colors, radius) -> np.ndarray:
    """Score of each lost row whose 3D reprojection lands near an unclaimed detection of its dye."""
    from scipy.spatial import cKDTree

    out = np.zeros(len(m))
    lost = (m.status.isin(["lost", "predicted"]) & (m.status3d == "measured")).to_numpy()
    lost = lost & np.isfinite(proj).all(axis=1)
    if detections is None or stripe_colors is None or not lost.any() or not len(detections):
        return out
    # detections no track took: tracks sit exactly on the centroids they took
    took = tracks2d[tracks2d.x.notna() & (tracks2d.get("status", "") != "predicted")]
    took = took[["camera", "frame", "x", "y"]].assign(taken=True)
    d = detections.merge(took, on=["camera", "frame", "x", "y"], how="left")
    d = d[d.taken.isna()]
    if not len(d):
        return out
    # one tree over every camera x frame x dye: the group is a third coordinate far apart
    keys = pd.MultiIndex.from_frame(d[["camera", "frame", "color"]])
    groups = pd.Index(keys.unique())
    tree = cKDTree(np.c_[d[["x", "y"]].to_numpy(), 1e7 * groups.get_indexer(keys)])
    rows = np.flatnonzero(lost)
    color = [stripe_colors[s][j] for s, j in zip(m.strand.to_numpy()[rows], m.stripe.to_numpy()[rows])]
    g = groups.get_indexer(pd.MultiIndex.from_arrays([m.camera.to_numpy()[rows], m.frame.to_numpy()[rows], color]))
    ok = g >= 0
    dist, _ = tree.query(np.c_[proj[rows[ok]], 1e7 * g[ok]], distance_upper_bound=radius)
    hit = np.isfinite(dist)
    out[rows[ok][hit]] = 1.0 + (1.0 - dist[hit] / radius)
    return out
