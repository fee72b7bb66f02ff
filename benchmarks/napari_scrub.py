"""Time-slider speed of the napari plugin on a 1920x1080 session: cached and uncached frames.

Opens the session with the plugin (every camera: video, stripe regions, names,
tracked points, trajectories) in a real viewer and moves the time slider:

- uncached: to frames not seen yet (each camera decodes its frame and computes its
  stripe regions), then a full redraw of the canvas;
- cached: back to frames just seen (the frames and regions come from the cache).

It prints the median and 90th percentile per move, and per camera for the uncached
moves (the goal: cached within 50 ms, uncached within 150 ms per camera).

    xvfb-run -a .venv/bin/python benchmarks/napari_scrub.py [--session DIR] [--moves 8]

Without ``--session`` it renders a 1920x1080 capture of 8 cameras x 20 frames and runs
detection and tracking on it first (a few minutes).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def make_session(out: Path, frames: int) -> Path:
    from hairlab import pipeline
    from hairlab.synth import SynthOptions, synthesize

    paths = synthesize(out, SynthOptions(frames=frames, size=(1920, 1080), cameras=8, seed=5), progress=True)
    pipeline.run_detect(paths["session"], progress=True)
    pipeline.run_track(paths["session"], progress=True)
    return paths["session"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path)
    ap.add_argument("--frames", type=int, default=20, help="frames of the capture made without --session")
    ap.add_argument("--moves", type=int, default=8, help="slider moves of each kind")
    args = ap.parse_args()

    import napari
    from qtpy.QtWidgets import QApplication

    tmp = None
    session = args.session
    if session is None:
        tmp = tempfile.TemporaryDirectory(prefix="hairlab-scrub-")
        session = make_session(Path(tmp.name), args.frames)

    viewer = napari.Viewer(show=True)
    viewer.window.resize(1600, 1000)
    t0 = time.perf_counter()
    viewer.open(str(session), plugin="napari-hairlab")
    from napari_hairlab._widgets import HairlabWidget

    viewer.window.add_dock_widget(HairlabWidget(viewer), name="hairlab")  # as a user works: with the dock
    canvas = viewer.window._qt_viewer.canvas.native
    app = QApplication.instance()

    def redraw():
        app.processEvents()
        canvas.repaint()  # draws now (QOpenGLWidget.paintGL), not at the next event-loop turn
        app.processEvents()

    redraw()
    opened = time.perf_counter() - t0
    viewer.reset_view()
    n_cams = sum(1 for layer in viewer.layers if layer.metadata.get("kind") == "video")
    n_frames = int(viewer.dims.range[0].stop) + 1
    width = next(layer for layer in viewer.layers if layer.metadata.get("kind") == "video").data.shape[2]

    def move(frame: int) -> float:
        t = time.perf_counter()
        viewer.dims.set_current_step(0, frame)
        redraw()
        return time.perf_counter() - t

    # uncached: frames not visited yet, spread over the capture; cached: straight back to them
    new = [int(f) for f in np.linspace(1, n_frames - 1, min(args.moves, n_frames - 1))]
    move(0)
    uncached = [move(f) for f in new]
    cached = [move(f) for f in new[::-1]]
    cached += [move(f) for f in new]

    def line(name, ts, per=1):
        ts = np.asarray(ts) * 1000 / per
        return f"{name:<34} median {np.median(ts):7.1f} ms   p90 {np.percentile(ts, 90):7.1f} ms"

    print(f"session {session}: {n_cams} cameras, {width} px wide, {n_frames} frames, {len(viewer.layers)} layers")
    print(f"open (reader + first draw)          {opened:7.2f} s")
    print(line("uncached move, all cameras", uncached))
    print(line("uncached move, per camera", uncached, n_cams) + "   (goal 150 ms)")
    print(line("cached move, all cameras", cached) + "   (goal 50 ms)")
    viewer.close()
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
