"""Detection throughput against the decoder: in-process on one 1920x1080 video, and end to end on a session.

Times (a) decode only with PyAV (frames to RGB, the form the detector takes),
(b) decode + hairlab's default detector and its paper detector, and (c) decode + a plain scikit-image
version of the same §4.2 steps, all with one worker on the same video, and
prints frame rates and the ratio b / a (the goal is 0.5 and more: detection should
cost no more than decoding does). The timings are interleaved over ``--rounds`` rounds and the
median round counts: the machines are shared.

    .venv/bin/python benchmarks/detect_throughput.py [--video cam0.mp4] [--frames 60]

Without ``--video`` it renders a 1920x1080 capture of two cameras first (about a minute).

``--end-to-end SESSION`` times, on one core (``--core``, by CPU affinity), the whole command
``hairlab detect SESSION --workers 1`` (start-up, checks, colour models, background plates,
every camera's frames, the table written) against decoding the same videos to RGB, each in a
fresh process, interleaved over ``--rounds`` rounds (in a rotating order), and prints that ratio,
wall and CPU time, median and range over the rounds, beside the in-process one of its first
camera's video (the goal: at least 0.5, stretch 0.8). ``--baseline SRC`` times another version's
command in the same rounds and compares its detections with this one's::

    git archive main hairlab | tar -x -C /tmp/main_src
    .venv/bin/python benchmarks/detect_throughput.py --end-to-end SESSION --baseline /tmp/main_src \
        --end-to-end-only --rounds 5 [--chunk 20]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def skimage_detect(rgb: np.ndarray, *, ratio: float = 0.5, min_brightness: int = 120, threshold: int = 40,
                   min_area: int = 12):
    """The paper's §4.2 steps written plainly with scikit-image (white-backdrop model)."""
    from skimage import measure, morphology
    from skimage.filters import median

    f = rgb.astype(np.float64)
    total = f.sum(axis=2)
    mx, mn = f.max(axis=2), f.min(axis=2)
    fg = ((mx < 255 - 2 * threshold) | (mx - mn >= threshold)) & (total >= min_brightness)
    out = []
    for ch in range(3):
        mask = (f[..., ch] / np.maximum(total, 1) > ratio) & fg
        mask = morphology.opening(mask, morphology.footprint_rectangle((3, 3)))
        mask = median(mask.astype(np.uint8), morphology.footprint_rectangle((3, 3))) > 0
        for r in measure.regionprops(measure.label(mask, connectivity=2)):
            if r.area >= min_area:
                out.append((r.centroid[1], r.centroid[0], ch))
    return out


_DECODE = r"""
import sys, time
from hairlab.video import VideoReader
t, c = time.perf_counter(), time.process_time()
n = 0
for path in sys.argv[1:]:
    with VideoReader(path) as v:
        for _ in v.frames(format="rgb"):
            n += 1
print(n, time.perf_counter() - t, time.process_time() - c)
"""

#: `hairlab ...` from the source tree first on PYTHONPATH (this checkout's, or --baseline's)
_HAIRLAB = "import sys; sys.argv[0] = 'hairlab'; from hairlab.cli import main; main()"


def _on_core(core: int):
    return lambda: os.sched_setaffinity(0, {core})


def _timed(cmd: list[str], *, core: int, env: dict, cwd: Path) -> tuple[float, float, str]:
    """(wall seconds, CPU seconds of the child and its threads, stdout) of one command pinned to `core`."""
    import resource
    import subprocess

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    # `cwd`: not a source tree (``python -c`` puts the working folder first on the path)
    p = subprocess.run(cmd, preexec_fn=_on_core(core), env=env, capture_output=True, text=True, cwd=cwd)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # one child at a time: the difference is its own
    if p.returncode:
        raise SystemExit(f"{' '.join(cmd[:3])} ... failed ({p.returncode}): {p.stderr.strip()[-500:]}")
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return wall, cpu, p.stdout


def _compare(a, b) -> str:
    """How two detections tables differ: rows, and the largest centroid shift of rows matched in order."""
    keys = ["camera", "frame", "color", "y", "x"]
    a, b = a.sort_values(keys, ignore_index=True), b.sort_values(keys, ignore_index=True)
    if len(a) != len(b) or not (a[["camera", "frame", "color"]].values == b[["camera", "frame", "color"]].values).all():
        return f"DIFFERENT: {len(a)} against {len(b)} rows"
    d = float(np.abs(a[["x", "y"]].to_numpy() - b[["x", "y"]].to_numpy()).max()) if len(a) else 0.0
    same = a.equals(b)
    return f"{len(a)} rows, {'identical' if same else 'same rows'}, largest centroid difference {d:.2g} px"


