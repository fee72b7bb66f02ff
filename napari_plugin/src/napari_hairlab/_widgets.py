"""Thin widgets that wire napari to hairlab's API; the logic stays in hairlab.

- :class:`NamingWidget`: choose a strand and stripe (or follow "next unnamed"), click it in any
  camera; the click snaps to a detected stripe of its dye.
- :class:`ReviewWidget`: the ranked review list (``output/review.csv``); "Next problem" jumps to
  that camera and frame and selects the point.
- :class:`CorrectionWidget`: drag a tracked point, or mark it lost; hairlab retracks from there
  (:meth:`hairlab.track.MultiviewTracker.correct`) off the UI thread and the layers update.
- :class:`PipelineWidget`: run detect / track / triangulate / review / strands / export in a
  worker thread with a progress bar.
- :class:`SaveWidget`: write ``labels/first_frame.csv`` and ``labels/corrections.csv`` (every
  edit is also autosaved to ``labels/.autosave/``).
- :class:`View3DWidget`: hairlab's pyvista 3D view at the current frame, in its own process.
- :class:`HairlabWidget`: all of them as tabs of one dock.

All widgets of a viewer share one :class:`~napari_hairlab._state.SessionState`.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from qtpy.QtCore import QObject, QTimer, Signal
from qtpy.QtWidgets import (QAbstractItemView, QCheckBox, QComboBox, QHBoxLayout, QHeaderView, QLabel, QListWidget,
                            QProgressBar, QPushButton, QSpinBox, QTableWidget, QTableWidgetItem, QTabWidget,
                            QVBoxLayout, QWidget)

from hairlab.labels import next_unnamed, snap_click, unnamed

from ._lazy import full_resolution
from ._layers import camera_at, camera_layers, find_point, world_point
from ._state import session_of, state_for

__all__ = ["NamingWidget", "ReviewWidget", "CorrectionWidget", "PipelineWidget", "SaveWidget", "View3DWidget",
           "HairlabWidget", "session_of"]

_NO_SESSION = "open a hairlab session first (File > Open Folder, or File > Open Sample > hairlab)"


class _SessionWidget(QWidget):
    """A widget bound to the viewer's session state once a session's layers are in the viewer."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.state = None
        self.status = QLabel(_NO_SESSION)
        self.status.setWordWrap(True)
        napari_viewer.layers.events.inserted.connect(self._maybe_bind)

    def _maybe_bind(self, *_):
        st = state_for(self.viewer)
        if st is not None and st is not self.state:
            self.state = st
            self.status.setText("")
            self.bind(st)
        return self.state

    def bind(self, state) -> None:  # subclasses connect to the state here
        pass


