"""Accuracy and smoothness on studio-like captures (issue 23), beside the clean ones, in one run.

For each capture (``hairlab.synth.studio_options`` with different seeds and strengths, calm and
windy, at 1920x1080 and 960x540, 8 cameras, and clean captures of the same sizes) it renders the
footage, runs detect -> track -> triangulate with ``[smooth] method = "none"`` (the output before
smoothing), then smooths that output with the configured smoother, and prints for both:

identity (share of truth points within 20 mm), median, RMSE and 95th percentile of the 3D error,
jitter (95th percentile and max of the frame-to-frame second difference of the error vector, per
point track), the mean error of the last tenth of the take over the first, the share of tracked 2D
points more than 3 px from their stripe's true centre, and the peak tip speed of the truth and of
the output (the fastest tip, and the median over strands of each tip's peak); then, of the smoothed
output, the error by status (``hairlab.evaluate.error_by_status``: points measured by 4+, 3 or 2 cameras,
interpolated, pattern-filled, held; each kind's share, RMSE and share of the squared error).

Then every studio capture's default output (smoothed) is checked against the goals: RMSE <= 1.0 mm
(1.3 mm at 960x540), p95 <= 2 mm, jitter p95 <= 2 mm, identity >= 99.9 %, last tenth within 20 % of
the first; and every clean capture's smoothed output against its unsmoothed one (it must lose nothing).

    .venv/bin/python benchmarks/studio.py                  # six captures, 30 frames (tens of minutes on 2 cores)
    .venv/bin/python benchmarks/studio.py --quick          # two 960x540 captures of 16 frames
    .venv/bin/python benchmarks/studio.py --keep /tmp/studio   # keep the captures; a rerun reuses them
    .venv/bin/python benchmarks/studio.py --keep /tmp/studio --reuse-output   # and the tracking (smoothing only)
    .venv/bin/python benchmarks/studio.py --losses         # and where each capture loses identity
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from hairlab import registry
from hairlab.config import SmoothConfig, load_config, save_config
from hairlab.evaluate import compare_points3d, compare_tracks2d
from hairlab.io import read_parquet
from hairlab.pipeline import run_detect, run_track, run_triangulate
from hairlab.session import Session
from hairlab.synth import SynthOptions, studio_options, synthesize
from hairlab.tables import POINTS3D, TRACKS2D, TRUTH2D, TRUTH3D

GOALS = {"rmse_mm": 1.0, "p95_mm": 2.0, "jitter_p95_mm": 2.0, "within": 0.999, "last_first": 1.2}
RMSE_960 = 1.3


def captures(quick: bool, frames: int) -> list[tuple[str, SynthOptions]]:
    """(name, options) of every capture of the run."""
    if quick:
        f = min(frames, 16)
        return [
            ("clean-960-windy", SynthOptions(frames=f, size=(960, 540), seed=0, wind=2.0)),
            ("studio-960-s3-windy", studio_options(seed=3, frames=f, size=(960, 540), wind=2.0)),
        ]
    return [
        ("clean-1080-calm", SynthOptions(frames=frames, size=(1920, 1080), seed=0, wind=1.0)),
        ("studio-1080-s1-calm", studio_options(seed=1, frames=frames, size=(1920, 1080), wind=1.0)),
        ("studio-1080-s2-windy", studio_options(seed=2, strength=1.2, frames=frames, size=(1920, 1080), wind=2.0)),
        ("clean-960-windy", SynthOptions(frames=frames, size=(960, 540), seed=0, wind=2.0)),
        ("studio-960-s3-calm", studio_options(seed=3, frames=frames, size=(960, 540), wind=1.0)),
        ("studio-960-s4-windy", studio_options(seed=4, strength=0.7, frames=frames, size=(960, 540), wind=2.0)),
    ]


def tip_speeds(points3d) -> np.ndarray:
    """(S,) each strand's peak tip speed, metres per frame (frame-to-frame steps of its last stripe)."""
    tip = points3d[points3d.stripe == points3d.stripe.max()].sort_values(["strand", "frame"])
    S = tip.strand.nunique()
    xyz = tip[["x", "y", "z"]].to_numpy(float).reshape(S, -1, 3)
    return np.nanmax(np.linalg.norm(np.diff(xyz, axis=1), axis=-1), axis=1)


def measure(folder: Path, options: SynthOptions, *, reuse_output: bool = False) -> dict:
    """Render (unless already there), run and evaluate one capture: figures before and after smoothing.

    `reuse_output`: keep an unsmoothed ``output/points3d.parquet`` of an earlier run of this benchmark."""
    timing = {}
    meta = folder / "truth" / "synth.json"
    want = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(options).items()}
    if not (meta.is_file() and json.loads(meta.read_text()) == want):
        t = time.perf_counter()
        synthesize(folder, options, progress=False, overwrite=True)
        timing["render_s"] = time.perf_counter() - t
    session = folder / "session"
    cfg = load_config(session / "hairlab.toml")
    smooth = SmoothConfig()  # today's defaults, not those a kept capture was written with
    save_config(dataclasses.replace(cfg, smooth=dataclasses.replace(smooth, method="none")), session / "hairlab.toml")
    raw_file = session / "output" / "points3d.parquet"
    if not (reuse_output and raw_file.is_file() and "render_s" not in timing):
        t = time.perf_counter()
        run_detect(session)
        run_track(session)
        run_triangulate(session)
        timing["run_s"] = time.perf_counter() - t
    s = Session(session)
    raw = read_parquet(s.output("points3d"), list(POINTS3D))
    t = time.perf_counter()
    smoothed = registry.method("smoother", smooth.method).load()(raw, s.calibration, fps=cfg.capture.fps,
                                                                  options=smooth)
    timing["smooth_s"] = time.perf_counter() - t
    save_config(dataclasses.replace(cfg, smooth=smooth), session / "hairlab.toml")  # default smoothing
    truth3d = read_parquet(folder / "truth" / "points3d.parquet", list(TRUTH3D))
    truth2d = read_parquet(folder / "truth" / "points2d.parquet", list(TRUTH2D))
    tracks = read_parquet(s.output("tracks2d"), list(TRACKS2D))
    off = compare_tracks2d(tracks, truth2d)["off"]
    fps = cfg.capture.fps
    v_true = tip_speeds(truth3d) * fps
    out = {"timing": timing, "truth_tip": v_true}
    for name, pts in (("raw", raw), ("smoothed", smoothed)):
        r = compare_points3d(pts, truth3d)
        r["off2d"] = off
        r["tip"] = tip_speeds(pts) * fps
        out[name] = r
    return out


