"""The plugin's model: the open session, the user's edits with their history, the tracks. No Qt.

The user's edits are three small tables: the first-frame names (LABELS), the stripes
marked "not visible here" (NOT_VISIBLE) and the corrections (CORRECTIONS). Every edit
(naming, accepting proposed names, removing a name, "not visible here", moving a
point, marking it lost) goes through :class:`SessionState`, which

- keeps one :class:`History` for the session, whatever camera or layer the edit came
  from, so Ctrl+Z / Ctrl+Shift+Z undo and redo any of them;
- writes the tables to ``labels/.autosave/`` at once (atomically), so a crash loses
  nothing, and to the session's own files on :meth:`SessionState.save`; opening a
  session whose autosave holds unsaved edits brings them back;
- says what changed (psygnal signals); the layers follow in :mod:`._layers`, and a
  worker retracks (:meth:`SessionState.retrack`) when corrections change, writing the
  result to ``output/tracks2d.parquet`` so a reopen shows what the user saw.

Every computation is hairlab's: :mod:`hairlab.labels` edits the tables and proposes
names, :func:`hairlab.track.make_tracker` / :meth:`~hairlab.track.MultiviewTracker.set_corrections`
retrack, :mod:`hairlab.pipeline` runs the stages.
"""

from __future__ import annotations

import logging
import threading
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from psygnal import Signal

from hairlab.errors import HairlabError
from hairlab.io import read_csv, write_csv, write_parquet
from hairlab.labels import add_correction, snap_click, unname_point
from hairlab.session import Session
from hairlab.tables import CORRECTIONS, DETECTIONS, LABELS, NOT_VISIBLE, REVIEW, TRACKS2D, conform, empty

__all__ = ["SessionState", "History", "Edits", "state_for", "forget_state", "session_of"]

log = logging.getLogger(__name__)
_STATES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def session_of(viewer) -> Path | None:
    """The session folder the viewer's layers came from (the reader records it in their metadata)."""
    for layer in viewer.layers:
        root = layer.metadata.get("hairlab_session")
        if root:
            return Path(root)
    return None


def state_for(viewer) -> "SessionState | None":
    """The one :class:`SessionState` of `viewer`'s open session (made on first use); None without a session."""
    root = session_of(viewer)
    if root is None:
        return None
    st = _STATES.get(viewer)
    if st is None or st.root != Path(root).resolve():
        st = SessionState(root)
        _STATES[viewer] = st
    return st


def forget_state(viewer) -> None:
    """Drop `viewer`'s :class:`SessionState` (its session's layers are gone): the next open reads the session
    afresh (its saved files, and any unsaved edits from the autosave)."""
    _STATES.pop(viewer, None)


@dataclass(frozen=True)
class Edits:
    """The tables the user edits, as one value (what an undo restores)."""

    labels: pd.DataFrame
    not_visible: pd.DataFrame
    corrections: pd.DataFrame


class History:
    """Undo and redo over :class:`Edits` snapshots, each with what the edit did.

    The tables are small (a few hundred rows), so a snapshot per edit is cheap and
    every kind of edit undoes the same way.

    Examples
    --------
    >>> h = History()
    >>> h.record("name s00:0 in cam0", "before")
    >>> h.undo("after")
    ('name s00:0 in cam0', 'before')
    >>> h.redo("before")
    ('name s00:0 in cam0', 'after')
    """

    def __init__(self, limit: int = 1000):
        self.limit = limit
        self._undo: list[tuple[str, object]] = []
        self._redo: list[tuple[str, object]] = []

    def record(self, what: str, before) -> None:
        """An edit described by `what` happened; `before` is the state it replaced."""
        self._undo.append((what, before))
        del self._undo[:-self.limit]
        self._redo.clear()

    def undo(self, current):
        """(what, the state to go back to), or None if there is nothing to undo."""
        if not self._undo:
            return None
        what, before = self._undo.pop()
        self._redo.append((what, current))
        return what, before

    def redo(self, current):
        """(what, the state to go forward to), or None if there is nothing to redo."""
        if not self._redo:
            return None
        what, after = self._redo.pop()
        self._undo.append((what, current))
        return what, after

    @property
    def next_undo(self) -> str | None:
        return self._undo[-1][0] if self._undo else None

    @property
    def next_redo(self) -> str | None:
        return self._redo[-1][0] if self._redo else None


