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

__all__ = ["review_list", "review_blocks", "jump_medians", "HALO"]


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
        :data:`~hairlab.tables.REVIEW`, worst first (equal scores in camera, frame, strand,
        stripe order): camera, frame, strand, stripe, x, y, score, reason,
        reprojection_error (px), jump (px), spacing_error (fraction).

    :func:`review_blocks` gives the same list reading a long take a block of frames at a time.
    """
    if not len(tracks2d):
        return empty(REVIEW)
    options = options if options is not None else AgreementConfig()
    medians = jump_medians([(None, tracks2d)], cameras)
    bad = _agreement_bad(agreement, options)
    out = _review_rows(tracks2d, points3d, cameras, hair=hair, detections=detections, start=None,
                       reprojection_px=reprojection_px, jump_factor=jump_factor, min_jump_px=min_jump_px,
                       spacing_tolerance=spacing_tolerance, min_score=min_score, bad=bad, medians=medians,
                       drop=options.drop)
    return _ranked([out])


#: frames before a block that its jumps need (``x_t - 2 x_(t-1) + x_(t-2)``)
HALO = 2


def review_blocks(blocks, cameras: CameraGroup, *, hair: HairConfig,
                  reprojection_px: float = TriangulateConfig.outlier_threshold, jump_factor: float = 4.0,
                  min_jump_px: float = 12.0, spacing_tolerance: float = 0.25, min_score: float = 1.0,
                  agreement: pd.DataFrame | None = None, options: AgreementConfig | None = None) -> pd.DataFrame:
    """:func:`review_list` over a take a block of frames at a time (the ``review`` stage of a long take).

    Parameters
    ----------
    blocks : callable
        ``blocks()`` returns an iterator of ``(start, stop, tracks2d, points3d, detections)``:
        the rows of frames ``[start - HALO, stop)`` of each table (:data:`HALO` frames before the
        block, for the jumps), consecutive blocks in frame order; `detections` may be None. It is
        called twice: once for each camera's median jump, once for the rows.
    cameras, hair, reprojection_px, jump_factor, min_jump_px, spacing_tolerance, min_score, agreement, options
        As :func:`review_list`.

    Returns
    -------
    pandas.DataFrame
        The rows :func:`review_list` gives for the whole take (equal to them). Held: one block's
        tables, each camera's jumps (a float per tracked point, for its exact median) and the list.
    """
    options = options if options is not None else AgreementConfig()
    medians = jump_medians(((a, t) for a, _, t, _, _ in blocks()), cameras)
    bad = _agreement_bad(agreement, options)
    parts = [_review_rows(t, p, cameras, hair=hair, detections=d, start=a, reprojection_px=reprojection_px,
                          jump_factor=jump_factor, min_jump_px=min_jump_px, spacing_tolerance=spacing_tolerance,
                          min_score=min_score, bad=bad if bad is None else bad[(bad.frame >= a) & (bad.frame < b)],
                          medians=medians, drop=options.drop)
             for a, b, t, p, d in blocks() if len(t)]
    return _ranked(parts)


def _track_order(tracks2d: pd.DataFrame, cameras: CameraGroup) -> pd.DataFrame:
    t = tracks2d[tracks2d.camera.isin(cameras.names)].sort_values(["camera", "strand", "stripe", "frame"])
    return t.reset_index(drop=True)


def _jumps(t: pd.DataFrame) -> np.ndarray:
    """Per row of `t` (sorted by track, then frame): how far it lands from where its own motion would have
    taken it (``|x_t - 2 x_(t-1) + x_(t-2)|``, px; NaN without two frames before it)."""
    xy = t[["x", "y"]].to_numpy(dtype=np.float64)
    same = ((t.camera.to_numpy()[1:] == t.camera.to_numpy()[:-1])
            & (t.strand.to_numpy()[1:] == t.strand.to_numpy()[:-1])
            & (t.stripe.to_numpy()[1:] == t.stripe.to_numpy()[:-1])
            & (t.frame.to_numpy()[1:] == t.frame.to_numpy()[:-1] + 1))
    # fast hair tips move far but smoothly, a swap does not
    vel = np.full((len(t), 2), np.nan)
    vel[1:] = np.where(same[:, None], xy[1:] - xy[:-1], np.nan)
    jump = np.full(len(t), np.nan)
    jump[1:] = np.where(same, np.linalg.norm(vel[1:] - vel[:-1], axis=1), np.nan)
    return jump


def jump_medians(tracks, cameras: CameraGroup) -> dict:
    """Each camera's median jump (:func:`_jumps`, px) over a take; NaN for a camera without one.

    `tracks` gives ``(start, tracks2d)`` pairs: the take whole (start None), or in blocks, each
    table holding :data:`HALO` frames before its `start` (its jumps are counted from `start` on).
    """
    vals: dict[str, list] = {}
    for start, wide in tracks:
        if not len(wide):
            continue
        t = _track_order(wide, cameras)
        jump = _jumps(t)
        keep = np.ones(len(t), bool) if start is None else t.frame.to_numpy() >= start
        for cam, j in pd.Series(jump[keep]).groupby(t.camera.to_numpy()[keep]):
            j = j.to_numpy()
            vals.setdefault(cam, []).append(j[np.isfinite(j)])
    return {c: float(np.median(np.concatenate(v))) if sum(map(len, v)) else np.nan for c, v in vals.items()}


def _agreement_bad(agreement, options):
    if agreement is None or not len(agreement):
        return None
    from .agreement import agreement_problems

    bad = agreement_problems(agreement, column=options.column, drop=options.drop, floor=options.floor)
    return bad[bad.stripe >= 0]


def _ranked(parts) -> pd.DataFrame:
    """The review rows of every block, worst first (ties in camera, frame, strand, stripe order)."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return empty(REVIEW)
    out = pd.concat(parts, ignore_index=True) if len(parts) > 1 else parts[0]
    out = out.sort_values(["score", "camera", "frame", "strand", "stripe"],
                          ascending=[False, True, True, True, True], kind="stable")
    return conform(out, REVIEW)


def _review_rows(tracks2d, points3d, cameras, *, hair, detections, start, reprojection_px, jump_factor,
                 min_jump_px, spacing_tolerance, min_score, bad, medians, drop) -> pd.DataFrame:
    """The review rows of the tracked points of frames >= `start` (None: all) of the tables given."""
    spacing, stripe_colors = hair.stripe_spacing, hair.stripe_colors
    t = _track_order(tracks2d, cameras)
    jump = _jumps(t)
    if start is not None:
        keep = (t.frame >= start).to_numpy()
        t, jump = t[keep].reset_index(drop=True), jump[keep]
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
    med = np.array([medians.get(c, np.nan) for c in m.camera.to_numpy()], dtype=np.float64)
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
    if bad is not None and len(bad):
        out = pd.concat([out, _agreement_rows(bad, out, m, reproj, jump, spacing_err, drop)],
                        ignore_index=True)
        out = out[out.score >= min_score].sort_values("score", ascending=False, kind="stable")
        out = out.drop_duplicates(["camera", "frame", "strand", "stripe"])  # one row per point: its worst
    return out


def _agreement_rows(bad, out, m, reproj, jump, spacing_err, drop) -> pd.DataFrame:
    """One review row per camera-frame where the agreement drops (`bad`, :func:`_agreement_bad`), at its
    stripe farthest off its dye."""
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
    rows["score"] = np.maximum(rows.shortfall.to_numpy() / max(drop, 1e-9), 1.0)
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
