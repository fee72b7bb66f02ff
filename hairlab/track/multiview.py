"""The multi-view tracker: every point tracked in 3D and named in every camera (:class:`MultiviewTracker`)."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from ..config import HairConfig, LabelsConfig, TrackConfig, TriangulateConfig
from ..tables import TRACKS2D, conform, empty
from .chains import _broken_chain, _chain_guess, _chain_motion, _chain_swaps, _onto_label_rays
from .first_frame import SUPPORT_PX, discover_strands, min_distance, place_single_labels
from .seeds import seeds_from_labels


def _assign(pred: np.ndarray, scale: np.ndarray, dets: np.ndarray, gate, *, with_confidence: bool = False):
    """One-to-one matching of predicted pixels to detections, cost in metres (px / (f / depth)).

    `gate` is a number or one per prediction. Returns (point index, detection index)
    pairs within it, and with `with_confidence` a confidence per pair: ``(1 - d1 / g) *
    min(1, (d2 - d1) / g)`` with d1 the match's cost and d2 the next detection's.
    """
    if not len(pred) or not len(dets):
        return (np.empty(0, int), np.empty(0, int)) + ((np.empty(0),) if with_confidence else ())
    cost = np.hypot(pred[:, None, 0] - dets[None, :, 0], pred[:, None, 1] - dets[None, :, 1]) / scale[:, None]
    cost = np.where(np.isfinite(cost), cost, np.inf)
    g = np.broadcast_to(np.asarray(gate, dtype=np.float64), (len(pred),))[:, None]
    big = 1e6
    r, c = linear_sum_assignment(np.where(cost <= g, cost, big))
    ok = cost[r, c] <= g[r, 0]
    r, c = r[ok], c[ok]
    if not with_confidence:
        return r, c
    d1 = cost[r, c]
    rest = cost[r].copy()
    rest[np.arange(len(r)), c] = np.inf
    d2 = rest.min(axis=1) if rest.shape[1] > 1 else np.full(len(r), np.inf)
    gr = g[r, 0]
    conf = np.clip(1 - d1 / gr, 0, 1) * np.clip((d2 - d1) / gr, 0, 1)
    return r, c, conf


def track_multiview(detections: pd.DataFrame, seeds: pd.DataFrame, cameras, *, points: pd.MultiIndex,
                    stripe_colors: dict[str, list[str]], n_frames: int, gate: float = TrackConfig.gate,
                    refine_gate: float = TrackConfig.refine_gate,
                    threshold: float = TriangulateConfig.outlier_threshold, spacing: float | None = None,
                    corrections: pd.DataFrame | None = None, progress: bool = False) -> pd.DataFrame:
    """Track every point in 3D and name it in every camera (:class:`MultiviewTracker`).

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
        Strand -> dye per stripe, strands in their order round the head (``hair.strands``).
    n_frames : int
    gate, refine_gate : float
        Matching gates in metres.
    threshold : float
        Outlier-view threshold of the triangulation (pixels).
    spacing : float, optional
        Stripe spacing (metres), for the chain checks.
    corrections : pandas.DataFrame, optional
        :data:`~hairlab.tables.CORRECTIONS`: the user's fixes, held at their frames.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D` for every camera, frame and point.
    """
    trk = MultiviewTracker(detections, seeds, cameras, points=points, stripe_colors=stripe_colors, n_frames=n_frames,
                           gate=gate, refine_gate=refine_gate, threshold=threshold, spacing=spacing,
                           corrections=corrections)
    trk.run(progress=progress)
    return trk.tracks()


class MultiviewTracker:
    """Track every point in 3D and name it in every camera; corrections rerun only what they change.

    The labelled points are triangulated in their first frame; each later frame
    predicts every point with constant velocity, projects the prediction into
    every camera, matches detections of the stripe's dye one-to-one
    (``linear_sum_assignment``) within `gate` metres at the point's depth,
    triangulates robustly (wrong views rejected), and matches again around the
    reprojection of the result within `refine_gate`. Cameras without labels are
    named by that reprojection, so labels in two cameras suffice.

    The chain structure of a strand runs through it (with `spacing`): a lost point
    moves like its chain neighbours (:func:`_chain_motion`), or sits where they put it
    once it has been lost for `stale_after` frames; a point whose segments to both
    neighbours are off the spacing and which strays from where its neighbours' motion
    puts it is searched for again there, with the wide gate; runs of same-dye stripes
    of two strands lying against each other are swapped back when the swap straightens
    both chains (:func:`_chain_swaps`).

    Each stripe has a motion model in 3D: after the matching, a point farther from both its
    own constant-velocity prediction and where its neighbours' motion puts it than the frame's
    gate (:func:`_leap_gates`: a multiple of the frame's typical distance, wider for points seen
    by four cameras or more and for points lost the frame before) may have taken wrong
    detections. It is looked for again where its motion puts it, with the narrow gate, and is
    kept there if found by as many cameras. Else the measurement is refused (the point is lost
    this frame rather than carrying a wrong association into the next) only when it is weak:
    measured by `refuse_views` cameras or fewer, or with a firm prediction (the point's last two
    positions measured by `firm_views` cameras or more) and segments to this frame's measured
    strand neighbours off their measured lengths (:attr:`seg_len`, a running mean over the frames
    both ends were measured by `firm_views` cameras) by more than `seg_tolerance` spacings; a
    point measured by `trust_views` cameras or more always stands. Predictions err too (a gust,
    a velocity from two-view points, a wrong start), and throwing a good measurement away lets
    the point drift onto wrong detections later. A point seen by three cameras or fewer and
    more than `doubt_factor` spacings from its prediction is looked for there too, and moves
    there if more cameras see it there. `leap` holds :func:`_leap_gates`' options;
    :attr:`n_used` (frames x points) the cameras that measured each point.

    In the first frame, a point labelled in one camera is found on its label's ray by
    the other cameras' detections of its dye, chosen along its strand
    (:func:`hairlab.track.first_frame.place_single_labels`); a point labelled nowhere on a
    labelled strand is placed by the chain and searched for; and a strand labelled
    nowhere is found among the detections nothing else explains, by its dye sequence and
    its place between its neighbours in ``hair.strands``
    (:func:`hairlab.track.first_frame.discover_strands`); then the frame is tracked again.

    Status of a 2D point: ``labelled`` (the user's first-frame click), ``corrected``
    (the user's correction; x, y NaN if they marked it lost), ``tracked`` (a matched
    detection), ``predicted`` (no detection, but the point is measured from other
    cameras: x, y is its reprojection, not used for triangulation) or ``lost``.
    ``confidence`` is 1 for the user's points; for a tracked one it falls with the
    match distance and with how close the next detection of its dye is; 0 otherwise.

    Examples
    --------
    Run once, then correct one point; only the frames the correction changes are
    redone (until the 3D state is the same as before)::

        trk = MultiviewTracker(det, seeds, cameras, points=points, stripe_colors=colors, n_frames=60,
                               spacing=0.04)
        trk.run()
        changed = trk.correct(pd.DataFrame([{"camera": "cam3", "frame": 20, "strand": "s04",
                                             "stripe": 2, "x": 512.0, "y": 300.5, "lost": False}]))
    """

    def __init__(self, detections, seeds, cameras, *, points: pd.MultiIndex, stripe_colors, n_frames: int,
                 gate: float = TrackConfig.gate, refine_gate: float = TrackConfig.refine_gate,
                 threshold: float = TriangulateConfig.outlier_threshold,
                 spacing: float | None = None, corrections: pd.DataFrame | None = None,
                 chain_tolerance: float = 0.25, search_factor: float = 0.6, stale_after: int = 1,
                 leap: dict | None = None, doubt_factor: float = 0.1, refuse_views: int = 2,
                 firm_views: int = 3, trust_views: int = 4,
                 seg_tolerance: float = 0.075, few_cameras: int = 4):
        from ..triangulate import tracks_to_array, triangulate_points

        self._triangulate = triangulate_points
        self.cameras, self.points, self.n_frames = cameras, points, n_frames
        self.gate, self.refine_gate, self.threshold, self.spacing = gate, refine_gate, threshold, spacing
        self.chain_tolerance, self.search_factor, self.stale_after = chain_tolerance, search_factor, stale_after
        self.leap_options, self.doubt_factor, self.refuse_views = dict(leap or {}), doubt_factor, refuse_views
        self.firm_views, self.trust_views, self.seg_tolerance = firm_views, trust_views, seg_tolerance
        self.few_cameras = few_cameras
        C, M = len(cameras), len(points)
        self.C, self.M = C, M
        self.names = cameras.names
        self.dye = np.array([stripe_colors[s][j] for s, j in points])
        self.f_px = np.array([c.matrix[0, 0] for c in cameras.cameras])
        self.by_key = _group_detections(detections[detections.camera.isin(self.names)])
        self.start = int(seeds.frame.min()) if len(seeds) else n_frames
        self.seed_obs = tracks_to_array(seeds[seeds.frame == self.start], self.names, points, 1)[:, :M]
        pos = {p: i for i, p in enumerate(points)}
        self._pos = pos
        self.chain_prev = np.array([pos.get((s, j - 1), -1) for s, j in points])
        self.chain_next = np.array([pos.get((s, j + 1), -1) for s, j in points])
        strand_of = points.get_level_values(0).to_numpy()
        self.chains = [np.flatnonzero(strand_of == s) for s in pd.unique(strand_of)]
        F = n_frames
        self.xs = np.full((F, C, M, 2), np.nan)
        self.status = np.full((F, C, M), "lost", dtype=object)
        self.conf = np.zeros((F, C, M))
        self.X = np.full((F, M, 3), np.nan)        # 3D state after each frame
        self.P2 = np.full((F, M, 3), np.nan)       # the "previous" position carried into the next frame
        self.lost_for = np.zeros((F, M), int)
        self.n_used = np.zeros((F, M), int)         # cameras that measured each point (0: not measured)
        # each point's segment lengths to its root- and tip-side neighbours as measured (by `firm_views` cameras
        # or more at both ends) up to each frame: hand-dyed bands are not exactly `spacing` apart
        self.seg_len = np.full((F, M, 2), np.nan)
        self.corr: dict[int, list[tuple[int, int, np.ndarray]]] = {}
        self._start_X: np.ndarray | None = None   # where tracking starts (:meth:`_start_positions`)
        self._found: dict | None = None           # strands found unlabelled in the first frame
        if corrections is not None and len(corrections):
            self._add_corrections(corrections)

    # -- corrections ------------------------------------------------------------------------
    def _add_corrections(self, corrections: pd.DataFrame) -> list[int]:
        frames = []
        cam_idx = {n: i for i, n in enumerate(self.names)}
        for r in corrections.itertuples(index=False):
            ci, m = cam_idx.get(r.camera), self._pos.get((r.strand, int(r.stripe)))
            if ci is None or m is None or not 0 <= int(r.frame) < self.n_frames:
                continue  # validated upstream (Session.corrections); a stray row changes nothing
            xy = np.array([np.nan, np.nan]) if bool(getattr(r, "lost", False)) else np.array([r.x, r.y], float)
            lst = [c for c in self.corr.get(int(r.frame), []) if not (c[0] == ci and c[1] == m)]
            self.corr[int(r.frame)] = lst + [(ci, m, xy)]
            frames.append(int(r.frame))
        return frames

    def _hold(self, obs, status, conf, f):
        """The user's points hold in their frame: labels at the start, corrections anywhere."""
        if f == self.start:
            lab = np.isfinite(self.seed_obs).all(axis=-1)
            obs[lab], status[lab], conf[lab] = self.seed_obs[lab], "labelled", 1.0
        for ci, m, xy in self.corr.get(f, []):
            if np.isfinite(xy).all():
                # whoever had that detection in this camera lets go of it
                taken = np.flatnonzero(np.hypot(*(obs[ci] - xy).T) < 0.5)
                for k in taken:
                    if k != m:
                        obs[ci, k], status[ci, k], conf[ci, k] = np.nan, "lost", 0.0
            obs[ci, m], status[ci, m], conf[ci, m] = xy, "corrected", 1.0

    def _corrected(self, f) -> np.ndarray:
        """(M,) True where a point has a correction in frame `f` (swaps leave it alone)."""
        out = np.zeros(self.M, bool)
        for _, m, _ in self.corr.get(f, []):
            out[m] = True
        return out

    # -- one frame ----------------------------------------------------------------------------
    def _shift(self, ci, X):
        """(M, 2): how far camera ci sees X from its projection at the frame's instant (0 here; a camera
        out of sync sees it elsewhere, :mod:`hairlab.timeline`)."""
        return np.zeros((len(X), 2))

    def _match(self, Xp, f, g, *, only=None, taken=None):
        """Match projections of Xp into every camera: pixels (C, M, 2), status and confidence (C, M).

        With `only` (M,) bool, just those points are matched, to detections no other point holds in
        `taken` (C, M, 2 pixels)."""
        C, M = self.C, self.M
        out_xy = np.full((C, M, 2), np.nan)
        out_status = np.full((C, M), "lost", dtype=object)
        out_conf = np.zeros((C, M))
        g = np.broadcast_to(np.asarray(g, dtype=np.float64), (M,))
        for ci, cam in enumerate(self.cameras.cameras):
            shift = self._shift(ci, Xp)
            pred = cam.project(Xp) + shift  # where the camera saw it
            depth = cam.world_to_camera(Xp)[:, 2]
            scale = self.f_px[ci] / np.where(depth > 0, depth, np.nan)
            for d in np.unique(self.dye if only is None else self.dye[only]):
                sel = np.flatnonzero((self.dye == d) if only is None else (self.dye == d) & only)
                dets = self.by_key.get((self.names[ci], f, d))
                if dets is None:
                    continue
                if taken is not None:
                    held = taken[ci, (self.dye == d) & ~only]
                    dets = dets[min_distance(dets, held[np.isfinite(held).all(axis=1)]) >= 0.5]
                ok = np.isfinite(pred[sel]).all(axis=1) & np.isfinite(scale[sel])
                r, c, conf = _assign(pred[sel][ok], scale[sel][ok], dets, g[sel][ok], with_confidence=True)
                idx = sel[ok][r]
                out_xy[ci, idx] = dets[c] - shift[idx]  # at the frame's instant, for triangulation
                out_status[ci, idx] = "tracked"
                out_conf[ci, idx] = conf
        return out_xy, out_status, out_conf

    def _step(self, f, prev, prev2, lost_for):
        """Track frame `f` from the state after f - 1; stores and returns the new state."""
        n_points, spacing, gate = self.M, self.spacing, self.gate
        chain_prev, chain_next = self.chain_prev, self.chain_next

        def triangulate(views):
            return self._triangulate(self.cameras, views, threshold=self.threshold)[0]

        def triangulate_used(views):
            X, used = self._triangulate(self.cameras, views, threshold=self.threshold)
            return X, used.sum(axis=0)

        if f == self.start:
            predicted = self._start_positions()
        else:
            vel = np.where(np.isfinite(prev2), prev - prev2, 0.0)
            predicted = prev + vel
        # points never found yet (labelled in fewer than two cameras): where their strand puts them,
        # on the ray of their one label if they have one, searched for with a wider gate
        unknown = ~np.isfinite(predicted).all(axis=1)
        gates = np.full(n_points, gate)
        if spacing is not None and unknown.any():
            guess = _chain_guess(predicted, chain_prev, chain_next, spacing)
            if f == self.start:
                guess = _onto_label_rays(guess, self.seed_obs, self.cameras)
            predicted[unknown] = guess[unknown]
            gates[unknown] = self.search_factor * spacing
        first_obs, first_status, first_conf = self._match(predicted, f, gates)
        self._hold(first_obs, first_status, first_conf, f)
        estimate = triangulate(first_obs)
        lost = ~np.isfinite(estimate).all(axis=1)
        base = np.where(np.isfinite(prev), prev, predicted) if prev is not None else predicted
        previous = prev if prev is not None else np.full_like(predicted, np.nan)
        measured = np.isfinite(estimate).all(axis=1)[:, None] & np.isfinite(previous)
        moved = np.where(measured, estimate - previous, np.nan)
        follow = _chain_motion(moved, chain_prev, chain_next)
        estimate[lost] = np.where(np.isfinite(follow[lost]), base[lost] + follow[lost], base[lost])
        if spacing is not None and lost.any():
            # better still: where this frame's measured neighbours put it (a point lost for a while
            # has a stale last position; its strand has moved on)
            guess = _chain_guess(np.where(lost[:, None], np.nan, estimate), chain_prev, chain_next, spacing)
            stale = ~np.isfinite(follow).all(axis=1) | (lost_for >= self.stale_after)
            ok = lost & stale & np.isfinite(guess).all(axis=1)
            estimate[ok] = guess[ok]
        target, stray, by_chain = estimate, np.zeros(n_points, bool), predicted
        if spacing is not None and f > self.start:
            # the chain's word: a point moves like its neighbours on the strand. Where a point's
            # own estimate strays from that (it took a same-dye stripe of the next strand), the
            # second pass looks where the chain says
            by_chain = np.where(np.isfinite(follow) & np.isfinite(previous), previous + follow, predicted)
            stray = (np.linalg.norm(estimate - by_chain, axis=1) > self.chain_tolerance * spacing) & _broken_chain(
                estimate, chain_prev, chain_next, spacing, self.chain_tolerance)
            target = np.where(stray[:, None] & np.isfinite(by_chain), by_chain, estimate)
        # second pass around the reprojection: recovers views the first pass missed or got wrong;
        # a point lost, or straying from its chain, is searched for with the wide gate (re-identified)
        wide = gate if spacing is None else max(gate, self.search_factor * spacing)
        obs, status, conf = self._match(target, f, np.where(lost | stray, wide, self.refine_gate))
        self._hold(obs, status, conf, f)
        refined, n_used = triangulate_used(obs)
        good = np.isfinite(refined).all(axis=1)
        estimate = np.where(good[:, None], refined, target)
        if spacing is not None and f > self.start:
            fixed = self._corrected(f)
            for i, k in _chain_swaps(estimate, by_chain, good & ~fixed, self.dye, chain_prev, chain_next, spacing):
                estimate[[i, k]] = estimate[[k, i]]
                for arr in (obs, status, conf):
                    arr[:, [i, k]] = arr[:, [k, i]]
                good[[i, k]] = good[[k, i]]
                n_used[[i, k]] = n_used[[k, i]]
            # a motion model per stripe: a measured point must stay near where its own constant velocity or its
            # neighbours' motion along the strand put it. Each prediction counts where it knows something: the
            # point's own velocity once it has one (not in its first frame tracked, nor right after it was lost),
            # its neighbours' motion where they were measured in both frames
            has_vel = np.isfinite(prev2).all(axis=1) if prev2 is not None else np.zeros(n_points, bool)
            own_ok = has_vel & (lost_for == 0)
            chain_ok = np.isfinite(follow).all(axis=1) & np.isfinite(previous).all(axis=1)
            fixed = self._corrected(f)

            def leap(X):
                return np.fmin(np.where(own_ok, np.linalg.norm(X - predicted, axis=1), np.nan),
                               np.where(chain_ok, np.linalg.norm(X - by_chain, axis=1), np.nan))

            d = leap(estimate)
            check = good & ~fixed & np.isfinite(d)

            def fits(X, n):
                """(M,) True where X stands: within the leap gate (wider the longer the point was lost)."""
                with np.errstate(invalid="ignore"):
                    return leap(X) <= _leap_gates(d, n, lost_for, spacing, check, **self.leap_options)

            # a prediction is firm when the point's last two positions were measured by `firm_views` cameras or
            # more; one from two-view points (noisy, their velocity more so) is not
            recent = [self.n_used[g] if g >= self.start else np.zeros(n_points, int) for g in (f - 1, f - 2)]
            firm = np.minimum(*recent) >= self.firm_views
            seg_len, ends = self.seg_len[f - 1], np.stack([chain_prev, chain_next], axis=1)

            def seg_off(X):
                """(M,) metres: how far X's segments to this frame's measured neighbours are off their lengths."""
                nb = np.where(ends >= 0, ends, 0)
                ok = (ends >= 0) & good[nb] & np.isfinite(seg_len)
                off = np.abs(np.linalg.norm(X[:, None] - estimate[nb], axis=-1) - seg_len)
                return np.fmax(*np.where(ok, off, np.nan).T)
            # a point that `trust_views` cameras or more agree on stands wherever its motion put it: so many
            # views seldom agree on a wrong place, while a prediction from a wrong start or a gust often errs
            jumped = check & ~fits(estimate, n_used) & (n_used < self.trust_views)
            # a point seen by few cameras away from where its motion puts it may have taken a wrong view
            # (two views always agree): where more cameras see it at the prediction, that is where it is
            doubt = check & ~jumped & (n_used <= 3) & (lost_for == 0) & (d > self.doubt_factor * spacing)
            again = jumped | doubt
            if again.any():
                # a point that leapt away from where its own motion and its strand's put it took wrong
                # detections: it is looked for again, with the narrow gate, where they put it, and kept only if
                # found there; else it is lost this frame (searched for with the wide gate the next), rather
                # than carrying the wrong association into the following frames
                ref = np.where(np.isfinite(by_chain).all(axis=1)[:, None], by_chain, predicted)
                keep_obs = obs[:, again].copy(), status[:, again].copy(), conf[:, again].copy()
                obs[:, again], status[:, again], conf[:, again] = np.nan, "lost", 0.0
                o2, s2, c2 = self._match(ref, f, self.refine_gate, only=again, taken=obs)
                X2, n2 = triangulate_used(o2)
                back = again & fits(X2, n2) & (jumped | (n2 > n_used))
                # a leap is refused outright when two cameras measured it, or three against a firm prediction
                # unless the strand vouches for it (its segments to this frame's measured neighbours keep their
                # measured lengths: in a gust the tip outruns its prediction, not its strand); else the point
                # stays where they see it unless as many see it where its motion puts it (a wrong prediction,
                # from a noisy velocity, must not throw a good measurement away)
                with np.errstate(invalid="ignore"):
                    strand_agrees = seg_off(estimate) <= self.seg_tolerance * spacing
                # on a rig of `few_cameras` or fewer, two views are the usual measurement, not a weak one (and
                # cameras not yet in sync, :mod:`hairlab.sync`, make most points leap): refused only as three are
                weak = ((n_used <= self.refuse_views) & (self.C > self.few_cameras)) | (firm & ~strand_agrees)
                back &= weak | (n2 >= n_used)
                jumped &= weak | back
                obs[:, again], status[:, again], conf[:, again] = keep_obs  # a doubtful point not found keeps its own
                obs[:, jumped], status[:, jumped], conf[:, jumped] = np.nan, "lost", 0.0
                obs[:, back], status[:, back], conf[:, back] = o2[:, back], s2[:, back], c2[:, back]
                estimate[back] = X2[back]
                n_used[back] = n2[back]
                lose = jumped & ~back
                estimate[lose] = ref[lose]
                good[lose] = False
        if f == self.start and self._found is None:
            self._found = self._discover(obs, estimate, good, f) if spacing is not None else {}
            if self._found:  # strands nobody labelled, found from the other cameras: the frame again
                return self._step(f, prev, prev2, lost_for)
        self._predict(obs, status, conf, estimate, good)
        lost_for = np.where(good, 0, lost_for + 1)
        # a point measured this frame keeps its velocity; one still lost holds (no extrapolation)
        prev2_new = np.where(good[:, None], previous, estimate)
        self.xs[f], self.status[f], self.conf[f] = obs, status, conf
        self.X[f], self.P2[f], self.lost_for[f] = estimate, prev2_new, lost_for
        self.n_used[f] = np.where(good, n_used, 0)
        self.seg_len[f] = self._segment_lengths(f, estimate, self.n_used[f] >= self.firm_views)
        return estimate, prev2_new, lost_for

    def _segment_lengths(self, f, X, sure) -> np.ndarray:
        """(M, 2) the segment lengths known after frame `f`: those before, moved a fifth of the way towards
        this frame's where both ends are `sure` (M,) (a running mean: one frame's error moves it little)."""
        before = self.seg_len[f - 1] if f > self.start else np.full((self.M, 2), np.nan)
        ends = np.stack([self.chain_prev, self.chain_next], axis=1)
        nb = np.where(ends >= 0, ends, 0)
        now = np.linalg.norm(X[:, None] - X[nb], axis=-1)
        both = (ends >= 0) & sure[:, None] & sure[nb] & np.isfinite(now)
        return np.where(both, np.where(np.isfinite(before), 0.8 * before + 0.2 * now, now), before)

    def _frame_dets(self, f) -> dict:
        """(camera index, dye) -> (K, 2) detections of frame `f`."""
        return {(ci, d): D for ci, n in enumerate(self.names) for d in np.unique(self.dye)
                if (D := self.by_key.get((n, f, d))) is not None}

    def _start_positions(self) -> np.ndarray:
        """(M, 3) where tracking starts: the labels triangulated; a point labelled in one camera found
        on its ray by the others (:func:`place_single_labels`); strands found unlabelled (NaN: unknown)."""
        if self._start_X is None:
            X = self._triangulate(self.cameras, self.seed_obs, threshold=self.threshold)[0]
            if self.spacing is not None:
                X = place_single_labels(X, self.seed_obs, self.cameras, self._frame_dets(self.start), self.dye,
                                        self.chains, self.spacing)
            self._start_X = X
        X = self._start_X.copy()
        for m, p in (self._found or {}).items():
            X[m] = p
        return X

    def _discover(self, obs, X, good, f) -> dict:
        """Strands without a single label, found among the detections no named point explains."""
        labelled = np.isfinite(self.seed_obs).all(axis=-1).any(axis=0)
        missing = [i for i, ch in enumerate(self.chains) if not labelled[ch].any()]
        if not missing:
            return {}
        free, every = {}, self._frame_dets(f)
        for (ci, d), D in every.items():
            # a detection is explained when a named point took it and its 3D position agrees (a view
            # the robust triangulation rejected explains nothing)
            sel = (self.dye == d) & good
            pts = obs[ci, sel]
            pts = pts[np.hypot(*(pts - self.cameras.cameras[ci].project(X[sel])).T) < SUPPORT_PX]
            free[ci, d] = D[min_distance(D, pts) >= 0.5]
        return discover_strands(np.where(good[:, None], X, np.nan), free, every, self.cameras, self.dye, self.chains,
                                missing, self.spacing)

    def _predict(self, obs, status, conf, X, good):
        """Where a measured point has no detection in a camera, show its reprojection as ``predicted``."""
        for ci, cam in enumerate(self.cameras.cameras):
            miss = (status[ci] == "lost") & good
            if not miss.any():
                continue
            uv = cam.project(X[miss])
            w, h = cam.size
            inside = (cam.world_to_camera(X[miss])[:, 2] > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) \
                & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
            idx = np.flatnonzero(miss)[inside]
            obs[ci, idx], status[ci, idx], conf[ci, idx] = uv[inside], "predicted", 0.0

    # -- runs ---------------------------------------------------------------------------------
    def run(self, *, progress: bool = False) -> None:
        """Track every frame from the first labelled one."""
        self._run_from(self.start, progress=progress)

    def _state_before(self, f):
        if f <= self.start:
            return None, None, np.zeros(self.M, int)
        return self.X[f - 1].copy(), self.P2[f - 1].copy(), self.lost_for[f - 1].copy()

    def _run_from(self, f0, *, until_same_after: int | None = None, progress: bool = False) -> int:
        """Track frames f0 ... end; with `until_same_after`, stop once a frame past it comes out as before.

        Returns the last frame tracked.
        """
        from tqdm.auto import tqdm

        prev, prev2, lost_for = self._state_before(f0)
        last = f0 - 1
        for f in tqdm(range(max(f0, self.start), self.n_frames), desc="track", unit="frame", disable=not progress,
                      leave=False):
            old = None
            if until_same_after is not None and f > until_same_after:
                old = (self.X[f].copy(), self.lost_for[f].copy(), self.status[f].copy(), self.xs[f].copy())
            prev, prev2, lost_for = self._step(f, prev, prev2, lost_for)
            last = f
            if old is not None and _same_state(old, (self.X[f], self.lost_for[f], self.status[f], self.xs[f])):
                break  # the state is as before, so every later frame is too
        return last

    def correct(self, corrections: pd.DataFrame) -> pd.DataFrame:
        """Add corrections and retrack only what they change.

        Frames before the earliest correction are kept as they are; tracking reruns
        from it, in every camera (a corrected view moves the 3D point, which every
        camera's matching uses), until a frame after the last correction comes out as
        it was before.

        Parameters
        ----------
        corrections : pandas.DataFrame
            :data:`~hairlab.tables.CORRECTIONS` rows.

        Returns
        -------
        pandas.DataFrame
            :data:`~hairlab.tables.TRACKS2D` rows of the frames that were retracked.
        """
        frames = self._add_corrections(corrections)
        if not frames:
            return empty(TRACKS2D)
        f0, f1 = min(frames), max(frames)
        last = self._run_from(f0, until_same_after=f1)
        return self.tracks(frames=range(f0, last + 1))

    def set_corrections(self, corrections: pd.DataFrame) -> pd.DataFrame:
        """Make `corrections` the whole set of corrections and retrack what differs from the last set.

        Unlike :meth:`correct`, which only adds, this also takes corrections back (an undo):
        frames whose corrections were added, moved or removed are retracked, from the
        earliest of them until a frame after the last comes out as it was before.

        Returns
        -------
        pandas.DataFrame
            :data:`~hairlab.tables.TRACKS2D` rows of the frames that were retracked (none if
            nothing changed).
        """
        before = {f: {(ci, m): xy for ci, m, xy in lst} for f, lst in self.corr.items()}
        self.corr = {}
        self._add_corrections(corrections)
        after = {f: {(ci, m): xy for ci, m, xy in lst} for f, lst in self.corr.items()}

        def same(a: dict, b: dict) -> bool:
            return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)

        changed = [f for f in set(before) | set(after) if not same(before.get(f, {}), after.get(f, {}))]
        if not changed:
            return empty(TRACKS2D)
        f0, f1 = min(changed), max(changed)
        last = self._run_from(f0, until_same_after=f1)
        return self.tracks(frames=range(f0, last + 1))

    def tracks(self, frames=None) -> pd.DataFrame:
        """:data:`~hairlab.tables.TRACKS2D` of `frames` (default: every tracked frame)."""
        frames = np.arange(self.start, self.n_frames) if frames is None else np.asarray(list(frames), dtype=int)
        frames = frames[(frames >= self.start) & (frames < self.n_frames)]
        C, M = self.C, self.M
        fi, ci, mi = np.meshgrid(frames, np.arange(C), np.arange(M), indexing="ij")
        out = pd.DataFrame({
            "camera": np.asarray(self.names)[ci.ravel()], "frame": fi.ravel(),
            "strand": self.points.get_level_values(0).to_numpy()[mi.ravel()],
            "stripe": self.points.get_level_values(1).to_numpy()[mi.ravel()],
            "x": self.xs[frames][..., 0].ravel(), "y": self.xs[frames][..., 1].ravel(),
            "status": self.status[frames].ravel(), "confidence": self.conf[frames].ravel(),
        })
        return conform(out.sort_values(["camera", "frame", "strand", "stripe"]), TRACKS2D)

    def run_blocks(self, blocks, *, progress: bool = False):
        """Track a take given in blocks of frames, holding one block's detections and history at a time.

        The 3D state (positions, velocities, frames lost) is carried from one block to the next,
        so the rows equal those of :meth:`run` then :meth:`tracks`; the tracker keeps only the
        last block afterwards (:meth:`correct` needs :meth:`run`).

        Parameters
        ----------
        blocks : iterable
            ``(a, b, detections)``: consecutive frames [a, b) from 0 to `n_frames`, and the
            :data:`~hairlab.tables.DETECTIONS` of those frames.
        progress : bool
            Show a tqdm bar (frames).

        Yields
        ------
        pandas.DataFrame
            :data:`~hairlab.tables.TRACKS2D` of each block's frames from the first labelled one on.
        """
        from tqdm.auto import tqdm

        C, M = self.C, self.M
        state = None
        with tqdm(total=max(self.n_frames - self.start, 0), desc="track", unit="frame", disable=not progress,
                  leave=False) as bar:
            for a, b, det in blocks:
                n = b - a
                self.by_key = _group_detections(det[det.camera.isin(self.names)])
                self.xs = _Window(np.full((n, C, M, 2), np.nan), a)
                self.status = _Window(np.full((n, C, M), "lost", dtype=object), a)
                self.conf = _Window(np.zeros((n, C, M)), a)
                self.X = _Window(np.full((n, M, 3), np.nan), a)
                self.P2 = _Window(np.full((n, M, 3), np.nan), a)
                self.lost_for = _Window(np.zeros((n, M), int), a)
                for f in range(max(a, self.start), min(b, self.n_frames)):
                    if state is None:  # the first frame tracked (:meth:`_state_before` its start)
                        state = self._state_before(f)
                    state = self._step(f, *state)
                    bar.update()
                yield self.tracks(frames=range(a, min(b, self.n_frames)))


