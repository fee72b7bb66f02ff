"""Cameras' time offsets found from the hair itself (``hairlab sync``).

The hair is tracked and triangulated on the timeline the current offsets give (none at
first): robust triangulation keeps the views that agree, the cameras in sync with the
reference. Then each camera c is placed in time against those 3D points X(t) (reference
frames, interpolated between them by :func:`hairlab.timeline.sample_in_time`):

1. a coarse search over whole frames: the median distance from the projection of X(k + d) to
   the nearest detection of its dye in c's frame k, least where c's frames are of the
   instants k + d (``max_offset`` either way);
2. a sub-frame refinement: each projected point takes the nearest detection of its dye there
   (c's 2D trajectories, named by the 3D points), and the offset is moved by Gauss-Newton
   until the trajectories and the projections of X at the instants k + offset agree (outliers,
   a swap or a miss, left out by their median absolute deviation). The residuals are vectors
   in the image, so the smoothing that interpolation does cannot pull the estimate toward
   half frames as a smallest mean distance would.

The standard error of each offset comes from that fit. The offsets are measured against the
reference camera (the first, offset 0). With the new offsets the hair is tracked and
triangulated again (more cameras agree), and so on until the offsets change by less than
0.01 frame (:func:`sync_session`, at most ``rounds`` times). This needs the reference and at
least one other camera within about half a frame of each other at the start, so that there
are 3D points to begin from.

Qt-free: the CLI (``hairlab sync``) and the napari dock call :func:`sync_session`.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from .timeline import align_tracks, sample_in_time

__all__ = ["SyncResult", "estimate_offsets", "sync_session", "write_offsets", "plot_sync", "points_on_timeline",
           "open_for_sync", "SYNC_ROUNDS"]

#: rounds of track, triangulate, estimate in :func:`sync_session` (it stops sooner when the offsets settle)
SYNC_ROUNDS = 10


@dataclass
class SyncResult:
    """Estimated offsets: camera -> frames against the reference, their uncertainty, and the evidence."""

    reference: str
    offsets: dict[str, float]
    uncertainty: dict[str, float]
    #: camera, coarse (whole frames), offset, uncertainty, samples (matched points used), error (px, median)
    cameras: pd.DataFrame
    #: camera, offset, error (px), kind: each camera's median reprojection error against its offset (the
    #: plot): "coarse" (whole frames: to the nearest detection of the dye) and "fine" (near the estimate:
    #: to the camera's matched trajectories)
    curves: pd.DataFrame = field(default_factory=pd.DataFrame)
    rounds: int = 1

    def table(self) -> pd.DataFrame:
        """camera, offset, uncertainty (frames), as ``hairlab sync`` prints them."""
        return pd.DataFrame({"camera": list(self.offsets), "offset": list(self.offsets.values()),
                             "uncertainty": [self.uncertainty[c] for c in self.offsets]})

    def lines(self) -> list[str]:
        """One line per camera: ``cam3     +2.401 +- 0.012 frames``."""
        out = []
        notes = dict(zip(self.cameras.camera, self.cameras.note)) if "note" in self.cameras else {}
        for c, v in self.offsets.items():
            if not np.isfinite(v):
                out.append(f"{c:<8}      nan  (not estimated: {notes.get(c) or 'too few points matched'})")
                continue
            note = "  (reference)" if c == self.reference else ""
            out.append(f"{c:<8} {v:+8.3f} +- {self.uncertainty[c]:.3f} frames{note}")
        return out


def _points_array(points3d: pd.DataFrame, points: pd.MultiIndex, n_frames: int) -> np.ndarray:
    """(F, M, 3) measured 3D points (NaN where not measured)."""
    X = np.full((n_frames, len(points), 3), np.nan)
    p = points3d[(points3d.status == "measured") & (points3d.frame >= 0) & (points3d.frame < n_frames)]
    m = points.get_indexer(pd.MultiIndex.from_frame(p[["strand", "stripe"]]))
    ok = m >= 0
    X[p.frame.to_numpy()[ok], m[ok]] = p[["x", "y", "z"]].to_numpy(dtype=np.float64)[ok]
    return X


def _project(cam, X: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 2) pixels (NaN stays NaN)."""
    shape = X.shape[:-1]
    flat = X.reshape(-1, 3)
    out = np.full((len(flat), 2), np.nan)
    ok = np.isfinite(flat).all(axis=1)
    if ok.any():
        out[ok] = cam.project(flat[ok])
    return out.reshape(shape + (2,))