# -- naming ------------------------------------------------------------------------------------
class NamingWidget(_SessionWidget):
    """Name first-frame points by clicking them in any camera."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.active = QPushButton("Name points by clicking")
        self.active.setCheckable(True)
        self.active.toggled.connect(self._on_toggled)
        self.strand = QComboBox()
        self.stripe = QSpinBox()
        self.auto_next = QCheckBox("then go to the next unnamed point")
        self.auto_next.setChecked(True)
        self.camera = QComboBox()
        self.camera.currentTextChanged.connect(self._show_unnamed)
        self.cameras = QLabel("")
        self.todo = QListWidget()
        self.todo.itemClicked.connect(lambda item: self.set_target(*_parse_point(item.text())))
        self.remove = QPushButton("Remove this name in this camera")
        self.remove.clicked.connect(self.remove_name)
        row = QHBoxLayout()
        row.addWidget(QLabel("strand"))
        row.addWidget(self.strand)
        row.addWidget(QLabel("stripe"))
        row.addWidget(self.stripe)
        cam_row = QHBoxLayout()
        cam_row.addWidget(QLabel("unnamed in"))
        cam_row.addWidget(self.camera)
        layout = QVBoxLayout(self)
        for w in (self.active,):
            layout.addWidget(w)
        layout.addLayout(row)
        layout.addWidget(self.auto_next)
        layout.addWidget(self.cameras)
        layout.addLayout(cam_row)
        layout.addWidget(self.todo)
        layout.addWidget(self.remove)
        layout.addWidget(self.status)
        napari_viewer.mouse_drag_callbacks.append(self._on_mouse)
        self._maybe_bind()

    def bind(self, state) -> None:
        self.strand.clear()
        self.strand.addItems(list(state.colors))
        self.stripe.setRange(0, state.config.hair.stripes_per_strand - 1)
        self.camera.clear()
        self.camera.addItems(state.config.cameras)
        state.labels_changed.connect(self._refresh)
        self._refresh()
        first = next_unnamed(state.labels, state.colors, state.config.cameras[0])
        if first:
            self.set_target(*first)

    def target(self) -> tuple[str, int]:
        return self.strand.currentText(), int(self.stripe.value())

    def set_target(self, strand: str, stripe: int) -> None:
        self.strand.setCurrentText(strand)
        self.stripe.setValue(int(stripe))

    def naming_frame(self) -> int:
        """The frame names are given in: that of the names so far, else the first (tracking starts there)."""
        lab = self.state.labels
        return int(lab.frame.min()) if len(lab) else 0

    def _on_toggled(self, on: bool) -> None:
        if on and self._maybe_bind():
            self.viewer.dims.set_current_step(0, self.naming_frame())
            # clicks must reach us, not add points to a points layer
            video = next((ls["video"] for ls in camera_layers(self.viewer).values() if "video" in ls), None)
            if video is not None:
                self.viewer.layers.selection.active = video
                video.mode = "pan_zoom"
            for layers in camera_layers(self.viewer).values():
                if "labels" in layers:
                    layers["labels"].visible = True
            self.status.setText(f"frame {self.naming_frame()}: click a stripe in any camera to name it")

    def _on_mouse(self, viewer, event):
        if not self.active.isChecked() or getattr(event, "button", 1) not in (1, None):
            return
        start = np.asarray(event.pos, float)
        yield
        while event.type == "mouse_move":
            yield
        if np.hypot(*(np.asarray(event.pos, float) - start)) <= 4:  # a click, not a pan
            self.click(event.position)

    def click(self, position) -> tuple[str, float, float] | None:
        """Name the current target at world `position` (frame, y, x); returns (camera, x, y) used."""
        st = self._maybe_bind()
        if st is None:
            self.status.setText(_NO_SESSION)
            return None
        where = camera_at(self.viewer, position)
        if where is None:
            self.status.setText("click inside one of the cameras")
            return None
        cam, x, y = where
        frame = int(self.viewer.dims.current_step[0])
        if frame != self.naming_frame():
            self.status.setText(f"names are given in frame {self.naming_frame()}, where tracking starts: go back "
                                "to it (this is frame {frame})")
            return None
        strand, stripe = self.target()
        image = None if st.detections() is not None else full_resolution(camera_layers(self.viewer)[cam]["video"])[frame]
        sx, sy, snapped = st.name(cam, frame, x, y, strand, stripe, image=image)
        dye = st.colors[strand][stripe]
        how = "on the stripe" if snapped else (f"no {dye} stripe within {st.config.labels.snap_tolerance:g} px: "
                                              "kept where clicked")
        self.status.setText(f"{cam} frame {frame}: {strand}:{stripe} ({dye}) named at ({sx:.1f}, {sy:.1f}), {how}")
        self.camera.setCurrentText(cam)
        if self.auto_next.isChecked():
            nxt = next_unnamed(st.labels, st.colors, cam, after=(strand, stripe))
            if nxt:
                self.set_target(*nxt)
        return cam, sx, sy

    def remove_name(self) -> None:
        if self._maybe_bind() is None:
            return
        strand, stripe = self.target()
        self.state.unname(self.camera.currentText(), strand, stripe)

    def _refresh(self) -> None:
        st = self.state
        n = len(st.points)
        counts = [f"{c}: {n - len(unnamed(st.labels, st.colors, c))}/{n}" for c in st.config.cameras]
        self.cameras.setText("named  " + "   ".join(counts))
        self._show_unnamed(self.camera.currentText())

    def _show_unnamed(self, cam: str) -> None:
        if self.state is None or not cam:
            return
        self.todo.clear()
        self.todo.addItems([f"{s}:{j} ({self.state.colors[s][j]})" for s, j in unnamed(self.state.labels,
                                                                                       self.state.colors, cam)])


def _parse_point(text: str) -> tuple[str, int]:
    s, rest = text.split(":", 1)
    return s, int(rest.split()[0])


# -- review ------------------------------------------------------------------------------------
class ReviewWidget(_SessionWidget):
    """The ranked review list; "Next problem" goes to the camera and frame and selects the point."""

    COLUMNS = ("camera", "frame", "point", "reason", "score")

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.table = QTableWidget(0, len(self.COLUMNS))
        self.table.setHorizontalHeaderLabels(self.COLUMNS)
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.table.cellDoubleClicked.connect(lambda r, c: self.go_to(r))
        self.table.verticalHeader().setVisible(False)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeToContents)
        self.table.horizontalHeader().setStretchLastSection(True)
        self.next = QPushButton("Next problem")
        self.next.clicked.connect(self.next_problem)
        self.current = -1
        layout = QVBoxLayout(self)
        layout.addWidget(self.next)
        layout.addWidget(self.table)
        layout.addWidget(self.status)
        self._maybe_bind()

    def bind(self, state) -> None:
        state.review_changed.connect(self._fill)
        self._fill()

    def _fill(self) -> None:
        rev = self.state.review
        self.current = -1
        shown = rev.head(500)
        self.table.setRowCount(len(shown))
        for i, r in enumerate(shown.itertuples(index=False)):
            for j, v in enumerate((r.camera, r.frame, f"{r.strand}:{r.stripe}", r.reason, f"{r.score:.1f}")):
                self.table.setItem(i, j, QTableWidgetItem(str(v)))
        more = f" (first 500 of {len(rev)})" if len(rev) > 500 else ""
        self.status.setText(f"{len(rev)} points to look at{more}" if len(rev) else
                            "nothing to review (run track, triangulate and review)")

    def next_problem(self) -> dict | None:
        return self.go_to(self.current + 1)

    def go_to(self, i: int) -> dict | None:
        """Show review row `i`: its frame, its camera centred, the point selected in that camera's layer."""
        if self._maybe_bind() is None or not 0 <= i < min(len(self.state.review), self.table.rowCount()):
            self.status.setText("no more problems in the list")
            return None
        self.current = i
        r = self.state.review.iloc[i]
        cam, frame = str(r.camera), int(r.frame)
        self.viewer.dims.set_current_step(0, frame)
        layers = camera_layers(self.viewer).get(cam, {})
        pts = layers.get("points")
        if pts is not None:
            idx = find_point(pts, frame, str(r.strand), int(r.stripe))
            self.viewer.layers.selection.active = pts
            pts.mode = "select"
            pts.selected_data = {idx} if idx is not None else set()
        if np.isfinite(r.x) and np.isfinite(r.y):
            w = world_point(self.viewer, cam, float(r.x), float(r.y), frame)
            cam_model = getattr(self.viewer, "scene", None)
            cam_model = cam_model.camera if cam_model is not None else self.viewer.camera
            cam_model.center = tuple(w[1:])
            video = layers.get("video")
            if video is not None:  # at least one camera across the canvas
                canvas_w = float(self.viewer._canvas_size[1]) if hasattr(self.viewer, "_canvas_size") else 800.0
                cam_model.zoom = max(cam_model.zoom, 1.5 * canvas_w / full_resolution(video).shape[2])
        self.table.selectRow(i)
        self.status.setText(f"{i + 1}/{len(self.state.review)}: {cam} frame {frame}, {r.strand}:{r.stripe}: "
                            f"{r.reason} (score {r.score:.1f}); drag it onto the right stripe or mark it lost")
        return {"camera": cam, "frame": frame, "strand": str(r.strand), "stripe": int(r.stripe)}


