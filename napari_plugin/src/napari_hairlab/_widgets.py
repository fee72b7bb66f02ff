"""The dock's widgets: thin Qt views of the session state (:mod:`._state`) and the viewer's
:class:`~._controller.Controller`, whose ``do_*`` actions their buttons call.

- :class:`NamingWidget`: the naming target, the two cameras named, per camera named +
  not visible against the total.
- :class:`ReviewWidget`: the ranked review list (``output/review.csv``).
- :class:`CorrectionWidget`: mark lost, retrack progress.
- :class:`PipelineWidget`: run detect / track / triangulate / review / strands / export in a
  worker thread with a progress bar.
- :class:`SaveWidget`, :class:`View3DWidget`, :class:`HelpWidget` (keys and marks).
- :class:`HairlabWidget`: all of them as tabs of one dock, with one status line.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from qtpy.QtCore import QAbstractTableModel, QModelIndex, QObject, Qt, QTimer, Signal
from qtpy.QtWidgets import (
    QAbstractItemView,
    QCheckBox,
    QComboBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QListWidget,
    QProgressBar,
    QPushButton,
    QTableView,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from hairlab import registry

from . import _worker
from ._controller import KEYS, Controller, controller_for
from ._layers import layers_of, layout_of, zoom_to_camera, zoom_to_grid
from ._lazy import levels
from ._naming import _NO_SESSION, _one_line, points_left
from ._state import session_of
from .convert import MARKS

__all__ = ["Controller", "NamingWidget", "ReviewWidget", "CorrectionWidget", "PipelineWidget", "SaveWidget",
           "View3DWidget", "HelpWidget", "HairlabWidget", "KEYS", "session_of", "controller_for"]


# -- widgets -----------------------------------------------------------------------------------
class _SessionWidget(QWidget):
    """A widget over the viewer's :class:`Controller`."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.ctl = controller_for(napari_viewer)
        self.status = QLabel(_NO_SESSION if self.ctl.state is None else "")
        self.status.setWordWrap(True)
        self.ctl.message.connect(self.status.setText)
        self._dirty = False
        self.ctl.changed.connect(self._refresh_soon)

    @property
    def state(self):
        return self.ctl.bind()

    def _refresh_soon(self) -> None:
        # one refresh per turn of the event loop, after the edit that asked for it
        if not self._dirty:
            self._dirty = True
            QTimer.singleShot(0, self._refresh_now)

    def _refresh_now(self) -> None:
        self._dirty = False
        self._refresh()

    def _refresh(self) -> None:  # subclasses show the controller's state here
        pass

    def _button(self, text: str, action: str) -> QPushButton:
        key = KEYS[action][0]
        b = QPushButton(f"{text}  [{key}]")
        b.setToolTip(KEYS[action][1])
        b.clicked.connect(lambda: (self.ctl.act(action), self._focus_canvas()))
        return b

    def _focus_canvas(self) -> None:
        # keys reach napari's key bindings from the canvas: give it the focus back after a button
        from qtpy.QtOpenGLWidgets import QOpenGLWidget

        canvas = self.window().findChild(QOpenGLWidget)
        if canvas is not None:
            canvas.setFocus()