def _nearest(trees: dict, frames: np.ndarray, P: np.ndarray, dye: np.ndarray, radius: float = np.inf):
    """For P (T, M, 2) at c's frames `frames` (T,): (T, M) distance to and (T, M, 2) position of the nearest
    detection of each point's dye in that frame (inf / NaN if none within `radius`)."""
    T, M = P.shape[:2]
    dist = np.full((T, M), np.inf)
    pos = np.full((T, M, 2), np.nan)
    for t, k in enumerate(frames):
        for color in np.unique(dye):
            tree = trees.get((int(k), color))
            sel = np.flatnonzero((dye == color) & np.isfinite(P[t, :, 0]))
            if tree is None or not len(sel):
                continue
            d, j = tree[0].query(P[t, sel], distance_upper_bound=radius)
            hit = np.isfinite(d)
            dist[t, sel[hit]] = d[hit]
            pos[t, sel[hit]] = tree[1][j[hit]]
    return dist, pos


def _one_camera(cam, X: np.ndarray, det: pd.DataFrame, dye: np.ndarray, *, max_offset: float, min_samples: int):
    """One camera's offset against the timeline of X: (coarse, offset, sigma, samples, error px, curve rows),
    or why it was not estimated (a str)."""
    F = len(X)
    trees = {}
    for (k, color), g in det.groupby(["frame", "color"]):
        xy = g[["x", "y"]].to_numpy(dtype=np.float64)
        trees[(int(k), str(color))] = (cKDTree(xy), xy)
    frames = np.array(sorted({k for k, _ in trees}), dtype=np.int64)
    if not len(frames):
        return "no detections"
    P_all = _project(cam, X)  # (F, M, 2) at the reference frames
    curve = []
    best = None
    for d in range(-int(np.floor(max_offset)), int(np.floor(max_offset)) + 1):
        ref = frames + d
        ok = (ref >= 0) & (ref < F)
        if not ok.any():
            continue
        dist, _ = _nearest(trees, frames[ok], P_all[ref[ok]], dye)
        dist = dist[np.isfinite(dist)]
        if len(dist) < min_samples:
            continue
        e = float(np.median(dist))
        curve.append((float(d), e, "coarse"))
        if best is None or e < best[1]:
            best = (d, e)
    if best is None:
        return "too few points matched"
    coarse, e0 = best
    delta = float(coarse)
    # c's frames whose instants stay inside the timeline within 1.5 frames of the coarse offset
    k = frames[(frames + coarse >= 1.5) & (frames + coarse <= F - 2.5)]
    radius = max(3.0 * e0, 4.0)
    sigma, n, err, xy = np.inf, 0, e0, None
    h = 0.05
    for it in range(12):
        P = _project(cam, sample_in_time(X, k + delta))
        if it % 3 == 0:  # c's trajectories: each projected point's nearest detection of its dye
            _, xy = _nearest(trees, k, P, dye, radius)
        ahead, behind = sample_in_time(X, k + delta + h), sample_in_time(X, k + delta - h)
        dP = (_project(cam, ahead) - _project(cam, behind)) / (2 * h)
        r = xy - P
        good = np.isfinite(r).all(axis=-1) & np.isfinite(dP).all(axis=-1)
        r, g, tk = r[good], dP[good], np.nonzero(good)[0]
        if len(r) < min_samples:
            return "too few points matched"
        norm = np.hypot(r[:, 0], r[:, 1])
        mad = 1.4826 * np.median(np.abs(norm - np.median(norm)))
        keep = norm <= np.median(norm) + max(3 * mad, 0.5)
        r, g, tk = r[keep], g[keep], tk[keep]
        gg = float(np.sum(g * g))
        n = len(r)
        if n < min_samples or gg <= 0:
            return "too few points matched"
        step = float(np.clip(np.sum(g * r) / gg, -0.5, 0.5))
        delta += step
        res = r - g * step
        sigma = _bootstrap_sigma(g, res, tk, len(k))
        err = float(np.median(np.hypot(res[:, 0], res[:, 1])))
        if it % 3 == 2:
            radius = max(4.0 * err, 3.0)
            if abs(step) < 1e-4:
                break
    if abs(delta - coarse) > 1.5:  # wandered off the coarse minimum: not trusted
        return "the sub-frame fit did not settle near the whole-frame one"
    if abs(delta) > max_offset:  # the searched range is a limit: the refinement may not leave it
        return f"its best offset {delta:+.2f} lies outside the searched +-{max_offset:g} frames"
    # the fine curve: the matched trajectories against the projections at offsets near the estimate
    for d in np.arange(delta - 1, delta + 1 + 1e-9, 0.02):
        tt = k + d
        inside = (tt >= 0) & (tt <= F - 1)
        P = _project(cam, sample_in_time(X, tt[inside]))
        e = np.hypot(*(xy[inside] - P).transpose(2, 0, 1))
        e = e[np.isfinite(e)]
        if len(e) >= min_samples:
            curve.append((float(d), float(np.median(e)), "fine"))
    return coarse, delta, sigma, n, err, curve