# -- corrections -------------------------------------------------------------------------------
class CorrectionWidget(_SessionWidget):
    """Drag a tracked point onto its stripe, or mark it lost; hairlab retracks from there."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.lost = QPushButton("Mark selected points lost")
        self.lost.clicked.connect(self.mark_lost)
        self.retrack = QCheckBox("retrack after each correction")
        self.retrack.setChecked(True)
        self.busy = QProgressBar()
        self.busy.setRange(0, 1)
        self.busy.setTextVisible(False)
        self.worker = None
        self._queue: list = []
        self._pending: dict = {}
        self._hooked: set = set()
        layout = QVBoxLayout(self)
        how = QLabel("Select a point in a camera's points layer (select mode) and drag it onto the right "
                     "stripe; the drop snaps to the stripe.")
        how.setWordWrap(True)
        layout.addWidget(how)
        layout.addWidget(self.lost)
        layout.addWidget(self.retrack)
        layout.addWidget(self.busy)
        layout.addWidget(self.status)
        layout.addStretch(1)
        napari_viewer.layers.events.inserted.connect(self._hook_layers)
        self._maybe_bind()

    def bind(self, state) -> None:
        self._hook_layers()

    def _hook_layers(self, *_):
        for cam, layers in camera_layers(self.viewer).items():
            pts = layers.get("points")
            if pts is not None and id(pts) not in self._hooked:
                self._hooked.add(id(pts))
                pts.events.data.connect(lambda e, layer=pts: self._on_data(layer, e))

    def _on_data(self, layer, event) -> None:
        # napari's select mode emits "changed" once, when a drag ends
        if self.state is None or self.state.updating or str(getattr(event, "action", "")) != "changed":
            return
        if len(event.data_indices) == len(layer.data) and len(layer.data) > 1:
            return  # the whole layer was replaced, not a point dragged
        self._pending.setdefault(id(layer), (layer, set()))[1].update(int(i) for i in event.data_indices)
        QTimer.singleShot(0, lambda: self.flush(layer))  # after napari has finished its own handling

    def flush(self, layer) -> list[dict]:
        """Turn the points dragged in `layer` since the last flush into corrections."""
        _, moved = self._pending.pop(id(layer), (layer, set()))
        if not moved:
            return []
        st = self.state
        cam = layer.metadata["camera"]
        rows = []
        for i in sorted(moved):
            f, y, x = (float(v) for v in layer.data[i])
            frame = int(round(f))
            strand, stripe = str(layer.features.strand.iloc[i]), int(layer.features.stripe.iloc[i])
            sx, sy, _ = snap_click(x, y, st.frame_detections(cam, frame), color=st.colors[strand][stripe],
                                   tolerance=st.config.labels.snap_tolerance)
            rows.append({"camera": cam, "frame": frame, "strand": strand, "stripe": stripe, "x": sx, "y": sy,
                         "lost": False})
        self.apply(rows)
        return rows

    def mark_lost(self) -> list[dict]:
        """Mark the selected points of the active points layer lost at their frames."""
        layer = self.viewer.layers.selection.active
        if self._maybe_bind() is None or layer is None or layer.metadata.get("kind") != "points":
            self.status.setText("select points in a camera's points layer first")
            return []
        rows = [{"camera": layer.metadata["camera"], "frame": int(round(layer.data[i, 0])),
                 "strand": str(layer.features.strand.iloc[i]), "stripe": int(layer.features.stripe.iloc[i]),
                 "lost": True} for i in sorted(layer.selected_data)]
        if rows:
            self.apply(rows)
        return rows

    def apply(self, rows: list[dict]) -> None:
        """Record corrections (autosaved) and, if asked, retrack from them in a worker thread."""
        new = self.state.add_corrections(rows)
        what = ", ".join(f"{r['camera']} f{r['frame']} {r['strand']}:{r['stripe']}"
                         + (" lost" if r.get("lost") else "") for r in rows)
        self.status.setText(f"corrected {what}")
        if not self.retrack.isChecked():
            return
        self._queue.append(new)
        if self.worker is None:
            self._start()

    def _start(self) -> None:
        from napari.qt.threading import create_worker

        import pandas as pd

        new = pd.concat(self._queue, ignore_index=True) if self.state.tracker is not None else None
        self._queue = []
        st, t0 = self.state, time.perf_counter()
        self.busy.setRange(0, 0)  # busy
        self.worker = create_worker(st.retrack, new)
        self.worker.returned.connect(lambda out: self._done(out, t0))
        self.worker.errored.connect(self._failed)
        self.worker.start()

    def _done(self, out, t0) -> None:
        rows, frames = out
        self.state.set_tracks(rows, frames)
        took = time.perf_counter() - t0
        span = "all frames" if frames is None else (f"frames {frames.start}-{frames.stop - 1}" if len(frames)
                                                    else "nothing changed")
        self.status.setText(f"{self.status.text()}; retracked {span} in {took * 1000:.0f} ms")
        self._finish()

    def _failed(self, exc) -> None:
        self.status.setText(f"retracking failed: {exc}")
        self._finish()

    def _finish(self) -> None:
        self.worker = None
        self.busy.setRange(0, 1)
        if self._queue:
            self._start()


# -- pipeline ----------------------------------------------------------------------------------
class _Progress(QObject):
    """Carries progress from the worker thread to the UI thread (a queued Qt signal)."""

    step = Signal(str, float)


STAGES = ("detect", "track", "triangulate", "review", "strands", "export")


def run_stages(session, stages, report=lambda stage, fraction: None):
    """Run hairlab's pipeline `stages` in order on `session`; `report(stage, fraction)` as they go."""
    from hairlab import pipeline

    for i, stage in enumerate(stages):
        report(stage, i / len(stages))
        if stage == "detect":
            pipeline.run_detect(session, on_progress=lambda d, t, i=i: report(stage, (i + d / t) / len(stages)))
        else:
            getattr(pipeline, f"run_{stage}")(session)
    report("done", 1.0)