class NamingWidget(_SessionWidget):
    """Name first-frame points: click a stripe, check the proposed rest of its strand, Enter."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.active = QPushButton("Name points by clicking")
        self.active.setCheckable(True)
        self.active.toggled.connect(self.ctl.set_naming)
        self.target = QLabel("")
        self.target.setWordWrap(True)
        self.cam_a, self.cam_b = QComboBox(), QComboBox()
        for c in (self.cam_a, self.cam_b):
            c.currentTextChanged.connect(self._pair_changed)
        self.counts = QLabel("")
        self.counts.setWordWrap(True)
        self.todo = QListWidget()
        self.todo.itemClicked.connect(lambda item: self.ctl.set_target(_parse_point(item.text())))
        pair = QHBoxLayout()
        pair.addWidget(QLabel("name in"))
        pair.addWidget(self.cam_a)
        pair.addWidget(QLabel("and"))
        pair.addWidget(self.cam_b)
        hint = QLabel("Click the target's strand where you first see it (its root, or the next stripe up when the "
                      "root is hidden) in either camera: hairlab proposes the rest of the strand in both (magenta "
                      "rings). Enter accepts; drag a ring to fix it; H over a ring: not visible there.")
        hint.setWordWrap(True)
        layout = QVBoxLayout(self)
        layout.addWidget(self.active)
        layout.addWidget(hint)
        layout.addLayout(pair)
        layout.addWidget(self.target)
        for pair in ((("Accept", "accept"), ("Not visible", "not_visible")), (("Undo", "undo"), ("Redo", "redo"))):
            row = QHBoxLayout()
            for text, action in pair:
                row.addWidget(self._button(text, action))
            layout.addLayout(row)
        layout.addWidget(self.counts)
        layout.addWidget(QLabel("left to do in the first camera (click one to make it the target):"))
        layout.addWidget(self.todo)
        layout.addWidget(self.status)
        self._filling = False
        self._refresh()

    def _pair_changed(self, *_):
        if not self._filling and self.ctl.state is not None:
            self.ctl.pair = [self.cam_a.currentText(), self.cam_b.currentText()]
            self._refresh()

    def _refresh(self) -> None:
        st = self.ctl.state
        if st is None:
            return
        self._filling = True
        for box, cam in ((self.cam_a, 0), (self.cam_b, 1)):
            if box.count() != len(st.cameras):
                box.clear()
                box.addItems(st.cameras)
            if len(self.ctl.pair) > cam:
                box.setCurrentText(self.ctl.pair[cam])
        self._filling = False
        up = self.ctl.upcoming()
        text = f"target: <b>{self.ctl.target_text()}</b>" if self.ctl.target else "target: none, every point is done"
        if up is not None and up != self.ctl.target:
            text += f"; a click on another strand accepts the proposed names and names <b>{up[0]}:{up[1]}</b>"
        self.target.setText(text)
        lines = []
        for c in st.cameras:
            named, hidden, total = st.progress(c)
            if named or hidden or c in self.ctl.pair:
                done = " ✓" if named + hidden == total else ""
                lines.append(f"{c}: {named} named + {hidden} not visible = {named + hidden}/{total}{done}")
        complete = st.complete_cameras()
        lines.append(f"<b>{' and '.join(complete[:2])} complete: Run track</b>" if len(complete) >= 2 else
                     f"{len(complete)} of the 2 cameras needed complete")
        self.counts.setText("<br>".join(lines))
        first = self.ctl.pair[0] if self.ctl.pair else None
        if first:
            self.todo.clear()
            self.todo.addItems([f"{s}:{j} ({st.colors[s][j]})" for s, j in points_left(st, first)])


def _parse_point(text: str) -> tuple[str, int]:
    s, rest = text.split(":", 1)
    return s, int(rest.split()[0])


class ReviewTable(QAbstractTableModel):
    """The review list as a read-only Qt model: a view draws only the rows on screen, so the list
    shows every problem of a long take and refills at once after a Run."""

    COLUMNS = ("camera", "frame", "point", "reason", "score")

    def __init__(self):
        super().__init__()
        self._texts: list[list[str]] = [[] for _ in self.COLUMNS]

    def set_review(self, review) -> None:
        """Show `review` (:data:`~hairlab.tables.REVIEW` rows, ranked)."""
        self.beginResetModel()
        self._texts = [review.camera.astype(str).tolist(), review.frame.astype(int).astype(str).tolist(),
                       (review.strand.astype(str) + ":" + review.stripe.astype(int).astype(str)).tolist(),
                       review.reason.astype(str).tolist(), [f"{v:.1f}" for v in review.score.to_numpy(float)]]
        self.endResetModel()

    def rowCount(self, parent=QModelIndex()) -> int:
        return 0 if parent.isValid() else len(self._texts[0])

    def columnCount(self, parent=QModelIndex()) -> int:
        return 0 if parent.isValid() else len(self.COLUMNS)

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        if role == Qt.ItemDataRole.DisplayRole and index.isValid():
            return self._texts[index.column()][index.row()]
        return None

    def headerData(self, section, orientation, role=Qt.ItemDataRole.DisplayRole):
        if role == Qt.ItemDataRole.DisplayRole and orientation == Qt.Orientation.Horizontal:
            return self.COLUMNS[section]
        return None


class ReviewWidget(_SessionWidget):
    """The ranked review list; N goes to the next problem: its frame, its camera, the point selected."""

    COLUMNS = ReviewTable.COLUMNS

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.model = ReviewTable()
        self.table = QTableView()
        self.table.setModel(self.model)
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.table.doubleClicked.connect(lambda index: self.go_to(index.row()))
        self.table.verticalHeader().setVisible(False)
        # widths fitted once to the header and a few rows (fitting every row at each refill cost a Run's end)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.Interactive)
        self.table.horizontalHeader().setStretchLastSection(True)
        row = QHBoxLayout()
        row.addWidget(self._button("Previous", "previous_problem"))
        row.addWidget(self._button("Next problem", "next_problem"))
        layout = QVBoxLayout(self)
        layout.addLayout(row)
        layout.addWidget(self.table)
        layout.addWidget(self.status)
        self._bound = None
        self._fitted = False
        self._refresh()

    @property
    def current(self) -> int:
        return self.ctl.review_index

    def _refresh(self) -> None:
        st = self.ctl.state
        if st is not None and st is not self._bound:
            self._bound = st
            st.review_changed.connect(self._fill)
            self._fill()
        if self.ctl.review_index >= 0:
            self.table.selectRow(self.ctl.review_index)

    def _fill(self) -> None:
        rev = self.ctl.state.review
        self.ctl.review_index = -1
        self.model.set_review(rev)
        if len(rev) and not self._fitted:
            self.table.resizeColumnsToContents()  # once: fitted to every row at each refill, the list stalled a Run
            self._fitted = True
        self.status.setText(f"{len(rev)} points to look at" if len(rev) else
                            "nothing to review (run track, triangulate and review)")

    def next_problem(self) -> dict | None:
        return self.ctl.act("next_problem")

    def go_to(self, i: int) -> dict | None:
        return self.ctl.go_to_problem(i) if self.ctl.bind() is not None else None


class CorrectionWidget(_SessionWidget):
    """Drag a tracked point onto its stripe (Shift: exactly where dropped), or mark it lost; hairlab retracks."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        how = QLabel("Drag any point in any camera: it lands on a stripe of its dye near the drop, or where you "
                     "drop it (Shift: always exactly there). Click a point to select it; L marks it lost; "
                     "Ctrl+Z undoes. Tracks are redone from the correction and saved.")
        how.setWordWrap(True)
        self.busy = QProgressBar()
        self.busy.setRange(0, 1)
        self.busy.setTextVisible(False)
        self.ctl.busy.connect(lambda on: self.busy.setRange(0, 0 if on else 1))
        row = QHBoxLayout()
        for text, action in (("Mark lost", "mark_lost"), ("Undo", "undo"), ("Redo", "redo")):
            row.addWidget(self._button(text, action))
        layout = QVBoxLayout(self)
        layout.addWidget(how)
        layout.addLayout(row)
        layout.addWidget(self.busy)
        layout.addWidget(self.status)
        layout.addStretch(1)

    @property
    def worker(self):
        return self.ctl.worker

    def mark_lost(self):
        return self.ctl.act("mark_lost")