class _Window:
    """Frames [first, first + n) of a take-long history array, indexed by the take's frame numbers (one
    block of :meth:`MultiviewTracker.run_blocks`)."""

    def __init__(self, data: np.ndarray, first: int):
        self.data, self.first = data, int(first)

    def _at(self, f):
        i = np.asarray(f) - self.first
        if i.size and (i.min() < 0 or i.max() >= len(self.data)):  # never wrap round to another frame
            raise IndexError(f"frame(s) {f} outside the block [{self.first}, {self.first + len(self.data)})")
        return int(i) if i.ndim == 0 else i

    def __getitem__(self, f):
        return self.data[self._at(f)]

    def __setitem__(self, f, value):
        self.data[self._at(f)] = value


def _leap_gates(d, n_used, lost_for, spacing, reference, *, floor: float = 0.2, k: float = 5.0, strong: int = 4,
                strong_factor: float = 2.5) -> np.ndarray:
    """(M,) how far (metres) each measured point may be from where its own motion and its strand's put it.

    `d` (M,) is that distance for this frame's points and `reference` (M,) bool the points to scale the
    gate by: `k` times the median of `d` over those seen by at least `strong` cameras and not lost the
    frame before (it widens with the frame's motion: gusts), at least `floor` spacings. A point seen by
    `strong` or more cameras has `strong_factor` times more room (several views seldom agree on wrong
    detections); one lost the frame before (its prediction is weak) as many times more as it was lost for.
    """
    ref = reference & (n_used >= strong) & (lost_for == 0) & np.isfinite(d)
    scale = float(np.median(d[ref])) if ref.sum() >= 5 else 0.0
    return max(floor * spacing, k * scale) * np.where(n_used >= strong, strong_factor, 1.0) * (1 + lost_for)