class SessionState:
    """The user's edits (with their history) and the pipeline's tables of one session."""

    labels_changed = Signal()            # names or "not visible" marks changed
    corrections_changed = Signal()       # corrections changed: the tracks are to be redone
    tracks_changed = Signal(object, object)  # tracks2d changed: the frames (range, None: all), the layers'
                                             # payload if made already (_layers.tracks_payload)
    review_changed = Signal()
    saved_changed = Signal(bool)         # True: everything saved
    history_changed = Signal()

    def __init__(self, root):
        self.session = Session(root)
        self.root = self.session.root.resolve()
        self.config = self.session.config
        self.colors = self.config.hair.stripe_colors
        self.cameras = list(self.config.cameras)
        self.points = [(s, j) for s in self.colors for j in range(len(self.colors[s]))]
        self.autosave_dir = self.session.labels_path.parent / ".autosave"
        self.history = History()
        self.labels, self.not_visible, self.corrections = self._read_saved()
        self._status = None
        self.recovered = self._recover()
        self.saved = not self.recovered
        self.tracks = read_tracks(self.session)
        self.review = read_review(self.session)
        self.tracker = None
        self.generation = 0  # counts the names and outputs trackers were built on (a new one: a new tracker)
        self.tracks_version = 0  # counts the tables :attr:`tracks` has held
        self.worker_holds = None  # (root, generation, tracks_version) the worker process holds (:mod:`._worker`)
        self._det = None
        self._det_by_key = None
        self._plates: dict = {}
        self._models = None
        self._live: dict = {}  # (camera, frame) -> detections made here, while the session has none
        self._live_lock = threading.Lock()

    # -- files ---------------------------------------------------------------------------
    def _files(self) -> dict[str, Path]:
        s = self.session
        return {"labels": s.labels_path, "not_visible": s.not_visible_path, "corrections": s.corrections_path}

    def _read_saved(self) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
        out = []
        s = self.session
        for read, schema, path in ((s.labels, LABELS, s.labels_path),
                                   (self._not_visible_saved, NOT_VISIBLE, s.not_visible_path),
                                   (s.corrections, CORRECTIONS, s.corrections_path)):
            try:
                out.append(read() if path.exists() else empty(schema))
            except HairlabError as exc:  # a bad file is the user's to fix; the plugin still opens
                log.warning("%s", exc)
                out.append(empty(schema))
        return tuple(out)

    def _not_visible_saved(self) -> pd.DataFrame:
        p = self.session.not_visible_path
        return _read_table(p, NOT_VISIBLE) if p.exists() else empty(NOT_VISIBLE)

    def _recover(self) -> bool:
        """Load edits autosaved but never saved; True if there were any."""
        paths = {k: self.autosave_dir / p.name for k, p in self._files().items()}
        if not paths["labels"].exists():
            return False
        try:
            got = {k: _read_table(p, schema) if p.exists() else empty(schema)
                   for (k, p), schema in zip(paths.items(), (LABELS, NOT_VISIBLE, CORRECTIONS))}
        except (HairlabError, ValueError, KeyError) as exc:
            log.warning("%s: autosave unreadable, ignored (%s)", self.autosave_dir, exc)
            return False
        if all(_same(got[k], getattr(self, k)) for k in got):
            return False
        self.labels, self.not_visible, self.corrections = got["labels"], got["not_visible"], got["corrections"]
        log.warning("%s: recovered edits that were never saved", self.autosave_dir)
        return True

    def _autosave(self, changed=None) -> None:
        """Write the edits to the autosave folder: the tables in `changed` (default all), and any not
        written there yet (one small file per edit, not three)."""
        for k, p in self._files().items():
            path = self.autosave_dir / p.name
            if changed is None or k in changed or not path.exists():
                write_csv(getattr(self, k), path)
        self.saved = False
        self.saved_changed.emit(False)

    def save(self) -> list[Path]:
        """Write the names, "not visible" marks and corrections to the session's files (atomically);
        clears the autosave."""
        out = [_write_if_changed(getattr(self, k), p) for k, p in self._files().items()]
        for p in self._files().values():
            (self.autosave_dir / p.name).unlink(missing_ok=True)
        self.saved = True
        self.saved_changed.emit(True)
        return out

    def take_outputs(self, tracks: pd.DataFrame | None, review: pd.DataFrame, payload=None) -> None:
        """Show what the pipeline wrote (read by :func:`read_tracks`, :func:`read_review` after a run, off the
        UI thread); the tracker starts afresh."""
        self.tracks, self.review = tracks, review
        self._drop_tracker()
        self.tracks_version += 1
        self._det = self._det_by_key = self._models = None  # detection may have learnt new colour models
        self._live = {}
        self.tracks_changed.emit(None, payload)
        self.review_changed.emit()

    def tracks_outdated(self) -> bool:
        """True if ``output/tracks2d.parquet`` is older than the corrections it should reflect."""
        p = self.session.output("tracks2d")
        if self.tracks is None or not p.exists() or not len(self.corrections):
            return False
        newest = max((q.stat().st_mtime for q in (self.session.corrections_path,
                                                  self.autosave_dir / self.session.corrections_path.name)
                      if q.exists()), default=0.0)
        return newest > p.stat().st_mtime

    # -- detections ----------------------------------------------------------------------
    def detections(self) -> pd.DataFrame | None:
        """``output/detections.parquet``, read once; None before detection ran."""
        if self._det is None:
            p = self.session.output("detections")
            if not p.exists():
                return None
            self._det = pd.read_parquet(p)
            self._det_by_key = {k: g for k, g in self._det.groupby(["camera", "frame"], sort=False)}
        return self._det

    def frame_detections(self, camera: str, frame: int, image=None) -> pd.DataFrame:
        """Detections of one camera and frame: from the table, or, if there is none, those
        :meth:`naming_detections` made, or detected now in `image`."""
        if self.detections() is not None:
            return self._det_by_key.get((camera, int(frame)), empty(DETECTIONS))
        if (camera, int(frame)) in self._live:
            return self._live[(camera, int(frame))]
        if image is None:
            return empty(DETECTIONS)
        from hairlab.detect import background_plate, detect_frame

        from ._reader import saved_color_models

        if camera not in self._plates:  # a plate is the median of many decoded frames: once per camera
            bg = self.config.capture.background.get(camera)
            self._plates[camera] = background_plate(self.session.path(bg)) if bg else None
        if self._models is None:
            self._models = saved_color_models(self.session)
        return detect_frame(np.asarray(image), background=self._plates[camera], options=self.config.detect,
                            frame=int(frame), camera=camera, color_model=self._models.get(camera))

    def naming_detections(self, frame: int) -> pd.DataFrame:
        """Every camera's detections at `frame` (DETECTIONS rows): from the table, or, before detection
        ran, detected here once per frame (with the plates and colour models detect would use), so that a
        click on a fresh recording proposes the rest of its strand. Slow the first time (a worker's job);
        threads asking at once wait for one detection."""
        if self.detections() is not None:
            d = self.detections()
            return d[d.frame == int(frame)]
        from hairlab.video import VideoReader

        with self._live_lock:
            for cam in self.cameras:
                if (cam, int(frame)) not in self._live:
                    with VideoReader(self.session.video_path(cam)) as reader:
                        image = reader.read(int(frame))  # its own decoder: napari's stays where it is
                    self._live[(cam, int(frame))] = self.frame_detections(cam, frame, image)
        parts = [self._live[(c, int(frame))] for c in self.cameras]
        return conform(pd.concat(parts, ignore_index=True), DETECTIONS) if parts else empty(DETECTIONS)

    def has_naming_detections(self, frame: int) -> bool:
        """Whether :meth:`naming_detections` of `frame` is at hand (no detection to wait for)."""
        return self.detections() is not None or all((c, int(frame)) in self._live for c in self.cameras)

    def naming_frame(self) -> int:
        """The frame names are given in: that of the names so far, else the first (tracking starts there)."""
        return int(self.labels.frame.min()) if len(self.labels) else 0

    # -- edits ---------------------------------------------------------------------------
    def edits(self) -> Edits:
        return Edits(self.labels, self.not_visible, self.corrections)

    def _apply(self, what: str, new: Edits, *, record: bool = True) -> None:
        """Make `new` the edits (recorded for undo as `what`), autosave, and say what changed."""
        old = self.edits()
        if record:
            self.history.record(what, old)
        self.labels, self.not_visible, self.corrections = new.labels, new.not_visible, new.corrections
        self._status = None
        self._autosave({k for k in self._files() if getattr(old, k) is not getattr(new, k)})
        if not (_same(old.labels, new.labels) and _same(old.not_visible, new.not_visible)):
            self._drop_tracker()  # its seeds changed
            self.labels_changed.emit()
        if not _same(old.corrections, new.corrections):
            self.corrections_changed.emit()
        self.history_changed.emit()

    def snap(self, camera: str, frame: int, x: float, y: float, strand: str, stripe: int, *, image=None,
             tolerance: float | None = None) -> tuple[float, float, bool]:
        """(`x`, `y`) moved onto the nearest detected stripe of the point's dye within `tolerance`
        (default ``[labels] snap_tolerance``), and whether it moved."""
        tol = self.config.labels.snap_tolerance if tolerance is None else tolerance
        return snap_click(x, y, self.frame_detections(camera, frame, image), color=self.colors[strand][int(stripe)],
                          tolerance=tol)

    def name(self, camera: str, frame: int, x: float, y: float, strand: str, stripe: int, *,
             image=None, exact: bool = False) -> tuple[float, float, bool]:
        """Name (`strand`, `stripe`) at a click in `camera`, snapped to a stripe of its dye unless `exact`.

        Returns the position used and whether it snapped. One undoable edit.
        """
        sx, sy, snapped = (float(x), float(y), False) if exact else self.snap(camera, frame, x, y, strand, stripe,
                                                                             image=image)
        self.name_many(pd.DataFrame([{"camera": camera, "frame": int(frame), "strand": strand,
                                      "stripe": int(stripe), "x": sx, "y": sy}]),
                       what=f"name {strand}:{stripe} in {camera}")
        return sx, sy, snapped

    def name_many(self, rows: pd.DataFrame, *, what: str) -> None:
        """Name several points at once (LABELS rows; x, y NaN = "not visible here"). One undoable edit."""
        rows = conform(rows[list(LABELS)], LABELS)  # a proposal's diagnostics (support) are not the user's
        keys = set(zip(rows.camera, rows.strand, rows.stripe))  # each point now named, or not visible, anew
        seen = rows.x.notna() & rows.y.notna()

        def rest(t):
            return t[[k not in keys for k in zip(t.camera, t.strand, t.stripe)]] if len(t) else t

        lab = conform(pd.concat([rest(self.labels), rows[seen]], ignore_index=True)
                      .sort_values(["camera", "strand", "stripe"], kind="stable"), LABELS)
        nv = conform(pd.concat([rest(self.not_visible), rows.loc[~seen, list(NOT_VISIBLE)]], ignore_index=True),
                     NOT_VISIBLE)
        self._apply(what, Edits(lab, nv, self.corrections))

    def unname(self, camera: str, strand: str, stripe: int) -> bool:
        """Remove the name (or "not visible" mark) of a point in `camera`; False if it had none."""
        key = dict(camera=camera, strand=strand, stripe=int(stripe))
        lab, nv = unname_point(self.labels, **key), _without(self.not_visible, **key)
        if len(lab) == len(self.labels) and len(nv) == len(self.not_visible):
            return False
        self._apply(f"remove the name of {strand}:{stripe} in {camera}", Edits(lab, nv, self.corrections))
        return True

    def mark_not_visible(self, camera: str, strand: str, stripe: int) -> None:
        """Say `camera` cannot see (`strand`, `stripe`) in the first frame (its name there goes)."""
        self.name_many(pd.DataFrame([{"camera": camera, "frame": self.naming_frame(), "strand": strand,
                                      "stripe": int(stripe), "x": np.nan, "y": np.nan}]),
                       what=f"{strand}:{stripe} not visible in {camera}")

    def status(self, camera: str) -> dict[tuple[str, int], str]:
        """(strand, stripe) -> "named" or "not visible" in `camera` (points with neither are left out)."""
        if self._status is None:  # one pass over the small tables per edit, not one per question
            out: dict = {c: {} for c in self.cameras}
            for table, mark in ((self.not_visible, "not visible"), (self.labels, "named")):
                for c, s, j in zip(table.camera.astype(str), table.strand.astype(str), table.stripe):
                    out.setdefault(c, {})[(s, int(j))] = mark
            self._status = out
        return self._status.get(camera, {})

    def progress(self, camera: str) -> tuple[int, int, int]:
        """(named, not visible, total) points in `camera`."""
        st = list(self.status(camera).values())
        return st.count("named"), st.count("not visible"), len(self.points)

    def complete_cameras(self) -> list[str]:
        """Cameras whose every point is named or marked not visible, with at least one name."""
        return [c for c in self.cameras if (p := self.progress(c))[0] and p[0] + p[1] == p[2]]

    def correct(self, rows: list[dict], *, what: str | None = None) -> pd.DataFrame:
        """Record corrections (dicts of camera, frame, strand, stripe and x, y or lost); one undoable edit."""
        cor = self.corrections
        for r in rows:
            cor = add_correction(cor, **r)
        what = what or ", ".join(f"{'lose' if r.get('lost') else 'move'} {r['strand']}:{r['stripe']} in "
                                 f"{r['camera']} frame {r['frame']}" for r in rows)
        self._apply(what, Edits(self.labels, self.not_visible, cor))
        return conform(pd.DataFrame([{"x": np.nan, "y": np.nan, "lost": False, **r} for r in rows]), CORRECTIONS)

    def undo(self) -> str | None:
        """Undo the last edit; returns what it was (None if there was none)."""
        got = self.history.undo(self.edits())
        if got is None:
            return None
        self._apply(got[0], got[1], record=False)
        return got[0]

    def redo(self) -> str | None:
        """Redo the last undone edit; returns what it was (None if there was none)."""
        got = self.history.redo(self.edits())
        if got is None:
            return None
        self._apply(got[0], got[1], record=False)
        return got[0]

    # -- tracking ------------------------------------------------------------------------
    def retrack(self, corrections: pd.DataFrame | None = None, *, layout=None) -> tuple[pd.DataFrame, range | None,
                                                                                       dict | None]:
        """Retrack with `corrections` (default: the current ones) and write the result; run it off the UI thread.

        The first call builds and runs the tracker on the current names and every
        correction (about a second per camera for 60 frames); later calls retrack
        only the frames whose corrections differ from the last call's
        (:meth:`~hairlab.track.MultiviewTracker.set_corrections`: added, moved and
        taken back alike). The whole table is written to ``output/tracks2d.parquet``
        (atomically), so what the user sees is what is on disk. The tracker lives in
        hairlab's worker process (:mod:`._worker`), so that its work never holds the
        GIL the UI thread needs to draw; the tables are the same as in this thread's
        (``_worker.enabled = False``, or where no process can be started).

        Parameters
        ----------
        corrections : pandas.DataFrame, optional
            CORRECTIONS rows; default: :attr:`corrections`.
        layout : convert.Layout, optional
            The viewer's layout: with it, the layers' payload
            (:func:`._layers.tracks_payload`) is made too, off the UI thread.

        Returns
        -------
        tracks : pandas.DataFrame
            The whole TRACKS2D table after the retrack.
        frames : range or None
            The frames that changed (None: all).
        payload : dict or None
            What the layers need to show `tracks` (None without `layout`).
        """
        corrections = self.corrections if corrections is None else corrections
        if self.detections() is None:
            raise HairlabError(self.session.output("detections"), "no detections yet: run detect first")
        from . import _worker

        if _worker.enabled:
            try:
                return _worker.retrack(self, corrections, layout)
            except _worker.Unavailable as exc:  # no worker process here: retrack in this thread
                log.warning("retracking in this process: %s", exc)
                _worker.enabled = False
        trk, generation = self.tracker, self.generation  # the UI thread may drop it meanwhile (new names)
        tracks, frames, trk = retrack_tables(self.session, self.detections(), self.labels, self.tracks, trk,
                                             corrections)
        if self.generation == generation:  # else it was built on names that are gone
            self.tracker = trk
        payload = None
        if layout is not None:
            from ._layers import tracks_payload

            payload = tracks_payload(tracks, layout, self.points, self.colors)
        return tracks, frames, payload

    def set_tracks(self, tracks: pd.DataFrame, frames: range | None, payload=None) -> None:
        """Take the retracked table (from :meth:`retrack`), and say which frames changed."""
        self.tracks = tracks
        self.tracks_version += 1
        self.tracks_changed.emit(frames, payload)

    def _drop_tracker(self) -> None:
        self.tracker = None
        self.generation += 1


