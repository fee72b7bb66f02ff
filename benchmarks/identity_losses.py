"""Where identity is lost: each run of frames in which a point is more than 20 mm from its truth, where it starts.

For a session that has been run (``output/points3d.parquet`` and ``output/tracks2d.parquet``) and its
capture's truth, prints one line per loss (a point's first frame beyond the tolerance after a frame
within it, or at the take's start): the frame, the point (strand/stripe), its ``points3d`` status
(``measured``, the fill that placed it, or ``missing``), how many cameras' tracked views it had in ``tracks2d``,
its error, the truth point it is nearest to (another strand's stripe: a swap; its own: a fill or a
measurement gone astray) and how many frames the loss lasts. Then a summary: the share of the take's
points beyond the tolerance, and how much of it (in point-frames) starts as a measured point with three
views or more (the tracker's association took another stripe's detections), as a fill (or no estimate)
where the tracker had three views or more (the triangulate stage refused them), or with fewer.

    .venv/bin/python benchmarks/identity_losses.py SESSION TRUTH [SESSION TRUTH ...]
    .venv/bin/python benchmarks/identity_losses.py /tmp/studio/studio-960-s4-windy/session \
        /tmp/studio/studio-960-s4-windy/truth        # a capture kept by benchmarks/studio.py --keep
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from hairlab.evaluate import point_errors
from hairlab.io import read_parquet
from hairlab.session import Session
from hairlab.tables import POINTS3D, TRACKS2D, TRUTH3D

KEY = ["frame", "strand", "stripe"]
SEEN = ("tracked", "labelled", "corrected")


def losses(points3d: pd.DataFrame, tracks2d: pd.DataFrame, truth3d: pd.DataFrame, *,
           within_mm: float = 20.0) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(every truth point with its error and views, one row per loss start)."""
    m = point_errors(points3d, truth3d)
    m["status"] = m.status.fillna("missing")  # a truth point without an estimate
    views = tracks2d[tracks2d.status.isin(SEEN)].groupby(KEY).size().rename("views")
    m = m.merge(views, left_on=KEY, right_index=True, how="left").fillna({"views": 0})
    m = m.sort_values(["strand", "stripe", "frame"]).reset_index(drop=True)
    bad = ~(m.error_mm <= within_mm)  # NaN (no estimate) counts as lost
    before = bad.groupby([m.strand, m.stripe]).shift(1, fill_value=False)
    run_id = (bad != bad.groupby([m.strand, m.stripe]).shift(1, fill_value=False)).cumsum()
    length = bad.groupby(run_id).transform("sum")
    start = m[bad & ~before].assign(frames=length[bad & ~before])
    # the truth point each loss is nearest to, in its frame
    rows = []
    truth_by_frame = {f: g for f, g in truth3d.groupby("frame")}
    for r in start.itertuples(index=False):
        near, near_mm = "", np.nan
        g = truth_by_frame.get(r.frame)
        if g is not None and np.isfinite([r.x, r.y, r.z]).all():
            d = np.linalg.norm(g[["x", "y", "z"]].to_numpy(float) - [r.x, r.y, r.z], axis=1)
            k = int(np.argmin(d))
            near, near_mm = f"{g.strand.iloc[k]}/{g.stripe.iloc[k]}", 1000 * d[k]
        rows.append({"frame": r.frame, "point": f"{r.strand}/{r.stripe}", "status": r.status,
                     "views": int(r.views), "error_mm": r.error_mm, "nearest": near, "nearest_mm": near_mm,
                     "frames": int(r.frames)})
    return m.assign(lost=bad), pd.DataFrame(rows, columns=["frame", "point", "status", "views", "error_mm",
                                                           "nearest", "nearest_mm", "frames"])


def report(session: Path, truth: Path, *, within_mm: float = 20.0) -> list[str]:
    s = Session(session)
    pts = read_parquet(s.output("points3d"), list(POINTS3D))
    tracks = read_parquet(s.output("tracks2d"), list(TRACKS2D))
    t3 = read_parquet(truth / "points3d.parquet", list(TRUTH3D))
    m, starts = losses(pts, tracks, t3, within_mm=within_mm)
    lines = [f"== {session}: {100 * m.lost.mean():.2f} % of {len(m)} points beyond {within_mm:g} mm, "
             f"{len(starts)} losses"]
    if not len(starts):
        return lines
    lines += ["  " + line for line in starts.sort_values(["frame", "point"]).to_string(
        index=False, float_format=lambda v: f"{v:.1f}").splitlines()]
    # each loss weighed by the frames it lasts: where the lost point-frames come from
    w = starts.frames.to_numpy(float)
    measured = (starts.status == "measured").to_numpy()
    many = (starts.views >= 3).to_numpy()
    other = starts.nearest.to_numpy() != starts.point.to_numpy()

    def share(sel):
        return f"{100 * w[sel].sum() / w.sum():.0f} %"

    lines.append(f"  lost point-frames that start as: measured with >= 3 views {share(measured & many)} (near another "
                 f"strand's stripe {share(measured & many & other)}), measured with fewer {share(measured & ~many)}, "
                 f"filled (or missing) where the tracker had >= 3 views {share(~measured & many)}, with fewer "
                 f"{share(~measured & ~many)}; starting in the first two frames {share(starts.frame.to_numpy() <= 1)}")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", type=Path, help="SESSION TRUTH, repeated")
    ap.add_argument("--within", type=float, default=20.0, help="Tolerance in mm (default 20).")
    a = ap.parse_args()
    if len(a.pairs) % 2:
        ap.error("give SESSION TRUTH pairs")
    for session, truth in zip(a.pairs[::2], a.pairs[1::2]):
        print("\n".join(report(session, truth, within_mm=a.within)), flush=True)


if __name__ == "__main__":
    main()
