"""Peak memory and time of every stage of ``hairlab run`` at several lengths of take, with fitted slopes.

A long capture is built cheaply from a short synthetic one: each camera's video is played
forwards and backwards (0, 1, ..., n-1, n-2, ..., 1, 0, 1, ...), so the motion stays
continuous, and the ground truth is rearranged the same way. The period (2n - 2 frames) is
encoded once per camera with a keyframe at its start, and its packets are repeated with
shifted timestamps: a take of any length costs no more encoding than the short one.

Each stage runs in a process of its own (``hairlab.pipeline.run_<stage>``), which reports its
peak resident memory (``VmHWM`` of ``/proc/self/status``; ``ru_maxrss`` would start at this
process's own size, which Linux carries across the child's ``execve``) and seconds; the whole
``hairlab run`` is measured the same way. A least-squares line over the lengths gives MB per frame
and seconds per frame.

    .venv/bin/python benchmarks/long_take.py [--size 960x540] [--lengths 150,600,1800] [--base 30] [--block-frames N]

The goal (issue 21): at most 2 GB for any length at 1920x1080, 8 cameras; time linear in frames.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

STAGE_NAMES = ("detect", "track", "triangulate", "strands", "agreement", "review", "export")

_CHILD = r"""
import inspect, json, resource, sys, time
t0 = time.perf_counter()
from hairlab import pipeline
stage, session, block = sys.argv[1], sys.argv[2], int(sys.argv[3])
t1 = time.perf_counter()
if stage == "run":
    pipeline.run(session)
else:
    fn = getattr(pipeline, "run_" + stage)
    kw = {"block_frames": block} if block and "block_frames" in inspect.signature(fn).parameters else {}
    fn(session, **kw)
