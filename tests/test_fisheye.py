"""Fisheye lenses (OpenCV's cv2.fisheye model, anipose's FisheyeCamera): camera, calibration, triangulation."""

import subprocess
import sys

import cv2
import numpy as np
import pytest

from hairlab.calibration import Board, calibrate_rig, extrinsics_from_points, views_from_images
from hairlab.camera import Camera, CameraGroup
from hairlab.errors import HairlabError
from hairlab.synth import SynthOptions, make_cameras, synthesize_board_sequence
from hairlab.triangulate import triangulate_points


@pytest.fixture(scope="module")
def rig():
    return make_cameras(6, (960, 540), np.random.default_rng(0), fisheye=True)


def _fill_image(cam, n=3000, seed=0):
    """World points whose projections fill the whole image, to its corners, and those pixels."""
    rng = np.random.default_rng(seed)
    px = np.c_[rng.uniform(0, cam.size[0], n), rng.uniform(0, cam.size[1], n)]
    ray = cv2.fisheye.undistortPoints(px.reshape(-1, 1, 2), cam.matrix, cam.dist,
                                      criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15))
    z = rng.uniform(0.5, 3.0, n)
    Xc = np.c_[ray.reshape(-1, 2) * z[:, None], z]
    return (Xc - cam.tvec) @ cam.rotation_matrix, px


def test_projection_and_undistortion_agree_with_opencv_fisheye(rig):
    worst_p = worst_u = 0.0
    for cam in rig.cameras:
        X, px = _fill_image(cam)
        want = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), cam.rvec, cam.tvec, cam.matrix, cam.dist)[0]
        worst_p = max(worst_p, np.abs(cam.project(X) - want.reshape(-1, 2)).max())
        und = cv2.fisheye.undistortPoints(px.reshape(-1, 1, 2), cam.matrix, cam.dist, P=cam.matrix,
                                          criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15))
        ours = cam.undistort_points(px) * cam.matrix[[0, 1], [0, 1]] + cam.matrix[:2, 2]
        worst_u = max(worst_u, np.abs(ours - und.reshape(-1, 2)).max())
    assert worst_p < 0.01 and worst_u < 0.01  # px
    # and the lens is far from a pinhole one: at the corners the models differ by tens of pixels
    cam = rig.cameras[0]
    X, px = _fill_image(cam)
    pin = Camera("p", cam.size, cam.matrix, np.zeros(5), cam.rvec, cam.tvec)
    assert np.abs(pin.project(X) - px).max() > 20


def test_anipose_fisheye_toml_round_trip_and_unknown_models_are_refused(rig, tmp_path):
    rig.dump(tmp_path / "c.toml")
    text = (tmp_path / "c.toml").read_text()
    assert text.count("fisheye = true") == 6
    back = CameraGroup.load(tmp_path / "c.toml")
    assert [c.model for c in back.cameras] == ["fisheye"] * 6 and back.cameras[0].dist.shape == (4,)
    X, _ = _fill_image(rig.cameras[2], 50)
    np.testing.assert_allclose(back.project(X), rig.project(X), atol=1e-9)
    # a pinhole file has no fisheye key, as aniposelib writes it
    make_cameras(2, (640, 360), np.random.default_rng(0)).dump(tmp_path / "p.toml")
    assert "fisheye" not in (tmp_path / "p.toml").read_text()
    base = text.split("[cam_1]")[0]
    for change, message in [
        (("fisheye = true", 'fisheye = "yes"'), "fisheye: expected true or false"),
        (("fisheye = true", 'model = "omnidir"'), "lens model 'omnidir' is not one hairlab knows"),
        (("fisheye = true", "fisheye = true\nxi = 1.2"), "omnidirectional"),
        (("distortions = [", "distortions = [0.0, "), "a fisheye lens has 4 coefficients"),
        (("fisheye = true\n", ""), None),  # four pinhole coefficients: k1, k2, p1, p2 (valid)
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(base.replace(*change, 1))
        if message is None:
            assert CameraGroup.load(bad).cameras[0].model == "pinhole"
            continue
        with pytest.raises(HairlabError, match=message) as e:
            CameraGroup.load(bad)
        assert str(bad) in str(e.value) and "[cam_0]" in str(e.value)
    # OpenCV's rational model (8 coefficients) is not silently cut to 5
    rational = base.replace("fisheye = true\n", "").replace("distortions = [", "distortions = [0.0, 0.0, 0.0, 0.0, ")
    bad.write_text(rational)
    with pytest.raises(HairlabError, match="8 coefficients is a lens model hairlab does not know"):
        CameraGroup.load(bad)


def test_check_refuses_a_calibration_of_unknown_model(tmp_path):
    from hairlab.synth import synthesize

    paths = synthesize(tmp_path / "x", SynthOptions(frames=3, size=(320, 180), cameras=3, fisheye=True),
                       progress=False)
    session = paths["session"]
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "check", str(session), "-q"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    calib = session / "calibration.toml"
    calib.write_text(calib.read_text().replace("fisheye = true", 'model = "kannala_brandt8"', 1))
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "check", str(session), "-q"], capture_output=True,
                       text=True)
    assert r.returncode == 2 and "1 problem" in r.stderr
    assert "calibration.toml" in r.stdout and "lens model 'kannala_brandt8' is not one hairlab knows" in r.stdout