class _Progress(QObject):
    """Carries progress from the worker thread to the UI thread (a queued Qt signal)."""

    step = Signal(str, float)


STAGES = tuple(stage.name for stage in registry.STAGES)


def models_stale(state) -> bool:
    """True if the detector has not yet learnt its colour models from the current names."""
    from hairlab.pipeline import color_models_stale

    return color_models_stale(state.session)


class PipelineWidget(_SessionWidget):
    """Run pipeline stages in a worker thread, with a progress bar; the layers update when done."""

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
        grid = QVBoxLayout()
        for pair in (STAGES[:3], STAGES[3:]):
            row = QHBoxLayout()
            for s in pair:
                row.addWidget(self.checks[s])
            grid.addLayout(row)
        layout = QVBoxLayout(self)
        layout.addLayout(grid)
        layout.addWidget(self.run_button)
        layout.addWidget(self.bar)
        layout.addWidget(self.status)
        layout.addStretch(1)
        self._bound = None
        self._refresh()

    def _refresh(self) -> None:
        st = self.ctl.state
        if st is not None and st is not self._bound:
            self._bound = st
            if st.detections() is None:
                self.checks["detect"].setChecked(True)

    def stages(self) -> list[str]:
        return [s for s in STAGES if self.checks[s].isChecked()]

    def run(self):
        """Start the checked stages in a worker thread (saving the edits first, since tracking reads them)."""
        from napari.qt.threading import create_worker

        st = self.ctl.bind()
        if st is None:
            self.status.setText(_NO_SESSION)
            return None
        if self.worker is not None:
            return None
        stages = self.stages()
        if not stages:
            self.status.setText("check at least one stage")
            return None
        needs_names = [s for s in stages if s != "detect"]
        if needs_names and not len(st.labels):
            if "detect" not in stages:
                self.status.setText("no names yet: name the first-frame points of two cameras (Name tab) before "
                                    f"{needs_names[0]}; detect runs without them")
                return None
            stages, needs_names = ["detect"], []  # what can run now runs; the rest waits for the names
        self._waiting = [s for s in self.stages() if s not in stages]
        if needs_names and not st.saved:
            st.save()
        if "track" in stages and "detect" not in stages and models_stale(st):
            stages = ["detect", *stages]  # the default detector learns each camera's colours from the names
            self.checks["detect"].setChecked(True)
        self.run_button.setEnabled(False)
        self.bar.setValue(0)
        self._ran = stages
        self.worker = create_worker(_worker.run, st.root, stages, self._progress.step.emit,
                                    layout_of(self.viewer), st.points, st.colors)
        self.worker.returned.connect(self._done)
        self.worker.errored.connect(self._failed)
        self.worker.start()
        return self.worker

    def _on_step(self, stage: str, fraction: float) -> None:
        self.bar.setValue(int(round(100 * fraction)))
        self.status.setText("finished" if stage == "done" else f"running {stage}")

    def _done(self, loaded) -> None:
        self.worker = None
        self.run_button.setEnabled(True)
        st = self.ctl.state
        st.take_outputs(*loaded)
        if _worker.enabled:
            _worker.prepare(st)  # the new tracks' tracker, before the first correction
        if "detect" in self._ran:
            _new_color_models(self.viewer, st)
        self.status.setText(f"finished: {', '.join(self._ran)}" + (
            f"; no names yet: name two cameras (Name tab), then Run {', '.join(self._waiting)}"
            if self._waiting else ""))

    def _failed(self, exc) -> None:
        self.worker = None
        self.run_button.setEnabled(True)
        self.bar.setValue(0)
        self.status.setText(f"failed: {_one_line(exc)}")