def _bootstrap_sigma(g: np.ndarray, res: np.ndarray, frame: np.ndarray, n_frames: int, *, block: int = 4,
                     draws: int = 400) -> float:
    """Standard error of the sub-frame step ``sum(g . res) / sum(g . g)`` by a block bootstrap over frames.

    The residuals of one frame are not independent (its 3D points share their errors, a strand's
    points theirs), nor are those of neighbouring frames (the motion's errors are smooth in time):
    the textbook ``sqrt(sum res^2 / (2n - 1) / sum g^2)`` counts every point as a separate measurement
    and came out up to 5x below the true errors. Resampling runs of `block` frames keeps what is
    shared within them.
    """
    nb = max(int(np.ceil(n_frames / block)), 1)
    b = np.minimum(frame // block, nb - 1)
    sgr = np.bincount(b, weights=np.sum(g * res, axis=-1), minlength=nb)
    sgg = np.bincount(b, weights=np.sum(g * g, axis=-1), minlength=nb)
    used = sgg > 0
    sgr, sgg = sgr[used], sgg[used]
    if len(sgg) < 2:
        return np.inf
    rng = np.random.default_rng(0)  # the same figures every run
    w = rng.multinomial(len(sgg), np.full(len(sgg), 1.0 / len(sgg)), size=draws).astype(np.float64)
    den = w @ sgg
    steps = (w @ sgr)[den > 0] / den[den > 0]
    return float(np.std(steps, ddof=1)) if len(steps) > 1 else np.inf


def estimate_offsets(points3d: pd.DataFrame, detections: pd.DataFrame, cameras, *, hair, n_frames: int,
                     max_offset: float = 8.0, min_samples: int = 100, progress=None) -> SyncResult:
    """Each camera's time offset against the timeline of `points3d` (whose frame 0 is the reference's).

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D` (its ``"measured"`` points are used).
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` in each camera's own frames.
    cameras : CameraGroup
        The calibration; its first camera is the reference (offset 0).
    hair : HairConfig
        The strands and their dyes.
    n_frames : int
        Frames of `points3d`'s timeline.
    max_offset : float
        Largest offset searched (frames, either way): a limit, a camera whose best offset lies
        outside it is not estimated (NaN).
    min_samples : int
        A camera's offset is estimated from at least this many matched points.
    progress : callable, optional
        ``progress(done, total)`` after each camera.

    Returns
    -------
    SyncResult
        Offsets in frames (a camera's frame i is the reference's instant i + offset; the
        reference's own estimate is subtracted from all), with standard errors; NaN for a
        camera too few points matched.
    """
    if max_offset <= 0:
        raise ValueError(f"max_offset: expected > 0 frames, got {max_offset}")
    points = hair.points
    dye = np.array([hair.stripe_colors[s][j] for s, j in points])
    X = _points_array(points3d, points, n_frames)
    names = cameras.names
    rows, curves = [], []
    for i, c in enumerate(names):
        got = _one_camera(cameras[c], X, detections[detections.camera == c], dye, max_offset=max_offset,
                          min_samples=min_samples)
        if isinstance(got, str):
            rows.append({"camera": c, "coarse": np.nan, "offset": np.nan, "uncertainty": np.nan, "samples": 0,
                         "error": np.nan, "note": got})
        else:
            coarse, delta, sigma, n, err, curve = got
            rows.append({"camera": c, "coarse": coarse, "offset": delta, "uncertainty": sigma, "samples": n,
                         "error": err, "note": ""})
            curves += [{"camera": c, "offset": d, "error": e, "kind": kind} for d, e, kind in curve]
        if progress is not None:
            progress(i + 1, len(names))
    table = pd.DataFrame(rows)
    curves = pd.DataFrame(curves, columns=["camera", "offset", "error", "kind"])
    ref = table.offset.iloc[0]
    if np.isfinite(ref):  # against the reference camera
        table["offset"] -= ref
        curves["offset"] -= ref
        u0 = table.uncertainty.iloc[0]
        table["uncertainty"] = np.hypot(table.uncertainty, u0)
        table.loc[0, ["offset", "uncertainty"]] = 0.0
    offsets = dict(zip(table.camera, table.offset.astype(float)))
    unc = dict(zip(table.camera, table.uncertainty.astype(float)))
    return SyncResult(names[0], offsets, unc, table, curves.sort_values(["camera", "offset"]).reset_index(drop=True))


def plot_sync(result: SyncResult):
    """A figure: each camera's reprojection error against its offset, its estimate marked."""
    from matplotlib.figure import Figure

    cams = [c for c in result.offsets if c != result.reference] or [result.reference]
    n = max(len(cams), 1)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(3.2 * cols, 2.6 * rows), constrained_layout=True)
    for k, c in enumerate(cams):
        ax = fig.add_subplot(rows, cols, k + 1)
        curves = result.curves if len(result.curves) else pd.DataFrame(columns=["camera", "offset", "error", "kind"])
        g = curves[curves.camera == c].sort_values("offset")
        coarse, fine = g[g.kind == "coarse"], g[g.kind == "fine"]
        ax.plot(coarse.offset, coarse.error, "o-", ms=3, lw=0.8, label="whole frames")
        ax.plot(fine.offset, fine.error, lw=1.2, label="sub-frame")
        if k == 0:
            ax.legend(fontsize=7)
        v = result.offsets[c]
        if np.isfinite(v):
            ax.axvline(v, color="C3", lw=0.8)
            ax.set_title(f"{c}: {v:+.3f} \u00b1 {result.uncertainty[c]:.3f}", fontsize=9)
        else:
            ax.set_title(f"{c}: not estimated", fontsize=9)
        ax.set_xlabel("offset (frames)", fontsize=8)
        ax.set_ylabel("median error (px)", fontsize=8)
        if (g.error > 0).any():
            ax.set_yscale("log")
        ax.tick_params(labelsize=7)
    fig.suptitle(f"hairlab sync: error against offset (reference {result.reference})", fontsize=10)
    return fig