def _track_options(session: Session, corrections: pd.DataFrame) -> dict:
    """The options of the pipeline's track stage (hairlab.pipeline.run_track)."""
    cfg = session.config
    return dict(hair=cfg.hair, n_frames=session.n_frames, cameras=session.calibration, options=cfg.track,
                snap_tolerance=cfg.labels.snap_tolerance, outlier_threshold=cfg.triangulate.outlier_threshold,
                corrections=corrections)


def build_tracker(session: Session, detections: pd.DataFrame, labels: pd.DataFrame, corrections: pd.DataFrame):
    """A tracker of `session` built on `labels` and run over the take, ready for
    :meth:`~hairlab.track.MultiviewTracker.set_corrections`; None if the session's tracker
    method is not incremental (each retrack then tracks the whole take)."""
    from hairlab import registry
    from hairlab.track import make_tracker

    if not registry.method("tracker", session.config.track.method).flag("incremental"):
        return None
    tracker = make_tracker(detections, labels, **_track_options(session, corrections))
    tracker.run()
    return tracker


def retrack_tables(session: Session, detections: pd.DataFrame, labels: pd.DataFrame, tracks: pd.DataFrame | None,
                   tracker, corrections: pd.DataFrame) -> tuple[pd.DataFrame, range | None, object]:
    """Retrack `session` with `corrections`, starting from `tracker` (None: build one on `labels`), and write
    ``output/tracks2d.parquet``: what :meth:`SessionState.retrack` does, in whichever process holds the tracker.

    Returns the whole TRACKS2D table, the frames that changed (None: all) and the tracker to keep.
    """
    from hairlab.track import observation_quality, track

    cfg = session.config
    if tracker is None:
        tracker = build_tracker(session, detections, labels, corrections)
        rows = tracker.tracks() if tracker is not None else track(detections, labels,
                                                                  **_track_options(session, corrections))
        frames = None
    else:
        rows = tracker.set_corrections(corrections)
        frames = range(int(rows.frame.min()), int(rows.frame.max()) + 1) if len(rows) else range(0)
    tracks = _merge_tracks(tracks, rows, frames)
    if frames is None or len(frames):
        # what other strands hide of each band (tracks2d dx, dy, weight, flag), over the whole take as the
        # pipeline's track stage does it (hairlab.track.track)
        tracks = observation_quality(tracks[list(TRACKS2D)], session.calibration, hair=cfg.hair,
                                     n_frames=session.n_frames, options=cfg.track,
                                     band_width=cfg.agreement.width, band_length=cfg.agreement.band_length,
                                     outlier_threshold=cfg.triangulate.outlier_threshold)
        write_parquet(tracks, session.output("tracks2d"))
    return tracks, frames, tracker


