"""Seeing the result: how exactly renders through a camera land, and whether the agreement finds errors.

Prints, measured in one run on synthetic captures:

1. render through a calibrated camera at 960x540: the distance (px) between each drawn
   stripe point and the camera's own projection of its 3D point (goal: within 1 px), for
   every camera, with the synthetic lens and with a strong one; render time per frame;
2. agreement of the reprojection with the dye regions against the 3D error: on the capture
   with its points moved off by a known amount per frame (goal: agreement falls where error
   rises, Spearman clearly negative), and on a windy capture tracked by the paper's tracker
   and by the multi-view one (no planted error: the tracker's own failures);
3. agreement table time per camera image.

    .venv/bin/python benchmarks/seeing.py
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_view import _blob_offsets  # noqa: E402

from hairlab.agreement import agreement_table  # noqa: E402
from hairlab.camera import CameraGroup  # noqa: E402
from hairlab.config import load_config, save_config  # noqa: E402
from hairlab.evaluate import point_errors  # noqa: E402
from hairlab.io import read_parquet, write_parquet  # noqa: E402
from hairlab.pipeline import run  # noqa: E402
from hairlab.synth import SynthOptions, synthesize  # noqa: E402
from hairlab.view import CameraRender  # noqa: E402


def render_accuracy(work: Path) -> None:
    paths = synthesize(work / "render", SynthOptions(frames=3, size=(960, 540), cameras=8, seed=5), progress=False)
    s = paths["session"]
    t = read_parquet(paths["truth"] / "points3d.parquet")
    write_parquet(t.assign(reprojection_error=0.1, n_cameras=8, status="measured", cameras=""),
                  s / "output" / "points3d.parquet")
    print("1. render through a camera at 960x540: drawn stripe point vs Camera.project (px), goal < 1")
    for lens in ("synthetic lens", "strong lens (k1 -0.35, principal point +25 px)"):
        if lens.startswith("strong"):
            g = CameraGroup.load(s / "calibration.toml")
            for cam in g.cameras:
                cam.dist = np.array([-0.35, 0.12, 0.0, 0.0, 0.0])
                cam.matrix[0, 2] += 25.0
            g.dump(s / "calibration.toml")
        errs, times = [], []
        for name in [f"cam{i}" for i in range(8)]:
            r = CameraRender(s, name, skeleton=False, point_size=7)
            for f in range(3):
                t0 = time.perf_counter()
                off = _blob_offsets(r, f)
                times.append(time.perf_counter() - t0)
                errs.append(np.linalg.norm(off, axis=1))
            r.close()
        e = np.concatenate(errs)
        print(f"   {lens:<48} {len(e)} isolated stripes: median {np.median(e):.2f} px, "
              f"95th {np.percentile(e, 95):.2f} px,"
              f" max {e.max():.2f} px; {1000 * np.median(times):.0f} ms per frame")


def planted(work: Path) -> None:
    paths = synthesize(work / "planted", SynthOptions(frames=12, size=(640, 360), cameras=8, seed=3), progress=False)
    s = paths["session"]
    run(s)
    p = read_parquet(s / "output" / "points3d.parquet")
    shift = np.array([0, 0, 4, 8, 0, 12, 16, 0, 24, 32, 0, 6]) / 1000
    rng = np.random.default_rng(0)
    names = sorted(p.strand.unique())
    dirs = rng.normal(size=(len(names), 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    p[["x", "y", "z"]] += dirs[pd.Index(names).get_indexer(p.strand)] * shift[p.frame.to_numpy()][:, None]
    write_parquet(p, s / "output" / "points3d.parquet")
    t0 = time.perf_counter()
    a = agreement_table(s)
    dt = time.perf_counter() - t0
    e = point_errors(p, read_parquet(paths["truth"] / "points3d.parquet")).groupby("frame").error_mm.median()
    m = a.groupby("frame")[["inside", "overlap"]].mean()
    print("2a. points moved off by 0-32 mm per frame (640x360, 12 frames): per-frame agreement vs median 3D error")
    print(f"   Spearman inside {spearmanr(m.inside, e).statistic:+.2f}, "
          f"overlap {spearmanr(m.overlap, e).statistic:+.2f}"
          f" (goal: clearly negative); inside {100 * m.inside[shift == 0].mean():.0f} % where untouched, "
          f"{100 * m.inside[shift >= 0.016].mean():.0f} % where 16 mm or more off")
    print(f"3. agreement table: {1000 * dt / len(a):.0f} ms per camera image at 640x360 ({len(a)} images)")


def windy(work: Path) -> None:
    paths = synthesize(work / "windy", SynthOptions(frames=20, size=(640, 360), seed=2, wind=1.5), progress=False)
    truth = read_parquet(paths["truth"] / "points3d.parquet")
    print("2b. windy capture (640x360, 20 frames), no planted error:")
    for method in ("nearest", "multiview"):
        dst = Path(shutil.copytree(paths["session"], work / "windy" / method))
        cfg = load_config(dst / "hairlab.toml")
        save_config(dataclasses.replace(cfg, track=dataclasses.replace(cfg.track, method=method)), dst / "hairlab.toml")
        run(dst)
        a = agreement_table(dst)
        e = point_errors(read_parquet(dst / "output" / "points3d.parquet"), truth)
        wrong = e.groupby("frame").error_mm.apply(lambda x: (x > 20).mean())
        m = a.groupby("frame")[["inside", "overlap"]].mean()
        cf = a.set_index(["camera", "frame"]).overlap
        print(f"   {method:>9}: {100 * (e.error_mm <= 20).mean():.1f} % within 20 mm; stripe centres on their dye "
              f"{100 * a.inside.mean():.0f} %, band overlap {a.overlap.mean():.2f}; per frame vs share > 20 mm off: "
              f"Spearman inside {spearmanr(m.inside, wrong).statistic:+.2f}, "
              f"overlap {spearmanr(m.overlap, wrong).statistic:+.2f}"
              f" ({len(cf)} camera-frames)")


def main() -> None:
    work = Path(tempfile.mkdtemp(prefix="hairlab-seeing-"))
    try:
        render_accuracy(work)
        planted(work)
        windy(work)
    finally:
        shutil.rmtree(work)


if __name__ == "__main__":
    main()