def points_on_timeline(session, offsets: dict[str, float], detections: pd.DataFrame, *, progress: bool = False
                       ) -> pd.DataFrame:
    """The session's hair tracked and triangulated, in memory, with `offsets` (nothing is written):
    :func:`hairlab.timeline.track_on_timeline`, :func:`hairlab.timeline.align_tracks`, then
    :func:`hairlab.triangulate.triangulate`. Returns :data:`~hairlab.tables.POINTS3D`."""
    from .timeline import track_on_timeline
    from .triangulate import triangulate

    s = session
    cfg = s.config
    spans = {c: s.frame_span(c) for c in cfg.cameras}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # labels of an earlier instant, unsnapped clicks: said by run
        tracks = track_on_timeline(detections, s.labels(), offsets=offsets, spans=spans, corrections=s.corrections(),
                                   hair=cfg.hair, cameras=s.calibration, options=cfg.track,
                                   snap_tolerance=cfg.labels.snap_tolerance,
                                   outlier_threshold=cfg.triangulate.outlier_threshold, progress=progress)
    n = spans[cfg.cameras[0]]
    # the checks of measured points against their strand (chain lengths, two-view gate) presume cameras in
    # sync: with offsets still wrong they would leave too few points to place the cameras in time by
    options = dataclasses.replace(cfg.triangulate, chain_tolerance=0.0, two_view_gate=0.0)
    return triangulate(align_tracks(tracks, offsets, n), s.calibration, hair=cfg.hair, n_frames=n, options=options)