def models_stale(state) -> bool:
    """True if the default detector has not yet learnt its colour models from the current names."""
    if state.config.detect.method != "default" or not state.session.labels_path.exists():
        return False
    models = state.session.output_dir / "color_models.json"
    return not models.exists() or models.stat().st_mtime < state.session.labels_path.stat().st_mtime


class PipelineWidget(_SessionWidget):
    """Run pipeline stages in a worker thread, with a progress bar; the layers reload when done."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.checks = {s: QCheckBox(s) for s in STAGES}
        for s in ("track", "triangulate", "review"):
            self.checks[s].setChecked(True)
        self.run_button = QPushButton("Run")
        self.run_button.clicked.connect(self.run)
        self.bar = QProgressBar()
        self.bar.setRange(0, 100)
        self.worker = None
        self._progress = _Progress()
        self._progress.step.connect(self._on_step)
        row = QHBoxLayout()
        for c in self.checks.values():
            row.addWidget(c)
        layout = QVBoxLayout(self)
        layout.addLayout(row)
        layout.addWidget(self.run_button)
        layout.addWidget(self.bar)
        layout.addWidget(self.status)
        layout.addStretch(1)
        self._maybe_bind()

    def bind(self, state) -> None:
        if state.detections() is None:
            self.checks["detect"].setChecked(True)

    def stages(self) -> list[str]:
        return [s for s in STAGES if self.checks[s].isChecked()]

    def run(self):
        """Start the checked stages in a worker thread (saving the edits first, since tracking reads them)."""
        from napari.qt.threading import create_worker

        st = self._maybe_bind()
        if st is None or self.worker is not None:
            return None
        stages = self.stages()
        if not stages:
            self.status.setText("check at least one stage")
            return None
        if "track" in stages and not st.saved:
            st.save()
        if "track" in stages and "detect" not in stages and models_stale(st):
            stages = ["detect", *stages]  # the default detector learns each camera's colours from the names
            self.checks["detect"].setChecked(True)
        self.run_button.setEnabled(False)
        self.bar.setValue(0)
        self.worker = create_worker(run_stages, st.root, stages, self._progress.step.emit)
        self.worker.returned.connect(self._done)
        self.worker.errored.connect(self._failed)
        self.worker.start()
        return self.worker

    def _on_step(self, stage: str, fraction: float) -> None:
        self.bar.setValue(int(round(100 * fraction)))
        self.status.setText("finished" if stage == "done" else f"running {stage}")

    def _done(self, _=None) -> None:
        self.worker = None
        self.run_button.setEnabled(True)
        self.state.reload_outputs()
        self.status.setText(f"finished: {', '.join(self.stages())}")

    def _failed(self, exc) -> None:
        self.worker = None
        self.run_button.setEnabled(True)
        self.status.setText(f"failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")


# -- save --------------------------------------------------------------------------------------
class SaveWidget(_SessionWidget):
    """Write the names and corrections to the session's files; shows whether everything is saved."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.button = QPushButton("Save names and corrections")
        self.button.clicked.connect(self.save)
        layout = QVBoxLayout(self)
        layout.addWidget(self.button)
        layout.addWidget(self.status)
        layout.addStretch(1)
        self._maybe_bind()

    def bind(self, state) -> None:
        state.saved_changed.connect(self._show)
        self._show(state.saved)
        if state.recovered:
            self.status.setText(f"recovered unsaved edits from {state.autosave_dir}; Save keeps them")

    def _show(self, saved: bool) -> None:
        st = self.state
        self.status.setText(f"saved: {st.session.labels_path.name} ({len(st.labels)} names), "
                            f"{st.session.corrections_path.name} ({len(st.corrections)} corrections)" if saved else
                            f"unsaved edits (autosaved in {st.autosave_dir.relative_to(st.root)})")

    def save(self) -> list[Path]:
        if self._maybe_bind() is None:
            self.status.setText(_NO_SESSION)
            return []
        return self.state.save()


