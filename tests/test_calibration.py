"""Calibration: real stereo images against plain OpenCV, and the synthetic 8-camera rig."""

import glob
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from hairlab.calibration import (
    Board,
    CameraViews,
    align_to_board,
    align_to_points,
    calibrate_rig,
    detect_board,
    extrinsics_from_points,
    rectify_stereo,
    triangulate_parallel,
    views_from_images,
    views_from_video,
)
from hairlab.camera import CameraGroup
from hairlab.errors import HairlabError
from hairlab.synth import SynthOptions, make_cameras, render_board_view, synthesize_board_sequence

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "stereo-chessboard"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real images not found at {DATA}")
BOARD = Board.parse("chessboard:9x6", square=1.0)


def adjacent_lengths(X):
    """Distances between horizontally and vertically adjacent corners of a 9x6 grid, (N, 3) -> flat."""
    g = X.reshape(6, 9, 3)
    return np.concatenate([np.linalg.norm(np.diff(g, axis=1), axis=-1).ravel(),
                           np.linalg.norm(np.diff(g, axis=0), axis=-1).ravel()])


@pytest.fixture(scope="module")
def opencv_baseline():
    """Plain OpenCV: calibrateCamera per camera, then stereoCalibrate with fixed intrinsics."""
    obj = BOARD.object_points.astype(np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    corners = {}
    for side in ("left", "right"):
        cs = []
        for f in sorted(glob.glob(str(DATA / f"{side}*.jpg"))):
            g = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
            ok, c = cv2.findChessboardCorners(g, (9, 6))
            assert ok
            cs.append(cv2.cornerSubPix(g, c, (11, 11), (-1, -1), crit).reshape(-1, 2))
        corners[side] = cs
        size = g.shape[::-1]
    n = len(corners["left"])
    _, Kl, dl, _, _ = cv2.calibrateCamera([obj] * n, corners["left"], size, None, None)
    _, Kr, dr, _, _ = cv2.calibrateCamera([obj] * n, corners["right"], size, None, None)
    rms, *_, R, T, _, _ = cv2.stereoCalibrate([obj] * n, corners["left"], corners["right"], Kl, dl, Kr, dr, size,
                                              flags=cv2.CALIB_FIX_INTRINSIC)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([R, T.reshape(3, 1)])
    lengths = []
    for a, b in zip(corners["left"], corners["right"]):
        ua = cv2.undistortPoints(a.reshape(-1, 1, 2), Kl, dl).reshape(-1, 2)
        ub = cv2.undistortPoints(b.reshape(-1, 1, 2), Kr, dr).reshape(-1, 2)
        X = cv2.triangulatePoints(P1, P2, ua.T, ub.T)
        lengths.append(adjacent_lengths((X[:3] / X[3]).T))
    d = np.concatenate(lengths)
    return {"rms": rms, "abs_err": np.mean(np.abs(d - 1)), "bias": d.mean() - 1}


@pytest.fixture(scope="module")
def real_calibration():
    left = views_from_images("left", str(DATA / "left*.jpg"), BOARD)
    right = views_from_images("right", str(DATA / "right*.jpg"), BOARD)
    return left, right, calibrate_rig([left, right], BOARD)


@needs_data
def test_real_stereo_rig_matches_or_beats_opencv(opencv_baseline, real_calibration):
    left, right, cal = real_calibration
    assert cal.views_used == {"left": 25, "right": 25}
    # RMS reprojection error no worse than OpenCV's (+0.02 px)
    assert cal.rms <= opencv_baseline["rms"] + 0.02, (cal.rms, opencv_baseline)
    lengths = [adjacent_lengths(cal.group.triangulate(np.stack([left.views[k][1], right.views[k][1]])))
               for k in sorted(left.views)]
    d = np.concatenate(lengths)
    # adjacent corners one square apart: no worse than OpenCV, scale bias within 0.3 %
    assert np.mean(np.abs(d - 1)) <= opencv_baseline["abs_err"], (np.mean(np.abs(d - 1)), opencv_baseline)
    assert abs(d.mean() - 1) < 0.003


@needs_data
def test_real_pair_rectifies_and_parallel_stereo_triangulates(real_calibration):
    left, right, cal = real_calibration
    rect = rectify_stereo(cal.group["left"], cal.group["right"])
    dy, lengths = [], []
    for k in sorted(left.views):
        a, b = left.views[k][1], right.views[k][1]
        dy.append(np.abs(rect.rectify(a, "left")[:, 1] - rect.rectify(b, "right")[:, 1]))
        lengths.append(adjacent_lengths(triangulate_parallel(a, b, rect)))
    assert np.concatenate(dy).mean() <= 0.3
    d = np.concatenate(lengths)
    assert np.mean(np.abs(d - 1)) < 0.01 and abs(d.mean() - 1) < 0.003
    # parallel stereo (eq. 2) and DLT agree on the same corners
    k0 = sorted(left.views)[0]
    a, b = left.views[k0][1], right.views[k0][1]
    np.testing.assert_allclose(triangulate_parallel(a, b, rect), cal.group.triangulate(np.stack([a, b])), atol=0.05)


@needs_data
def test_calibration_toml_round_trip(real_calibration, tmp_path):
    _, _, cal = real_calibration
    cal.group.dump(tmp_path / "c.toml")
    back = CameraGroup.load(tmp_path / "c.toml")
    assert back.metadata["error"] == cal.rms
    assert back.metadata["camera_errors"] == cal.camera_rms
    for a, b in zip(cal.group.cameras, back.cameras):
        np.testing.assert_array_equal(a.matrix, b.matrix)
        np.testing.assert_array_equal(a.dist, b.dist)
        np.testing.assert_array_equal(a.rvec, b.rvec)


@needs_data
def test_cli_calibrate_and_report(tmp_path):
    out = tmp_path / "calibration.toml"
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "calibrate", "--board", "chessboard:9x6",
                        "--square", "1.0",
                        "--camera", "left", str(DATA / "left*.jpg"), "--camera", "right", str(DATA / "right*.jpg"),
                        "--output", str(out), "--report", str(tmp_path / "qa"), "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].split()[:2] == ["left", "rms"] and lines[1].split()[:2] == ["right", "rms"]
    assert "views 25" in lines[0] and lines[2].startswith("total")
    assert CameraGroup.load(out).names == ["left", "right"]
    assert {p.name for p in (tmp_path / "qa").iterdir()} == {"errors.csv", "cameras.csv", "left_corners.png",
                                                             "right_corners.png"}


def test_synthetic_rig_bundle_adjustment_recovers_truth(tmp_path):
    opts = SynthOptions(size=(1920, 1080), cameras=8, seed=0)
    paths = synthesize_board_sequence(tmp_path, opts, views=40, progress=False)
    board = Board.parse("chessboard:9x6", square=0.04)
    views = [views_from_images(f"cam{i}", str(paths["board"] / f"cam{i}" / "view_*.png"), board) for i in range(8)]
    cal = calibrate_rig(views, board)
    true = CameraGroup.load(paths["truth"])
    R0, t0 = true.cameras[0].rotation_matrix, true.cameras[0].tvec  # the world frame is the first camera
    for got, want in zip(cal.group.cameras, true.cameras):
        Rw, tw = got.rotation_matrix @ R0, got.rotation_matrix @ t0 + got.tvec
        dR = Rw @ want.rotation_matrix.T
        angle = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        centre = np.linalg.norm(-Rw.T @ tw - want.center)
        assert angle <= 0.05, (got.name, angle)
        assert centre <= 0.001, (got.name, centre)
    assert cal.rms < 0.2


def _cam():
    return make_cameras(2, (640, 480), np.random.default_rng(4))


def _views(name, keys, cam, poses):
    cv = CameraViews(name, cam.size)
    for k in keys:
        R, t = poses[k]
        X = BOARD.object_points * 0.04 @ R.T + t
        cv.views[k] = (np.arange(54), cam.project(X))
    return cv


def test_bad_input_names_the_camera(tmp_path):
    cams = _cam()
    from hairlab.synth import board_poses

    poses = board_poses(12, np.random.default_rng(0), square=0.04)
    board = Board.parse("chessboard:9x6", square=0.04)
    with pytest.raises(HairlabError, match="camera b: no board found in any image"):
        calibrate_rig([_views("a", range(6), cams.cameras[0], poses), CameraViews("b", (640, 480))], board)
    with pytest.raises(HairlabError, match="camera b: only 2 usable board view"):
        calibrate_rig([_views("a", range(6), cams.cameras[0], poses), _views("b", [0, 1], cams.cameras[1], poses)],
                      board)
    with pytest.raises(HairlabError, match="camera b: shares no board view"):
        calibrate_rig([_views("a", range(4), cams.cameras[0], poses),
                       _views("b", range(4, 8), cams.cameras[0], poses)], board)
    # mixed image sizes for one camera
    d = tmp_path / "imgs"
    d.mkdir()
    cv2.imwrite(str(d / "v1.png"), np.zeros((48, 64), np.uint8))
    cv2.imwrite(str(d / "v2.png"), np.zeros((40, 64), np.uint8))
    with pytest.raises(HairlabError, match="camera x: image size 64x40 differs"):
        views_from_images("x", str(d / "*.png"), BOARD)
    # the CLI: one line, exit 2, no calibration.toml
    out = tmp_path / "calibration.toml"
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "calibrate", "--board", "chessboard:9x6", "--square",
                        "1", "--camera", "x", str(d / "v1.png"), "--output", str(out), "-q"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    assert "camera x: no board found in any image" in r.stderr
    assert not out.exists()


def test_world_frames_and_pnp():
    cams = make_cameras(3, (800, 600), np.random.default_rng(1))
    cam = cams.cameras[0]
    rng = np.random.default_rng(2)
    X = rng.uniform(-0.2, 0.2, (12, 3)) + [0, 0, 1.5]
    r, t = extrinsics_from_points(cam.matrix, cam.dist, X, cam.project(X))
    np.testing.assert_allclose(r, cam.rvec, atol=1e-6)
    np.testing.assert_allclose(t, cam.tvec, atol=1e-6)
    # named points: a known rigid motion of the world is recovered
    a = 0.3
    Rw = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    tw = np.array([0.1, -0.2, 0.05])
    moved = align_to_points(cams, X, X @ Rw.T + tw)
    np.testing.assert_allclose(moved.cameras[1].project(X @ Rw.T + tw), cams.cameras[1].project(X), atol=1e-6)


@needs_data
def test_world_board_puts_the_board_on_z0(real_calibration):
    left, right, cal = real_calibration
    g = align_to_board(cal, 3)
    X = g.triangulate(np.stack([left.views[3][1], right.views[3][1]]))
    assert np.abs(X[:, 2]).mean() < 0.05 and np.abs(X[:, 2]).max() < 0.15  # squares; depth noise at this baseline
    np.testing.assert_allclose(X[0, :2], [0, 0], atol=0.05)


def test_charuco_board_is_detected():
    board = Board.parse("charuco:7x5", square=0.04, marker=0.03)
    img = board._charuco().generateImage((700, 500), marginSize=40)
    found = detect_board(img, board)
    assert found is not None
    ids, corners = found
    assert corners.shape == (len(ids), 2) and len(ids) == 24
    np.testing.assert_array_less(ids, len(board.object_points))


def test_views_from_video_skips_duplicates(tmp_path):
    from hairlab.synth import board_poses
    from hairlab.video import write_video

    cam = make_cameras(1, (640, 360), np.random.default_rng(0)).cameras[0]
    poses = board_poses(16, np.random.default_rng(3), square=0.04)
    frames = []
    for R, t in poses:
        img = render_board_view(cam, R, t, max_angle=89)
        if img is not None:
            frames += [cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)] * 2  # every view held for two frames
    write_video(tmp_path / "b.mp4", frames, 30, crf=12)
    cv = views_from_video("cam0", tmp_path / "b.mp4", Board.parse("chessboard:9x6", square=0.04), every=1)
    assert 2 <= len(cv.views) <= len(frames) // 2
