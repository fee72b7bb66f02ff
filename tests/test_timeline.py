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
    """With every remainder +0.45 frame, the tracked 2D points are where each camera saw their stripes."""
    _, tracks, truth = leaning
    for cam in ["cam0", *OFFSETS]:
        # (4 cameras at 480x270 in wind: identity is far from perfect even in sync, so the median only;
        # identity is measured in benchmarks/sync.py)
        r = compare_tracks2d(tracks[tracks.camera == cam], truth, tolerance=3.0)
        assert r["tracked"] > 300, (cam, r)
        assert r["median_px"] < 1.0, (cam, r)
    # a tracked point is the detection it matched, exactly (not moved to the frame's instant and back)
    s = Session(leaning[0])
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    t = tracks[(tracks.status == "tracked") & (tracks.camera == "cam2")]
    m = t.merge(det, on=["camera", "frame", "x", "y"], how="left", indicator=True)
    assert (m.drop_duplicates(["frame", "strand", "stripe"])._merge == "both").mean() == 1.0


def test_occlusion_pass_runs_at_each_cameras_instants(leaning):
    """Cameras out of sync get the occlusion pass too, and it finds as much hidden in their views as in the
    reference camera's (predicted at the frame's instant instead of theirs, or not at all, it would not)."""
    _, tracks, _ = leaning
    assert {"dx", "dy", "weight", "flag"} <= set(tracks.columns)
    t = tracks[tracks.status == "tracked"]
    judged = t.flag.ne("clean").groupby(t.camera).mean()
    shifted = (np.hypot(t.dx, t.dy) > 0.1).groupby(t.camera).mean()
    assert judged["cam0"] > 0.1 and shifted["cam0"] > 0.02, (judged, shifted)
    for cam in OFFSETS:
        assert abs(judged[cam] - judged["cam0"]) < 0.15, judged
        assert shifted[cam] > 0.4 * shifted["cam0"], shifted
    # weights go into the triangulation, at the reference instants (align_tracks keeps them)
    assert (t.weight < 1).groupby(t.camera).mean()[list(OFFSETS)].min() > 0.05


