"""3D accuracy at the paper's resolution, before and after the occlusion-aware observations, in one run.

For each capture (``--capture DIR`` made by ``hairlab synth``, repeatable; by default a calm
and a windy one are synthesised at ``--size``), detects the stripes with the configured
detector, then:

* **hairlab**: tracks them (``[track]``, the multi-view tracker), triangulates (robust) and
  fills the gaps, once with ``occlusion_passes = 0`` and neither chain check nor two-view gate
  (every observation at its detection, weight 1: before) and once with the configured passes
  (partly hidden bands shifted back to their centre, merged/split/hidden ones down-weighted,
  points off their strand's chain rejected, two-view points checked against the filling:
  after). Prints the 3D error against
  the truth over every point (median, RMSE, p95, identity = share within 20 mm, mean error of
  the last tenth of the take over the first's, as ``hairlab evaluate``), and the share of
  tracked 2D points more than 3 px from their stripe's true centre: as detected, after the
  shifts, and among the observations that count (weight >= 0.5);
* **oracle**: names each detection after the true stripe it belongs to
  (:func:`hairlab.evaluate.oracle_tracks`, tracking errors out of the picture) and
  triangulates with robust, DLT and the paper's parallel stereo, and robust after the
  occlusion pass; median and RMSE over the points seen by at least two cameras.

    .venv/bin/python benchmarks/accuracy3d.py                       # calm + windy, 30 frames at 1080p (minutes)
    .venv/bin/python benchmarks/accuracy3d.py --size 960x540
    .venv/bin/python benchmarks/accuracy3d.py --capture calm --capture windy
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hairlab.evaluate import compare_points3d, oracle_tracks, point_errors
from hairlab.io import read_parquet
from hairlab.pipeline import run_detect
from hairlab.session import Session
from hairlab.synth import SynthOptions, synthesize
from hairlab.tables import DETECTIONS, TRUTH2D, TRUTH3D
from hairlab.track import observation_quality, track
from hairlab.triangulate import fill_gaps, triangulate, triangulate_tracks

KEY = ["camera", "frame", "strand", "stripe"]


def off_centre(tracks: pd.DataFrame, truth2d: pd.DataFrame, *, px: float = 3.0) -> tuple[float, float, float]:
    """Shares of tracked 2D points farther than `px` from their stripe's true centre: as detected, at
    x + dx, y + dy, and among the observations with weight >= 0.5 (at x + dx)."""
    t = tracks[tracks.status == "tracked"].merge(truth2d[KEY + ["x", "y"]], on=KEY, suffixes=("", "_t"))
    raw = np.hypot(t.x - t.x_t, t.y - t.y_t)
    dx = t.dx if "dx" in t else 0.0
    dy = t.dy if "dy" in t else 0.0
    fixed = np.hypot(t.x + dx - t.x_t, t.y + dy - t.y_t)
    w = t.weight if "weight" in t else pd.Series(1.0, index=t.index)
    return float((raw > px).mean()), float((fixed > px).mean()), float((fixed[w >= 0.5] > px).mean())


def errors(points3d: pd.DataFrame, truth3d: pd.DataFrame, *, measured_only: bool = False) -> tuple[float, ...]:
    m = point_errors(points3d, truth3d)
    e = m.error_mm.to_numpy()
    if measured_only:
        e = e[(m.status == "measured").to_numpy()]
    e = e[np.isfinite(e)]
    return float(np.median(e)), float(np.sqrt(np.mean(e**2))), float(np.percentile(e, 95))


def bench(capture: Path) -> None:
    s = Session(capture / "session")
    cfg = s.config
    t = time.perf_counter()
    run_detect(s)
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    truth2d = read_parquet(capture / "truth" / "points2d.parquet", list(TRUTH2D))
    truth3d = read_parquet(capture / "truth" / "points3d.parquet", list(TRUTH3D))
    size = s.calibration.cameras[0].size
    print(f"\n== {capture.name}: {len(cfg.cameras)} cameras, {s.n_frames} frames, {size[0]}x{size[1]}; "
          f"detection ({cfg.detect.method}) {time.perf_counter() - t:.1f} s")
    print(f"{'hairlab':<22}{'seconds':>8}{'median mm':>11}{'RMSE mm':>9}{'p95 mm':>8}{'identity':>10}"
          f"{'last/first':>11}{'>3 px detected':>16}{'at x+dx':>9}{'weight>=.5':>12}")
    for name, passes in (("before (no occlusion)", 0), ("after", cfg.track.occlusion_passes)):
        t = time.perf_counter()
        options = dataclasses.replace(cfg.track, occlusion_passes=passes)
        tracks = track(det, s.labels(), hair=cfg.hair, n_frames=s.n_frames, cameras=s.calibration, options=options,
                       snap_tolerance=cfg.labels.snap_tolerance, outlier_threshold=cfg.triangulate.outlier_threshold,
                       band_width=cfg.agreement.width, band_length=cfg.agreement.band_length)
        # before: as hairlab was, no chain check or two-view gate either
        tri = cfg.triangulate if passes else dataclasses.replace(cfg.triangulate, chain_tolerance=0.0, min_weight=0.0,
                                                                 two_view_gate=0.0)
        pts = triangulate(tracks, s.calibration, hair=cfg.hair, n_frames=s.n_frames, options=tri)
        dt = time.perf_counter() - t
        r = compare_points3d(pts, truth3d)
        a, b, c = off_centre(tracks, truth2d)
        print(f"{name:<22}{dt:>8.1f}{r['median_mm']:>11.3f}{r['rmse_mm']:>9.3f}{r['p95_mm']:>8.2f}"
              f"{100 * r['within']:>9.2f}%{r['last_first']:>11.2f}{100 * a:>15.1f}%{100 * b:>8.1f}%{100 * c:>11.1f}%")

    tracks = oracle_tracks(det, truth2d, stripe_colors=cfg.hair.stripe_colors)
    print(f"{'oracle':<22}{'seconds':>8}{'median mm':>11}{'RMSE mm':>9}{'p95 mm':>8}   (measured points; "
          f"{len(tracks)} named 2D points of {len(det)} detections)")
    for method in ("robust", "dlt", "parallel", "robust+occlusion"):
        t = time.perf_counter()
        options = dataclasses.replace(cfg.triangulate, method=method.split("+")[0], fill="spline")
        tr = tracks
        if method.endswith("occlusion"):
            tr = observation_quality(tracks, s.calibration, hair=cfg.hair, n_frames=s.n_frames, options=cfg.track,
                                     band_width=cfg.agreement.width, band_length=cfg.agreement.band_length,
                                     outlier_threshold=cfg.triangulate.outlier_threshold)
        pts = fill_gaps(triangulate_tracks(tr, s.calibration, hair=cfg.hair, n_frames=s.n_frames, options=options),
                        hair=cfg.hair, options=options)
        dt = time.perf_counter() - t
        med, rmse, p95 = errors(pts, truth3d, measured_only=True)
        print(f"{method:<22}{dt:>8.2f}{med:>11.3f}{rmse:>9.3f}{p95:>8.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--capture", type=Path, action="append",
                    help="A folder made by `hairlab synth` (session/ and truth/); repeatable.")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="1920x1080")
    a = ap.parse_args()
    tmp = None
    captures = a.capture
    if not captures:
        tmp = tempfile.TemporaryDirectory()
        w, h = (int(v) for v in a.size.split("x"))
        captures = []
        for name, wind, head in (("calm", 1.0, 0.0), ("windy", 2.0, 1.0)):
            out = Path(tmp.name) / name
            t = time.perf_counter()
            synthesize(out, SynthOptions(frames=a.frames, size=(w, h), wind=wind, head_motion=head), progress=False)
            print(f"synthesised {name} (wind {wind}, head motion {head}): {a.frames} frames at {w}x{h} "
                  f"in {time.perf_counter() - t:.0f} s")
            captures.append(out)
    for c in captures:
        bench(c)
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
