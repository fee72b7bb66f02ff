"""Time every pipeline stage on one synthetic capture, in one run.

Prints, per stage, seconds and frames per second (camera-frames for the
per-camera stages), and decode-only throughput as the anchor detection is
measured against. Usage::

    python benchmarks/pipeline_stages.py [--size 960x540] [--frames 30] [--cameras 8]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from hairlab.pipeline import run_agreement, run_detect, run_review, run_strands, run_track, run_triangulate
from hairlab.session import Session
from hairlab.synth import SynthOptions, synthesize
from hairlab.video import VideoReader


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="960x540")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--cameras", type=int, default=8)
    a = ap.parse_args()
    size = tuple(int(v) for v in a.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        paths = synthesize(Path(tmp), SynthOptions(frames=a.frames, size=size, cameras=a.cameras), progress=False)
        t_synth = time.perf_counter() - t
        s = Session(paths["session"])
        cam_frames = a.frames * a.cameras
        t = time.perf_counter()
        for cam in s.config.cameras:
            with VideoReader(s.video_path(cam)) as v:
                for _ in v.frames():
                    pass
        t_decode = time.perf_counter() - t
        timings = {}
        for name, fn in (("detect", run_detect), ("track", run_track), ("triangulate", run_triangulate),
                         ("strands", run_strands), ("agreement", run_agreement), ("review", run_review)):
            t = time.perf_counter()
            fn(s)
            timings[name] = time.perf_counter() - t
    print(f"capture: {a.cameras} cameras x {a.frames} frames at {size[0]}x{size[1]}")
    print(f"{'stage':<14}{'seconds':>10}{'camera-frames/s':>18}")
    print(f"{'synth':<14}{t_synth:>10.2f}{cam_frames / t_synth:>18.1f}")
    print(f"{'decode only':<14}{t_decode:>10.2f}{cam_frames / t_decode:>18.1f}")
    for name, sec in timings.items():
        print(f"{name:<14}{sec:>10.2f}{cam_frames / sec:>18.1f}")
    print(f"detect / decode throughput ratio: {t_decode / timings['detect']:.2f}")
    print(f"agreement / decode throughput ratio: {t_decode / timings['agreement']:.2f} "
          f"({1000 * timings['agreement'] / cam_frames:.1f} ms per camera image; [agreement] enabled = false skips it)")


if __name__ == "__main__":
    main()
