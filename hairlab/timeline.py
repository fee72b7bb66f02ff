"""The common timeline of cameras that were not in sync: offsets, dropped frames, 2D tracks in time.

Camera c's frame k (its index by presentation timestamp, so a dropped frame is a gap, never a
shift of the frames after it) shows the instant ``k + offset[c]`` of the reference camera's
frames (``[capture.offsets]``; the reference is the first camera, offset 0). Outputs are
indexed by the reference camera's frames:

* :func:`track_on_timeline` runs the ``track`` stage with every camera's detections, labels
  and corrections placed on the common timeline at the nearest whole reference frame (the
  tracker associates in 3D there), and gives the tracks back in each camera's own frames;
* :func:`align_tracks` interpolates each camera's 2D tracks in time to the reference instants
  (a cubic through the neighbouring frames; missing where the camera's nearest frame is missing)
  before triangulation, so a sub-frame offset costs no accuracy;
* :func:`coverage` tells what each camera covers and where they overlap (``hairlab check``).

Example
-------
>>> import numpy as np
>>> sample_in_time(np.array([[0.0], [1.0], [4.0], [9.0]]), np.array([1.5, 3.0, 3.5]))[:, 0].round(3).tolist()
[2.25, 9.0, nan]
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd

from .tables import CORRECTIONS, TRACKS2D, conform, empty

__all__ = ["coverage", "sample_in_time", "align_tracks", "track_on_timeline", "shifts"]


def shifts(offsets: dict[str, float]) -> dict[str, int]:
    """Each camera's offset rounded to whole frames (where the tracker places its frames)."""
    return {c: int(np.round(v)) for c, v in offsets.items()}


def coverage(indices: dict, offsets: dict[str, float]) -> pd.DataFrame:
    """What each camera covers on the common timeline.

    Parameters
    ----------
    indices : dict
        camera -> its frames' indices (by timestamp; a missing index is a dropped frame).
    offsets : dict
        camera -> offset in frames (0 if missing).

    Returns
    -------
    pandas.DataFrame
        One row per camera: ``camera, offset, span, frames, first, last, dropped, dropped_frames``
        (``first``/``last``: the reference instants of its first and last frame; ``dropped_frames``
        as text, ``"40-41, 97"``).
    """
    rows = []
    for cam, idx in indices.items():
        idx = np.asarray(list(idx) if not isinstance(idx, np.ndarray) else idx, dtype=np.int64)
        off = float(offsets.get(cam, 0.0))
        span = int(idx[-1]) + 1 if len(idx) else 0
        missing = np.setdiff1d(np.arange(span), idx)
        rows.append({"camera": cam, "offset": off, "span": span, "frames": len(idx), "first": off,
                     "last": span - 1 + off, "dropped": len(missing), "dropped_frames": _runs(missing)})
    return pd.DataFrame(rows, columns=["camera", "offset", "span", "frames", "first", "last", "dropped",
                                       "dropped_frames"])


def _runs(values) -> str:
    values = [int(v) for v in values]
    if not values:
        return ""
    out, start = [], values[0]
    for a, b in zip(values, values[1:] + [None]):
        if b != a + 1:
            out.append(f"{start}" if start == a else f"{start}-{a}")
            start = b
    return ", ".join(out[:8]) + (f" and {len(out) - 8} more" if len(out) > 8 else "")


