"""How fast one correction comes back: MultiviewTracker.correct against a full retrack.

On a capture made by ``hairlab synth`` (default: synthesises 960x540, 60 frames), runs
the multi-view tracker once, then applies corrections the way the napari plugin does
(one point in one camera, dragged onto the detection nearest its true position) at
several frames, and prints for each the time of ``correct()``, how many frames it
retracked, and the time of a full run for comparison.

    .venv/bin/python benchmarks/corrections.py [--capture DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hairlab.pipeline import run_detect
from hairlab.session import Session
from hairlab.synth import SynthOptions, synthesize
from hairlab.track import make_tracker


def drag_and_time(trk, det, camera, frame, strand, stripe, x_true, y_true):
    """Correct one point onto the detection nearest its true position; (seconds, frames retracked)."""
    d = det[(det.camera == camera) & (det.frame == frame)]
    near = d.iloc[int(np.argmin(np.hypot(d.x - x_true, d.y - y_true)))]
    corr = pd.DataFrame([{"camera": camera, "frame": frame, "strand": strand, "stripe": int(stripe),
                          "x": near.x, "y": near.y, "lost": False}])
    t = time.perf_counter()
    changed = trk.correct(corr)
    return time.perf_counter() - t, changed.frame.nunique()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path)
    a = ap.parse_args()
    tmp = None
    if a.capture is None:
        tmp = tempfile.TemporaryDirectory()
        a.capture = Path(tmp.name)
        synthesize(a.capture, SynthOptions(frames=60, size=(960, 540)), progress=False)
    s = Session(a.capture / "session")
    if not s.output("detections").exists():
        run_detect(s)
    cfg = s.config
    det = pd.read_parquet(s.output("detections"))
    truth = pd.read_parquet(a.capture / "truth" / "points2d.parquet")
    trk = make_tracker(det, s.labels(), hair=cfg.hair, n_frames=s.n_frames, cameras=s.calibration, options=cfg.track,
                       snap_tolerance=cfg.labels.snap_tolerance, outlier_threshold=cfg.triangulate.outlier_threshold)
    t = time.perf_counter()
    trk.run()
    full = time.perf_counter() - t
    print(f"capture: {len(cfg.cameras)} cameras x {s.n_frames} frames; full multi-view tracking {full:.2f} s "
          f"({1000 * full / s.n_frames:.0f} ms per frame, all cameras)")
    rng = np.random.default_rng(0)
    vis = truth[truth.in_frame & (truth.visible >= 0.8)]
    times = []
    for frame in (5, 20, 35, 50):
        row = vis[vis.frame == frame].iloc[int(rng.integers(0, (vis.frame == frame).sum()))]
        dt, n = drag_and_time(trk, det, row.camera, frame, row.strand, row.stripe, row.x, row.y)
        times.append(dt)
        print(f"correction at frame {frame:>2} ({row.camera} {row.strand}:{row.stripe}): {1000 * dt:6.0f} ms, "
              f"{n} frame(s) retracked ({1000 * dt / max(n, 1):.0f} ms per frame)")
    # corrections that fix a wrong point: its effect runs on until the tracks settle
    t2 = trk.tracks()
    m = t2[t2.status == "tracked"].merge(vis, on=["camera", "frame", "strand", "stripe"], suffixes=("", "_t"))
    wrong = m[np.hypot(m.x - m.x_t, m.y - m.y_t) > 6].drop_duplicates(["strand", "stripe"]).head(3)
    for row in wrong.itertuples():
        dt, n = drag_and_time(trk, det, row.camera, row.frame, row.strand, row.stripe, row.x_t, row.y_t)
        times.append(dt)
        print(f"fixing a wrong point at frame {row.frame:>2} ({row.camera} {row.strand}:{row.stripe}): "
              f"{1000 * dt:6.0f} ms, {n} frame(s) retracked")
    print(f"median correction {1000 * np.median(times):.0f} ms; full retrack {1000 * full:.0f} ms "
          f"(ratio {full / np.median(times):.1f}x)")
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