def sync_session(session, *, max_offset: float = 8.0, rounds: int = SYNC_ROUNDS, start: dict | None = None,
                 progress=None) -> SyncResult:
    """Estimate a session's offsets from its hair; writes nothing (:func:`write_offsets` does).

    Rounds of: track and triangulate with the offsets so far (`start`, else none: all cameras in
    sync), then :func:`estimate_offsets`; until no offset changes by more than 0.01 frame, or
    `rounds`. Runs the detect stage first if ``output/detections.parquet`` is missing.

    Parameters
    ----------
    session : path-like or Session
    max_offset : float
        Largest offset searched (frames, either way).
    rounds : int
        At most this many rounds.
    start : dict, optional
        Offsets to start from (camera -> frames).
    progress : callable, optional
        ``progress(done, total)`` (steps: each round's tracking and each camera), for a GUI's bar.

    Returns
    -------
    SyncResult
    """
    from .io import read_parquet
    from .pipeline import run_detect
    from .session import Session
    from .tables import DETECTIONS

    if rounds < 1:
        raise ValueError(f"rounds: expected >= 1, got {rounds}")
    s = session if isinstance(session, Session) else open_for_sync(session)[0]
    if not s.output("detections").exists():
        run_detect(s)
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    names = s.config.cameras
    offsets = {c: float((start or {}).get(c, 0.0)) for c in names}
    steps = rounds * (len(names) + 1)
    done = [0]

    def tick(*_):
        done[0] += 1
        if progress is not None:
            progress(done[0], steps)

    result = None
    for r in range(rounds):
        pts = points_on_timeline(s, offsets, det)
        tick()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            result = estimate_offsets(pts, det, s.calibration, hair=s.config.hair, n_frames=s.frame_span(names[0]),
                                      max_offset=max_offset, progress=tick)
        result.rounds = r + 1
        new = {c: (v if np.isfinite(v) else offsets[c]) for c, v in result.offsets.items()}
        change = max(abs(new[c] - offsets[c]) for c in names)
        offsets = new
        if change < 0.01:
            break
    if progress is not None:
        progress(steps, steps)
    return result


