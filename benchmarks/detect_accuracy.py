"""Detection accuracy on synthetic captures: recall, false detections and centroid error, per detector.

For each capture (made by ``hairlab synth``; or rendered here) and each detector, detects
the first frames of every camera (colour models learnt from the capture's first-frame
labels, as ``hairlab detect`` does) and prints, against the projected true stripe centres:

- recall: share of stripes at least half visible with a detection of their dye within
  ``--tolerance`` px (a stripe is some 38 x 24 px at 1920x1080), matched
  one-to-one, these stripes before the less visible ones
  (:func:`hairlab.evaluate.compare_detections`);
- false: share of detections with no stripe of their dye visible within twice that;
- median error (px) of the centroids of fully visible stripes;
- the time per frame (decode included).

    .venv/bin/python benchmarks/detect_accuracy.py CAPTURE [CAPTURE ...] [--frames 30]
    .venv/bin/python benchmarks/detect_accuracy.py            # renders a 1920x1080 capture (8 cameras, 8 frames)
    .venv/bin/python benchmarks/detect_accuracy.py CAPTURE --set split_factor=1.6   # another setting
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import pandas as pd

from hairlab.detect import background_plate, detect_video
from hairlab.evaluate import compare_detections
from hairlab.pipeline import color_models
from hairlab.session import Session


def evaluate(capture: Path, frames: int, tolerance: float, methods: list[str],
             overrides: dict | None = None) -> list[str]:
    s = Session(capture / "session")
    cfg = s.config
    truth = pd.read_parquet(capture / "truth" / "points2d.parquet")
    truth = truth[truth.frame < frames]
    plates = {c: background_plate(s.path(p)) for c, p in cfg.capture.background.items()}
    lines = []
    for method in methods:
        o = dataclasses.replace(cfg.detect, method=method, **(overrides or {}))
        models = color_models(s) if method == "default" else {}
        t = time.perf_counter()
        det = pd.concat([detect_video(s.video_path(c), camera=c, options=o, stop=frames, background=plates.get(c),
                                      color_model=models.get(c)) for c in cfg.cameras], ignore_index=True)
        ms = 1000 * (time.perf_counter() - t) / (frames * len(cfg.cameras))
        r = compare_detections(det, truth, stripe_colors=cfg.hair.stripe_colors, tolerance=tolerance)
        lines.append(f"  {method:<8} recall {100 * r['recall']:6.2f} %   false {100 * r['false']:5.2f} %   "
                     f"median error {r['median_px']:.3f} px   ({r['stripes']} stripes, {r['detections']} detections, "
                     f"{ms:.1f} ms/frame, {len(models)} colour models)")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("captures", nargs="*", type=Path)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--tolerance", type=float, default=10.0)
    ap.add_argument("--detect", default="default,paper", help="Comma-separated detectors.")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="Override a [detect] number of the capture's hairlab.toml (repeatable).")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        caps = list(a.captures)
        if not caps:
            from hairlab.synth import SynthOptions, synthesize

            synthesize(tmp, SynthOptions(frames=8, size=(1920, 1080), seed=21), progress=False)
            caps = [Path(tmp)]
            a.frames = min(a.frames, 8)
        for cap in caps:
            print(f"{cap} (first {a.frames} frames, tolerance {a.tolerance:g} px)", flush=True)
            overrides = {k: float(v) for k, v in (kv.split("=", 1) for kv in a.set)}
            for line in evaluate(cap, a.frames, a.tolerance, a.detect.split(","), overrides):
                print(line, flush=True)


if __name__ == "__main__":
    main()
