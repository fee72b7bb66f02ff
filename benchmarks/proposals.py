"""One click names a whole strand: accuracy and speed of :func:`hairlab.labels.propose_strand`.

On synthetic captures (frame 0 of ``hairlab.synth``, detected in every camera), a
seeded user clicks stripe 0 of every strand in cam0, 2 to 3 px off its true position
(the first stripe visible in cam0 when stripe 0 is not), with no other names given;
the clicked stripe's own name in cam0 (the user's click, snapped) is not scored.
Per camera group it prints, of the names proposed, the share right (within 2 px of a
stripe at least half visible) and the number wrong; the share of visible stripes
missed (NaN); the share of NaN proposals that really are hidden (or out of the image);
and the time per call.

    .venv/bin/python benchmarks/proposals.py                       # 960x540, seeds 0-2, calm and wind 1
    .venv/bin/python benchmarks/proposals.py --size 640x360 --seeds 2 --wind 2.0
    .venv/bin/python benchmarks/proposals.py --detect learnt       # detections after naming (colour models)

``--detect ratio`` (default) uses the detections the user names on (no colour models
yet); ``learnt`` detects again with every camera's colours learnt from the capture's names.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hairlab.detect import background_plate, detect_video
from hairlab.labels import propose_strand
from hairlab.pipeline import color_models
from hairlab.session import Session
from hairlab.synth import SynthOptions, synthesize

RIGHT_PX = 2.0


def capture(work: Path, size: tuple[int, int], seed: int, wind: float, detect: str):
    """(session, truth2d, detections of frame 0) of a 2-frame synthetic capture."""
    out = work / f"{size[0]}x{size[1]}-{seed}-{wind}"
    if not (out / "session" / "hairlab.toml").exists():
        synthesize(out, SynthOptions(frames=2, size=size, cameras=8, seed=seed, wind=wind), progress=False)
    s = Session(out / "session")
    cfg = s.config
    models = color_models(s) if detect == "learnt" else {}
    det = pd.concat([detect_video(s.video_path(c), camera=c, options=cfg.detect, stop=1, color_model=models.get(c),
                                  background=background_plate(s.path(cfg.capture.background[c])))
                     for c in cfg.cameras], ignore_index=True)
    truth = pd.read_parquet(out / "truth" / "points2d.parquet")
    return s, truth[truth.frame == 0], det


def clicks(truth: pd.DataFrame, strands: list[str], rng: np.random.Generator, camera: str = "cam0"):
    """(strand, stripe, x, y): per strand its first stripe at least half visible in `camera`, 2-3 px off."""
    t = truth[(truth.camera == camera) & truth.in_frame & (truth.visible >= 0.5)].sort_values("stripe")
    out = []
    for s in strands:
        g = t[t.strand == s]
        if not len(g):
            continue
        r = g.iloc[0]
        a, d = rng.uniform(0, 2 * np.pi), rng.uniform(2.0, 3.0)
        out.append((s, int(r.stripe), r.x + d * np.cos(a), r.y + d * np.sin(a)))
    return out


def score(proposed: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Proposals with the truth: columns named, visible, right, wrong, missed, hidden."""
    m = proposed.merge(truth, on=["camera", "frame", "strand", "stripe"], suffixes=("", "_t"))
    err = np.hypot(m.x - m.x_t, m.y - m.y_t)
    vis = m.in_frame & (m.visible >= 0.5)
    m["named"] = np.isfinite(m.x)
    m["visible"] = vis
    m["right"] = m.named & vis & (err < RIGHT_PX)
    m["wrong"] = m.named & ~m.right
    m["missed"] = ~m.named & vis
    m["hidden"] = ~m.named & ~vis
    return m


def summary(m: pd.DataFrame) -> str:
    n = m.named.sum()
    nan = (~m.named).sum()
    return (f"right {m.right.sum() / max(n, 1):6.1%} of {n:4d} named, wrong {m.wrong.sum():3d}; "
            f"missed {m.missed.sum() / max(m.visible.sum(), 1):5.1%} of {m.visible.sum():4d} visible; "
            f"NaN really hidden {m.hidden.sum() / max(nan, 1):6.1%} of {nan:3d}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="960x540")
    ap.add_argument("--seeds", type=int, default=3, help="captures per wind: seeds 0 .. N-1")
    ap.add_argument("--wind", type=float, default=1.0, help="the windy captures' wind (also run calm: 0)")
    ap.add_argument("--detect", choices=("ratio", "learnt"), default="ratio")
    ap.add_argument("--work", type=Path, help="keep the captures here (default: a temporary folder)")
    a = ap.parse_args(argv)
    size = tuple(int(v) for v in a.size.lower().split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        work = a.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for wind in (0.0, a.wind):
            parts, times, n_clicks, n_strands = [], [], 0, 0
            for seed in range(a.seeds):
                s, truth, det = capture(work, size, seed, wind, a.detect)
                cfg = s.config
                group = s.calibration
                rng = np.random.default_rng(1000 + seed)
                n_strands += len(cfg.hair.strands)
                for strand, stripe, x, y in clicks(truth, cfg.hair.strands, rng):
                    t0 = time.perf_counter()
                    p = propose_strand(det, group, stripe_colors=cfg.hair.stripe_colors, strand=strand, stripe=stripe,
                                       camera="cam0", x=x, y=y, spacing=cfg.hair.stripe_spacing,
                                       tolerance=cfg.labels.snap_tolerance)
                    times.append(time.perf_counter() - t0)
                    # the click's own name is the user's (snapped), not a proposal
                    parts.append(score(p[~((p.camera == "cam0") & (p.stripe == stripe))], truth))
                    n_clicks += 1
            m = pd.concat(parts, ignore_index=True)
            ms = np.array(times[1:] or times) * 1e3  # the first call compiles the triangulation kernel
            print(f"{a.size} wind {wind:g}, {a.seeds} capture(s), {a.detect} detections: "
                  f"{n_clicks} clicks on {n_strands} strands; {np.median(ms):.1f} ms median, "
                  f"{np.percentile(ms, 90):.1f} ms p90 per call")
            for cams in (["cam0"], ["cam1"], sorted(m.camera.unique())):
                label = "+".join(cams) if len(cams) < 3 else "all cameras"
                print(f"  {label:12s} {summary(m[m.camera.isin(cams)])}")


if __name__ == "__main__":
    main()
