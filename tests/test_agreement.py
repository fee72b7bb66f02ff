import shutil

import numpy as np
import pandas as pd
import pytest
from scipy.stats import spearmanr

from hairlab.agreement import agreement_problems, agreement_table, frame_agreement, visible_from
from hairlab.evaluate import point_errors
from hairlab.io import read_parquet, write_parquet


def test_frame_agreement_counts_centres_on_their_dye_and_band_overlap():
    labels = np.zeros((40, 60), np.uint8)
    labels[10:20, 10:20] = 1  # a red region
    labels[10:20, 30:40] = 3  # a blue one
    centres = np.array([[15.0, 15.0], [35.0, 15.0], [35.0, 15.0], [50.0, 30.0]])
    dyes = np.array([0, 2, 0, 1])  # red on red, blue on blue, red on blue, green on nothing
    bands = np.array([[[15, 10], [15, 19]], [[35, 10], [35, 19]], [[35, 10], [35, 19]], [[50, 28], [50, 32]]], float)
    inside, overlap, hit = frame_agreement(labels, centres, bands, np.full(4, 10.0), dyes)
    assert hit.tolist() == [True, True, False, False] and inside == 0.5
    assert 0.3 < overlap < 0.9
    perfect = frame_agreement(labels, centres[:2], bands[:2], np.full(2, 10.0), dyes[:2])
    assert perfect[0] == 1.0 and perfect[1] > 0.8
    none = frame_agreement(labels, np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(0), np.zeros(0, int))
    assert np.isnan(none[0]) and none[2].shape == (0,)


def test_points_behind_the_head_are_not_visible():
    head, r = np.zeros(3), 0.1
    cam = np.array([1.0, 0.0, 0.0])
    pts = np.array([[0.2, 0.0, 0.0], [-0.2, 0.0, 0.0], [-0.2, 0.3, 0.0], [np.nan, 0, 0]])
    assert visible_from(cam, pts, head, r).tolist() == [True, False, True, False]