def _same_state(a, b) -> bool:
    Xa, la, sa, xa = a
    Xb, lb, sb, xb = b
    return (np.array_equal(la, lb) and np.array_equal(sa, sb)
            and np.allclose(Xa, Xb, atol=1e-9, equal_nan=True) and np.allclose(xa, xb, atol=1e-9, equal_nan=True))


def _group_detections(det: pd.DataFrame) -> dict:
    """(camera, frame, color) -> (K, 2) detection pixels, by one sort instead of a groupby per key."""
    if not len(det):
        return {}
    d = det.sort_values(["camera", "frame", "color"], kind="stable")
    keys = list(zip(d.camera.to_numpy(), d.frame.to_numpy(), d.color.to_numpy()))
    xy = d[["x", "y"]].to_numpy(dtype=np.float64)
    cut = np.flatnonzero([keys[i] != keys[i - 1] for i in range(1, len(keys))]) + 1
    starts = np.r_[0, cut]
    ends = np.r_[cut, len(keys)]
    return {(str(keys[a][0]), int(keys[a][1]), str(keys[a][2])): xy[a:b] for a, b in zip(starts, ends)}


def make_tracker(detections: pd.DataFrame, labels: pd.DataFrame, *, hair: HairConfig, n_frames: int, cameras,
                 options: TrackConfig = TrackConfig(), snap_tolerance: float = LabelsConfig.snap_tolerance,
                 outlier_threshold: float = TriangulateConfig.outlier_threshold,
                 corrections: pd.DataFrame | None = None) -> "MultiviewTracker":
    """A :class:`MultiviewTracker` for these inputs (labels snapped), not yet run.

    The arguments are those of :func:`track`. The napari plugin keeps one, runs it
    once, and applies each correction with :meth:`MultiviewTracker.set_corrections`,
    which retracks only the frames it changes.
    """
    seeds = seeds_from_labels(labels, detections, hair.stripe_colors, snap_tolerance)
    return _multiview(detections, seeds, hair=hair, n_frames=n_frames, cameras=cameras, options=options,
                      outlier_threshold=outlier_threshold, corrections=corrections)


def _multiview(detections, seeds, *, hair, n_frames, cameras, options, outlier_threshold, corrections):
    return MultiviewTracker(detections, seeds, cameras, points=hair.points, stripe_colors=hair.stripe_colors,
                            n_frames=n_frames, gate=options.gate, refine_gate=options.refine_gate,
                            threshold=outlier_threshold, spacing=hair.stripe_spacing, corrections=corrections)


def _multiview_tracker(detections, seeds, *, hair, n_frames, cameras, options, outlier_threshold, corrections,
                       progress):
    """The ``"multiview"`` tracker (registered in :mod:`hairlab.registry`): :class:`MultiviewTracker`, run."""
    trk = _multiview(detections, seeds, hair=hair, n_frames=n_frames, cameras=cameras, options=options,
                     outlier_threshold=outlier_threshold, corrections=corrections)
    trk.run(progress=progress)
    return trk.tracks()
