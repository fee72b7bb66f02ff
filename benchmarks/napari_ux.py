"""How the napari plugin feels on a 1920x1080 session of 8 cameras: open, scrub, name, correct, undo, Run.

Every action goes through real Qt events on the canvas (``napari_hairlab._testing``)
in a real viewer; for each it prints the worst stall of the event loop (the longest
the loop went without turning, from the action until its work, workers included, is
shown), and the time to open and to move the time slider:

- open: reader, layers and the first draw;
- scrub: a move to a frame not seen yet (every camera decodes it and finds its stripe
  regions), and back to one just seen (cached), each with one full draw of the canvas;
- naming click: from the press to the status line answering (the proposal follows from a
  worker), and the worst stall until the proposed names are drawn; Enter to accept them;
- drag (a correction, retracked in a worker and written to disk), L (lost), Ctrl+Z;
- the end of a Run (track), when every layer takes the new tracks.

Retracks and the Run go to hairlab's worker process (``napari_hairlab._worker``);
``--in-thread`` runs them in a thread of napari's process instead, to compare.

Goals (issue 16): no stall over 100 ms, a naming click answered within 100 ms, cached
moves within 50 ms, uncached within 150 ms. The last line gives this machine's floor:
one draw of an unchanged canvas at this window size (software OpenGL here).

    xvfb-run -a -s "-screen 0 1920x1200x24" .venv/bin/python benchmarks/napari_ux.py [--session DIR] [--moves 6]

Without ``--session`` it renders a 1920x1080 capture of 8 cameras x 20 frames and runs
detection and tracking on it first (a few minutes).
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def make_session(out: Path, frames: int) -> Path:
    from hairlab import pipeline
    from hairlab.synth import SynthOptions, synthesize

    paths = synthesize(out, SynthOptions(frames=frames, size=(1920, 1080), cameras=8, seed=5), progress=True)
    pipeline.run_detect(paths["session"], progress=True)
    pipeline.run_track(paths["session"], progress=True)
    return paths["session"]


def open_viewer(session: Path):
    import napari

    from napari_hairlab import _testing as T
    from napari_hairlab._widgets import HairlabWidget

    viewer = napari.Viewer(show=True)
    viewer.window.resize(1600, 1000)
    t0 = time.perf_counter()
    viewer.open(str(session), plugin="napari-hairlab")
    dock = HairlabWidget(viewer)  # as a user works: with the dock
    viewer.window.add_dock_widget(dock, name="hairlab")
    T.canvas_widget(viewer).repaint()
    opened = time.perf_counter() - t0
    T.wait_until(lambda: False, 1.6)  # the first view settles
    return viewer, dock, opened


_DRAWS: dict = {}


def draw(viewer) -> None:
    """Turn the event loop until the canvas has drawn once: what the loop does by itself (a change
    posts a draw), and a draw now if it did not (an unchanged canvas: the floor)."""
    from qtpy.QtWidgets import QApplication

    canvas = viewer.window._qt_viewer.canvas
    drawn = _DRAWS.get(id(canvas))
    if drawn is None:
        drawn = _DRAWS[id(canvas)] = [0]
        canvas._scene_canvas.events.draw.connect(lambda _e: drawn.__setitem__(0, drawn[0] + 1))
    n = drawn[0]
    QApplication.instance().processEvents()
    if drawn[0] == n:
        canvas.native.repaint()  # one draw, now


def scrub(viewer, moves: int) -> tuple[list[float], list[float], float]:
    n_frames = int(viewer.dims.range[0].stop) + 1

    def move(frame: int) -> float:
        t = time.perf_counter()
        viewer.dims.set_current_step(0, frame)
        draw(viewer)
        return time.perf_counter() - t

    new = [int(f) for f in np.linspace(1, n_frames - 1, min(moves, n_frames - 1))]
    move(0)
    uncached = [move(f) for f in new]
    cached = [move(f) for f in new[::-1]] + [move(f) for f in new]
    floor = []
    for _ in range(6):
        t = time.perf_counter()
        draw(viewer)
        floor.append(time.perf_counter() - t)
    return uncached, cached, float(np.median(floor))


def stall(action, until=lambda: True, settle: float = 0.25) -> float:
    """Worst event-loop stall (s) while `action` runs and until `until()` holds (and `settle` s after)."""
    from napari_hairlab import _testing as T

    with T.StallMeter() as m:
        action()
        m.run(until, 300)
        T.wait_until(lambda: False, settle)
    return m.worst


def naming(session: Path, truth2d: pd.DataFrame, rows: dict) -> None:
    """Name three strands in a session without names: click latency, stalls of click and Enter."""
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import world_point

    viewer, dock, _ = open_viewer(session)
    ctl = dock.ctl
    t0 = truth2d[truth2d.frame == 0].set_index(["camera", "strand", "stripe"])
    answered = {}
    ctl.message.connect(lambda m: answered.setdefault("t", time.perf_counter()))
    clicks, click_stalls, enter_stalls = [], [], []
    for strand in list(ctl.state.colors)[:3]:
        k = next(((c, strand, j) for j in range(6) for c in ctl.pair if (c, strand, j) in t0.index
                  and t0.loc[(c, strand, j), "visible"] >= 0.9), None)
        if k is None:
            continue
        ctl.set_target(k[1:])
        r = t0.loc[k]
        where = world_point(viewer, k[0], float(r.x) + 1.0, float(r.y) - 1.0, 0)
        T.hover(viewer, where)
        answered.clear()
        t = time.perf_counter()
        click_stalls.append(stall(lambda where=where: T.click(viewer, where), lambda: not ctl.proposing))
        clicks.append(answered.get("t", np.nan) - t)
        enter_stalls.append(stall(lambda: T.key(viewer, "Enter")))
    rows["naming click: answered"] = clicks
    rows["naming click: worst stall"] = click_stalls
    rows["Enter (accept proposed names)"] = enter_stalls
    viewer.close()


def correcting(viewer, dock, rows: dict) -> None:
    """Three drags, L and Ctrl+Z in one camera at 3x its fitted zoom (where a user corrects: a 6 px move is
    about 6 screen pixels there, beyond a click's 3), each centred on its point first."""
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import _view, world_point, zoom_to_camera

    ctl, st = dock.ctl, dock.ctl.state
    frame = 8
    viewer.dims.set_current_step(0, frame)
    zoom_to_camera(viewer, "cam3")
    view = _view(viewer)
    view.zoom = 3 * view.zoom

    def centre_on(r):
        view.center = tuple(world_point(viewer, "cam3", r.x, r.y, frame)[1:])
        T.wait_until(lambda: False, 0.3)

    t = st.tracks
    pts = t[(t.camera == "cam3") & (t.frame == frame) & (t.status == "tracked")]
    drags, losts, undos = [], [], []
    for i in range(3):
        r = pts.iloc[4 * i]
        centre_on(r)
        a = world_point(viewer, "cam3", r.x, r.y, frame)
        b = world_point(viewer, "cam3", r.x + 6, r.y + 2, frame)
        n = len(st.corrections)
        drags.append(stall(lambda a=a, b=b: T.drag(viewer, a, b),
                           lambda n=n: ctl.worker is None and len(st.corrections) > n))
        if len(st.corrections) <= n:
            raise RuntimeError(f"drag {i}: no correction made (taken as a click?)")
        q = pts.iloc[4 * i + 2]
        centre_on(q)
        T.click(viewer, world_point(viewer, "cam3", q.x, q.y, frame))
        n = len(st.corrections)
        losts.append(stall(lambda: T.key(viewer, "L"), lambda: ctl.worker is None))
        if len(st.corrections) <= n:
            raise RuntimeError(f"L {i}: nothing marked lost (no point selected?)")
        undos.append(stall(lambda: T.key(viewer, "Ctrl+Z"), lambda: ctl.worker is None))
    rows["drag (retracked, written)"] = drags
    rows["L (lost, retracked)"] = losts
    rows["Ctrl+Z (retracked)"] = undos


def run_end(viewer, dock, rows: dict) -> None:

    pipe = dock.pipeline
    for s in pipe.checks:
        pipe.checks[s].setChecked(s == "track")
    marks = {}
    orig = pipe._done

    def done(loaded):
        t = time.perf_counter()
        orig(loaded)
        marks["apply"] = time.perf_counter() - t

    pipe.worker = None
    pipe._done = done
    rows["end of a Run (track): worst stall"] = [stall(pipe.run, lambda: pipe.worker is None and "apply" in marks,
                                                       settle=0.5)]
    rows["end of a Run: layers updated in"] = [marks.get("apply", np.nan)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--session", type=Path)
    ap.add_argument("--frames", type=int, default=20, help="frames of the capture made without --session")
    ap.add_argument("--moves", type=int, default=6, help="slider moves of each kind")
    ap.add_argument("--in-thread", action="store_true",
                    help="retrack and Run in a thread of napari's process, not in hairlab's worker process "
                         "(to compare)")
    args = ap.parse_args()
    if args.in_thread:
        from napari_hairlab import _worker

        _worker.enabled = False
    tmp = tempfile.TemporaryDirectory(prefix="hairlab-ux-")
    session = args.session or make_session(Path(tmp.name), args.frames)
    truth = session.parent / "truth" / "points2d.parquet"

    viewer, dock, opened = open_viewer(session)
    rows: dict[str, list[float]] = {}
    n_cams, layers = len(dock.ctl.state.cameras), len(viewer.layers)
    uncached, cached, floor = scrub(viewer, args.moves)
    correcting(viewer, dock, rows)
    run_end(viewer, dock, rows)
    viewer.close()
    if truth.exists():  # naming needs the truth to click where a user would
        fresh = Path(tmp.name) / "unnamed"
        shutil.copytree(session, fresh, ignore=shutil.ignore_patterns(".autosave", "*.lock"))
        for f in ("first_frame.csv", "corrections.csv", "not_visible.csv"):
            (fresh / "labels" / f).unlink(missing_ok=True)
        for f in ("tracks2d.parquet", "points3d.parquet", "review.csv"):
            (fresh / "output" / f).unlink(missing_ok=True)
        naming(fresh, pd.read_parquet(truth), rows)

    def line(name, ts, goal=""):
        ts = np.asarray(ts, float) * 1000
        return f"{name:<38} median {np.nanmedian(ts):7.1f} ms   worst {np.nanmax(ts):7.1f} ms   {goal}"

    where = "a thread of napari's process" if args.in_thread else "hairlab's worker process"
    print(f"session {session}: {n_cams} cameras at 1920x1080, {layers} layers, window 1600x1000; "
          f"retrack and Run in {where}")
    print(f"open (reader + layers + first draw)    {opened:7.2f} s")
    print(line("uncached move, all cameras", uncached, "(goal 150 ms)"))
    print(line("cached move, all cameras", cached, "(goal 50 ms)"))
    for name, ts in rows.items():  # every action's worst stall, and the click's answer, within 100 ms
        print(line(name, ts, "" if "updated in" in name else "(goal 100 ms)"))
    print(f"{'floor: one draw of an unchanged canvas':<38} median {floor * 1000:7.1f} ms")
    tmp.cleanup()


if __name__ == "__main__":
    main()
