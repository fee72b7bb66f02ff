"""What the widgets of one viewer share: the open session, the user's edits, the tracks, the tracker.

The edits (first-frame names and corrections) live here, are written to
``labels/.autosave/`` after every change (atomically, so a crash loses nothing), and
go to the session's real files (``labels/first_frame.csv``, ``labels/corrections.csv``)
on :meth:`SessionState.save`. Opening a session whose autosave holds edits that were
never saved brings them back.

Every computation is hairlab's: :mod:`hairlab.labels` edits the tables,
:func:`hairlab.track.make_tracker` / :meth:`~hairlab.track.MultiviewTracker.correct`
retrack, :mod:`hairlab.pipeline` runs the stages. This module only keeps the state and
says when it changed (psygnal signals); the layers follow in :mod:`._layers`.
"""

from __future__ import annotations

import contextlib
import logging
import weakref
from pathlib import Path

import numpy as np
import pandas as pd
from psygnal import Signal

from hairlab.errors import HairlabError
from hairlab.io import read_csv, write_csv
from hairlab.labels import add_correction, name_point, snap_click, unname_point
from hairlab.session import Session
from hairlab.tables import CORRECTIONS, DETECTIONS, LABELS, REVIEW, TRACKS2D, conform, empty

from ._reader import saved_labels

__all__ = ["SessionState", "state_for"]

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
    if st is None or st.root != root:
        from . import _layers

        st = SessionState(root)
        _STATES[viewer] = st
        ref = weakref.ref(viewer)

        def labels_changed():
            if ref() is not None:
                _layers.refresh_labels(ref(), st)

        def tracks_changed(frames):
            if ref() is not None:
                _layers.refresh_tracks(ref(), st, guard=st.updating_layers)

        st.labels_changed.connect(labels_changed)
        st.tracks_changed.connect(tracks_changed)
        _layers.follow_view(viewer)
        if st.recovered:  # the layers came from the saved files: show the recovered edits
            labels_changed()
    return st


