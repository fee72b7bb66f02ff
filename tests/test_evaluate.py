import numpy as np
import pandas as pd
import pytest

from hairlab.evaluate import (
    compare_points3d,
    compare_tracks2d,
    error_by_status,
    error_over_time,
    jitter,
    point_errors,
)


def _tables(F=20, offset=None):
    f, j = np.meshgrid(np.arange(F), np.arange(3), indexing="ij")
    truth = pd.DataFrame({"frame": f.ravel(), "strand": "s00", "stripe": j.ravel(),
                          "x": 0.01 * f.ravel(), "y": 0.02 * j.ravel(), "z": 1.5})
    est = truth.copy()
    est["status"] = "measured"
    if offset is not None:
        est[["x", "y", "z"]] += offset(est)
    return est, truth


def test_steady_offset_has_no_jitter_and_a_pop_has_its_second_difference():
    est, truth = _tables(offset=lambda e: np.array([0.002, 0.0, 0.0]))  # 2 mm everywhere
    r = compare_points3d(est, truth)
    assert r["median_mm"] == pytest.approx(2.0) and r["p95_mm"] == pytest.approx(2.0)
    assert r["jitter_p95_mm"] == pytest.approx(0.0, abs=1e-9) and r["jitter_max_mm"] == pytest.approx(0, abs=1e-9)
    # one point pops 3 mm for one frame: its second difference is 6 mm there, 3 mm either side
    pop = (est.frame == 10) & (est.stripe == 1)
    est2, _ = _tables()
    est2.loc[pop, "z"] += 0.003
    d2 = jitter(point_errors(est2, truth))["d2_mm"]
    assert len(d2) == 3 * 18
    assert d2.max() == pytest.approx(6.0) and np.sort(d2)[-3:-1] == pytest.approx([3.0, 3.0])
    r2 = compare_points3d(est2, truth)
    assert r2["jitter_max_mm"] == pytest.approx(6.0) and r2["jitter_p95_mm"] < 3.01


def test_jitter_skips_gaps_and_other_tracks():
    est, truth = _tables(F=6)
    est = est[~((est.frame == 3) & (est.stripe == 0))]  # a gap: no second difference across it
    est.loc[est.stripe == 2, "x"] += 0.004 * (est.frame[est.stripe == 2] % 2)  # zig-zag of 4 mm
    d2 = jitter(point_errors(est, truth))["d2_mm"]
    assert len(d2) == 1 + 4 + 4  # stripe 0: only frames 0, 1, 2 make a triple; stripes 1 and 2: four each
    assert d2.max() == pytest.approx(8.0)


def test_error_over_time_per_tenth():
    est, truth = _tables(F=40, offset=lambda e: np.stack([0.001 * (1 + e.frame.to_numpy() / 39), 0 * e.x, 0 * e.x],
                                                            axis=1))
    r = compare_points3d(est, truth)
    assert len(r["tenths_mm"]) == 10
    assert r["tenths_mm"][0] == pytest.approx(1 + 1.5 / 39) and r["last_first"] == pytest.approx(
        (1 + 37.5 / 39) / (1 + 1.5 / 39))
    assert np.all(np.diff(r["tenths_mm"]) > 0)
    assert len(error_over_time(point_errors(est[est.frame < 4], truth[truth.frame < 4]))) == 4
    with pytest.raises(ValueError, match="parts"):
        error_over_time(point_errors(est, truth), parts=0)


def test_error_by_status_says_where_the_error_is():
    est, truth = _tables(F=10)
    est["n_cameras"] = 5
    two = est.stripe == 2
    est.loc[two, "n_cameras"] = 2
    est.loc[two, "x"] += 0.003  # two views: 3 mm off
    fill = (est.frame == 4) & (est.stripe == 0)
    est.loc[fill, "status"] = "pattern"
    est.loc[fill, "z"] += 0.004  # a fill 4 mm off
    r = compare_points3d(est, truth)["by_status"]
    assert list(r) == ["measured 4+", "measured 2", "pattern"]
    assert r["measured 2"]["share"] == pytest.approx(1 / 3) and r["measured 2"]["rmse_mm"] == pytest.approx(3.0)
    assert r["measured 4+"]["rmse_mm"] == pytest.approx(0.0, abs=1e-9)
    assert r["pattern"]["p95_mm"] == pytest.approx(4.0)
    assert r["pattern"]["squared"] == pytest.approx(16 / (16 + 10 * 9))
    assert sum(v["squared"] for v in r.values()) == pytest.approx(1.0)
    assert error_by_status(point_errors(est.iloc[:0], truth)) == {}
    # estimates without camera counts: one kind of measured points
    assert "measured" in error_by_status(point_errors(est.drop(columns="n_cameras"), truth))


def test_empty_estimates():
    _, truth = _tables(F=5)
    est = truth.iloc[:0].assign(status=pd.Series(dtype=str))
    r = compare_points3d(est, truth)
    assert r["covered"] == 0 and np.isnan(r["jitter_p95_mm"]) and np.isnan(r["p95_mm"])


def test_compare_tracks2d_share_off_centre():
    truth2d = pd.DataFrame({"camera": "cam0", "frame": [0, 0, 1, 1], "strand": "s00", "stripe": [0, 1, 0, 1],
                            "x": [10.0, 20, 11, 21], "y": [5.0, 5, 5, 5], "visible": 1.0, "in_frame": True})
    tracks = truth2d[["camera", "frame", "strand", "stripe", "x", "y"]].assign(status="tracked", weight=1.0)
    tracks.loc[1, "x"] += 4  # 4 px off
    tracks.loc[2, "status"] = "labelled"  # not a tracked point
    r = compare_tracks2d(tracks, truth2d)
    assert r["tracked"] == 3 and r["off"] == pytest.approx(1 / 3)
