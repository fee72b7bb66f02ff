import numpy as np
import pytest

from hairlab.camera import Camera, CameraGroup, look_at
from hairlab.errors import HairlabError
from hairlab.synth import make_cameras


@pytest.fixture
def group():
    return make_cameras(8, (960, 540), np.random.default_rng(0))


def test_look_at_puts_target_at_principal_point():
    rvec, tvec = look_at([1.0, 0, 1.5], [0, 0, 1.5])
    cam = Camera("c", (100, 100), [[100, 0, 49.5], [0, 100, 49.5], [0, 0, 1]], rvec=rvec, tvec=tvec)
    np.testing.assert_allclose(cam.project([[0, 0, 1.5]]), [[49.5, 49.5]], atol=1e-9)
    # world up (z) is image up (smaller row)
    assert cam.project([[0, 0, 1.6]])[0, 1] < 49.5
    np.testing.assert_allclose(cam.center, [1, 0, 1.5], atol=1e-12)


def test_undistort_inverts_project(group):
    cam = group.cameras[0]
    X = np.random.default_rng(1).uniform(-0.2, 0.2, (500, 3)) + [0, 0, 1.5]
    n = cam.undistort_points(cam.project(X))
    Xc = cam.world_to_camera(X)
    np.testing.assert_allclose(n, Xc[:, :2] / Xc[:, 2:], atol=1e-9)


def test_triangulate_exact_with_missing_views(group):
    rng = np.random.default_rng(2)
    X = rng.uniform(-0.2, 0.2, (300, 3)) + [0, 0, 1.5]
    p = group.project(X)
    p[rng.random(p.shape[:2]) < 0.5] = np.nan
    Y = group.triangulate(p)
    n = np.isfinite(p).all(-1).sum(0)
    assert np.all(np.isnan(Y[n < 2]))
    np.testing.assert_allclose(Y[n >= 2], X[n >= 2], atol=1e-9)
    err = group.reprojection_errors(Y, p)
    assert np.nanmax(err[:, n >= 2]) < 1e-6


def test_triangulate_checks_shape(group):
    with pytest.raises(ValueError, match="points2d"):
        group.triangulate(np.zeros((3, 4, 2)))


def test_toml_round_trip_is_exact(group, tmp_path):
    group.metadata["error"] = 0.25
    group.dump(tmp_path / "calibration.toml")
    text = (tmp_path / "calibration.toml").read_text()
    assert "[cam_0]" in text and "distortions" in text and "[metadata]" in text
    back = CameraGroup.load(tmp_path / "calibration.toml")
    assert back.names == group.names and back.metadata["error"] == 0.25
    for a, b in zip(group.cameras, back.cameras):
        assert a.size == b.size
        for attr in ("matrix", "dist", "rvec", "tvec"):
            np.testing.assert_array_equal(getattr(a, attr), getattr(b, attr))


def test_bad_calibration_file(tmp_path):
    p = tmp_path / "calibration.toml"
    p.write_text("[metadata]\n")
    with pytest.raises(HairlabError, match="no \\[cam_N\\] sections"):
        CameraGroup.load(p)
    p.write_text("[cam_0]\nname = 'a'\n")
    with pytest.raises(HairlabError, match="not a valid camera"):
        CameraGroup.load(p)


def test_numpy_projection_matches_opencv(group):
    import cv2

    X = np.random.default_rng(5).uniform(-0.3, 0.3, (400, 3)) + [0, 0, 1.5]
    for cam in group.cameras:
        ref = cv2.projectPoints(X.reshape(-1, 1, 3), cam.rvec, cam.tvec, cam.matrix, cam.dist)[0].reshape(-1, 2)
        np.testing.assert_allclose(cam.project(X), ref, atol=1e-9)
