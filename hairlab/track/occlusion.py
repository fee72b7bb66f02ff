"""Which part of each stripe every camera sees, from the reconstructed strands: observations
corrected, down-weighted or dropped where other strands hide part of a band (:func:`observation_quality`).

A detection is the centroid of what a camera sees of a dyed band. Where another strand
passes in front of part of the band, or the band leaves the frame, that centroid is not
the band's centre: one in five tracked points at 1920x1080 lies more than 3 px from
it. With every strand reconstructed, each camera's view can be predicted: each strand
becomes a ribbon of the band's width through its stripe centres (a Catmull-Rom curve,
half a spacing beyond the first and the last stripe), each band a
rectangle sampled on a grid, and a sample is hidden when a nearer piece of another
strand's ribbon covers it or it falls outside the image. The predicted centroid of
the visible samples minus that of all of them is the shift the occlusion causes; the
observation is moved back by it (``dx``, ``dy``), weighted by what is left of the band,
or dropped when too little is seen or what is seen cannot be one centroid
(``flag``, :data:`hairlab.tables.OBSERVATION_FLAGS`). The 3D points are then triangulated
again from the fixed observations and the prediction repeated.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..config import AgreementConfig, HairConfig, TrackConfig, TriangulateConfig
from ..tables import TRACKS2D, TRACKS2D_QUALITY, conform

__all__ = ["observation_quality", "observation_quality_blocks", "band_visibility", "strand_ribbons"]

_NU, _NV = 12, 6        # band samples along the strand and across it
_SUB = 4                # ribbon pieces per stripe spacing
_USER = ("labelled", "corrected")
# weights of what cannot be put right: a region merged with another strand's band of the dye (times the
# partial weight), a band seen in pieces (the detector may keep one), too little seen. Small rather than 0,
# so that such views still make a point where nothing better sees it, when they agree (see
# ``[triangulate] min_weight``)
_W = {"merged": 0.25, "split": 0.05, "hidden": 0.02}


def strand_ribbons(X: np.ndarray, *, n_strands: int, spacing: float, sub: int = _SUB):
    """Ribbon centre lines through the stripe centres of each strand.

    Parameters
    ----------
    X : (F, S * J, 3) array
        Stripe centres, strand-major (``hair.points`` order); NaN where unknown.
    n_strands : int
    spacing : float
        Stripe spacing (metres).
    sub : int
        Curve points per stripe interval.

    Returns
    -------
    curve : (F, S, P, 3) array
        Points along each strand, P = (J + 1) * sub + 1; stripe j is at ``(j + 1) * sub``.
    """
    F = X.shape[0]
    S = n_strands
    J = X.shape[1] // S
    P = X.reshape(F, S, J, 3)
    if J >= 2:
        d0, d1 = P[:, :, 0] - P[:, :, 1], P[:, :, -1] - P[:, :, -2]
    else:
        d0 = d1 = np.broadcast_to([0.0, 0.0, spacing], P[:, :, 0].shape)
    root = P[:, :, 0] + 0.5 * d0
    tip = P[:, :, -1] + 0.5 * d1
    knots = np.concatenate([root[:, :, None], P, tip[:, :, None]], axis=2)  # (F, S, J + 2, 3)
    n = knots.shape[2]
    pad = np.concatenate([2 * knots[:, :, :1] - knots[:, :, 1:2], knots, 2 * knots[:, :, -1:] - knots[:, :, -2:-1]],
                         axis=2)
    u = np.arange(sub) / sub
    u2, u3 = u * u, u * u * u
    w = np.stack([-u3 + 2 * u2 - u, 3 * u3 - 5 * u2 + 2, -3 * u3 + 4 * u2 + u, u3 - u2], axis=0) * 0.5  # (4, sub)
    segs = []
    for i in range(n - 1):
        p = pad[:, :, i:i + 4]  # (F, S, 4, 3)
        segs.append(np.einsum("kq,fskd->fsqd", w, p))
    curve = np.concatenate(segs + [knots[:, :, -1:]], axis=2)
    return curve


def _side(tangent, points, center):
    side = np.cross(tangent, points - center)
    return side / np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-12)


def band_visibility(X: np.ndarray, cam, *, n_strands: int, spacing: float, band_width: float, band_length: float,
                    dyes: np.ndarray, merge_px: float = 1.5, depth_margin: float = 0.004):
    """What camera `cam` sees of each stripe's band, predicted from the stripe centres `X`.

    Parameters
    ----------
    X : (F, M, 3) array
        Stripe centres of every point (``hair.points`` order), NaN where unknown.
    cam : Camera
    n_strands : int
    spacing, band_width, band_length : float
        Metres.
    dyes : (M,) array
        Dye of each point (same-dye bands touching in the image are one region to a detector).
    merge_px : float
        Bands of one dye closer than this (pixels) touch.
    depth_margin : float
        Metres: a piece less than this nearer than the band may as well be behind it.

    Returns
    -------
    visible : (F, M) array
        Seen share of each band (0..1; NaN where X is unknown).
    shift : (F, M, 2) array
        Predicted centroid of the seen part minus that of the whole band (pixels).
    split : (F, M) bool
        The seen part is in pieces along the band (a strand crosses its middle).
    touching : (F, M) bool
        The seen part touches a seen part of another strand's band of the same dye.
    ambiguous : (F, M) bool
        More than a tenth of the band is hidden by pieces less than `depth_margin` nearer (which is
        in front is uncertain).
    """
    from ._occlusion_engine import touching_same_dye, visible_samples

    F, M, _ = X.shape
    S = n_strands
    J = M // S
    curve = strand_ribbons(X, n_strands=S, spacing=spacing)  # (F, S, P, 3)
    Pn = curve.shape[2]
    c = cam.center
    tangent = np.gradient(curve, axis=2)
    side = _side(tangent, curve, c)
    W, H = cam.size
    left = cam.project((curve + 0.5 * band_width * side).reshape(-1, 3)).reshape(F, S, Pn, 2)
    right = cam.project((curve - 0.5 * band_width * side).reshape(-1, 3)).reshape(F, S, Pn, 2)
    quads = np.stack([left[:, :, :-1], left[:, :, 1:], right[:, :, 1:], right[:, :, :-1]], axis=3)  # F,S,P-1,4,2
    mid = 0.5 * (curve[:, :, :-1] + curve[:, :, 1:])
    qdepth = np.linalg.norm(mid - c, axis=-1)
    bad = ~np.isfinite(quads).all(axis=(3, 4)) | ~np.isfinite(qdepth)
    qdepth = np.where(bad, np.inf, qdepth)  # an unknown piece hides nothing
    quads = np.where(bad[..., None, None], 0.0, quads)
    Q = S * (Pn - 1)
    qpx = np.ascontiguousarray(quads.reshape(F, Q, 4, 2))
    qlo, qhi = qpx.min(axis=2), qpx.max(axis=2)
    qstrand = np.repeat(np.arange(S), Pn - 1)
    pstrand = np.repeat(np.arange(S), J)

    # the bands: straight rectangles along the curve's tangent at the stripe, facing the camera
    at = (np.arange(J) + 1) * _SUB
    ax = tangent[:, :, at].reshape(F, M, 3)
    ax = ax / np.maximum(np.linalg.norm(ax, axis=-1, keepdims=True), 1e-12)
    sd = _side(ax, X, c)
    u = np.linspace(-0.5, 0.5, _NU)
    v = np.linspace(-0.5, 0.5, _NV)
    uu, vv = (a.ravel() for a in np.meshgrid(u, v, indexing="ij"))
    samples = (X[:, :, None] + band_length * uu[None, None, :, None] * ax[:, :, None]
               + band_width * vv[None, None, :, None] * sd[:, :, None])  # (F, M, K, 3)
    K = len(uu)
    spx = cam.project(samples.reshape(-1, 3)).reshape(F, M, K, 2)
    known = np.isfinite(spx).all(axis=(2, 3)) & (cam.world_to_camera(np.nan_to_num(X.reshape(-1, 3)))[:, 2]
                                                  .reshape(F, M) > 0) & np.isfinite(X).all(axis=-1)
    sdepth = np.where(known, np.linalg.norm(X - c, axis=-1), 0.0)
    spx = np.ascontiguousarray(np.where(known[..., None, None], spx, 0.0))
    vis = np.zeros((F, M, K), bool)
    args = (np.ascontiguousarray(qlo), np.ascontiguousarray(qhi))
    visible_samples(spx, sdepth, known, qpx, *args, np.ascontiguousarray(qdepth.reshape(F, Q)), qstrand, pstrand,
                    float(W), float(H), vis)
    # the same with only what is clearly nearer (by `depth_margin`): where the two differ, which strand
    # is in front is not known well enough to predict a shift
    clear = np.zeros((F, M, K), bool)
    visible_samples(spx, sdepth, known, qpx, *args, np.ascontiguousarray(qdepth.reshape(F, Q) + depth_margin),
                    qstrand, pstrand, float(W), float(H), clear)
    n = vis.sum(axis=-1)
    visible = np.where(known, n / K, np.nan)
    ambiguous = known & (np.abs(clear.sum(axis=-1) - n) > 0.1 * K)
    with np.errstate(invalid="ignore", divide="ignore"):
        seen_c = (spx * vis[..., None]).sum(axis=2) / n[..., None]
    shift = np.where((n > 0)[..., None], seen_c - spx.mean(axis=2), 0.0)
    # pieces along the band: a hidden run of columns between seen ones
    cols = vis.reshape(F, M, _NU, _NV).any(axis=-1)
    first = np.argmax(cols, axis=-1)
    last = _NU - 1 - np.argmax(cols[..., ::-1], axis=-1)
    span = last - first + 1
    split = known & (n > 0) & (cols.sum(axis=-1) < span)
    lo = np.where(vis[..., None], spx, np.inf).min(axis=2)
    hi = np.where(vis[..., None], spx, -np.inf).max(axis=2)
    lo = np.where((n > 0)[..., None], lo, np.nan)
    hi = np.where((n > 0)[..., None], hi, np.nan)
    codes = pd.factorize(np.asarray(dyes))[0]
    touching = np.zeros((F, M), bool)
    touching_same_dye(spx, vis, np.ascontiguousarray(lo), np.ascontiguousarray(hi), known & (n > 0), codes, pstrand,
                      float(merge_px), touching)
    return visible, shift, split, touching, ambiguous


def observation_quality(tracks2d: pd.DataFrame, cameras, *, hair: HairConfig, n_frames: int,
                        options: TrackConfig = TrackConfig(), band_width: float = AgreementConfig.width,
                        band_length: float = AgreementConfig.band_length,
                        outlier_threshold: float = TriangulateConfig.outlier_threshold,
                        offsets: dict[str, float] | None = None) -> pd.DataFrame:
    """Correct, down-weight or drop the tracked points that other strands partly hide.

    Triangulates `tracks2d`, predicts in every camera which part of each band the
    reconstructed strands hide (:func:`band_visibility`), fixes the observations, and
    repeats ``options.occlusion_passes`` times. The user's points (``labelled``,
    ``corrected``) are left as they are.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`.
    cameras : CameraGroup or None
        None: nothing is predicted (every measurement ``clean``, weight 1).
    hair : HairConfig
    n_frames : int
    options : TrackConfig
        ``[track]``: ``occlusion_passes``, ``min_visible`` (a band seen less than this is
        dropped) and ``partial_visible`` (a band seen less than this is partial).
    band_width, band_length : float
        The dyed band's width and length (metres; length 0 = half the stripe spacing).
    outlier_threshold : float
        ``[triangulate] outlier_threshold`` (pixels), for the triangulations in between.
    offsets : dict, optional
        Cameras not in sync (:mod:`hairlab.timeline`): camera -> frames by which its frame ``f`` shows
        the instant ``f + offset`` of the others. Its tracks are interpolated in time before each
        triangulation, and what hides what in its view is predicted from the 3D points at its own
        instants (interpolated in time), not at the frame's.

    Returns
    -------
    pandas.DataFrame
        `tracks2d` with the columns of :data:`~hairlab.tables.TRACKS2D_QUALITY`: ``dx``, ``dy``
        (pixels to add to x, y for the stripe's centre), ``weight`` (0 = not to be triangulated)
        and ``flag`` (why).
    """
    from ..triangulate import fill_gaps, triangulate_tracks

    t = with_quality(tracks2d).reset_index(drop=True)
    if not len(t):
        return conform(t, {**TRACKS2D, **TRACKS2D_QUALITY})
    rows = _Rows(t, cameras, hair, n_frames)
    # the tracker's own 3D prediction, as it was tuned: every view at its track weight (view_scale is the
    # triangulate stage's)
    tri = TriangulateConfig(outlier_threshold=outlier_threshold, view_scale=0.0)
    off = {c: float((offsets or {}).get(c, 0.0)) for c in (cameras.names if cameras is not None else [])}
    for _ in range(options.occlusion_passes if cameras is not None else 0):
        cur = t.assign(dx=rows.dx, dy=rows.dy, weight=rows.weight)
        if any(off.values()):
            from ..timeline import align_tracks

            cur = align_tracks(cur, off, n_frames)
        pts = fill_gaps(triangulate_tracks(cur, cameras, hair=hair, n_frames=n_frames, options=tri), hair=hair,
                        options=tri)
        X = _points_array(pts, hair.points, n_frames)
        rows.judge(X, 0, cameras, hair=hair, options=options, band_width=band_width, band_length=band_length,
                   offsets=off)
    return rows.finish(t)


def observation_quality_blocks(blocks, cameras, *, hair: HairConfig, n_frames: int,
                               options: TrackConfig = TrackConfig(), band_width: float = AgreementConfig.width,
                               band_length: float = AgreementConfig.band_length,
                               outlier_threshold: float = TriangulateConfig.outlier_threshold):
    """:func:`observation_quality` of a take given in blocks of frames, one block's tracks held at a time.

    Each pass triangulates the take block by block, fills its gaps over the whole take (the
    3D points are small: one row per frame and point) and keeps the (F, M, 3) stripe centres;
    what a camera sees of each band in a frame depends only on that frame's centres, so the
    next pass (and the result) judges each block from them alone. The blocks' rows equal
    those of :func:`observation_quality` of the whole take (cameras in sync only: the
    ``offsets`` of :mod:`hairlab.timeline` interpolate in time across blocks).

    Parameters
    ----------
    blocks : callable
        ``blocks()`` yields ``(a, b, tracks2d)``: the take's :data:`~hairlab.tables.TRACKS2D` rows of
        the frames [a, b), consecutive blocks in frame order; it is called once per pass and once more.
    cameras, hair, n_frames, options, band_width, band_length, outlier_threshold
        As :func:`observation_quality`.

    Yields
    ------
    pandas.DataFrame
        Each block's rows with the :data:`~hairlab.tables.TRACKS2D_QUALITY` columns.
    """
    from ..triangulate import fill_gaps, triangulate_tracks

    # the tracker's own 3D prediction, as it was tuned: every view at its track weight (view_scale is the
    # triangulate stage's)
    tri = TriangulateConfig(outlier_threshold=outlier_threshold, view_scale=0.0)
    judge = dict(hair=hair, options=options, band_width=band_width, band_length=band_length)
    X = None
    for _ in range(options.occlusion_passes if cameras is not None else 0):
        parts = []
        for a, b, block in blocks():
            t = with_quality(block).reset_index(drop=True)
            rows = _Rows(t, cameras, hair, n_frames)
            if X is not None:
                rows.judge(X[a:b], a, cameras, **judge)
            cur = t.assign(dx=rows.dx, dy=rows.dy, weight=rows.weight, frame=t.frame - a)
            pts = triangulate_tracks(cur, cameras, hair=hair, n_frames=b - a, options=tri)
            parts.append(pts.assign(frame=pts.frame + a))
            del t, rows, cur
        pts = pd.concat(parts, ignore_index=True) if parts else None
        del parts
        if pts is None or not len(pts):
            break
        X = _points_array(fill_gaps(pts, hair=hair, options=tri), hair.points, n_frames)
        del pts
    for a, b, block in blocks():
        t = with_quality(block).reset_index(drop=True)
        if not len(t):
            yield conform(t, {**TRACKS2D, **TRACKS2D_QUALITY})
            continue
        rows = _Rows(t, cameras, hair, n_frames)
        if X is not None:
            rows.judge(X[a:b], a, cameras, **judge)
        yield rows.finish(t)


class _Rows:
    """Each row's camera, point and frame, whether it is a measurement, and its quality so far."""

    def __init__(self, t: pd.DataFrame, cameras, hair: HairConfig, n_frames: int):
        self.cam_idx = pd.Index(cameras.names if cameras is not None else []).get_indexer(t.camera)
        self.pt_idx = hair.points.get_indexer(pd.MultiIndex.from_arrays([t.strand, t.stripe]))
        f = self.f = t.frame.to_numpy()
        # a measurement: a detection or the user's point (a predicted point is a reprojection)
        self.ok = (((self.cam_idx >= 0) | (cameras is None)) & (self.pt_idx >= 0) & (f >= 0) & (f < n_frames)
                   & np.isfinite(t[["x", "y"]]).all(axis=1).to_numpy() & (t.status != "predicted").to_numpy())
        self.judged = self.ok & ~t.status.isin(_USER).to_numpy()
        self.n_frames = n_frames
        self.dx = np.zeros(len(t))
        self.dy = np.zeros(len(t))
        self.weight = np.ones(len(t))
        self.flag = np.full(len(t), "clean", dtype=object)

    def judge(self, X: np.ndarray, first: int, cameras, *, hair: HairConfig, options: TrackConfig,
              band_width: float, band_length: float, offsets: dict[str, float] | None = None) -> None:
        """The judged rows' shift, weight and flag from the stripe centres `X` of frames first, first + 1, ..."""
        length = band_length if band_length > 0 else 0.5 * hair.stripe_spacing
        S = len(hair.strands)
        dyes = np.array([hair.stripe_colors[s][j] for s, j in hair.points])
        f, pt_idx, cam_idx, judged = self.f, self.pt_idx, self.cam_idx, self.judged
        dx, dy, weight, flag = self.dx, self.dy, self.weight, self.flag
        off = offsets or {}
        n_frames = self.n_frames
        for ci, cam in enumerate(cameras.cameras):
            rows = np.flatnonzero(judged & (cam_idx == ci))
            if not len(rows):
                continue
            Xc = X
            if off.get(cameras.names[ci]):
                from ..timeline import sample_in_time

                # the strands where this camera saw them (at the ends, the nearest instant the others saw)
                Xc = sample_in_time(X, np.clip(np.arange(n_frames) + off[cameras.names[ci]], 0, n_frames - 1))
            fr, m = f[rows] - first, pt_idx[rows]
            v, sh, split, touching, ambiguous = _band_rows(Xc, fr, m, cam, n_strands=S, spacing=hair.stripe_spacing,
                                                          band_width=band_width, band_length=length, dyes=dyes)
            sh = np.nan_to_num(sh)  # a point never reconstructed: nothing to predict
            dx[rows], dy[rows] = -sh[:, 0], -sh[:, 1]
            w = np.ones(len(rows))
            fl = np.full(len(rows), "clean", dtype=object)
            part = v < options.partial_visible  # NaN (unknown): stays clean
            fl[part] = "partial"
            w[part] = np.clip(v[part], 0, 1) ** 2
            fl[touching] = "merged"
            w[touching] *= _W["merged"]
            fl[split] = "split"
            w[split] = _W["split"]
            hid = v < options.min_visible
            fl[hid] = "hidden"
            w[hid] = _W["hidden"]
            # only a partial view is shifted: what a detector makes of a merged or split region is not the
            # visible part's centroid
            amb = part & ambiguous
            w[amb] *= 0.5
            keep = (fl != "partial") | amb
            dx[rows[keep]] = 0.0
            dy[rows[keep]] = 0.0
            weight[rows], flag[rows] = w, fl

    def finish(self, t: pd.DataFrame) -> pd.DataFrame:
        """`t` with the quality columns; the user's points flagged ``user``, what is no measurement weight 0."""
        ok = self.ok
        t["dx"], t["dy"], t["weight"], t["flag"] = self.dx, self.dy, self.weight, self.flag
        t.loc[ok & t.status.isin(_USER).to_numpy(), "flag"] = "user"
        t.loc[~ok, "weight"] = 0.0
        t.loc[~ok, "flag"] = np.where(t.status[~ok] == "predicted", "predicted", "lost")
        return conform(t, {**TRACKS2D, **TRACKS2D_QUALITY})


#: frames whose bands :func:`band_visibility` predicts at a time (about 1 MB a frame at 8 cameras x 78 stripes)
_CHUNK = 32


def _band_rows(X, fr, m, cam, **kw):
    """:func:`band_visibility` of frames `fr` (indices into `X`) and points `m`: seen share, shift (K, 2),
    split, touching, ambiguous, :data:`_CHUNK` frames at a time (each frame's prediction is its own)."""
    v, sh = np.full(len(fr), np.nan), np.zeros((len(fr), 2))
    split, touching, ambiguous = (np.zeros(len(fr), bool) for _ in range(3))
    for c0 in range(0, len(X), _CHUNK):
        sel = np.flatnonzero((fr >= c0) & (fr < c0 + _CHUNK))
        if not len(sel):
            continue
        vis, shift, sp, to, am = band_visibility(X[c0:c0 + _CHUNK], cam, **kw)
        at = (fr[sel] - c0, m[sel])
        v[sel], sh[sel], split[sel], touching[sel], ambiguous[sel] = vis[at], shift[at], sp[at], to[at], am[at]
    return v, sh, split, touching, ambiguous


def _points_array(pts: pd.DataFrame, points: pd.MultiIndex, n_frames: int) -> np.ndarray:
    """POINTS3D -> (F, M, 3) in ``points`` order."""
    out = np.full((n_frames, len(points), 3), np.nan)
    idx = points.get_indexer(pd.MultiIndex.from_arrays([pts.strand, pts.stripe]))
    fr = pts.frame.to_numpy()
    ok = (idx >= 0) & (fr >= 0) & (fr < n_frames)
    out[fr[ok], idx[ok]] = pts[["x", "y", "z"]].to_numpy(dtype=np.float64)[ok]
    return out


def with_quality(tracks2d: pd.DataFrame) -> pd.DataFrame:
    """`tracks2d` with the :data:`~hairlab.tables.TRACKS2D_QUALITY` columns (kept if present; else no
    shift, weight 1, flag ``clean``; ``lost``/``predicted`` rows weight 0)."""
    t = tracks2d.copy()
    if "dx" not in t:
        t["dx"] = 0.0
    if "dy" not in t:
        t["dy"] = 0.0
    if "weight" not in t:
        t["weight"] = 1.0
    if "flag" not in t:
        t["flag"] = "clean"
    return t