# -- 3D view -----------------------------------------------------------------------------------
def view3d_command(session: Path, frame: int, color_by: str = "dye") -> list[str]:
    """The ``hairlab view`` command that opens the 3D view of `session` at `frame`."""
    return [sys.executable, "-m", "hairlab.cli", "view", str(session), "--frame", str(int(frame)),
            "--color-by", color_by]


class View3DWidget(QWidget):
    """A button that opens hairlab's pyvista 3D view at napari's current frame.

    The view runs in its own process (``hairlab view``), so napari never waits for it.
    """

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.process: subprocess.Popen | None = None
        self.color_by = QComboBox()
        self.color_by.addItems(["dye", "status", "error"])
        self.button = QPushButton("Open 3D view at this frame")
        self.button.clicked.connect(self.open_view)
        self.status = QLabel("")
        row = QHBoxLayout()
        row.addWidget(QLabel("colour by"))
        row.addWidget(self.color_by)
        layout = QVBoxLayout(self)
        layout.addLayout(row)
        layout.addWidget(self.button)
        layout.addWidget(self.status)
        layout.addStretch(1)

    def open_view(self) -> list[str] | None:
        session = session_of(self.viewer)
        if session is None:
            self.status.setText(_NO_SESSION)
            return None
        frame = int(self.viewer.dims.current_step[0]) if self.viewer.dims.ndim else 0
        if not (session / "output" / "points3d.parquet").exists():
            self.status.setText("no 3D points yet: run triangulate first")
            return None
        cmd = view3d_command(session, frame, self.color_by.currentText())
        self.process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.status.setText(f"3D view of frame {frame} opening")
        return cmd


class HairlabWidget(QTabWidget):
    """Every hairlab widget as a tab of one dock: Name, Review, Correct, Run, Save, 3D."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.naming = NamingWidget(napari_viewer)
        self.review = ReviewWidget(napari_viewer)
        self.correction = CorrectionWidget(napari_viewer)
        self.pipeline = PipelineWidget(napari_viewer)
        self.saving = SaveWidget(napari_viewer)
        self.view3d = View3DWidget(napari_viewer)
        for w, title in ((self.naming, "Name"), (self.review, "Review"), (self.correction, "Correct"),
                         (self.pipeline, "Run"), (self.saving, "Save"), (self.view3d, "3D")):
            self.addTab(w, title)
        self.setMinimumWidth(360)
        self.setMaximumWidth(460)  # the cameras need the room
        QTimer.singleShot(0, napari_viewer.reset_view)  # fit every camera into the canvas left beside the dock