def sample_in_time(series: np.ndarray, times: np.ndarray, *, one_sided: bool = False) -> np.ndarray:
    """`series` (K, ...) sampled at fractional frame `times` (T,): a Catmull-Rom cubic, exact at whole frames.

    The cubic runs through the two frames either side of each time, its slopes from their
    neighbours (a missing neighbour: the slope of the two frames). A time beside a missing
    frame (NaN) or outside ``0 .. K-1`` gives NaN: a gap stays a gap.

    Parameters
    ----------
    series : (K, ...) float array
        Samples at frames 0 .. K-1, NaN where missing.
    times : (T,) float array
    one_sided : bool
        Where the frame on one side of a time is missing but the nearer one (within half a
        frame) is there, extrapolate from the nearer frame along its motion over the frames on
        its own side (a quadratic through three frames, else a line through two) instead of
        giving NaN: a time is then missing only where its nearest frame is, as a camera in sync
        misses only the frames it did not see. Also up to half a frame past either end.

    Returns
    -------
    (T, ...) float array
    """
    series = np.asarray(series, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    K = len(series)
    out = np.full((len(times),) + series.shape[1:], np.nan)
    if K == 0 or not len(times):
        return out
    i = np.floor(times).astype(np.int64)
    u = times - i
    whole = u < 1e-9
    ok = (i >= 0) & (i < K) & (whole | (i + 1 < K))

    def at(k):
        v = np.full((len(times),) + series.shape[1:], np.nan)
        inside = (k >= 0) & (k < K)
        v[inside] = series[k[inside]]
        return v

    p1 = at(i)
    out[whole & ok] = p1[whole & ok]
    frac = ~whole & ok
    if frac.any():
        p0, p2, p3 = at(i - 1), at(i + 1), at(i + 2)
        p0 = np.where(np.isfinite(p0), p0, 2 * p1 - p2)
        p3 = np.where(np.isfinite(p3), p3, 2 * p2 - p1)
        uu = u.reshape((-1,) + (1,) * (series.ndim - 1))
        val = 0.5 * ((2 * p1) + (-p0 + p2) * uu + (2 * p0 - 5 * p1 + 4 * p2 - p3) * uu ** 2
                     + (-p0 + 3 * p1 - 3 * p2 + p3) * uu ** 3)
        out[frac] = val[frac]
    if one_sided:
        out = _one_sided(series, times, out, at, K)
    return out


#: frames: how far from a lone frame (no neighbour on either side) its value still stands for the time
#: (the accuracy offsets are recovered to; a camera in sync is estimated within a few thousandths)
_HOLD = 0.05


def _one_sided(series, times, out, at, K):
    """`out` with its missing times filled from the nearest frame, where that frame is there, along the
    motion of the frames on its own side (the far side is missing: a lost point, a dropped frame, an end)."""
    near = np.rint(times).astype(np.int64)
    d = times - near  # -0.5 .. 0.5: the way to the far side
    side = np.where(d >= 0, -1, 1)  # towards the frames on the near frame's own side
    q0, q1, q2 = at(near), at(near + side), at(near + 2 * side)
    dd = np.abs(d).reshape((-1,) + (1,) * (series.ndim - 1))
    # Newton form at near + |d| away from the own side: q0 + s (q0 - q1) + s (s + 1) / 2 (q0 - 2 q1 + q2)
    lin = q0 + dd * (q0 - q1)
    quad = lin + 0.5 * dd * (dd + 1) * (q0 - 2 * q1 + q2)
    est = np.where(np.isfinite(quad), quad, lin)
    # a frame seen alone (no motion to go on) still stands for a time within the offsets' own tolerance of it
    est = np.where(np.abs(d).reshape(dd.shape) <= _HOLD, np.where(np.isfinite(est), est, q0), est)
    fill = ~np.isfinite(out) & np.isfinite(est) & ((near >= 0) & (near < K)).reshape(
        (-1,) + (1,) * (series.ndim - 1))
    return np.where(fill, est, out)


def align_tracks(tracks2d: pd.DataFrame, offsets: dict[str, float], n_frames: int) -> pd.DataFrame:
    """Each camera's 2D tracks interpolated in time to the reference camera's frames 0 .. `n_frames`-1.

    Camera c's position at reference frame f is its track at its own instant ``f - offset[c]``
    (:func:`sample_in_time`: a cubic through the neighbouring frames). Where its nearest own frame
    is lost, predicted or dropped, it is missing, as it would be in sync; beside such a frame it is
    extrapolated from the nearer frame along the motion on that frame's own side
    (``one_sided=True``), with that frame's confidence. Cameras in sync are passed
    through unchanged.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D` in each camera's own frames.
    offsets : dict
        camera -> offset in frames (0 if missing).
    n_frames : int
        Frames of the reference camera.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D` at the reference frames (status, weight and any further
        columns from the nearest own frame, confidence the lower of the two frames', status ``"lost"``
        where the interpolated point is missing).
    """
    if not len(tracks2d) or not any(offsets.get(c, 0.0) for c in pd.unique(tracks2d.camera)):
        return tracks2d[(tracks2d.frame >= 0) & (tracks2d.frame < n_frames)] if len(tracks2d) else tracks2d
    parts = []
    for cam, g in tracks2d.groupby("camera", sort=False):
        off = float(offsets.get(cam, 0.0))
        if off == 0.0:
            parts.append(g[(g.frame >= 0) & (g.frame < n_frames)])
            continue
        keys = g[["strand", "stripe"]].drop_duplicates().reset_index(drop=True)
        key_index = pd.MultiIndex.from_frame(keys)
        m = key_index.get_indexer(pd.MultiIndex.from_frame(g[["strand", "stripe"]]))
        K = int(g.frame.max()) + 1
        xy = np.full((K, len(keys), 2), np.nan)
        conf = np.full((K, len(keys)), np.nan)
        row = np.full((K, len(keys)), -1)
        fr = g.frame.to_numpy()
        ok = fr >= 0
        # a predicted point is the tracker's reprojection, not a measurement: not interpolated from
        measured = ok & (g.status.to_numpy(dtype=object) != "predicted")
        xy[fr[measured], m[measured]] = g[["x", "y"]].to_numpy(dtype=np.float64)[measured]
        conf[fr[ok], m[ok]] = g.confidence.to_numpy(dtype=np.float64)[ok]
        row[fr[ok], m[ok]] = np.flatnonzero(ok)
        ref = np.arange(n_frames)
        t = ref - off
        val = sample_in_time(xy, t, one_sided=True)  # (F, M, 2)
        # beside a missing frame, from the nearest frame alone: its confidence and weight alone
        edge = (np.isfinite(val) & ~np.isfinite(sample_in_time(xy, t))).any(axis=-1)
        i = np.clip(np.floor(t).astype(int), 0, K - 1)
        # the frame after, where the cubic reaches it (at a whole frame only that frame counts)
        j = np.where(np.abs(t - np.rint(t)) < 1e-9, np.clip(np.rint(t).astype(int), 0, K - 1), np.clip(i + 1, 0, K - 1))
        i = np.where(np.abs(t - np.rint(t)) < 1e-9, j, i)
        near = np.clip(np.rint(t).astype(int), 0, K - 1)
        c = np.where(edge, conf[near], np.fmin(conf[i], conf[j]))
        src = row[near]  # (F, M) the nearest own frame's row, -1 if none
        fi, mi = np.meshgrid(ref, np.arange(len(keys)), indexing="ij")
        have = src >= 0
        base = g.iloc[np.where(have, src, 0).ravel()].reset_index(drop=True)
        base["camera"] = cam
        base["frame"] = fi.ravel()
        base["strand"] = keys.strand.to_numpy()[mi.ravel()]
        base["stripe"] = keys.stripe.to_numpy()[mi.ravel()]
        base["x"], base["y"] = val[..., 0].ravel(), val[..., 1].ravel()
        found = np.isfinite(val).all(axis=-1).ravel()
        base["confidence"] = np.where(found, np.nan_to_num(c.ravel()), 0.0)
        if {"dx", "dy", "weight"} <= set(g.columns):
            # the observations' quality (:func:`hairlab.track.observation_quality`) moves in time with them:
            # the shift to the band's centre interpolated, the weight the nearest frame's (as its status and
            # flag: the lower of the two frames' dropped views that a camera in sync keeps)
            d = np.zeros((K, len(keys), 2))
            d[fr[measured], m[measured]] = np.nan_to_num(g[["dx", "dy"]].to_numpy(dtype=np.float64)[measured])
            dv = np.nan_to_num(sample_in_time(d, np.clip(t, 0, K - 1)))
            base["dx"], base["dy"] = dv[..., 0].ravel(), dv[..., 1].ravel()
            w = np.zeros((K, len(keys)))
            w[fr[ok], m[ok]] = g.weight.to_numpy(dtype=np.float64)[ok]
            base["weight"] = np.where(found, w[near].ravel(), 0.0)
        base["status"] = np.where(found & have.ravel(), base["status"].to_numpy(dtype=object), "lost")
        parts.append(base)
    out = pd.concat(parts, ignore_index=True).sort_values(["camera", "frame", "strand", "stripe"], kind="stable")
    return conform(out, TRACKS2D)


def _moved(table: pd.DataFrame, by: dict[str, int]) -> pd.DataFrame:
    """`table` with each camera's frames moved by `by[camera]`."""
    if not len(table):
        return table
    return table.assign(frame=table.frame.to_numpy() + table.camera.map(by).fillna(0).astype(np.int64).to_numpy())


def track_on_timeline(detections: pd.DataFrame, labels: pd.DataFrame, *, offsets: dict[str, float],
                      spans: dict[str, int], corrections: pd.DataFrame | None = None, **track_options
                      ) -> pd.DataFrame:
    """The ``track`` stage (:func:`hairlab.track.track`) for cameras that were not in sync.

    Every camera's detections, labels and corrections are placed on the common timeline at the
    nearest whole frame (its offset rounded), so that the tracker matches and triangulates
    views of nearly the same instant (within half a frame; :func:`align_tracks` takes the
    rest before triangulation); a dropped frame is a frame without detections for that camera
    only. Tracking starts at the reference camera's labelled instant (else the one most
    cameras labelled); another camera's labels of a later instant hold there as the user's
    points (status ``"labelled"``), those of an earlier one are not used (that camera is named
    from the others, as one without labels).

    Parameters
    ----------
    detections, labels : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS`, :data:`~hairlab.tables.LABELS` in each camera's frames.
    offsets : dict
        camera -> offset in frames; the first camera is the reference.
    spans : dict
        camera -> frames its video spans.
    corrections : pandas.DataFrame, optional
        :data:`~hairlab.tables.CORRECTIONS` in each camera's frames.
    **track_options
        The other arguments of :func:`hairlab.track.track` (``hair``, ``cameras``, ``options``, ...).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D` in each camera's own frames.
    """
    from .track import snap_labels, track

    hair = track_options["hair"]
    sh = shifts(offsets)
    ref = next(iter(spans))
    by = {c: sh.get(c, 0) for c in spans}  # own frame -> reference frame (whole)
    start = 0
    if len(labels):
        at = labels.frame.to_numpy() + labels.camera.map(by).fillna(0).astype(np.int64).to_numpy()
        frames = pd.Series(at).groupby(labels.camera.to_numpy()).min()
        start = int(frames[ref]) if ref in frames.index else int(frames.mode().min())
    # tracking starts at internal frame 0 (the tracker's first labelled frame); earlier ones are negative
    by = {c: b - start for c, b in by.items()}
    n = max(spans[c] + by[c] for c in spans) if spans else 0
    det = _moved(detections, by)
    lab = _moved(labels, by)
    corr = _moved(corrections if corrections is not None else empty(CORRECTIONS), by)
    extra = empty(CORRECTIONS)
    if len(lab):
        early = sorted(pd.unique(lab.camera[lab.frame < 0]))
        if early:
            which = "those cameras are" if len(early) > 1 else "that camera is"
            warnings.warn(f"labels of {', '.join(early)} name an instant before the tracking start (reference frame "
                          f"{start}): {which} named from the others", stacklevel=2)
        later = lab[lab.frame > 0]
        lab = lab[lab.frame == 0]
        if len(later):  # a later instant's labels hold as the user's points, snapped as labels are
            snapped = snap_labels(later, det, stripe_colors=hair.stripe_colors,
                                  tolerance=track_options.get("snap_tolerance", 12.0))
            extra = conform(snapped[["camera", "frame", "strand", "stripe", "x", "y"]].assign(lost=False), CORRECTIONS)
    held = pd.concat([extra, corr], ignore_index=True) if len(extra) else corr
    options = track_options.get("options")
    residual = np.array([offsets.get(c, 0.0) - sh.get(c, 0) for c in spans])
    if options is not None and options.method == "multiview" and np.any(residual):
        tracks = _track_subframe(det, lab, residual, n_frames=n, corrections=held if len(held) else None,
                                 **track_options)
    else:
        tracks = track(det, lab, n_frames=n, corrections=held if len(held) else None, **track_options)
    if len(extra):  # the labels held as corrections are labels
        key = pd.MultiIndex.from_frame(extra[["camera", "frame", "strand", "stripe"]])
        was = pd.MultiIndex.from_frame(tracks[["camera", "frame", "strand", "stripe"]]).isin(key)
        tracks.loc[was & (tracks.status == "corrected").to_numpy(), "status"] = "labelled"
    back = _moved(tracks, {c: -b for c, b in by.items()})
    span = back.camera.map(spans).to_numpy()
    keep = (back.frame.to_numpy() >= 0) & (back.frame.to_numpy() < span)
    return conform(back[keep], TRACKS2D)


def _track_subframe(detections, labels, residual, *, hair, n_frames, cameras, options, snap_tolerance=12.0,
                    outlier_threshold=3.0, corrections=None, progress=False, band_width=None, band_length=None):
    """The multiview tracker told each camera's sub-frame remainder (its frames' instants are the timeline's
    frames + `residual`, (C,) in frames): it looks for a point where the camera saw it, and triangulates
    what the camera saw moved back to the timeline's instant (:class:`_SubframeTracker`).

    The observations get the columns of :data:`~hairlab.tables.TRACKS2D_QUALITY` from the occlusion pass
    (:func:`~hairlab.track.observation_quality`) told the same remainders: what hides what in a camera's
    view is predicted from the 3D points interpolated to that camera's own instants.
    """
    from .track import observation_quality, seeds_from_labels

    seeds = seeds_from_labels(labels, detections, hair.stripe_colors, snap_tolerance)
    trk = _SubframeTracker(detections, seeds, cameras, points=hair.points, stripe_colors=hair.stripe_colors,
                           n_frames=n_frames, gate=options.gate, refine_gate=options.refine_gate,
                           threshold=outlier_threshold, spacing=hair.stripe_spacing, corrections=corrections)
    trk.residual = np.asarray(residual, dtype=np.float64)
    trk.run(progress=progress)
    quality = {k: v for k, v in (("band_width", band_width), ("band_length", band_length)) if v is not None}
    return observation_quality(trk.tracks(), cameras, hair=hair, n_frames=n_frames, options=options,
                               outlier_threshold=outlier_threshold, offsets=dict(zip(cameras.names, trk.residual)),
                               **quality)


def _subframe_tracker_class():
    from .track.multiview import MultiviewTracker

    class SubframeTracker(MultiviewTracker):
        """:class:`~hairlab.track.MultiviewTracker` whose cameras each see their frames `residual` frames
        after the timeline's (within half a frame): a point's prediction is moved along its motion to the
        camera's instant before matching, the match moved back before triangulating, and the 2D tracks
        it gives are where each camera saw the points (at its own instants, as the video has them)."""

        residual: np.ndarray
        _vel = None
        _last: dict | None = None

        def _shift(self, ci, X):
            """(M, 2): the image motion of X over camera ci's remainder (0 without a velocity)."""
            r = self.residual[ci]
            if self._vel is None or r == 0:
                d = np.zeros((len(X), 2))
            else:
                cam = self.cameras.cameras[ci]
                d = cam.project(X + r * self._vel) - cam.project(X)
                d = np.where(np.isfinite(d), d, 0.0)
            if self._last is None:
                self._last = {}
            self._last[ci] = d  # what this match moved camera ci's views by (for the user's points, _hold)
            return d

        def _hold(self, obs, status, conf, f):
            """The user's points, clicked at the camera's instant, moved back to the frame's (as matches are)."""
            super()._hold(obs, status, conf, f)
            if not self._last:
                return
            for ci in range(self.C):
                d = self._last.get(ci)
                user = np.isin(status[ci], ("labelled", "corrected")) & np.isfinite(obs[ci]).all(axis=-1)
                if d is not None and user.any():
                    obs[ci, user] -= d[user]

        def _step(self, f, prev, prev2, lost_for):
            # The motion over the remainder comes from the two frames before, triangulated from what the
            # cameras saw (unmoved), not from the tracker's state: the state is triangulated from views
            # moved by this very motion, and a velocity taken from it feeds its own error back frame after
            # frame (an oscillation that grows when the remainders lean one way), and carries any
            # disturbance, such as a dropped frame, on for ever. From the views as seen, it is a function
            # of the matches of the last frames only.
            if getattr(self, "Xraw", None) is None:
                self.Xraw = np.full((self.n_frames, self.M, 3), np.nan)
            self._vel = None
            if f - 2 >= self.start:
                vel = self.Xraw[f - 1] - self.Xraw[f - 2]
                self._vel = np.where(np.isfinite(vel), vel, 0.0)
            self._last = None
            out = super()._step(f, prev, prev2, lost_for)
            # the tracks as each camera saw them: a match is its detection, a predicted point moved to the
            # camera's instant, the user's points exactly where they were clicked
            self._snap_tracked(f)
            X = np.where(np.isfinite(self.X[f]), self.X[f], 0.0)
            for ci in range(self.C):
                moved = self.status[f, ci] == "predicted"
                if moved.any():
                    self.xs[f, ci, moved] += self._shift(ci, X)[moved]
            self._restore_user(f)
            seen = np.isin(self.status[f], ("tracked", "labelled", "corrected"))
            self.Xraw[f] = self._triangulate(self.cameras, np.where(seen[..., None], self.xs[f], np.nan),
                                             threshold=self.threshold)[0]
            return out

        def _snap_tracked(self, f):
            """A tracked view is its detection: the one nearest where the moved-back match puts it."""
            for ci, name in enumerate(self.names):
                tracked = self.status[f, ci] == "tracked"
                if not tracked.any() or self.residual[ci] == 0:
                    continue
                d = self._last.get(ci) if self._last else None
                if d is not None:
                    self.xs[f, ci, tracked] += d[tracked]  # first guess: moved by the last match's shift
                for dye in np.unique(self.dye[tracked]):
                    sel = np.flatnonzero(tracked & (self.dye == dye))
                    dets = self.by_key.get((name, f, dye))
                    if dets is None or not len(sel):
                        continue
                    p = self.xs[f, ci, sel]
                    k = np.argmin(np.hypot(p[:, None, 0] - dets[None, :, 0], p[:, None, 1] - dets[None, :, 1]), axis=1)
                    self.xs[f, ci, sel] = dets[k]

        def _restore_user(self, f):
            if f == self.start:
                lab = np.isfinite(self.seed_obs).all(axis=-1) & (self.status[f] == "labelled")
                self.xs[f][lab] = self.seed_obs[lab]
            for ci, m, xy in self.corr.get(f, []):
                if self.status[f, ci, m] == "corrected":
                    self.xs[f, ci, m] = xy

    return SubframeTracker


class _LazyTracker:
    def __call__(self, *args, **kwargs):
        return _subframe_tracker_class()(*args, **kwargs)


_SubframeTracker = _LazyTracker()