def read_tracks(session: Session) -> pd.DataFrame | None:
    """``output/tracks2d.parquet``, or None before tracking."""
    p = session.output("tracks2d")
    return conform(pd.read_parquet(p), TRACKS2D) if p.exists() else None


def read_review(session: Session) -> pd.DataFrame:
    """``output/review.csv``, or an empty REVIEW table."""
    p = session.output("review")
    return conform(read_csv(p, list(REVIEW)), REVIEW) if p.exists() else empty(REVIEW)


def _merge_tracks(tracks: pd.DataFrame | None, rows: pd.DataFrame, frames: range | None) -> pd.DataFrame:
    if frames is None or tracks is None:
        return conform(rows, TRACKS2D)
    if not len(frames):
        return tracks
    keep = tracks[~tracks.frame.isin(list(frames))]
    return conform(pd.concat([keep, rows], ignore_index=True).sort_values(["camera", "frame", "strand", "stripe"]),
                   TRACKS2D)


def _without(table: pd.DataFrame, *, camera: str, strand: str, stripe: int) -> pd.DataFrame:
    if not len(table):
        return table
    return table[~((table.camera == camera) & (table.strand == strand) & (table.stripe == int(stripe)))] \
        .reset_index(drop=True)


def _read_table(path: Path, schema: dict) -> pd.DataFrame:
    """A table the plugin wrote (autosave, not_visible.csv), typed by `schema`."""
    if not path.stat().st_size:
        return empty(schema)
    df = read_csv(path, [c for c in schema if c != "lost"])
    if not len(df):
        return empty(schema)
    if "lost" in schema:
        df = df.assign(lost=df.get("lost", False)).assign(
            lost=lambda d: d.lost.map(lambda v: str(v).strip().lower() in ("1", "true")))
    return conform(df, schema)