@pytest.fixture(scope="module")
def perturbed(ran_capture, tmp_path_factory):
    """The small capture with its 3D points moved off the truth by a different amount in each frame."""
    s = tmp_path_factory.mktemp("agree") / "session"
    shutil.copytree(ran_capture["session"], s)
    p = read_parquet(s / "output" / "points3d.parquet")
    shift_mm = np.array([0, 0, 4, 8, 0, 12, 16, 0, 24, 32, 0, 6])
    rng = np.random.default_rng(0)
    names = sorted(p.strand.unique())
    dirs = rng.normal(size=(len(names), 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    d = dirs[pd.Index(names).get_indexer(p.strand)] * shift_mm[p.frame.to_numpy()][:, None] / 1000
    p[["x", "y", "z"]] += d
    write_parquet(p, s / "output" / "points3d.parquet")
    return s, p, shift_mm


def test_agreement_falls_where_the_3d_error_rises(ran_capture, perturbed):
    good = agreement_table(ran_capture["session"])
    assert len(good) == 8 * 12 and good.points.min() > 20
    assert good.inside.median() > 0.75 and good.overlap.median() > 0.3
    s, p, shift = perturbed
    a = agreement_table(s)
    truth = read_parquet(ran_capture["truth"] / "points3d.parquet")
    err = point_errors(p, truth).groupby("frame").error_mm.median()
    per_frame = a.groupby("frame")[["inside", "overlap"]].mean()
    rho_inside = spearmanr(per_frame.inside, err).statistic
    rho_overlap = spearmanr(per_frame.overlap, err).statistic
    assert rho_inside < -0.7 and rho_overlap < -0.8, (rho_inside, rho_overlap)
    # a frame 16 mm or more off agrees less than every frame on the truth's side of 1 mm
    clean = shift == 0
    assert per_frame.inside[shift >= 16].max() < per_frame.inside[clean].min()
    # the list of drops names exactly those frames first
    worst = agreement_problems(a, column="overlap")
    assert set(worst.frame.head(8 * 3)) <= {f for f in range(12) if shift[f] >= 12}
    assert len(agreement_problems(good)) <= 0.05 * len(good)  # on the untouched result, hardly any
    with pytest.raises(ValueError, match="column"):
        agreement_problems(a, column="nope")


def test_cli_writes_the_table_and_lists_the_drops(perturbed):
    import subprocess
    import sys

    s, _, shift = perturbed
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "agreement", str(s), "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    t = pd.read_csv(s / "output" / "agreement.csv")
    assert len(t) == 96 and "camera-frame(s) where it drops" in r.stdout
    first = [int(line.split("frame ")[1].split(":")[0]) for line in r.stdout.splitlines() if line.startswith("  cam")]
    assert first and all(shift[f] >= 12 for f in first)


@pytest.fixture(scope="module")
def consistent_error(ran_capture, tmp_path_factory):
    """The small capture's result moved 16 mm off the truth in frames 6-9, the 2D tracks moved with it.

    Every camera's tracked point sits on the reprojection of its (wrong) 3D point, as after a
    tracker that followed the wrong stripes consistently in every view: the reprojection
    check sees nothing, the jump check only the frames where the error starts and ends.
    """
    from hairlab.session import Session

    s = tmp_path_factory.mktemp("consistent") / "session"
    shutil.copytree(ran_capture["session"], s)
    p = read_parquet(s / "output" / "points3d.parquet")
    planted = np.array([6, 7, 8, 9])
    rng = np.random.default_rng(1)
    names = sorted(p.strand.unique())
    dirs = rng.normal(size=(len(names), 3))
    dirs = 0.016 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    on = p.frame.isin(planted).to_numpy()
    p.loc[on, ["x", "y", "z"]] += dirs[pd.Index(names).get_indexer(p.strand[on])]
    write_parquet(p, s / "output" / "points3d.parquet")
    t = read_parquet(s / "output" / "tracks2d.parquet")
    xyz = t[["frame", "strand", "stripe"]].merge(p, on=["frame", "strand", "stripe"], how="left")
    group = Session(s).calibration
    moved = (t.frame.isin(planted) & t.x.notna()).to_numpy()
    for cam in group.cameras:
        sel = moved & (t.camera == cam.name).to_numpy()
        t.loc[sel, ["x", "y"]] = cam.project(xyz.loc[sel, ["x", "y", "z"]].to_numpy())
    write_parquet(t, s / "output" / "tracks2d.parquet")
    return s, planted


def _camera_frames(review):
    """The review list's camera-frames in the order of their first row."""
    return list(dict.fromkeys(zip(review.camera, review.frame)))


def test_the_review_list_ranks_a_consistent_3d_error_near_the_top(consistent_error):
    import time

    from hairlab.pipeline import run_agreement, run_review
    from hairlab.review import review_list
    from hairlab.session import Session

    s, planted = consistent_error
    t0 = time.perf_counter()
    run_agreement(s)
    seconds = time.perf_counter() - t0
    agree = pd.read_csv(s / "output" / "agreement.csv")
    assert len(agree) == 8 * 12 and seconds < 60
    run_review(s)
    review = pd.read_csv(s / "output" / "review.csv")
    # without the agreement the list sees the error only where it starts and ends (jumps): its
    # reprojections are exact, and frame 8, in the middle of it, is hardly listed
    sess = Session(s)
    before = review_list(read_parquet(s / "output" / "tracks2d.parquet"),
                         read_parquet(s / "output" / "points3d.parquet"), sess.calibration, hair=sess.config.hair,
                         detections=read_parquet(s / "output" / "detections.parquet"))
    planted_cf = {(c, int(f)) for c in sess.calibration.names for f in planted}
    middle = {(c, 8) for c in sess.calibration.names}
    assert len(set(_camera_frames(before)) & middle) <= 2
    # with it, every planted camera-frame is listed, and they lead the list
    rows = review[review.reason == "agreement"]
    assert set(zip(rows.camera, rows.frame)) == planted_cf, rows
    order = _camera_frames(review)
    assert all(f in planted for _, f in order[:24]), order[:24]
    ranks = sorted(order.index(cf) for cf in planted_cf)
    assert ranks[-1] < 40 and sorted(order.index(cf) for cf in middle)[-1] < 32, ranks
    # N in the plugin selects the point: each agreement row names a tracked point of its camera-frame
    t = read_parquet(s / "output" / "tracks2d.parquet")
    named = rows.merge(t, on=["camera", "frame", "strand", "stripe"], suffixes=("", "_t"))
    assert len(named) == len(rows) and np.isfinite(rows[["x", "y"]].to_numpy()).all()


def test_the_agreement_stage_can_be_switched_off(consistent_error, tmp_path):
    from hairlab.pipeline import run_agreement, run_review

    s = tmp_path / "session"
    shutil.copytree(consistent_error[0], s)
    toml = (s / "hairlab.toml").read_text()
    assert "\n[agreement]\nenabled = true\n" in toml  # written with every default
    (s / "hairlab.toml").write_text(toml.replace("\n[agreement]\nenabled = true\n", "\n[agreement]\nenabled = false\n"))
    run_agreement(s)
    assert len(pd.read_csv(s / "output" / "agreement.csv")) == 0
    run_review(s)
    assert "agreement" not in set(pd.read_csv(s / "output" / "review.csv").reason)