def open_for_sync(path) -> tuple:
    """The session to sync, and a line saying why it starts from offsets 0 (or None).

    ``hairlab check`` sends a user here when the videos differ in length and there is no
    ``[capture.offsets]``, and sync is how a broken offsets value is overwritten: in both cases the
    session is opened with every camera at offset 0 (in memory; nothing is written), not refused.
    Any other problem of the configuration is raised (:class:`~hairlab.errors.HairlabError`).
    """
    import dataclasses
    import tomllib

    from .config import config_from_dict
    from .errors import HairlabError
    from .session import Session

    try:
        s = Session(path)
        note = None
        if not s.config.capture.offsets and len({s.frame_span(c) for c in s.config.cameras}) > 1:
            note = (f"{s.config_path}: videos differ in length and there is no [capture.offsets]: "
                    f"starting from offsets 0")
    except HairlabError as exc:
        p = Path(path)
        p = p / "hairlab.toml" if p.is_dir() else p
        try:
            data = tomllib.loads(p.read_text())
        except (OSError, ValueError):
            raise exc from None
        capture = data.get("capture")
        if not isinstance(capture, dict) or "offsets" not in capture:
            raise
        del capture["offsets"]
        try:
            cfg = config_from_dict(data, p)
        except HairlabError:
            raise exc from None  # offsets are not the only problem: say the first, as everywhere
        s = Session(p, config=cfg)
        note = f"{p}: [capture.offsets] is not valid ({exc.problem}): starting from offsets 0"
    if note is not None:
        cfg = s.config
        zeros = {c: 0.0 for c in cfg.cameras[1:]}
        s.config = dataclasses.replace(cfg, capture=dataclasses.replace(cfg.capture, offsets=zeros))
    return s, note


def _decimals(uncertainty: float) -> int:
    """Decimals worth writing for an offset known within `uncertainty` frames: its first digit and one more."""
    if not np.isfinite(uncertainty) or uncertainty <= 0:
        return 4
    return int(np.clip(np.ceil(-np.log10(uncertainty)) + 1, 1, 4))


def _offsets_text(offsets: dict[str, float]) -> str:
    return "[capture.offsets]\n" + "".join(f"{c} = {v!r}\n" for c, v in offsets.items())


def write_offsets(session, offsets: dict[str, float], *, uncertainty: dict[str, float] | None = None) -> Path:
    """Write `offsets` as ``[capture.offsets]`` of the session's ``hairlab.toml`` (atomically: a temporary
    file, then a rename), validated first.

    Only the ``[capture.offsets]`` table of the file's text is replaced (or added at its end), so the
    rest of the file, comments included, stays as it was; where the offsets are written some other way
    (inline, dotted keys) the whole file is rewritten, without its comments. Each value is rounded to
    what its `uncertainty` supports (4 decimals without one) and written as 0 when it is within its
    uncertainty of 0 (a camera in sync); the reference and NaN are left out.

    Returns the path written.
    """
    import re
    import tomllib

    import tomli_w

    from .config import config_from_dict
    from .io import write_text

    path = Path(session) if not hasattr(session, "config_path") else session.config_path
    path = path / "hairlab.toml" if path.is_dir() else path
    text = path.read_text()
    data = tomllib.loads(text)
    names = list(data.get("capture", {}).get("videos", {})) or list(offsets)
    ref = names[0] if names else None
    unc = uncertainty or {}
    clean = {}
    for c, v in offsets.items():
        u = float(unc.get(c, np.nan))
        if c == ref or not np.isfinite(v):
            continue
        v = 0.0 if np.isfinite(u) and abs(v) <= u else round(float(v), _decimals(u))
        clean[c] = v + 0.0  # no -0.0
    data.setdefault("capture", {})["offsets"] = clean
    config_from_dict(data, path)  # never write a file that would not load
    # the table's text: its header up to the next table header (or the end)
    m = re.search(r"(?m)^[ \t]*\[[ \t]*capture[ \t]*\.[ \t]*offsets[ \t]*\][^\n]*\n?", text)
    if m:
        nxt = re.compile(r"(?m)^[ \t]*\[").search(text, m.end())
        end = nxt.start() if nxt else len(text)
        body = _offsets_text(clean) + ("\n" if nxt else "")
        new = text[:m.start()] + body + text[end:]
    else:
        new = text.rstrip("\n") + "\n\n" + _offsets_text(clean)
    try:
        ok = tomllib.loads(new) == data
    except tomllib.TOMLDecodeError:
        ok = False
    if not ok:  # the offsets were not a plain table of their own: rewrite the whole file
        warnings.warn(f"{path}: [capture.offsets] is not a table of its own there: the file is rewritten "
                      f"without its comments", stacklevel=2)
        new = tomli_w.dumps(data)
    return write_text(new, path)