def _write_if_changed(df: pd.DataFrame, path: Path) -> Path:
    """Write `df` as CSV atomically, unless the file already holds exactly that (its date then tells
    the truth about when the content last changed)."""
    text = df.to_csv(index=False)
    if path.exists() and path.read_text() == text:
        return path
    from hairlab.io import write_text

    return write_text(text, path)


def _same(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    if len(a) != len(b):
        return False
    if not len(a):
        return True
    key = [c for c in ("camera", "frame", "strand", "stripe") if c in a.columns]
    a = a.sort_values(key).reset_index(drop=True)
    b = b.sort_values(key).reset_index(drop=True)
    try:
        pd.testing.assert_frame_equal(a, b, check_dtype=False)
        return True
    except AssertionError:
        return False


def drop_position(start: tuple[float, float], drop: tuple[float, float], detections: pd.DataFrame, *, color: str,
                  tolerance: float, exact: bool = False) -> tuple[float, float, str]:
    """Where a point dragged from `start` to `drop` (pixels x, y) lands, and what happened, in words.

    It snaps to a detection of its dye only if one lies within `tolerance` and within
    half the drag's length of the drop: so a short nudge is kept as the user made it,
    never pulled back onto the stripe it came from, while a long drag that lands near a
    stripe lands on it. `exact` (the modifier key) places it where dropped.

    Examples
    --------
    >>> from hairlab.tables import DETECTIONS, conform
    >>> det = conform(pd.DataFrame({"camera": ["c"], "frame": [0], "x": [10.0], "y": [10.0], "area": [30],
    ...                             "color": ["red"]}), DETECTIONS)
    >>> drop_position((10.0, 10.0), (15.0, 10.0), det, color="red", tolerance=12.0)[:2]  # a 5 px nudge stays
    (15.0, 10.0)
    >>> drop_position((40.0, 10.0), (12.0, 11.0), det, color="red", tolerance=12.0)[:2]  # a long drag snaps
    (10.0, 10.0)
    """
    length = float(np.hypot(drop[0] - start[0], drop[1] - start[1]))
    if exact:
        return float(drop[0]), float(drop[1]), "placed exactly where dropped"
    radius = min(float(tolerance), 0.5 * length)
    x, y, snapped = snap_click(drop[0], drop[1], detections, color=color, tolerance=radius)
    if snapped:
        return x, y, f"onto the {color} stripe {np.hypot(x - drop[0], y - drop[1]):.1f} px from the drop"
    return x, y, f"where dropped (no {color} stripe within {radius:.1f} px of the drop)"
