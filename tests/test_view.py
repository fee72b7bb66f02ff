import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from hairlab.camera import CameraGroup
from hairlab.errors import HairlabError
from hairlab.io import read_parquet, write_parquet
from hairlab.synth import SynthOptions, synthesize
from hairlab.video import VideoReader
from hairlab.view import CameraRender, HairView, error_range, frustum_lines, load_scene


@pytest.fixture(scope="module")
def view(ran_capture):
    v = HairView(ran_capture["session"], off_screen=True, window_size=(960, 540))
    yield v
    v.close()


@pytest.fixture(scope="module")
def truth_session(tmp_path_factory):
    """A 960x540 capture whose points3d is the truth itself (every stripe where the calibration projects it)."""
    out = tmp_path_factory.mktemp("render")
    paths = synthesize(out, SynthOptions(frames=2, size=(960, 540), cameras=3, seed=5), progress=False)
    s = paths["session"]
    t = read_parquet(paths["truth"] / "points3d.parquet")
    pts = t.assign(reprojection_error=0.1, n_cameras=3, status="measured", cameras="cam0,cam1,cam2")
    write_parquet(pts, s / "output" / "points3d.parquet")
    return s


def _share(img, rgb, tol=40):
    return float((np.abs(img.astype(int) - rgb).max(axis=-1) < tol).mean())


def _blob_offsets(render: CameraRender, frame: int, *, apart: float = 20.0) -> np.ndarray:
    """(N, 2) offset of each drawn stripe point (alpha-weighted blob centre) from the camera's projection,
    for the stripes at least `apart` px from every other."""
    rgba = render.render_rgba(frame)
    scene = render.scene
    s = render.size[0] / render.camera.size[0]
    uv = (render.camera.project(scene.stripes[scene.index(frame)].reshape(-1, 3)) + 0.5) * s - 0.5
    _, lab = cv2.connectedComponents((rgba[..., 3] > 0.5).astype(np.uint8))
    out = []
    for k, p in enumerate(uv):
        d = np.linalg.norm(uv - p, axis=1)
        d[k] = np.inf
        x, y = np.rint(p).astype(int)
        if d.min() < apart or not (0 <= x < render.size[0] and 0 <= y < render.size[1]):
            continue
        assert lab[y, x] > 0, f"nothing drawn at stripe {k}'s projection {p}"
        w = rgba[..., 3] * (lab == lab[y, x])
        yy, xx = np.nonzero(w)
        c = np.array([(xx * w[yy, xx]).sum(), (yy * w[yy, xx]).sum()]) / w[yy, xx].sum()
        out.append(c - p)
    return np.array(out)


@pytest.mark.parametrize("camera", ["cam0", "cam1", "cam2"])
def test_render_through_a_camera_puts_each_stripe_where_the_calibration_projects_it(truth_session, camera):
    r = CameraRender(truth_session, camera, skeleton=False, point_size=7)
    assert r.size == (960, 540)
    off = np.vstack([_blob_offsets(r, f) for f in (0, 1)])
    r.close()
    assert len(off) >= 10
    err = np.linalg.norm(off, axis=1)
    assert err.max() < 1.0 and np.median(err) < 0.5, err


