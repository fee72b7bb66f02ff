"""Identity: share of frame x strand x stripe points within 20 mm of the truth, per tracker.

For each capture (made by ``hairlab synth``; or synthesised here), runs the
default pipeline with ``[track] method = "multiview"`` and ``"nearest"`` on the same
detections and prints the share within 20 mm, the median and RMSE, and the
tracking time.

    .venv/bin/python benchmarks/identity.py CAPTURE [CAPTURE ...]
    .venv/bin/python benchmarks/identity.py --synth   # 960x540: all cameras labelled, two labelled, a harder
                                                      # one with all and with two labelled
    .venv/bin/python benchmarks/identity.py --detect paper CAPTURE   # with the paper's detector
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

import pandas as pd

from hairlab.config import load_config, save_config
from hairlab.evaluate import compare_points3d
from hairlab.io import read_parquet
from hairlab.pipeline import run_detect, run_track, run_triangulate
from hairlab.synth import SynthOptions, synthesize
from hairlab.tables import POINTS3D, TRUTH3D

SYNTH = {
    "960x540, all cameras labelled": SynthOptions(frames=60, size=(960, 540)),
    "960x540, labels in cam0+cam1 only": SynthOptions(frames=60, size=(960, 540), label_cameras=("cam0", "cam1")),
    "960x540, wind 2, moving head": SynthOptions(frames=60, size=(960, 540), wind=2.0, head_motion=1.0, seed=5),
    "960x540, wind 2, moving head, labels in cam0+cam1 only": SynthOptions(
        frames=60, size=(960, 540), wind=2.0, head_motion=1.0, seed=5, label_cameras=("cam0", "cam1")),
}


def evaluate(capture: Path, work: Path, detector: str | None = None) -> list[str]:
    lines = []
    det_done = None
    for method in ("multiview", "nearest"):
        s = work / f"{capture.name}-{method}"
        shutil.copytree(capture / "session", s, dirs_exist_ok=True)
        cfg = load_config(s / "hairlab.toml")
        cfg = dataclasses.replace(cfg, track=dataclasses.replace(cfg.track, method=method))
        if detector:
            cfg = dataclasses.replace(cfg, detect=dataclasses.replace(cfg.detect, method=detector))
        save_config(cfg, s / "hairlab.toml")
        if det_done is None:
            if detector or not (s / "output" / "detections.parquet").exists():
                run_detect(s, workers=2)
            det_done = s / "output" / "detections.parquet"
        else:
            (s / "output").mkdir(exist_ok=True)
            shutil.copy(det_done, s / "output" / "detections.parquet")
        t = time.perf_counter()
        run_track(s)
        dt = time.perf_counter() - t
        run_triangulate(s)
        r = compare_points3d(read_parquet(s / "output" / "points3d.parquet", list(POINTS3D)),
                             read_parquet(capture / "truth" / "points3d.parquet", list(TRUTH3D)))
        lines.append(f"  {method:<10} within 20 mm {100 * r['within']:6.2f} %   median {r['median_mm']:6.2f} mm   "
                     f"RMSE {r['rmse_mm']:6.1f} mm   tracking {dt:5.1f} s")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("captures", nargs="*", type=Path)
    ap.add_argument("--synth", action="store_true", help="Synthesise the three standard captures first.")
    ap.add_argument("--detect", choices=["default", "paper"],
                    help="Detect again with this detector (default: each capture's own, or its detections).")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        caps = [(str(c), c) for c in a.captures]
        if a.synth:
            for name, opt in SYNTH.items():
                out = tmp / f"cap{len(caps)}"
                synthesize(out, opt, progress=False)
                caps.append((name, out))
        for name, cap in caps:
            labels = pd.read_csv(cap / "session" / "labels" / "first_frame.csv")
            print(f"{name}: first-frame labels in {labels.camera.nunique()} cameras")
            for line in evaluate(cap, tmp, a.detect):
                print(line, flush=True)


if __name__ == "__main__":
    main()
