"""Cameras not in sync: offsets recovered from the hair, and 3D accuracy in sync / unsynced / synced.

For each scenario, synthesises (same seed, same motion) a capture recorded in sync and the
same capture with per-camera offsets (and, in one scenario, dropped frames), then prints in
one run:

* each camera's offset recovered by ``hairlab sync`` (:func:`hairlab.sync.sync_session`)
  against the true one, its error and its stated uncertainty (goal: within 0.05 frame);
* 3D accuracy (median, RMSE over all truth points, share within 20 mm = identity) of the
  whole pipeline (detect, multiview track, triangulate) on the in-sync capture, on the
  faulty one with the offsets ignored, with the true offsets and with the estimated ones
  (goal: estimated within 10 % of in sync, identity as good);
* the same with every identity right (:func:`hairlab.evaluate.oracle_tracks`), which
  isolates the time alignment before triangulation;
* with dropped frames: the largest 3D difference between the capture without drops and the
  same with the dropped frames' detections taken out, outside the reference frames whose
  interpolation reaches a gap (goal: nothing changes outside the gaps).

Accuracy is given over all frames and over the frames every camera of the faulty capture
sees (at its ends, a camera that started late or stopped early is missing).

    .venv/bin/python benchmarks/sync.py            # 960x540 and 1920x1080, calm and windy; drops
    .venv/bin/python benchmarks/sync.py --quick    # one small scenario
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from hairlab.evaluate import compare_points3d, oracle_tracks
from hairlab.io import read_parquet
from hairlab.pipeline import run_detect, run_track, run_triangulate
from hairlab.session import Session
from hairlab.sync import sync_session, write_offsets
from hairlab.synth import SynthOptions, synthesize
from hairlab.tables import DETECTIONS, POINTS3D, TRUTH2D, TRUTH3D
from hairlab.timeline import align_tracks
from hairlab.triangulate import triangulate

OFFSETS = {"cam2": 2.4, "cam3": -1.35, "cam5": 0.65, "cam6": -4.8}
SCENARIOS = {
    "960x540 calm": dict(size=(960, 540), wind=1.0, frames=40, offsets=OFFSETS),
    "960x540 windy": dict(size=(960, 540), wind=2.0, frames=40, offsets={"cam1": -3.7, "cam4": 4.95, "cam7": 1.5}),
    "1920x1080 calm": dict(size=(1920, 1080), wind=1.0, frames=30, offsets=OFFSETS),
    "1920x1080 windy": dict(size=(1920, 1080), wind=2.0, frames=30, offsets=OFFSETS),
    "960x540 windy, dropped frames": dict(size=(960, 540), wind=2.0, frames=100, offsets=OFFSETS,
                                          drop=(("cam1", 30), ("cam4", 55), ("cam4", 56), ("cam6", 80))),
}
QUICK = {"960x540 calm, 6 cameras": dict(size=(960, 540), wind=1.0, frames=30, cameras=6,
                                         offsets={"cam2": 2.4, "cam4": -1.3}, drop=(("cam5", 12),))}


def synth(out: Path, **kw) -> Path:
    if not (out / "session" / "hairlab.toml").exists():
        synthesize(out, SynthOptions(seed=3, cameras=kw.pop("cameras", 8), **kw), progress=False)
    return out


def pipeline(capture: Path, work: Path, name: str, offsets: dict | None, detections: Path | None) -> Path:
    """Copy the session, set its offsets, run detect (or reuse `detections`), track and triangulate."""
    s = work / name
    shutil.copytree(capture / "session", s)
    if offsets:
        write_offsets(s, offsets)
    if detections is not None:
        shutil.copy(detections, s / "output" / "detections.parquet")
    else:
        run_detect(s, workers=min(2, os.cpu_count() or 1))
    run_track(s)
    run_triangulate(s)
    return s


def oracle(session: Path, capture: Path, offsets: dict | None):
    """3D points from tracks with every identity right, aligned in time with `offsets` (none: as if in sync)."""
    s = Session(session)
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    t2 = read_parquet(capture / "truth" / "points2d.parquet", list(TRUTH2D))
    tracks = oracle_tracks(det, t2, stripe_colors=s.config.hair.stripe_colors)
    n = s.frame_span(s.config.cameras[0])
    tracks = align_tracks(tracks, {c: (offsets or {}).get(c, 0.0) for c in s.config.cameras}, n)
    return triangulate(tracks, s.calibration, hair=s.config.hair, n_frames=n, options=s.config.triangulate)


def row(label: str, pts, truth3d, overlap) -> tuple[str, dict]:
    """All frames, and the frames every camera sees (the faulty capture has fewer views at its ends)."""
    r = compare_points3d(pts, truth3d)
    o = compare_points3d(pts[pts.frame.isin(overlap)], truth3d[truth3d.frame.isin(overlap)])
    return (f"  {label:<20}{r['median_mm']:>8.2f}{r['rmse_mm']:>8.2f}{100 * r['within']:>9.2f} %"
            f"{o['median_mm']:>10.2f}{o['rmse_mm']:>8.2f}{100 * o['within']:>9.2f} %"), o


def scenario(name: str, kw: dict, work: Path) -> list[str]:
    lines = [f"== {name}: {kw.get('cameras', 8)} cameras, {kw['frames']} frames, offsets "
             + ", ".join(f"{c}={v:+g}" for c, v in kw["offsets"].items())
             + (", dropped " + ", ".join(f"{c}:{f}" for c, f in kw["drop"]) if kw.get("drop") else "")]
    base = {k: v for k, v in kw.items() if k not in ("offsets", "drop")}
    t0 = time.perf_counter()
    insync = synth(work / "insync", **base)
    faulty = synth(work / "faulty", **kw)
    nodrop = synth(work / "nodrop", **{k: v for k, v in kw.items() if k != "drop"}) if kw.get("drop") else None
    lines.append(f"  synthesised in {time.perf_counter() - t0:.0f} s")
    truth3d = read_parquet(insync / "truth" / "points3d.parquet", list(TRUTH3D))
    true = {c: kw["offsets"].get(c, 0.0) for c in Session(faulty / "session").config.cameras}

    # sync
    t0 = time.perf_counter()
    a = pipeline(faulty, work / "runs", "unsynced", None, None)  # also detects once for the faulty videos
    det = a / "output" / "detections.parquet"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sync_session(a)
    dt = time.perf_counter() - t0
    errs = {c: res.offsets[c] - true[c] for c in true}
    lines.append(f"  sync: {res.rounds} rounds, {dt:.0f} s (with one detect, track, triangulate)")
    lines.append(f"  {'camera':<8}{'true':>9}{'estimated':>11}{'error':>9}{'+-':>8}{'error/+-':>10}")
    z = {}
    for c in true:
        u = res.uncertainty[c]
        z[c] = abs(errs[c]) / u if u > 0 else np.nan
        lines.append(f"  {c:<8}{true[c]:>+9.4f}{res.offsets[c]:>+11.4f}{errs[c]:>+9.4f}{u:>8.4f}"
                     f"{z[c] if np.isfinite(z[c]) else float('nan'):>10.2f}")
    worst = max(abs(e) for e in errs.values())
    lines.append(f"  largest offset error {worst:.4f} frame (goal <= 0.05): {'met' if worst <= 0.05 else 'NOT met'}")
    zs = np.array([v for v in z.values() if np.isfinite(v)])
    if len(zs):
        lines.append(f"  error / stated uncertainty: largest {zs.max():.2f}, rms {np.sqrt(np.mean(zs ** 2)):.2f} "
                     f"(honest: rms about 1, largest within about 3)")

    # accuracy
    sf = Session(faulty / "session")
    n = sf.frame_span("cam0")
    lo = max(0, int(np.ceil(max(true.values()))))
    hi = min(n - 1, int(np.floor(min(sf.frame_span(c) - 1 + true[c] for c in true))))
    overlap = range(lo, hi + 1)
    lines.append(f"  {'':<20}{'all ' + str(n) + ' frames':^27}{'overlap ' + str(lo) + '-' + str(hi):^29}")
    lines.append(f"  {'3D, whole pipeline':<20}{'median':>8}{'RMSE':>8}{'<=20 mm':>11}{'median':>10}{'RMSE':>8}"
                 f"{'<=20 mm':>11}")
    runs = {"in sync": pipeline(insync, work / "runs", "insync", None, None),
            "offsets ignored": a,
            "true offsets": pipeline(faulty, work / "runs", "true", true, det),
            "estimated offsets": pipeline(faulty, work / "runs", "estimated", res.offsets, det)}
    got = {}
    for label, s in runs.items():
        text, got[label] = row(label, read_parquet(s / "output" / "points3d.parquet", list(POINTS3D)), truth3d,
                               overlap)
        lines.append(text)
    ref, est = got["in sync"], got["estimated offsets"]
    lines.append(f"  overlap, estimated / in sync: median {est['median_mm'] / ref['median_mm']:.3f}, RMSE "
                 f"{est['rmse_mm'] / ref['rmse_mm']:.3f}, within 20 mm {100 * (est['within'] - ref['within']):+.2f} "
                 f"points (goal: ratios <= 1.10, identity as good)")
    lines.append(f"  {'3D, identity right':<20}")
    ora = {"in sync": oracle(runs["in sync"], insync, None), "offsets ignored": oracle(a, faulty, None),
           "estimated offsets": oracle(a, faulty, res.offsets)}
    og = {}
    for label, pts in ora.items():
        text, og[label] = row(label, pts, truth3d, overlap)
        lines.append(text)
    ref, est = og["in sync"], og["estimated offsets"]
    lines.append(f"  overlap, estimated / in sync: median {est['median_mm'] / ref['median_mm']:.3f}, "
                 f"RMSE {est['rmse_mm'] / ref['rmse_mm']:.3f}")

    if kw.get("drop"):
        # the same capture without drops, and with the dropped frames' detections taken out (what a
        # drop is after decoding; two encodes of the same frames differ by the encoder's own noise)
        b = pipeline(nodrop, work / "runs", "nodrop", true, None)
        c = work / "runs" / "nodrop-gaps"
        shutil.copytree(b, c)
        d = read_parquet(c / "output" / "detections.parquet", list(DETECTIONS))
        gone = np.zeros(len(d), bool)
        for cam, f in kw["drop"]:
            gone |= ((d.camera == cam) & (d.frame == f)).to_numpy()
        d[~gone].to_parquet(c / "output" / "detections.parquet")
        run_track(c)
        run_triangulate(c)
        near = set()  # reference frames whose interpolation reaches a dropped frame (cubic: 2 frames either side)
        for cam, f in kw["drop"]:
            inst = f + true[cam]
            near |= set(range(int(np.floor(inst)) - 2, int(np.ceil(inst)) + 3))
        n = Session(b).frame_span("cam0")
        for label, pa, pb in (
                ("whole pipeline", read_parquet(c / "output" / "points3d.parquet", list(POINTS3D)),
                 read_parquet(b / "output" / "points3d.parquet", list(POINTS3D))),
                ("every identity right", oracle(c, nodrop, true), oracle(b, nodrop, true))):
            m = pa.merge(pb, on=["frame", "strand", "stripe"], suffixes=("", "_b"))
            dd = 1000 * np.linalg.norm(m[["x", "y", "z"]].to_numpy() - m[["x_b", "y_b", "z_b"]].to_numpy(), axis=1)
            out = ~m.frame.isin(near).to_numpy()
            both = np.isfinite(dd)
            same = (m.status == m.status_b).to_numpy()
            meas = ((m.status == "measured") & (m.status_b == "measured")).to_numpy()
            lines.append(f"  drops, {label}: outside reference frames {_ranges(sorted(near & set(range(n))))}: "
                         f"status unchanged {100 * same[out].mean():.2f} %, largest 3D change of a measured point "
                         f"{np.max(dd[out & both & meas], initial=0):.4f} mm, of a filled one "
                         f"{np.max(dd[out & both & ~meas], initial=0):.2f} mm; inside: status unchanged "
                         f"{100 * same[~out].mean():.2f} %, largest change {np.max(dd[~out & both], initial=0):.2f} mm")
    return lines


def _ranges(v: list[int]) -> str:
    out, start = [], None
    for a, b in zip(v, v[1:] + [None]):
        start = a if start is None else start
        if b != a + 1:
            out.append(f"{start}" if start == a else f"{start}-{a}")
            start = None
    return ", ".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="One small scenario (a minute or two).")
    ap.add_argument("--only", default=None, help="Run only the scenarios whose name contains this.")
    ap.add_argument("--keep", type=Path, default=None, help="Keep the captures in this folder (reused next time).")
    a = ap.parse_args()
    scen = QUICK if a.quick else SCENARIOS
    print(f"load average {os.getloadavg()[0]:.1f} (2 cores shared)")
    for name, kw in scen.items():
        if a.only and a.only not in name:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            if a.keep:
                work = a.keep / name.replace(" ", "_").replace(",", "")
                shutil.rmtree(work / "runs", ignore_errors=True)
            t = time.perf_counter()
            for line in scenario(name, dict(kw), work):
                print(line, flush=True)
            print(f"  scenario: {time.perf_counter() - t:.0f} s, load average {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