def test_fisheye_triangulation_and_pnp(rig):
    rng = np.random.default_rng(3)
    truth = rng.uniform(-0.15, 0.15, (500, 3)) + [0.0, 0.0, 1.45]
    obs = rig.project(truth) + rng.normal(0, 0.3, (6, 500, 2))
    X, used = triangulate_points(rig, obs)
    pin = make_cameras(6, (960, 540), np.random.default_rng(0))
    Xp, _ = triangulate_points(pin, pin.project(truth) + rng.normal(0, 0.3, (6, 500, 2)))
    e_fish = np.linalg.norm(X - truth, axis=1)
    e_pin = np.linalg.norm(Xp - truth, axis=1)
    assert np.median(e_fish) < 1.2 * np.median(e_pin) + 1e-5 and np.median(e_fish) < 5e-4
    np.testing.assert_allclose(rig.triangulate(rig.project(truth)), truth, atol=1e-8)
    cam = rig.cameras[1]
    r, t = extrinsics_from_points(cam.matrix, cam.dist, truth[:20], cam.project(truth[:20]))
    np.testing.assert_allclose(r, cam.rvec, atol=1e-6)
    np.testing.assert_allclose(t, cam.tvec, atol=1e-6)


def test_fisheye_rig_calibration_recovers_truth(tmp_path):
    opts = SynthOptions(size=(960, 540), cameras=8, seed=0, fisheye=True)
    paths = synthesize_board_sequence(tmp_path, opts, views=30, progress=False)
    board = Board.parse("chessboard:9x6", square=0.04)
    views = [views_from_images(f"cam{i}", str(paths["board"] / f"cam{i}" / "view_*.png"), board) for i in range(8)]
    cal = calibrate_rig(views, board, fisheye=True)
    true = CameraGroup.load(paths["truth"])
    assert [c.model for c in cal.group.cameras] == ["fisheye"] * 8
    assert cal.rms < 0.3
    R0, t0 = true.cameras[0].rotation_matrix, true.cameras[0].tvec
    for got, want in zip(cal.group.cameras, true.cameras):
        Rw, tw = got.rotation_matrix @ R0, got.rotation_matrix @ t0 + got.tvec
        dR = Rw @ want.rotation_matrix.T
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        assert angle < 0.15 and np.linalg.norm(-Rw.T @ tw - want.center) < 0.003, (got.name, angle)
        assert cal.camera_rms[got.name] < 0.3
    # the command line, as a user calibrates two neighbouring fisheye cameras
    out = tmp_path / "calibration.toml"
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "calibrate", "--board", "chessboard:9x6", "--square",
                        "0.04", "--fisheye", "--camera", "cam0", str(paths["board"] / "cam0" / "view_*.png"),
                        "--camera", "cam1", str(paths["board"] / "cam1" / "view_*.png"), "--output", str(out), "-q"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert out.read_text().count("fisheye = true") == 2
    back = CameraGroup.load(out)
    assert [c.model for c in back.cameras] == ["fisheye", "fisheye"] and back.metadata["error"] < 0.3


def test_fisheye_rig_reconstructs_as_accurately_as_a_pinhole_one(ran_capture, tmp_path):
    """The small capture of conftest (same scene, same rig) seen through fisheye lenses, run end to end."""
    import dataclasses

    import pandas as pd
    from conftest import SMALL

    from hairlab.evaluate import compare_points3d
    from hairlab.pipeline import run
    from hairlab.synth import synthesize

    paths = synthesize(tmp_path / "fe", dataclasses.replace(SMALL, fisheye=True), progress=False)
    assert "fisheye = true" in (paths["session"] / "calibration.toml").read_text()
    run(paths["session"])
    got = {}
    for name, p in (("pinhole", ran_capture), ("fisheye", paths)):
        est = pd.read_parquet(p["session"] / "output" / "points3d.parquet")
        got[name] = compare_points3d(est, pd.read_parquet(p["truth"] / "points3d.parquet"))
    fe, pin = got["fisheye"], got["pinhole"]
    assert fe["measured"] >= pin["measured"] - 0.02
    assert fe["measured_median_mm"] <= 1.25 * pin["measured_median_mm"] + 0.1, got
    assert fe["within"] >= pin["within"] - 0.02, got
