"""3D accuracy with every identity right, at the paper's resolution.

Synthesises a capture (1920x1080, 8 cameras; or uses ``--capture DIR`` made by
``hairlab synth``), detects the stripes with the configured detector, names each
detection after the true stripe it belongs to (:func:`hairlab.evaluate.oracle_tracks`,
so tracking errors are out of the picture), triangulates (robust), fills the gaps,
and prints the 3D error against the truth: median and RMSE over the points seen
by at least two cameras, and the coverage after filling with the share of filled
points per status. Also runs DLT and the paper's parallel stereo on the same tracks.

    .venv/bin/python benchmarks/accuracy3d.py              # synthesises 30 frames at 1080p (a few minutes)
    .venv/bin/python benchmarks/accuracy3d.py --capture demo
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from hairlab.evaluate import oracle_tracks, point_errors
from hairlab.io import read_parquet
from hairlab.pipeline import run_detect
from hairlab.session import Session
from hairlab.synth import SynthOptions, synthesize
from hairlab.tables import DETECTIONS, TRUTH2D, TRUTH3D
from hairlab.triangulate import fill_gaps, triangulate_tracks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path, help="A folder made by `hairlab synth` (session/ and truth/).")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="1920x1080")
    a = ap.parse_args()
    tmp = None
    if a.capture is None:
        tmp = tempfile.TemporaryDirectory()
        a.capture = Path(tmp.name)
        w, h = (int(v) for v in a.size.split("x"))
        t = time.perf_counter()
        synthesize(a.capture, SynthOptions(frames=a.frames, size=(w, h)), progress=False)
        print(f"synthesised {a.frames} frames at {w}x{h} in {time.perf_counter() - t:.0f} s")
    s = Session(a.capture / "session")
    cfg = s.config
    t = time.perf_counter()
    run_detect(s)
    print(f"detection ({cfg.detect.method}): {time.perf_counter() - t:.1f} s")
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    truth2d = read_parquet(a.capture / "truth" / "points2d.parquet", list(TRUTH2D))
    truth3d = read_parquet(a.capture / "truth" / "points3d.parquet", list(TRUTH3D))
    tracks = oracle_tracks(det, truth2d, stripe_colors=cfg.hair.stripe_colors)
    size = s.calibration.cameras[0].size
    print(f"capture: {len(cfg.cameras)} cameras, {s.n_frames} frames, {size[0]}x{size[1]}; "
          f"{len(tracks)} named 2D points of {len(det)} detections")
    print(f"{'method':<10}{'seconds':>8}{'seen >= 2':>11}{'median mm':>11}{'RMSE mm':>9}{'p99 mm':>8}"
          f"{'covered':>9}  filled by status")
    for method in ("robust", "dlt", "parallel"):
        t = time.perf_counter()
        options = dataclasses.replace(cfg.triangulate, method=method, fill="spline")
        pts = triangulate_tracks(tracks, s.calibration, hair=cfg.hair, n_frames=s.n_frames, options=options)
        dt = time.perf_counter() - t
        filled = fill_gaps(pts, hair=cfg.hair, options=options)
        m = point_errors(filled, truth3d)
        meas = (m.status == "measured").to_numpy()
        e = m.error_mm.to_numpy()[meas]
        covered = np.isfinite(m.error_mm).mean()
        counts = m.status[~meas].value_counts()
        print(f"{method:<10}{dt:>8.2f}{100 * meas.mean():>10.1f}%{np.median(e):>11.3f}{np.sqrt(np.mean(e**2)):>9.3f}"
              f"{np.percentile(e, 99):>8.2f}{100 * covered:>8.1f}%  "
              + ", ".join(f"{k} {100 * v / len(m):.1f}%" for k, v in counts.items()))
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
