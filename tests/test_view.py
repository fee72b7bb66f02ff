import subprocess
import sys

import numpy as np
import pytest

from hairlab.errors import HairlabError
from hairlab.video import VideoReader
from hairlab.view import HairView, frustum_lines


@pytest.fixture(scope="module")
def view(ran_capture):
    v = HairView(ran_capture["session"], off_screen=True, window_size=(960, 540))
    yield v
    v.close()


def _share(img, rgb, tol=40):
    return float((np.abs(img.astype(int) - rgb).max(axis=-1) < tol).mean())


def test_picture_shows_stripes_cards_and_cameras(view, tmp_path):
    path = view.screenshot(tmp_path / "v.png", frame=5)
    import imageio.v3 as iio

    img = iio.imread(path)[..., :3]
    assert img.shape == (540, 960, 3)
    left, right = img[:, :620], img[:, 660:]
    # stripe spheres in their dye colours in the close-up
    for rgb in ((235, 38, 31), (25, 191, 51), (38, 89, 242)):
        assert _share(left, rgb, 60) > 1e-4, rgb
    assert _share(left, (242, 239, 230), 25) > 1e-3  # the skeleton lines
    assert _share(right, (143, 184, 255), 40) > 5e-4  # the camera frusta in the rig view
    # the view is not empty: many pixels differ from the background gradient
    assert img.std() > 20


def test_set_frame_updates_arrays_without_adding_actors(view):
    n = len(view.plotter.renderers[0].actors)
    view.set_frame(0)
    p0 = view._points.points.copy()
    view.set_frame(11)
    assert len(view.plotter.renderers[0].actors) == n
    assert np.abs(view._points.points - p0).max() > 1e-3  # the hair moved
    assert view.frame == 11
    with pytest.raises(ValueError, match="frame"):
        view.set_frame(99)


def test_color_by_status_and_error(view):
    view.set_color_by("status")
    status = view._points["rgb"].copy()
    view.set_color_by("error")
    err = view._points["rgb"].copy()
    view.set_color_by("dye")
    assert not np.allclose(status, err)
    with pytest.raises(ValueError, match="color_by"):
        view.set_color_by("rainbow")


def test_play_steps_through_frames(view):
    view.set_frame(10)
    view.playing = True
    view.step()
    assert view.frame == 11
    view.step()
    assert view.frame == 0  # wraps
    view.playing = False
    view.step()
    assert view.frame == 0


def test_movie_has_one_frame_per_capture_frame(view, tmp_path):
    path = view.movie(tmp_path / "m.mp4", frames=range(4))
    with VideoReader(path) as r:
        assert len(r) == 4 and r.size[0] >= 900


def test_frustum_points_at_the_scene(ran_capture):
    from hairlab.session import Session

    cam = Session(ran_capture["session"]).calibration.cameras[0]
    P, L = frustum_lines(cam, depth=0.2)
    centre = P[0]
    # the frustum's axis (mean corner direction) points at the capture volume near the origin
    axis = P[1:].mean(axis=0) - centre
    to_head = np.array([0.0, 0.0, 1.5]) - centre
    cos = axis @ to_head / np.linalg.norm(axis) / np.linalg.norm(to_head)
    assert cos > 0.95 and len(L) == 8


def test_view_needs_points3d(session_copy):
    with pytest.raises(HairlabError, match="points3d"):
        HairView(session_copy, off_screen=True)


def test_cli_screenshot_and_errors(ran_capture, tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "hairlab.cli", "view", *map(str, a)],  # noqa: E731
                                    capture_output=True, text=True)
    r = run(ran_capture["session"], "--frame", "3", "--screenshot", tmp_path / "s.png", "--size", "800x450")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "s.png").stat().st_size > 20_000
    r = run(ran_capture["session"], "--frame", "500", "--screenshot", tmp_path / "t.png")
    assert r.returncode == 2 and "frame" in r.stderr and not (tmp_path / "t.png").exists()


def test_controls_slider_and_play_button(ran_capture):
    v = HairView(ran_capture["session"], off_screen=True, window_size=(640, 360))
    v.add_controls()
    assert v._slider is not None and v.playing is False
    v._on_slider(6.4)
    assert v.frame == 6
    v._on_play(True)
    v.step()
    assert v.frame == 7 and int(round(v._slider.GetRepresentation().GetValue())) == 7
    v.close()
