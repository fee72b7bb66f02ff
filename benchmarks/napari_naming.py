"""How many actions naming a capture in two cameras takes in the napari plugin, and how many names are right.

A seeded, repeatable "user" (:func:`napari_hairlab._testing.name_capture`) names the
first frame of two cameras the fast way, with real Qt mouse and key events on the
canvas: per strand one click on its lowest visible stripe, a look at the proposed
names in both cameras against the truth, a fix for each wrong one (a drag, or H), Enter.
Each capture is a fresh synthetic session with detections only (what the user has
before naming). The goal: at most 30 actions for 13 strands x 6 stripes in two cameras
(about 112 before proposals: a click or a skip per point).

    xvfb-run -a .venv/bin/python benchmarks/napari_naming.py [--size 960x540] [--seeds 0,1,2] [--wind 1.0]

A name is right when it sits on the detection a click at the true position would snap
to (or within 2 px of the truth); a "not visible" mark is right when the stripe is less
than half visible.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def make_capture(out: Path, size: tuple[int, int], seed: int, wind: float) -> dict:
    from hairlab import pipeline
    from hairlab.synth import SynthOptions, synthesize

    paths = synthesize(out, SynthOptions(frames=2, size=size, cameras=8, seed=seed, wind=wind,
                                         label_cameras=("cam0", "cam1")), progress=False)
    (paths["session"] / "labels" / "first_frame.csv").unlink()  # the user is to make them
    pipeline.run_detect(paths["session"])
    return paths


def snap_right(labels: pd.DataFrame, truth: pd.DataFrame, det: pd.DataFrame, colors) -> np.ndarray:
    """Per name: on the detection a click at the true position snaps to, or within 2 px of the truth."""
    from hairlab.labels import snap_click

    t = truth.set_index(["camera", "strand", "stripe"])
    ok = []
    for r in labels.itertuples():
        k = (r.camera, r.strand, int(r.stripe))
        if k not in t.index:
            ok.append(False)
            continue
        tx, ty = float(t.loc[k, "x"]), float(t.loc[k, "y"])
        d = det[(det.camera == r.camera) & (det.frame == r.frame)]
        sx, sy, snapped = snap_click(tx, ty, d, color=colors[r.strand][int(r.stripe)], tolerance=4.0)
        ok.append(np.hypot(r.x - tx, r.y - ty) <= 2.0 or (snapped and np.hypot(r.x - sx, r.y - sy) < 0.5))
    return np.array(ok, bool)


def run_one(paths: dict, seed: int) -> dict:
    import napari

    from napari_hairlab import _testing as T
    from napari_hairlab._widgets import HairlabWidget

    viewer = napari.Viewer(show=True)
    viewer.window.resize(1600, 1000)
    viewer.open(str(paths["session"]), plugin="napari-hairlab")
    dock = HairlabWidget(viewer)
    viewer.window.add_dock_widget(dock, name="hairlab")
    T.wait_until(lambda: dock.ctl.naming, 10.0)  # a fresh session opens naming
    T.wait_until(lambda: False, 0.3)
    truth = pd.read_parquet(paths["truth"] / "points2d.parquet")
    res = T.name_capture(viewer, dock.ctl, truth, rng=np.random.default_rng(seed))
    st = dock.ctl.state
    lab = st.labels[st.labels.camera.isin(dock.ctl.pair)]
    t0 = truth[truth.frame == st.naming_frame()]
    res["names_right_snap"] = int(snap_right(lab, t0, st.detections(), st.colors).sum())
    seen = t0[(t0.camera.isin(dock.ctl.pair)) & t0.in_frame & (t0.visible >= 0.5)]
    res["visible"] = len(seen)
    viewer.close()
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="960x540")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--wind", type=float, default=1.0)
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="hairlab-naming-") as tmp:
        for seed in (int(s) for s in args.seeds.split(",")):
            paths = make_capture(Path(tmp) / f"s{seed}", size, seed, args.wind)
            t = time.perf_counter()
            r = run_one(paths, seed)
            r["seed"], r["wall"] = seed, time.perf_counter() - t
            rows.append(r)
            print(f"seed {seed}: {r['actions']} actions ({r['clicks']} clicks, {r['keys']} keys, {r['drags']} drags); "
                  f"{r['names']} names, {r['names_right_snap']} right "
                  f"({100 * r['names_right_snap'] / max(r['names'], 1):.1f} %), "
                  f"{r['names_right']} within 2 px; {r['not_visible']} not visible, {r['not_visible_right']} right; "
                  f"{r['visible']} visible stripes in the two cameras; complete: {', '.join(r['complete']) or 'none'}; "
                  f"fixes {len(r['fixes'])}")
            why = sorted(r["why"].items(), key=lambda kv: -kv[1])
            print("    actions by reason: " + ", ".join(f"{k} {v}" for k, v in why))
    a = np.array([r["actions"] for r in rows])
    right = sum(r["names_right_snap"] for r in rows) / max(sum(r["names"] for r in rows), 1)
    nv = sum(r["not_visible_right"] for r in rows) / max(sum(r["not_visible"] for r in rows), 1)
    print(f"\n{args.size}, wind {args.wind}, {len(rows)} captures: actions median {np.median(a):.0f} "
          f"(max {a.max()}; goal <= 30, about 112 before), names right {100 * right:.1f} %, "
          f"not-visible marks right {100 * nv:.1f} %")


if __name__ == "__main__":
    main()
