"""The Sync dock: ``hairlab sync`` in napari (the cameras' time offsets from the hair), in a worker thread.

A thin widget over :func:`hairlab.sync.sync_session` and :func:`hairlab.sync.write_offsets`: it runs
the estimate with a progress bar, lists each camera's offset with its uncertainty, shows the plot of
the error against the offset, and writes ``[capture.offsets]`` when asked (Apply).
"""

from __future__ import annotations

from qtpy.QtCore import Qt
from qtpy.QtGui import QImage, QPixmap
from qtpy.QtWidgets import QLabel, QProgressBar, QPushButton, QTableWidget, QTableWidgetItem, QVBoxLayout, QWidget

from ._state import session_of

_NO_SESSION = "open a hairlab session first (File > Open Folder)"


def plot_image(result, width: int = 480):
    """The sync plot as an RGBA array (H, W, 4) uint8, for a QLabel."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from hairlab.sync import plot_sync

    fig = plot_sync(result)
    fig.set_dpi(width / fig.get_figwidth())
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba()).copy()


class SyncWidget(QWidget):
    """Estimate the cameras' offsets (Estimate, in a worker thread), then write them (Apply)."""

    def __init__(self, napari_viewer):
        super().__init__()
        self.viewer = napari_viewer
        self.worker = None
        self.result = None
        self.estimate = QPushButton("Estimate offsets from the hair")
        self.estimate.clicked.connect(self.start)
        self.apply = QPushButton("Write them to hairlab.toml")
        self.apply.setEnabled(False)
        self.apply.clicked.connect(self.write)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1)
        self.table = QTableWidget(0, 2)
        self.table.setHorizontalHeaderLabels(["offset (frames)", "+-"])
        self.plot = QLabel()
        self.plot.setAlignment(Qt.AlignCenter)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        layout = QVBoxLayout(self)
        for w in (self.estimate, self.progress, self.table, self.plot, self.apply, self.status):
            layout.addWidget(w)
        layout.addStretch(1)

    def start(self) -> None:
        """Run :func:`hairlab.sync.sync_session` on the open session in hairlab's worker process."""
        from napari.qt.threading import create_worker

        from hairlab.sync import sync_session

        session = session_of(self.viewer)
        if session is None:
            self.status.setText(_NO_SESSION)
            return
        if self.worker is not None:
            return
        self.estimate.setEnabled(False)
        self.apply.setEnabled(False)
        self.status.setText("tracking and placing each camera in time ...")

        def job():
            """A generator: yields (done, total) while sync runs in hairlab's worker process (or, where none
            can start, in a thread of its own), returns the result."""
            from . import _worker

            return (yield from _worker.calls(sync_session, session))

        worker = create_worker(job)
        worker.yielded.connect(self._step)
        worker.returned.connect(self._done)
        worker.errored.connect(self._failed)
        worker.finished.connect(self._finished)
        self.worker = worker
        worker.start()

    def _step(self, item) -> None:
        done, total = item
        self.progress.setRange(0, total)
        self.progress.setValue(done)

    def _done(self, result) -> None:
        import numpy as np

        self.result = result
        self.table.setRowCount(len(result.offsets))
        self.table.setVerticalHeaderLabels(list(result.offsets))
        for i, (cam, v) in enumerate(result.offsets.items()):
            self.table.setItem(i, 0, QTableWidgetItem(f"{v:+.3f}" if np.isfinite(v) else "not found"))
            self.table.setItem(i, 1, QTableWidgetItem(f"{result.uncertainty[cam]:.3f}" if np.isfinite(v) else ""))
        img = plot_image(result)
        h, w = img.shape[:2]
        self.plot.setPixmap(QPixmap.fromImage(QImage(img.data, w, h, 4 * w, QImage.Format_RGBA8888).copy()))
        missing = [c for c, v in result.offsets.items() if not np.isfinite(v)]
        self.apply.setEnabled(not missing)
        self.status.setText(f"{', '.join(missing)} could not be placed in time" if missing else
                            f"offsets against {result.reference}, {result.rounds} round(s); Write them, then Run")

    def _failed(self, exc) -> None:
        self.status.setText(f"sync failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")

    def _finished(self) -> None:
        self.worker = None
        self.estimate.setEnabled(True)

    def write(self) -> None:
        """Write the estimated offsets as ``[capture.offsets]`` (the button is the asking)."""
        from hairlab.sync import write_offsets

        session = session_of(self.viewer)
        if session is None or self.result is None:
            return
        path = write_offsets(session, self.result.offsets, uncertainty=self.result.uncertainty)
        self.status.setText(f"written to {path}; run the pipeline again (track, triangulate)")
        self.apply.setEnabled(False)