class SessionState:
    """The user's edits and the pipeline's tables of one session."""

    labels_changed = Signal()            # first-frame names changed
    tracks_changed = Signal(object)      # tracks2d changed: the frames (range) or None for all
    review_changed = Signal()
    saved_changed = Signal(bool)         # True: everything saved

    def __init__(self, root):
        self.session = Session(root)
        self.root = self.session.root
        self.config = self.session.config
        self.colors = self.config.hair.stripe_colors
        self.points = [(s, j) for s in self.colors for j in range(len(self.colors[s]))]
        self.autosave_dir = self.session.labels_path.parent / ".autosave"
        self.labels = saved_labels(self.session)
        try:
            self.corrections = self.session.corrections()
        except HairlabError as exc:
            log.warning("%s", exc)
            self.corrections = empty(CORRECTIONS)
        self.recovered = self._recover()
        self.saved = not self.recovered
        self.tracks = self._read_tracks()
        self.review = self._read_review()
        self.tracker = None
        self._det = None
        self._det_by_key = None
        self._plates: dict = {}
        self._models = None
        self.updating = False  # True while layers are being refilled from the state (not user edits)

    @contextlib.contextmanager
    def updating_layers(self):
        self.updating = True
        try:
            yield
        finally:
            self.updating = False

    # -- files ---------------------------------------------------------------------------
    def _autosave_paths(self) -> tuple[Path, Path]:
        return self.autosave_dir / "first_frame.csv", self.autosave_dir / "corrections.csv"

    def _recover(self) -> bool:
        """Load edits autosaved but never saved; True if there were any."""
        lab_p, cor_p = self._autosave_paths()
        if not lab_p.exists():
            return False
        try:
            lab = conform(read_csv(lab_p, list(LABELS)), LABELS) if lab_p.stat().st_size else empty(LABELS)
            cor = read_csv(cor_p, list(CORRECTIONS)) if cor_p.exists() else empty(CORRECTIONS)
            cor = conform(cor.assign(lost=cor.lost.map(lambda v: str(v).strip().lower() in ("1", "true"))),
                          CORRECTIONS) if len(cor) else empty(CORRECTIONS)
        except (HairlabError, ValueError, KeyError) as exc:
            log.warning("%s: autosave unreadable, ignored (%s)", self.autosave_dir, exc)
            return False
        if _same(lab, self.labels) and _same(cor, self.corrections):
            return False
        self.labels, self.corrections = lab, cor
        log.warning("%s: recovered edits that were never saved", self.autosave_dir)
        return True

    def _autosave(self) -> None:
        lab_p, cor_p = self._autosave_paths()
        write_csv(self.labels, lab_p)
        write_csv(self.corrections, cor_p)
        self.saved = False
        self.saved_changed.emit(False)

    def save(self) -> list[Path]:
        """Write the names and corrections to the session's files (atomically); clears the autosave."""
        out = [_write_if_changed(self.labels, self.session.labels_path),
               _write_if_changed(self.corrections, self.session.corrections_path)]
        for p in self._autosave_paths():
            p.unlink(missing_ok=True)
        self.saved = True
        self.saved_changed.emit(True)
        return out

    def _read_tracks(self) -> pd.DataFrame | None:
        p = self.session.output("tracks2d")
        return conform(pd.read_parquet(p), TRACKS2D) if p.exists() else None

    def _read_review(self) -> pd.DataFrame:
        p = self.session.output_dir / "review.csv"
        if not p.exists():
            return empty(REVIEW)
        return conform(read_csv(p, list(REVIEW)), REVIEW)

    def reload_outputs(self) -> None:
        """Reread what the pipeline wrote (after a run); the tracker starts afresh."""
        self.tracks = self._read_tracks()
        self.review = self._read_review()
        self.tracker = None
        self._det = self._det_by_key = self._models = None  # detection may have learnt new colour models
        self.tracks_changed.emit(None)
        self.review_changed.emit()

    # -- detections ----------------------------------------------------------------------
    def detections(self) -> pd.DataFrame | None:
        """``output/detections.parquet``, read once; None before detection ran."""
        if self._det is None:
            p = self.session.output("detections")
            if not p.exists():
                return None
            self._det = pd.read_parquet(p, columns=list(DETECTIONS))
            self._det_by_key = {k: g for k, g in self._det.groupby(["camera", "frame"], sort=False)}
        return self._det

    def frame_detections(self, camera: str, frame: int, image=None) -> pd.DataFrame:
        """Detections of one camera and frame: from the table, or detected now in `image` if there is none."""
        if self.detections() is not None:
            return self._det_by_key.get((camera, int(frame)), empty(DETECTIONS))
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

    # -- naming --------------------------------------------------------------------------
    def name(self, camera: str, frame: int, x: float, y: float, strand: str, stripe: int, *,
             image=None) -> tuple[float, float, bool]:
        """Name (`strand`, `stripe`) at a click in `camera`, snapped to a stripe of its dye; autosaves.

        Returns the position used and whether it snapped.
        """
        color = self.colors[strand][int(stripe)]
        sx, sy, snapped = snap_click(x, y, self.frame_detections(camera, frame, image), color=color,
                                     tolerance=self.config.labels.snap_tolerance)
        self.labels = name_point(self.labels, camera=camera, frame=frame, strand=strand, stripe=stripe, x=sx, y=sy)
        self.tracker = None  # its seeds changed
        self._autosave()
        self.labels_changed.emit()
        return sx, sy, snapped

    def unname(self, camera: str, strand: str, stripe: int) -> None:
        self.labels = unname_point(self.labels, camera=camera, strand=strand, stripe=stripe)
        self.tracker = None
        self._autosave()
        self.labels_changed.emit()

    # -- corrections ---------------------------------------------------------------------
    def add_corrections(self, rows: list[dict]) -> pd.DataFrame:
        """Record corrections (dicts of camera, frame, strand, stripe, x, y, lost); autosaves. Returns them."""
        for r in rows:
            self.corrections = add_correction(self.corrections, **r)
        self._autosave()
        return conform(pd.DataFrame([{"x": np.nan, "y": np.nan, "lost": False, **r} for r in rows]), CORRECTIONS)

    def retrack(self, new: pd.DataFrame | None = None) -> tuple[pd.DataFrame, range | None]:
        """Apply `new` corrections (already recorded) through hairlab's tracker; heavy, run it off the UI thread.

        The first call builds and runs the tracker on the current names and every
        correction (about a second per camera for 60 frames); later calls retrack
        only the frames a correction changes (:meth:`~hairlab.track.MultiviewTracker.correct`).
        Returns the updated TRACKS2D rows and the frames they cover (None: all).
        """
        from hairlab.track import make_tracker, track

        det = self.detections()
        if det is None:
            raise HairlabError(self.session.output("detections"), "no detections yet: run detect first")
        cfg = self.config
        if cfg.track.method != "multiview":  # the paper's tracker is quick: rerun it whole
            out = track(det, self.labels, stripe_colors=self.colors, n_frames=self.session.n_frames,
                        method=cfg.track.method, snap_tolerance=cfg.labels.snap_tolerance,
                        max_distance=cfg.track.max_distance, corrections=self.corrections)
            return out, None
        if self.tracker is None or new is None:
            self.tracker = make_tracker(det, self.labels, stripe_colors=self.colors, n_frames=self.session.n_frames,
                                        cameras=self.session.calibration, snap_tolerance=cfg.labels.snap_tolerance,
                                        gate=cfg.track.gate, refine_gate=cfg.track.refine_gate,
                                        spacing=cfg.hair.stripe_spacing, corrections=self.corrections)
            self.tracker.run()
            return self.tracker.tracks(), None
        out = self.tracker.correct(new)
        frames = range(int(out.frame.min()), int(out.frame.max()) + 1) if len(out) else range(0)
        return out, frames

    def set_tracks(self, rows: pd.DataFrame, frames: range | None) -> None:
        """Take retracked rows into the tracks (all of them, or those of `frames`), and say so."""
        if frames is None or self.tracks is None:
            self.tracks = conform(rows, TRACKS2D)
        elif len(frames):
            keep = self.tracks[~self.tracks.frame.isin(list(frames))]
            self.tracks = conform(pd.concat([keep, rows], ignore_index=True)
                                  .sort_values(["camera", "frame", "strand", "stripe"]), TRACKS2D)
        self.tracks_changed.emit(frames)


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