def _new_color_models(viewer, state) -> None:
    """The stripes layer shows the regions of the colour models detection just learnt."""
    from ._reader import saved_color_models

    layer = layers_of(viewer).get("stripes")
    if layer is None:
        return
    models = saved_color_models(state.session)
    for level in levels(layer):
        level.clear()
        for cam, src in zip(state.cameras, level.sources):
            src.color_model = models.get(cam)
            src.clear()
    layer.refresh()


class SaveWidget(_SessionWidget):
    """Write the names, "not visible" marks and corrections to the session's files."""

    def __init__(self, napari_viewer):
        super().__init__(napari_viewer)
        self.button = self._button("Save names and corrections", "save")
        layout = QVBoxLayout(self)
        layout.addWidget(self.button)
        layout.addWidget(self.status)
        layout.addStretch(1)
        self._bound = None
        self._refresh()

    def _refresh(self) -> None:
        st = self.ctl.state
        if st is not None and st is not self._bound:
            self._bound = st
            st.saved_changed.connect(self._show)
            self._show(st.saved)
            if st.recovered:  # every tab says so: the one that opens first is the Name tab
                self.ctl.say(f"recovered unsaved edits from {st.autosave_dir}; Ctrl+S (Save) keeps them")

    def _show(self, saved: bool) -> None:
        st = self.ctl.state
        self.status.setText(f"saved: {st.session.labels_path.name} ({len(st.labels)} names), "
                            f"{st.session.corrections_path.name} ({len(st.corrections)} corrections)" if saved else
                            f"unsaved edits (autosaved in {st.autosave_dir.relative_to(st.root)}); Ctrl+S saves")

    def save(self) -> list[Path]:
        return self.ctl.act("save") or []


def view3d_command(session: Path, frame: int, color_by: str = "dye") -> list[str]:
    """The ``hairlab view`` command that opens the 3D view of `session` at `frame`."""
    return [sys.executable, "-m", "hairlab.cli", "view", str(session), "--frame", str(int(frame)),
            "--color-by", color_by]