def end_to_end(session: Path, *, core: int, rounds: int, baseline: Path | None = None, chunk: int = 100) -> None:
    """`hairlab detect SESSION --workers 1` against decode-only of its videos, both on one core, in one run.

    Each round runs, in a rotating order, a fresh process that decodes every video to RGB
    (timed inside it, so without its start-up), this checkout's command, and with
    `baseline` (a source tree of hairlab, e.g. ``git archive main hairlab``) that version's
    command; the command's time is the whole process's (start-up, checks, colour models,
    every frame, the table written). Wall time is what the goal is about; CPU time (the
    process's own, whatever else runs on the core) is much less disturbed by a shared machine.
    """
    import shutil
    import sys

    import pandas as pd

    from hairlab.session import Session

    s = Session(session)
    videos = [str(s.video_path(c)) for c in s.config.cameras]
    base = {**os.environ, "OMP_NUM_THREADS": "1"}
    trees = {"branch": Path(__file__).resolve().parents[1]}
    if baseline is not None:
        trees["baseline"] = baseline.resolve()
    keep = Path(tempfile.mkdtemp(prefix="detect_e2e_"))

    def fresh():
        for name in ("detections", "color_models"):
            s.output(name).unlink(missing_ok=True)
        shutil.rmtree(s.output_dir / ".detections-parts", ignore_errors=True)

    def tree_env(name):
        return {**base, "PYTHONPATH": os.pathsep.join([str(trees[name]), base.get("PYTHONPATH", "")])}

    def decode():
        wall, _, out = _timed([sys.executable, "-c", _DECODE, *videos], core=core, env=tree_env("branch"), cwd=keep)
        n, w, c = out.split()
        return float(w), float(c), int(n)

    def detect(name):
        fresh()
        wall, cpu, _ = _timed([sys.executable, "-c", _HAIRLAB, "-q", "detect", str(session), "--workers", "1",
                               "--chunk", str(chunk)], core=core, env=tree_env(name), cwd=keep)
        shutil.copy(s.output("detections"), keep / f"{name}.parquet")
        return wall, cpu

    for name in trees:  # each tree's hairlab is the one its commands import
        _, _, where = _timed([sys.executable, "-c", "import hairlab; print(hairlab.__file__)"], core=core,
                             env=tree_env(name), cwd=keep)
        if not Path(where.strip()).is_relative_to(trees[name]):
            raise SystemExit(f"{name}: imports {where.strip()}, not {trees[name]}'s hairlab")
    for name in trees:  # warm-up: compiled kernels' caches, the page cache
        detect(name)
    runs = {"decode": [], **{name: [] for name in trees}}
    order = list(runs)
    for r in range(rounds):
        for name in order[r % len(order):] + order[:r % len(order)]:  # rotated: drift hits each alike
            runs[name].append(decode()[:2] if name == "decode" else detect(name))
    n = decode()[2]
    w, h = s.calibration.cameras[0].size
    dec = np.array(runs["decode"])
    print(f"session: {session}, {len(videos)} cameras x {s.n_frames} frames at {w}x{h} ({n} frames), core {core}, "
          f"{rounds} rounds, chunks of {chunk} frames, load {os.getloadavg()[0]:.1f}")
    print(f"{'':<40}{'wall s: median [min-max]':>26}{'CPU s: median':>15}")

    def line(label, a):
        print(f"{label:<40}{np.median(a[:, 0]):>10.2f} [{a[:, 0].min():.2f}-{a[:, 0].max():.2f}]"
              f"{'':>4}{np.median(a[:, 1]):>15.2f}")

    line("(a) decode only, every video to RGB", dec)
    for name in trees:
        det = np.array(runs[name])
        line(f"(b) hairlab detect --workers 1 ({name})", det)
        wall, cpu = dec[:, 0] / det[:, 0], dec[:, 1] / det[:, 1]  # each round's own ratio
        print(f"    ratio a/b ({name}): wall {np.median(wall):.2f} [{wall.min():.2f}-{wall.max():.2f}], "
              f"CPU {np.median(cpu):.2f} [{cpu.min():.2f}-{cpu.max():.2f}]   (goal 0.5, stretch 0.8)")
    if baseline is not None:
        print("detections, branch against baseline: "
              + _compare(pd.read_parquet(keep / "branch.parquet"), pd.read_parquet(keep / "baseline.parquet")))
    shutil.rmtree(keep, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--video", type=Path, help="A 1920x1080 H.264 video (default: render one).")
    ap.add_argument("--session", type=Path, help="The session the video is from: its labels give the default "
                                                 "detector its colour model (default: the rendered one's).")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--skimage-frames", type=int, default=10, help="Frames for the (slow) scikit-image version.")
    ap.add_argument("--rounds", type=int, default=3, help="Interleaved rounds of each timing (the median counts).")
    ap.add_argument("--end-to-end", type=Path, metavar="SESSION",
                    help="Also time the whole command on this session against decode-only (one core).")
    ap.add_argument("--core", type=int, default=0, help="The core of the end-to-end timings.")
    ap.add_argument("--baseline", type=Path, metavar="SRC",
                    help="With --end-to-end: also time this source tree's hairlab (a folder holding hairlab/, "
                         "e.g. from `git archive main hairlab | tar -x -C SRC`) in the same rounds, and compare "
                         "its detections with this checkout's.")
    ap.add_argument("--end-to-end-only", action="store_true", help="Skip the in-process timings.")
    ap.add_argument("--chunk", type=int, default=100, help="With --end-to-end: the command's --chunk (frames per "
                                                           "task; a long take has many).")
    a = ap.parse_args()
    if a.end_to_end is not None:
        end_to_end(a.end_to_end, core=a.core, rounds=a.rounds, baseline=a.baseline, chunk=a.chunk)
        if a.end_to_end_only:
            return
        if a.video is None:
            from hairlab.session import Session

            s = Session(a.end_to_end)
            a.video, a.session = s.video_path(s.config.cameras[0]), a.end_to_end
    tmp = None
    if a.video is None:
        from hairlab.synth import SynthOptions, synthesize

        tmp = tempfile.TemporaryDirectory()
        paths = synthesize(tmp.name, SynthOptions(frames=a.frames, size=(1920, 1080), cameras=2), progress=False)
        a.video = paths["session"] / "videos" / "cam0.mp4"
        a.session = paths["session"]
    from hairlab.config import DetectConfig
    from hairlab.detect import detect_video
    from hairlab.pipeline import color_models
    from hairlab.video import VideoReader

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)  # one worker: no OpenCV thread pool either
    with VideoReader(a.video) as v:
        n = min(a.frames, v.frame_count)
        size = v.size

    def rate(fn, frames):
        with VideoReader(a.video) as v:
            t = time.perf_counter()
            for i, img in v.frames(0, frames):
                fn(i, img)
            return frames / (time.perf_counter() - t)

    model = color_models(a.session).get(a.video.stem) if a.session else None

    def detect_rate(method):
        # (b) the pipeline's own path: detect_video streams the frames and builds one table
        t = time.perf_counter()
        det = detect_video(a.video, camera="cam", options=DetectConfig(method=method), stop=n, color_model=model)
        return n / (time.perf_counter() - t), len(det) / n

    # rounds interleave the three timings, so that a busy spell of a shared machine hits them alike;
    # the median round counts
    rounds = {"decode": [], "default": [], "paper": []}
    detect_rate("default")  # warm-up: compiled kernels, lookup tables
    for _ in range(a.rounds):
        rounds["decode"].append(rate(lambda i, img: None, n))
        rounds["default"].append(detect_rate("default")[0])
        rounds["paper"].append(detect_rate("paper")[0])
    decode, default, paper = (float(np.median(rounds[k])) for k in ("decode", "default", "paper"))
    per_default, per_paper = detect_rate("default")[1], detect_rate("paper")[1]
    sk = rate(lambda i, img: skimage_detect(img), min(n, a.skimage_frames))
    print(f"video: {a.video.name}, {size[0]}x{size[1]}, {n} frames, one worker, median of {a.rounds} rounds"
          f"{', colour model from the labels' if model else ', no colour model (ratio test)'}")
    print(f"{'(a) decode only (PyAV, to RGB)':<44}{decode:8.1f} frames/s")
    print(f"{'(b) decode + hairlab default detector':<44}{default:8.1f} frames/s   ratio b/a {default / decode:.2f}"
          f"   ({per_default:.0f} regions per frame)")
    print(f"{'(b) decode + hairlab paper detector':<44}{paper:8.1f} frames/s   ratio b/a {paper / decode:.2f}"
          f"   ({per_paper:.0f} regions per frame)")
    print(f"{'(c) decode + plain scikit-image equivalent':<44}{sk:8.1f} frames/s   ratio c/a {sk / decode:.2f}")
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
