import numpy as np
import pandas as pd
import pytest

from hairlab import registry
from hairlab.config import SmoothConfig
from hairlab.evaluate import compare_points3d
from hairlab.smooth import measurement_sigma, smooth_kalman
from hairlab.synth import SynthOptions, simulate, truth_points3d
from hairlab.tables import POINTS3D

FPS = 29.97


@pytest.fixture(scope="module")
def gusty():
    """The truth of a strong gust (wind 2.5, no rendering) and noisy measurements of it."""
    cap = simulate(SynthOptions(frames=40, size=(320, 180), cameras=2, wind=2.5, seed=3))
    truth = truth_points3d(cap)
    rng = np.random.default_rng(0)
    rep = rng.uniform(0.2, 1.5, len(truth))
    n = rng.integers(2, 8, len(truth))
    meas = truth.assign(reprojection_error=rep, n_cameras=n, status="measured", cameras="")
    sigma = measurement_sigma(meas, None, floor_px=0.3, fill_noise=0.003)  # 1 mm pixels
    meas[["x", "y", "z"]] += rng.normal(0, 1, (len(meas), 3)) * sigma[:, None]
    return truth, meas, sigma


def _tip_speed(pts):
    tip = pts[pts.stripe == pts.stripe.max()].sort_values(["strand", "frame"])
    xyz = tip[["x", "y", "z"]].to_numpy().reshape(tip.strand.nunique(), -1, 3)
    return np.linalg.norm(np.diff(xyz, axis=1), axis=-1) * FPS  # (S, F-1) m/s


def test_smoothing_cuts_noise_and_jitter_but_keeps_gust_speeds(gusty):
    truth, meas, sigma = gusty
    out = smooth_kalman(meas, None, fps=FPS, options=SmoothConfig())
    before, after = compare_points3d(meas, truth), compare_points3d(out, truth)
    assert after["rmse_mm"] < 0.75 * before["rmse_mm"], (before["rmse_mm"], after["rmse_mm"])
    assert after["jitter_p95_mm"] < 0.5 * before["jitter_p95_mm"]
    # no lag and no rounding off: the fastest tip's peak speed survives within 5 %
    v_true, v_out = _tip_speed(truth), _tip_speed(out)
    assert v_true.max() > 1.5  # a real gust, m/s
    assert v_out.max() == pytest.approx(v_true.max(), rel=0.05)
    peak = np.unravel_index(np.argmax(v_true), v_true.shape)
    assert v_out[peak] == pytest.approx(v_true[peak], rel=0.08)
    # bounded by each point's measurement error
    moved = np.linalg.norm(out[["x", "y", "z"]].to_numpy() - meas[["x", "y", "z"]].to_numpy(), axis=1)
    assert np.all(moved <= SmoothConfig().bound * sigma * (1 + 1e-9))
    assert list(out.columns) == list(POINTS3D) and len(out) == len(meas)


def test_steady_motion_passes_unchanged_and_a_bound_holds_a_pop():
    F = 40
    t = np.arange(F)
    pts = pd.DataFrame({"frame": t, "strand": "s00", "stripe": 0, "x": 0.01 * t, "y": 0.002 * t**2 / F, "z": 1.5,
                        "reprojection_error": 0.5, "n_cameras": 4, "status": "measured", "cameras": ""})
    out = smooth_kalman(pts, None, fps=FPS, options=SmoothConfig())
    np.testing.assert_allclose(out[["x", "y", "z"]], pts[["x", "y", "z"]], atol=2e-5)  # a ramp: no lag
    popped = pts.copy()
    popped.loc[20, "x"] += 0.02  # one wrong frame of 2 cm, measured with a small error
    sm = smooth_kalman(popped, None, fps=FPS, options=SmoothConfig(bound=3.0))
    sigma = measurement_sigma(popped, None, floor_px=0.3, fill_noise=0.003)[20]
    assert abs(sm.x[20] - popped.x[20]) <= 3 * sigma + 1e-12  # never further than the bound allows
    free = smooth_kalman(popped, None, fps=FPS, options=SmoothConfig(bound=0))
    assert abs(free.x[20] - pts.x[20]) < abs(sm.x[20] - pts.x[20])


def test_filled_points_count_for_less_and_gaps_stay():
    F = 30
    t = np.arange(F)
    rng = np.random.default_rng(1)
    pts = pd.DataFrame({"frame": t, "strand": "s00", "stripe": 0, "x": 0.005 * t + rng.normal(0, 5e-4, F), "y": 0.0,
                        "z": 1.5, "reprojection_error": 0.5, "n_cameras": 4, "status": "measured", "cameras": ""})
    pts.loc[10, ["x", "status"]] = [pts.x[10] + 0.004, "interpolated"]
    pts.loc[15, ["x", "y", "z"]] = np.nan  # not estimated: stays so
    out = smooth_kalman(pts, None, fps=FPS, options=SmoothConfig())
    assert np.isnan(out.x[15])
    assert abs(out.x[10] - 0.05) < 0.002  # pulled back towards the measured neighbours


def test_registered_configured_and_empty():
    assert {"kalman", "none"} <= set(registry.names("smoother"))
    assert registry.choices("smooth", "method") == registry.names("smoother")
    empty = pd.DataFrame({c: pd.Series(dtype=d if d != "str" else object) for c, d in POINTS3D.items()})
    out = smooth_kalman(empty, None, fps=FPS, options=SmoothConfig())
    assert len(out) == 0 and list(out.columns) == list(POINTS3D)
    with pytest.raises(ValueError, match="fps"):
        smooth_kalman(empty, None, fps=0, options=SmoothConfig())
    from hairlab.config import config_from_dict
    from hairlab.errors import HairlabError

    base = {"capture": {"fps": 30.0, "videos": {"cam0": "a.mp4"}},
            "hair": {"strands": ["s00"], "stripe_colors": {"s00": ["red"] * 6}}}
    assert config_from_dict(base).smooth.method == "kalman"
    with pytest.raises(HairlabError, match="smooth.method"):
        config_from_dict({**base, "smooth": {"method": "boxcar"}})
    with pytest.raises(HairlabError, match="smooth.bound"):
        config_from_dict({**base, "smooth": {"bound": -1.0}})