def row(label: str, r: dict, v_true: np.ndarray) -> str:
    return (f"  {label:<9}{100 * r['within']:>9.2f}{r['median_mm']:>8.2f}{r['rmse_mm']:>7.2f}{r['p95_mm']:>7.2f}"
            f"{r['jitter_p95_mm']:>8.2f}{r['jitter_max_mm']:>8.1f}{r['last_first']:>7.2f}{100 * r['off2d']:>8.1f}"
            f"   {v_true.max():.2f} / {np.nanmax(r['tip']):.2f}"
            f"   {np.median(v_true):.2f} / {np.nanmedian(r['tip']):.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="Two 960x540 captures of at most 16 frames.")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--keep", type=Path, help="Keep the captures in this folder (a rerun reuses them).")
    ap.add_argument("--reuse-output", action="store_true",
                    help="With --keep: evaluate the unsmoothed points3d of an earlier run again (no detect/track).")
    ap.add_argument("--losses", action="store_true",
                    help="Also print where each capture's losses of identity start (benchmarks/identity_losses.py).")
    a = ap.parse_args()
    tmp = None
    if a.keep is None:
        tmp = tempfile.TemporaryDirectory()
        root = Path(tmp.name)
    else:
        root = a.keep
        root.mkdir(parents=True, exist_ok=True)
    results = {}
    for name, options in captures(a.quick, a.frames):
        results[name] = (options, measure(root / name, options, reuse_output=a.reuse_output))
        t = results[name][1]["timing"]
        print(f"{name}: " + ", ".join(f"{k} {v:.0f}" for k, v in t.items()), flush=True)
    print("\nidentity = share of truth points within 20 mm; jitter = 2nd difference of the error over frames;"
          "\nlast/1st = mean error of the last tenth of the take over the first; 2D>3px = tracked 2D points more"
          "\nthan 3 px from their stripe's true centre; tip speed truth / output (m/s): fastest tip, median of peaks")
    print(f"  {'':<9}{'ident %':>9}{'median':>8}{'RMSE':>7}{'p95':>7}{'jit p95':>8}{'jit max':>8}{'last/1st':>8}"
          f"{'2D>3px%':>8}   {'peak tip':>11}   {'median peak':>11}")
    failures = []
    for name, (options, m) in results.items():
        o = options
        effects = (f"shutter {o.shutter:.2f}, specular {o.specular:.2f}, fibre {o.fibre:.2f}, bands +-"
                   f"{1000 * o.band_jitter:.1f} mm, backdrop {o.backdrop:.2f}, shadow {o.shadow:.2f}, objects "
                   f"{o.objects}, crf {o.crf}") if o.studio else "clean"
        print(f"{name} ({o.size[0]}x{o.size[1]}, {o.cameras} cameras, {o.frames} frames, wind {o.wind:g}; {effects})")
        print(row("before", m["raw"], m["truth_tip"]))
        print(row("smoothed", m["smoothed"], m["truth_tip"]))
        r = m["smoothed"]
        print("  by status (smoothed; share of points / RMSE mm / share of the squared error): " + ", ".join(
            f"{k} {100 * v['share']:.1f}% / {v['rmse_mm']:.2f} / {100 * v['squared']:.0f}%"
            for k, v in r["by_status"].items()))
        if o.studio:
            goals = dict(GOALS, rmse_mm=RMSE_960 if o.size[0] <= 960 else GOALS["rmse_mm"])
            for key, goal in goals.items():
                ok = r[key] >= goal if key == "within" else r[key] <= goal
                if key == "last_first":
                    ok = abs(r[key] - 1) <= 0.2
                if not ok:
                    failures.append(f"{name}: {key} {r[key]:.4g} (goal {'>=' if key == 'within' else '<='} {goal})")
        else:
            raw = m["raw"]
            for key in ("rmse_mm", "p95_mm", "median_mm", "jitter_p95_mm"):
                if r[key] > raw[key] * 1.01 + 1e-6:
                    failures.append(f"{name}: smoothing made {key} worse ({raw[key]:.3f} -> {r[key]:.3f} mm)")
            if r["within"] < raw["within"]:
                failures.append(f"{name}: smoothing lost identity ({raw['within']:.4f} -> {r['within']:.4f})")
    print("\ngoals (default output, smoothed): " + ("all met" if not failures else f"{len(failures)} missed"))
    for f in failures:
        print(f"  missed  {f}")
    if a.losses:  # of the output as run (unsmoothed): what the tracker and the fills did
        from identity_losses import report

        for name in results:
            print("\n".join(report(root / name / "session", root / name / "truth")), flush=True)
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