def test_render_follows_a_strong_lens_to_the_corners_and_a_smaller_scale(truth_session, tmp_path):
    s = tmp_path / "session"
    shutil.copytree(truth_session, s)
    group = CameraGroup.load(s / "calibration.toml")
    cam = group["cam1"]
    cam.dist = np.array([-0.35, 0.12, 0.0, 0.0, 0.0])  # strong barrel distortion
    cam.matrix[0, 2] += 25.0  # and the principal point well off centre
    group.dump(s / "calibration.toml")
    # every stripe on the ray of one pixel of a grid reaching the image's corners, 1 m away
    p = read_parquet(s / "output" / "points3d.parquet").sort_values(["frame", "strand", "stripe"])
    n = p.groupby("frame").size().iat[0]
    gx, gy = np.meshgrid(np.linspace(30, 930, 13), np.linspace(30, 510, n // 13))
    px = np.c_[gx.ravel(), gy.ravel()][:n]
    rays = np.c_[cam.undistort_points(px), np.ones(n)]
    world = (rays - cam.tvec) @ cam.rotation_matrix  # camera -> world: R^T (X - t)
    p[["x", "y", "z"]] = np.tile(world, (p.frame.nunique(), 1))
    write_parquet(p, s / "output" / "points3d.parquet")
    np.testing.assert_allclose(cam.project(world), px, atol=1e-3)
    pinhole = cam.matrix @ rays.T
    assert np.abs(pinhole[:2].T / pinhole[2:].T - px).max() > 40  # ignoring the lens would miss by far
    r = CameraRender(s, "cam1", skeleton=False, point_size=7)
    off = _blob_offsets(r, 1)
    r.close()
    assert len(off) == n and np.linalg.norm(off, axis=1).max() < 1.0, off
    half = CameraRender(s, "cam1", skeleton=False, point_size=5, scale=0.5)
    assert half.size == (480, 270)
    off = _blob_offsets(half, 1, apart=12)
    half.close()
    assert len(off) == n and np.linalg.norm(off, axis=1).max() < 1.0, off


def test_render_over_the_video_keeps_the_video_where_nothing_is_drawn(truth_session):
    r = CameraRender(truth_session, "cam0")
    video = r.video_frame(1)
    img = r.render(1)
    rgba = r.render_rgba(1)
    r.close()
    empty = rgba[..., 3] == 0
    assert empty.mean() > 0.5 and np.array_equal(img[empty], video[empty])
    # the skeleton is drawn in its yellow, which no dye, skin or backdrop has
    assert _share(img, (255, 230, 25), 50) > 1e-3 > _share(video, (255, 230, 25), 50)


def test_picture_shows_stripes_cards_and_cameras(view, tmp_path):
    path = view.screenshot(tmp_path / "v.png", frame=5)
    import imageio.v3 as iio

    img = iio.imread(path)[..., :3]
    assert img.shape == (540, 960, 3)
    left, right = img[:, :620], img[:, 660:]
    # stripe spheres in their dye colours in the close-up
    for rgb in ((235, 38, 31), (25, 191, 51), (38, 89, 242)):
        assert _share(left, rgb, 60) > 1e-4, rgb
    assert _share(left, (42, 45, 51), 20) > 1e-3  # the dark skeleton lines on the light background
    assert _share(right, (47, 95, 179), 40) > 5e-4  # the camera frusta in the rig view
    # the view is not empty: many pixels differ from the background gradient
    assert img.std() > 20


def test_set_frame_updates_arrays_without_adding_actors_and_moves_the_slider(ran_capture):
    v = HairView(ran_capture["session"], off_screen=True, window_size=(640, 360))
    v.add_controls()
    n = len(v.plotter.renderers[0].actors)
    v.set_frame(0)
    p0 = v._points.points.copy()
    v.set_frame(11)
    assert len(v.plotter.renderers[0].actors) == n
    assert np.abs(v._points.points - p0).max() > 1e-3  # the hair moved
    assert v.frame == 11 and int(round(v._slider.GetRepresentation().GetValue())) == 11
    with pytest.raises(ValueError, match="frame"):
        v.set_frame(99)
    v.close()


def test_color_by_strand_keeps_neighbours_apart_and_error_has_a_bar(view):
    view.set_color_by("status")
    status = view._points["rgb"].copy()
    view.set_color_by("error")
    err = view._points["rgb"].copy()
    assert view._bar is not None
    view.set_color_by("strand")
    assert view._bar is None
    rgb = view._points["rgb"].reshape(len(view.strand_names), -1, 3)
    assert np.allclose(rgb, rgb[:, :1])  # one colour per strand
    order = view.session.config.hair.strands
    by_name = dict(zip(view.strand_names, rgb[:, 0]))
    gaps = [np.abs(by_name[a] - by_name[b]).max() for a, b in zip(order, order[1:]) if a in by_name and b in by_name]
    assert min(gaps) > 0.25  # neighbours round the head differ clearly
    view.set_color_by("dye")
    assert not np.allclose(status, err)
    with pytest.raises(ValueError, match="color_by"):
        view.set_color_by("rainbow")


def test_error_colour_range_follows_the_data(ran_capture, tmp_path):
    s = tmp_path / "session"
    shutil.copytree(ran_capture["session"], s)
    v = HairView(s, off_screen=True, window_size=(640, 360), color_by="error")
    top = v.error_range
    e = load_scene(s).errors
    assert np.nanpercentile(e, 95) <= top <= 2.5 * np.nanpercentile(e, 95)
    assert tuple(v._bar_actor.mapper.scalar_range) == (0.0, top)
    v.close()
    p = read_parquet(s / "output" / "points3d.parquet")
    write_parquet(p.assign(reprojection_error=p.reprojection_error * 10), s / "output" / "points3d.parquet")
    v = HairView(s, off_screen=True, window_size=(640, 360), color_by="error")
    assert 5 * top <= v.error_range <= 20 * top
    v.close()
    assert error_range([0.31, np.nan]) == 0.5 and error_range([]) == 1.0 and error_range([7.0]) == 10.0


def test_view_from_a_camera_looks_along_its_axis(view):
    cam = view.session.calibration["cam3"]
    view.view_from("cam3")
    c = view.plotter.renderers[0].camera
    axis = np.subtract(c.focal_point, c.position)
    assert np.allclose(c.position, cam.center) and np.allclose(axis / np.linalg.norm(axis), cam.rotation_matrix[2])
    view.view_from(None)
    assert not np.allclose(view.plotter.renderers[0].camera.position, cam.center)
    with pytest.raises(ValueError, match="camera"):
        view.view_from("nope")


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


def test_movie_has_one_frame_per_capture_frame_at_its_rate(view, tmp_path):
    path = view.movie(tmp_path / "m.mp4", frames=range(4), fps=7)
    with VideoReader(path) as r:
        assert len(r) == 4 and r.size[0] >= 900 and abs(r.fps - 7) < 1e-6
    path = view.movie(tmp_path / "c.mp4", frames=[2, 3], camera="cam1")
    with VideoReader(path) as r:  # the camera's footage (16:9 at the view's height) beside the 3D view
        assert len(r) == 2 and r.size == (960 + 960, 540)
    with pytest.raises(ValueError, match="frame"):
        view.movie(tmp_path / "x.mp4", frames=[3, 40])
    assert not (tmp_path / "x.mp4").exists()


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
    with pytest.raises(HairlabError, match="points3d"):
        CameraRender(session_copy, "cam0")


def _cli(*a):
    return subprocess.run([sys.executable, "-m", "hairlab.cli", *map(str, a)], capture_output=True, text=True)


def test_cli_screenshot_and_errors(ran_capture, tmp_path):
    r = _cli("view", ran_capture["session"], "--frame", "3", "--screenshot", tmp_path / "s.png", "--size", "800x450")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "s.png").stat().st_size > 20_000
    r = _cli("view", ran_capture["session"], "--frame", "500", "--screenshot", tmp_path / "t.png")
    assert r.returncode == 2 and "frame" in r.stderr and not (tmp_path / "t.png").exists()
    r = _cli("view", ran_capture["session"], "--camera", "nope", "--screenshot", tmp_path / "t.png")
    assert r.returncode == 2 and "nope" in r.stderr and not (tmp_path / "t.png").exists()
    r = _cli("view", ran_capture["session"], "--movie", tmp_path / "t.mp4", "--frames", "40:50")
    assert r.returncode == 2 and "--frames" in r.stderr and not (tmp_path / "t.mp4").exists()


def test_cli_through_a_camera_over_its_video_or_alone(ran_capture, tmp_path):
    import imageio.v3 as iio

    r = _cli("view", ran_capture["session"], "--camera", "cam2", "--frame", "4", "--screenshot", tmp_path / "v.png")
    assert r.returncode == 0, r.stderr
    r = _cli("view", ran_capture["session"], "--camera", "cam2", "--frame", "4", "--no-video", "--screenshot",
             tmp_path / "n.png")
    assert r.returncode == 0, r.stderr
    over, alone = iio.imread(tmp_path / "v.png")[..., :3], iio.imread(tmp_path / "n.png")[..., :3]
    assert over.shape == alone.shape == (360, 640, 3)  # the camera's image size
    with VideoReader(ran_capture["session"] / "videos" / "cam2.mp4") as v:
        video = v.read(4)
    far = np.abs(alone.astype(int) - (236, 236, 232)).max(axis=-1) < 3  # nothing drawn there
    assert far.mean() > 0.5 and np.abs(over[far].astype(int) - video[far]).mean() < 2
    r = _cli("view", ran_capture["session"], "--movie", tmp_path / "m.mp4", "--fps", "5", "--frames", "2:6",
             "--size", "640x360", "-q")
    assert r.returncode == 0, r.stderr
    with VideoReader(tmp_path / "m.mp4") as v:
        assert len(v) == 4 and abs(v.fps - 5) < 1e-6