@pytest.fixture(scope="module")
def dropped(leaning, tmp_path_factory):
    """The same detections with cam2's frame 9 taken out, tracked: (tracks before, after, merged, instants)."""
    s, tracks, _ = leaning
    gap = tmp_path_factory.mktemp("dropped") / "session"
    shutil.copytree(s, gap)
    det = read_parquet(Session(gap).output("detections"), list(DETECTIONS))
    cam, f = DROPPED
    det[~((det.camera == cam) & (det.frame == f))].to_parquet(Session(gap).output("detections"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_track(gap)
    after = read_parquet(Session(gap).output("tracks2d"), list(TRACKS2D))
    m = tracks.merge(after, on=["camera", "frame", "strand", "stripe"], suffixes=("", "_b"))
    assert len(m) == len(tracks) == len(after)
    inst = (m.frame + m.camera.map({"cam0": 0.0, **OFFSETS})).to_numpy()  # on the reference's frames
    return tracks, after, m, inst - (f + OFFSETS[cam])


def _unchanged(m, sel, columns=("x", "y", "dx", "dy", "weight")):
    key = ["camera", "frame", "strand", "stripe"]
    same = (m.status == m.status_b).to_numpy()
    assert same[sel].all(), m[sel & ~same][key + ["status", "status_b"]].head()
    meas = sel & (m.status == "tracked").to_numpy()
    for c in columns:
        d = np.abs(m[c] - m[c + "_b"]).to_numpy()[meas]
        assert np.nanmax(d, initial=0) < 1e-6, (c, np.nanmax(d))


def test_a_dropped_frame_is_a_gap_and_changes_nothing_before_it(dropped):
    _, after, m, since = dropped
    cam, f = DROPPED
    assert set(after[(after.camera == cam) & (after.frame == f)].status) <= {"lost", "predicted"}
    before = since <= -3  # the occlusion pass and the alignment reach 2 frames either side
    assert before.sum() > 0.3 * len(m)
    # the tracker's names and points; (not yet the occlusion pass's dx, dy, weight: its triangulation checks
    # segments against lengths measured over the whole take, which the frames after the gap change)
    _unchanged(m, before, columns=("x", "y"))


@pytest.mark.xfail(strict=True, reason="issue 19, not met: on this 4-camera capture (480x270, wind 1.5) 37 % of "
                                        "the tracked views are another stripe's detection even without the drop "
                                        "(21 % for the same scene in sync), so the views the gap takes away (points "
                                        "left with one view, lost, searched for with the wide gate) change 762 of the "
                                        "2106 statuses and points from 3 frames after it on; with every identity "
                                        "right nothing changes (test below)")
def test_a_dropped_frame_changes_nothing_after_its_gap(dropped):
    _, _, m, since = dropped
    _unchanged(m, since >= 3)


def test_aligned_quality_columns_move_in_time():
    """align_tracks interpolates each view's shift to the band's centre, and takes the nearest frame's weight."""
    from hairlab.timeline import align_tracks

    f = np.arange(6)
    t = pd.DataFrame({"camera": "c1", "frame": f, "strand": "s00", "stripe": 0, "x": 10.0 * f, "y": 5.0,
                      "status": "tracked", "confidence": 1.0, "dx": 0.1 * f, "dy": 0.0,
                      "weight": [1, 1, 0.5, 1, 1, 1.0], "flag": "clean"})
    a = align_tracks(t, {"c1": 0.5}, 6).set_index("frame")
    # reference frame 3 is c1's instant 2.5: between its frames 2 and 3
    assert a.loc[3, "x"] == pytest.approx(25.0)
    assert a.loc[3, "dx"] == pytest.approx(0.25)
    assert a.loc[3, "weight"] == pytest.approx(0.5) and a.loc[4, "weight"] == pytest.approx(1.0)  # 2.5: 2; 3.5: 4
    c = align_tracks(t, {"c1": 0.3}, 6).set_index("frame")  # 2.7 and 1.7: frame 3's weight, 2's
    assert c.loc[3, "weight"] == pytest.approx(1.0) and c.loc[2, "weight"] == pytest.approx(0.5)
    b = align_tracks(t, {"c1": 1.0}, 6).set_index("frame")  # a whole frame: that frame's weight alone
    assert b.loc[3, "weight"] == pytest.approx(0.5) and b.loc[4, "weight"] == pytest.approx(1.0)


def test_with_every_identity_right_a_dropped_frame_changes_no_view_or_3d_point_outside_its_gap(leaning):
    """The time alignment and the triangulation on the common timeline: with the tracker's part taken out
    (every identity right), cam2's dropped frame 9 changes no aligned view and no triangulated point at the
    reference frames its cubic does not reach, and costs only the one instant whose nearest frame it is.
    (The two-view check and the fills compare with a gap's far side, which can lie across the drop.)"""
    from hairlab.evaluate import oracle_tracks
    from hairlab.timeline import align_tracks
    from hairlab.triangulate import reject_chain_outliers, triangulate_tracks

    s, _, truth = leaning
    sess = Session(s)
    det = read_parquet(sess.output("detections"), list(DETECTIONS))
    cam, f = DROPPED
    gone = ((det.camera == cam) & (det.frame == f)).to_numpy()
    n, opts, hair = sess.n_frames, sess.config.triangulate, sess.config.hair
    out = {}
    for label, d in (("all", det), ("dropped", det[~gone])):
        aligned = align_tracks(oracle_tracks(d, truth, stripe_colors=hair.stripe_colors), sess.offsets, n)
        pts = triangulate_tracks(aligned, sess.calibration, hair=hair, n_frames=n, options=opts)
        out[label] = aligned, reject_chain_outliers(pts, tolerance=opts.chain_tolerance, spacing=hair.stripe_spacing)
    inst = f + OFFSETS[cam]  # 10.45: reference frame 10 is its nearest; 8 .. 12 reach it
    key = ["camera", "frame", "strand", "stripe"]
    v = out["all"][0].merge(out["dropped"][0], on=key, suffixes=("", "_b"))
    assert len(v) == len(out["all"][0])
    lost = v[v.x.notna() & v.x_b.isna()]
    assert set(lost.camera) == {cam}
    # at reference frame 10 the views go (as in sync); beside it, only a point whose other side was missing too
    # (carried from cam2's frames 9 .. 11 or 7 .. 9, not from a lone frame)
    assert set(lost.frame) <= {9, 10, 11} and (lost.frame == 10).sum() > 20 and (lost.frame != 10).sum() < 0.35 * len(
        lost), lost.frame.value_counts()
    far = (np.abs(v.frame - inst) > 3).to_numpy()
    assert far.sum() > 0.6 * len(v)
    for c in ("x", "y", "confidence"):
        assert np.allclose(v[c].to_numpy()[far], v[c + "_b"].to_numpy()[far], equal_nan=True, rtol=0, atol=1e-9), c
    assert (v.status == v.status_b).to_numpy()[far].all()
    m = out["all"][1].merge(out["dropped"][1], on=["frame", "strand", "stripe"], suffixes=("", "_b"))
    far = (np.abs(m.frame - inst) > 3).to_numpy()
    assert (m.status == m.status_b).to_numpy()[far].all()
    meas = far & (m.status == "measured").to_numpy()
    assert meas.sum() > 0.4 * len(m)
    d = np.linalg.norm(m[["x", "y", "z"]].to_numpy() - m[["x_b", "y_b", "z_b"]].to_numpy(), axis=1)
    assert np.nanmax(d[meas]) < 1e-9, np.nanmax(d[meas])