t2 = time.perf_counter()
# the peak of this process's own memory (VmHWM, reset by exec); ru_maxrss would keep the parent's
# resident size at the fork (Linux carries it across execve), which hid every stage below it
hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM:")]
peak = int(hwm[0].split()[1]) / 1024 if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"rss_mb": peak, "seconds": t2 - t1, "import_seconds": t1 - t0}))
"""


def palindrome(n_base: int, length: int) -> np.ndarray:
    """Base frame of each frame of the long take: 0, 1, ..., n-1, n-2, ..., 1, 0, 1, ..."""
    period = np.r_[np.arange(n_base), np.arange(n_base - 2, 0, -1)]
    return period[np.arange(length) % len(period)]


def long_video(src: Path, dst: Path, length: int) -> None:
    """Write `length` frames of `src` played forwards and backwards, encoding one period only."""
    import av

    from hairlab.video import VideoReader, fps_fraction

    with VideoReader(src) as v:
        frames = [img for _, img in v.frames()]
        fps = v.fps
    order = palindrome(len(frames), len(frames) * 2 - 2)
    rate = fps_fraction(fps)
    tmp = dst.with_name("." + dst.name)
    with av.open(str(tmp), mode="w", format="mp4") as out:
        stream = out.add_stream("libx264", rate=rate)
        stream.pix_fmt = "yuv420p"
        stream.height, stream.width = frames[0].shape[:2]
        stream.codec_context.time_base = Fraction(1) / rate
        # one keyframe per period, no B-frames: the period's packets can be repeated as they are
        stream.options = {"crf": "16", "preset": "veryfast", "bf": "0", "g": str(len(order)),
                          "x264-params": f"keyint={len(order)}:min-keyint={len(order)}:scenecut=0:open-gop=0"}
        packets = []
        for i in order:
            packets += stream.encode(av.VideoFrame.from_ndarray(frames[i], format="rgb24"))
        packets += stream.encode()
        period = [(bytes(p), p.pts, p.dts, p.is_keyframe) for p in packets]
        tb = packets[0].time_base
        step = (max(p[1] for p in period) - min(p[1] for p in period)) // (len(order) - 1)
        span = step * len(order)
        written = 0
        rep = 0
        while written < length:
            for data, pts, dts, key in period:
                if pts + rep * span >= length * step + min(p[1] for p in period):
                    continue
                pkt = av.Packet(data)
                pkt.stream = stream
                pkt.time_base = tb
                pkt.pts, pkt.dts = pts + rep * span, dts + rep * span
                pkt.duration = step
                pkt.is_keyframe = key
                out.mux(pkt)
                written += 1
            rep += 1
    os.replace(tmp, dst)


def long_capture(base: Path, out: Path, length: int) -> Path:
    """A session of `length` frames (and its truth) from the synthetic capture `base` (OUT of hairlab synth)."""
    import pandas as pd

    from hairlab.session import Session

    if (out / "done").exists():
        return out / "session"
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(base / "session", out / "session", ignore=shutil.ignore_patterns("output", "*.mp4"))
    shutil.copytree(base / "truth", out / "truth")
    s = Session(base / "session")
    n_base = s.n_frames
    for cam in s.config.cameras:
        src = s.video_path(cam)
        dst = out / "session" / src.relative_to(base / "session")
        long_video(src, dst, length)
        bg = s.config.capture.background.get(cam)
        if bg:
            shutil.copy(s.path(bg), out / "session" / bg)
    order = palindrome(n_base, length)
    frames = pd.DataFrame({"frame": np.arange(length), "base": order})
    for name in ("points3d", "points2d", "head", "roots"):
        p = out / "truth" / f"{name}.parquet"
        if p.exists():
            t = pd.read_parquet(p).rename(columns={"frame": "base"})
            t = frames.merge(t, on="base").drop(columns="base").sort_values("frame", kind="stable")
            t.to_parquet(p, index=False)
    meta = json.loads((out / "truth" / "synth.json").read_text())
    meta["frames"] = length
    meta["played"] = f"frames 0..{n_base - 1} of a {n_base}-frame capture forwards and backwards"
    (out / "truth" / "synth.json").write_text(json.dumps(meta, indent=1))
    (out / "done").write_text("")
    return out / "session"


def measure(stage: str, session: Path, block_frames: int = 0) -> dict:
    """Peak RSS (MB) and seconds of one stage run in a fresh process (`block_frames` > 0: the blocked
    stages' block, else their default)."""
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    res = subprocess.run([sys.executable, "-c", _CHILD, stage, str(session), str(block_frames)],
                         capture_output=True, text=True, env=env)
    if res.returncode:
        raise RuntimeError(f"{stage} failed on {session}:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def slope(x, y) -> tuple[float, float]:
    """(intercept, slope) of the least-squares line."""
    b, a = np.polyfit(np.asarray(x, float), np.asarray(y, float), 1)
    return float(a), float(b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="960x540", help="WIDTHxHEIGHT of the base capture.")
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--base", type=int, default=30, help="Frames of the short capture that is played back and forth.")
    ap.add_argument("--lengths", default="150,600,1800", help="Comma-separated lengths of take (frames).")
    ap.add_argument("--capture", type=Path, help="An existing short capture (OUT of hairlab synth) to play back "
                                                 "and forth (default: render one of --size, --cameras, --base).")
    ap.add_argument("--work", type=Path, help="Folder for the captures (kept; default: a temporary one).")
    ap.add_argument("--stages", default=",".join(STAGE_NAMES) + ",run",
                    help="Comma-separated stages to measure (run: the whole hairlab run, in one process).")
    ap.add_argument("--block-frames", type=int, default=0,
                    help="Frames per block of the stages that work in blocks (default hairlab.io.BLOCK_FRAMES); "
                         "below the lengths, short takes show whether memory stays flat beyond a block.")
    a = ap.parse_args()
    w, h = (int(v) for v in a.size.lower().split("x"))
    lengths = [int(v) for v in a.lengths.split(",")]
    stages = [s for s in a.stages.split(",") if s]
    tmp = None
    if a.work is None:
        tmp = tempfile.TemporaryDirectory()
        a.work = Path(tmp.name)
    a.work.mkdir(parents=True, exist_ok=True)
    base = a.capture or a.work / f"base-{w}x{h}-{a.cameras}cam-{a.base}f"
    if a.capture is None and not (base / "done").exists():
        from hairlab.synth import SynthOptions, synthesize

        synthesize(base, SynthOptions(frames=a.base, size=(w, h), cameras=a.cameras), progress=False, overwrite=True)
        (base / "done").write_text("")
    rows = {}
    for n in lengths:
        t = time.perf_counter()
        session = long_capture(base, a.work / f"take-{base.name}-{n}f", n)
        built = time.perf_counter() - t
        shutil.rmtree(session / "output", ignore_errors=True)
        rows[n] = {}
        for st in stages:
            if st == "run":
                shutil.rmtree(session / "output", ignore_errors=True)
            rows[n][st] = measure(st, session, a.block_frames)
        load = os.getloadavg()[0]
        print(f"{n:6d} frames (built in {built:.0f} s, load {load:.1f}): " + ", ".join(
            f"{st} {r['rss_mb']:.0f} MB {r['seconds']:.1f} s" for st, r in rows[n].items()), flush=True)
    print(f"\n{w}x{h}, {a.cameras} cameras, a {a.base}-frame capture played back and forth; "
          f"each stage in its own process; blocks of {a.block_frames or 'the default'} frames; "
          f"load {os.getloadavg()[0]:.1f}")
    head = f"{'stage':<12}" + "".join(f"{f'{n} f MB':>11}{'ms/f':>8}" for n in lengths) + \
        f"{'MB/frame':>10}{'s/frame':>9}{'MB at 18000':>13}"
    print(head)
    for st in stages:
        mem = [rows[n][st]["rss_mb"] for n in lengths]
        sec = [rows[n][st]["seconds"] for n in lengths]
        (m0, m1), (_, s1) = slope(lengths, mem), slope(lengths, sec)
        print(f"{st:<12}" + "".join(f"{m:11.0f}{1000 * s / n:8.1f}" for m, s, n in zip(mem, sec, lengths))
              + f"{m1:10.4f}{s1:9.4f}{m0 + m1 * 18000:13.0f}")
    if tmp:
        tmp.cleanup()


if __name__ == "__main__":
    main()
