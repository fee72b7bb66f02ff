"""The common timeline's tracker: sub-frame motion, the occlusion pass at each camera's instants, dropped frames."""

import shutil
import warnings

import numpy as np
import pandas as pd
import pytest

from hairlab.evaluate import compare_tracks2d
from hairlab.io import read_parquet
from hairlab.pipeline import run_detect, run_track
from hairlab.session import Session
from hairlab.sync import write_offsets
from hairlab.synth import SynthOptions, synthesize
from hairlab.tables import DETECTIONS, TRACKS2D, TRUTH2D

# every camera off the reference by +0.45 frame beyond whole frames: the remainders lean one way, which
# made the sub-frame tracker's motion feed its own error back (a velocity taken from its own state)
OFFSETS = {"cam1": 0.45, "cam2": 1.45, "cam3": -0.55}
LEANING = SynthOptions(frames=20, size=(480, 270), cameras=4, seed=2, wind=1.5, offsets=OFFSETS)
DROPPED = ("cam2", 9)


@pytest.fixture(scope="module")
def leaning(tmp_path_factory):
    """The capture, detected, its offsets written, tracked: (session, tracks2d, truth2d)."""
    paths = synthesize(tmp_path_factory.mktemp("leaning"), LEANING, progress=False)
    s = paths["session"]
    run_detect(s)
    write_offsets(s, OFFSETS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_track(s)
    tracks = read_parquet(Session(s).output("tracks2d"), list(TRACKS2D))
    truth = read_parquet(paths["truth"] / "points2d.parquet", list(TRUTH2D))
    return s, tracks, truth


def test_subframe_tracker_names_points_where_each_camera_saw_them(leaning):
    """With every remainder +0.45 frame, the tracked 2D points are their stripes, in every camera."""
    _, tracks, truth = leaning
    for cam in ["cam0", *OFFSETS]:
        r = compare_tracks2d(tracks[tracks.camera == cam], truth, tolerance=8.0)
        assert r["tracked"] > 300, (cam, r)
        assert r["off"] < 0.01, (cam, r)  # named after the wrong stripe (or a stray detection)
        assert r["median_px"] < 1.0, (cam, r)
    # a tracked point is the detection it matched, exactly (not moved to the frame's instant and back)
    s = Session(leaning[0])
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    t = tracks[(tracks.status == "tracked") & (tracks.camera == "cam2")]
    m = t.merge(det, on=["camera", "frame", "x", "y"], how="left", indicator=True)
    assert (m.drop_duplicates(["frame", "strand", "stripe"])._merge == "both").mean() == 1.0


def test_occlusion_pass_runs_at_each_cameras_instants(leaning):
    """Cameras out of sync get the occlusion pass too; a partial view's shift brings it nearer its stripe."""
    _, tracks, truth = leaning
    assert {"dx", "dy", "weight", "flag"} <= set(tracks.columns)
    off = tracks[tracks.camera.isin(list(OFFSETS)) & (tracks.status == "tracked")]
    flags = off.flag.value_counts()
    assert flags.get("clean", 0) < len(off) and flags.drop("clean", errors="ignore").sum() >= 10, flags
    part = off[(off.flag == "partial") & (np.hypot(off.dx, off.dy) > 0.5)]
    m = part.merge(truth, on=["camera", "frame", "strand", "stripe"], suffixes=("", "_t"))
    assert len(m) >= 5
    before = np.hypot(m.x - m.x_t, m.y - m.y_t)
    after = np.hypot(m.x + m.dx - m.x_t, m.y + m.dy - m.y_t)
    assert np.median(after) < 0.8 * np.median(before), (np.median(before), np.median(after))


def test_a_dropped_frame_changes_nothing_outside_its_gap(leaning, tmp_path):
    """The same detections with one camera's frame taken out: tracks 3 frames or more from its instant are as before."""
    s, tracks, _ = leaning
    gap = tmp_path / "session"
    shutil.copytree(s, gap)
    det = read_parquet(Session(gap).output("detections"), list(DETECTIONS))
    cam, f = DROPPED
    det[~((det.camera == cam) & (det.frame == f))].to_parquet(Session(gap).output("detections"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_track(gap)
    after = read_parquet(Session(gap).output("tracks2d"), list(TRACKS2D))
    key = ["camera", "frame", "strand", "stripe"]
    m = tracks.merge(after, on=key, suffixes=("", "_b"))
    assert len(m) == len(tracks) == len(after)
    inst = m.frame + m.camera.map({"cam0": 0.0, **OFFSETS})  # each row's instant on the reference's frames
    out = (np.abs(inst - (f + OFFSETS[cam])) >= 3).to_numpy()
    assert out.sum() > 0.6 * len(m)
    same = (m.status == m.status_b).to_numpy()
    assert same[out].all(), m[out & ~same][key + ["status", "status_b"]].head()
    meas = out & (m.status == "tracked").to_numpy()
    for c in ("x", "y", "dx", "dy", "weight"):
        d = np.abs(m[c] - m[c + "_b"]).to_numpy()[meas]
        assert np.nanmax(d) < 1e-6, (c, np.nanmax(d))
    # and the gap is a gap: nothing measured in the dropped frame
    assert set(after[(after.camera == cam) & (after.frame == f)].status) <= {"lost", "predicted"}


def test_aligned_quality_columns_move_in_time():
    """align_tracks interpolates each view's shift to the band's centre, and takes the lower weight."""
    from hairlab.timeline import align_tracks

    f = np.arange(6)
    t = pd.DataFrame({"camera": "c1", "frame": f, "strand": "s00", "stripe": 0, "x": 10.0 * f, "y": 5.0,
                      "status": "tracked", "confidence": 1.0, "dx": 0.1 * f, "dy": 0.0,
                      "weight": [1, 1, 0.5, 1, 1, 1.0], "flag": "clean"})
    a = align_tracks(t, {"c1": 0.5}, 6).set_index("frame")
    # reference frame 3 is c1's instant 2.5: between its frames 2 and 3
    assert a.loc[3, "x"] == pytest.approx(25.0)
    assert a.loc[3, "dx"] == pytest.approx(0.25)
    assert a.loc[3, "weight"] == pytest.approx(0.5) and a.loc[4, "weight"] == pytest.approx(1.0)
    b = align_tracks(t, {"c1": 1.0}, 6).set_index("frame")  # a whole frame: that frame's weight alone
    assert b.loc[3, "weight"] == pytest.approx(0.5) and b.loc[4, "weight"] == pytest.approx(1.0)
