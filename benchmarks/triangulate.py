"""Triangulation speed and accuracy: hairlab against aniposelib on the same input.

8 cameras x 78 points x 10,000 frames by default: the synthetic rig, points in
the capture volume, 0.3 px noise, 30 % of views missing and 3 % of views gross
outliers (a wrong identity). Prints time and 3D error for hairlab's robust
method, hairlab's plain DLT and aniposelib's ``CameraGroup.triangulate``,
and the speed ratio. aniposelib runs in a subprocess of the interpreter given
by ``--aniposelib-python`` (its OpenCV wheel conflicts with the headless one
hairlab uses), on the very same arrays::

    make bench-triangulate            # makes .bench-venv with aniposelib and runs this
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WORKER = r"""
import json, sys, time
import numpy as np
from aniposelib.cameras import Camera, CameraGroup
d = np.load(sys.argv[1])
cams = [Camera(name=f"cam{i}", size=tuple(d["size"]), matrix=d["K"][i], dist=d["dist"][i],
               rvec=d["rvec"][i], tvec=d["tvec"][i]) for i in range(len(d["K"]))]
g = CameraGroup(cams)
t = time.perf_counter()
X = g.triangulate(d["points2d"], undistort=True, progress=False)
dt = time.perf_counter() - t
np.save(sys.argv[2], X)
print(json.dumps({"seconds": dt}))
"""


def make_input(frames: int, points: int, seed: int = 1):
    from hairlab.synth import make_cameras

    group = make_cameras(8, (1920, 1080), np.random.default_rng(0))
    rng = np.random.default_rng(seed)
    N = frames * points
    X = rng.uniform(-0.15, 0.15, (N, 3)) + [0.0, 0.0, 1.47]
    p = group.project(X) + rng.normal(0, 0.3, (len(group), N, 2))
    p[rng.random((len(group), N)) < 0.3] = np.nan
    outlier = rng.random((len(group), N)) < 0.03
    p[outlier] += rng.normal(0, 40, (int(outlier.sum()), 2))
    return group, X, p


def summary(name, X, truth, seconds):
    e = np.linalg.norm(X - truth, axis=1) * 1000
    ok = np.isfinite(e)
    return {"method": name, "seconds": seconds, "covered": ok.mean(), "median_mm": float(np.median(e[ok])),
            "rmse_mm": float(np.sqrt(np.mean(e[ok] ** 2))), "p99_mm": float(np.percentile(e[ok], 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--points", type=int, default=78)
    ap.add_argument("--aniposelib-python", default=None, help="An interpreter with aniposelib installed.")
    a = ap.parse_args()
    import numba

    from hairlab.triangulate import triangulate_points

    group, truth, p = make_input(a.frames, a.points)
    triangulate_points(group, p[:, :100])  # compile (or load the cached machine code) outside the timing
    rows = []
    t = time.perf_counter()
    X, _ = triangulate_points(group, p)
    rows.append(summary(f"hairlab robust ({numba.get_num_threads()} threads)", X, truth, time.perf_counter() - t))
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    t = time.perf_counter()
    X, _ = triangulate_points(group, p)
    rows.append(summary("hairlab robust (1 thread)", X, truth, time.perf_counter() - t))
    numba.set_num_threads(threads)
    t = time.perf_counter()
    X = group.triangulate(p)
    rows.append(summary("hairlab dlt", X, truth, time.perf_counter() - t))
    if a.aniposelib_python:
        with tempfile.TemporaryDirectory() as tmp:
            cams = group.cameras
            np.savez(Path(tmp) / "in.npz", points2d=p, size=np.array(cams[0].size),
                     K=np.stack([c.matrix for c in cams]), dist=np.stack([c.dist for c in cams]),
                     rvec=np.stack([c.rvec for c in cams]), tvec=np.stack([c.tvec for c in cams]))
            (Path(tmp) / "worker.py").write_text(WORKER)
            r = subprocess.run([a.aniposelib_python, str(Path(tmp) / "worker.py"), str(Path(tmp) / "in.npz"),
                                str(Path(tmp) / "out.npy")], capture_output=True, text=True)
            if r.returncode != 0:
                sys.exit(f"aniposelib worker failed:\n{r.stderr}")
            seconds = json.loads(r.stdout.strip().splitlines()[-1])["seconds"]
            rows.append(summary("aniposelib", np.load(Path(tmp) / "out.npy"), truth, seconds))
    print(f"input: 8 cameras x {a.points} points x {a.frames} frames, 0.3 px noise, 30 % views missing, "
          f"3 % outlier views")
    print(f"{'method':<30}{'seconds':>9}{'covered':>9}{'median mm':>11}{'RMSE mm':>9}{'p99 mm':>8}")
    for r in rows:
        print(f"{r['method']:<30}{r['seconds']:>9.2f}{100 * r['covered']:>8.1f}%{r['median_mm']:>11.3f}"
              f"{r['rmse_mm']:>9.3f}{r['p99_mm']:>8.3f}")
    if rows[-1]["method"] == "aniposelib":
        ani = rows[-1]["seconds"]
        print(f"speed ratio aniposelib / hairlab robust: {ani / rows[0]['seconds']:.1f}x "
              f"({ani / rows[1]['seconds']:.1f}x on one thread)")
    else:
        print("(aniposelib not run: pass --aniposelib-python, or `make bench-triangulate`)")


if __name__ == "__main__":
    main()