class View3DWidget(QWidget):
    """A button that opens hairlab's pyvista 3D view at napari's current frame, in its own process."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.process: subprocess.Popen | None = None
        self.color_by = QComboBox()
        self.color_by.addItems(["dye", "status", "error"])
        self.button = QPushButton("Open 3D view at this frame")
        self.button.clicked.connect(self.open_view)
        self.status = QLabel("")
        self.status.setWordWrap(True)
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


_SWATCH = {"tracked": "●", "yours": "◆", "low": "●", "predicted": "✚", "proposed": "○", "selected": "◎"}
_SWATCH_COLOR = {"tracked": "#d22", "yours": "#2a4", "low": "#f80", "predicted": "#36f", "proposed": "#f0f",
                 "selected": "#fc0"}


class HelpWidget(QWidget):
    """The keys (as bound now) and what the marks on the points mean."""

    def __init__(self, napari_viewer=None):
        super().__init__()
        from napari.utils.action_manager import action_manager

        def keys_of(action):  # as bound now (the user may have rebound them), else the default
            bound = action_manager._shortcuts.get(f"napari-hairlab:{action}", [])
            return ", ".join(str(k) for k in bound) or KEYS[action][0]

        rows = "".join(f"<tr><td><b>{keys_of(a)}</b></td><td>{what}</td></tr>" for a, (_, what) in KEYS.items())
        marks = "".join(f"<tr><td><span style='color:{_SWATCH_COLOR[k]}; font-size:16px'>{_SWATCH[k]}</span></td>"
                        f"<td>{what} ({symbol}, {ring})</td></tr>" for k, (what, symbol, ring) in MARKS.items())
        text = QLabel(f"<p>Keys work with the cursor over the canvas; rebind them in Preferences &gt; Shortcuts "
                      f"(napari-hairlab).</p><table>{rows}</table><p>Drag a point to move it; Shift+drag places it "
                      f"exactly. Arrows also step frames.</p><p><b>Marks</b> (the fill is the dye)</p>"
                      f"<table>{marks}</table>")
        text.setWordWrap(True)
        layout = QVBoxLayout(self)
        layout.addWidget(text)
        layout.addStretch(1)


class HairlabWidget(QTabWidget):
    """Every hairlab widget as a tab of one dock: Name, Review, Correct, Run, Save, 3D, Help."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.ctl = controller_for(napari_viewer)
        self.naming = NamingWidget(napari_viewer)
        self.review = ReviewWidget(napari_viewer)
        self.correction = CorrectionWidget(napari_viewer)
        self.pipeline = PipelineWidget(napari_viewer)
        self.saving = SaveWidget(napari_viewer)
        self.view3d = View3DWidget(napari_viewer)
        self.help = HelpWidget(napari_viewer)
        for w, title in ((self.naming, "Name"), (self.review, "Review"), (self.correction, "Correct"),
                         (self.pipeline, "Run"), (self.saving, "Save"), (self.view3d, "3D"), (self.help, "Keys")):
            self.addTab(w, title)
        self.setMinimumWidth(380)
        self.setMaximumWidth(480)  # the cameras need the room
        self._fitting = True  # until the user moves the view, every canvas resize refits the grid
        napari_viewer.canvas.events.size.connect(self._refit)
        QTimer.singleShot(0, self._first_view)

    def _refit(self, *_):
        if self._fitting and self.ctl.state is not None:
            self._fit()

    def _fit(self) -> None:
        """The opening view: the two cameras being named side by side while naming, else every camera."""
        if self.ctl.naming and self.ctl.pair:
            zoom_to_camera(self.viewer, self.ctl.pair)
        else:
            zoom_to_grid(self.viewer)

    def _first_view(self) -> None:
        """Fit every camera into the canvas beside the dock, at frame 0; an unnamed session starts naming."""
        st = self.ctl.bind()
        if st is None:
            return
        self._fit()
        self.viewer.dims.set_current_step(0, st.naming_frame())
        QTimer.singleShot(1500, lambda: setattr(self, "_fitting", False))
        self.ctl.pan_zoom_everywhere()
        if not len(st.labels) and st.tracks is None:
            self.setCurrentWidget(self.naming)
            self.naming.active.setChecked(True)
            self.ctl.say("new session: click the first stripe you see of the strand named in the dock, in any "
                         "camera; hairlab proposes the rest, Enter accepts (Keys tab: every key)")
        elif st.tracks is not None:  # tracked already: what is left is proofreading
            self.setCurrentWidget(self.review)
            if not st.recovered:  # else the recovery's message stands
                self.ctl.say(f"tracked session: N goes to the next of {len(st.review)} problems in the review list, "
                             "drag a point to correct it, L marks it lost (Keys tab: every key)")
