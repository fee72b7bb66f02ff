"""Thin widgets that wire napari to hairlab's API; the logic stays in hairlab."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from qtpy.QtWidgets import QComboBox, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget

__all__ = ["View3DWidget", "session_of"]


def session_of(viewer) -> Path | None:
    """The session folder the viewer's layers came from (the reader records it in their metadata)."""
    for layer in viewer.layers:
        root = layer.metadata.get("hairlab_session")
        if root:
            return Path(root)
    return None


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

    def open_view(self) -> list[str] | None:
        session = session_of(self.viewer)
        if session is None:
            self.status.setText("open a hairlab session first (File > Open Folder)")
            return None
        frame = int(self.viewer.dims.current_step[0]) if self.viewer.dims.ndim else 0
        if not (session / "output" / "points3d.parquet").exists():
            self.status.setText("no 3D points yet: run triangulate first")
            return None
        cmd = view3d_command(session, frame, self.color_by.currentText())
        self.process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.status.setText(f"3D view of frame {frame} opening")
        return cmd
