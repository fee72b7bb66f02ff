import dataclasses

import cv2
import numpy as np
import pandas as pd
import pytest

from hairlab.session import Session
from hairlab.synth import SynthOptions, render_frame, simulate
from hairlab.video import VideoReader


@pytest.fixture(scope="module")
def capture960():
    return simulate(SynthOptions(frames=8, size=(960, 540), seed=5))


def _isolated_centroid_errors(cap, frames=(0, 4, 7), min_visible=0.999):
    """Centroid of each unoccluded stripe's colour region vs. its projected truth (px).

    Only regions that hold exactly one in-frame stripe of their dye count, so a
    band touching another of the same dye (a merge, not a rendering error) is left out.
    """
    errs = []
    P3 = cap.stripe_points
    for ci, cam in enumerate(cap.cameras.cameras):
        for f in frames:
            img, vis = render_frame(cap, ci, f)
            proj = cam.project(P3[f].reshape(-1, 3)).reshape(P3.shape[1], P3.shape[2], 2)
            rgb = img.astype(np.int32)
            tot = rgb.sum(axis=2)
            for ch, dye in enumerate(("red", "green", "blue")):
                m = ((rgb[..., ch] * 2 > tot) & (tot > 120)).astype(np.uint8)
                _, lab, _, cen = cv2.connectedComponentsWithStats(m, connectivity=8)
                members = {}
                for s, name in enumerate(cap.strand_names):
                    for j, c in enumerate(cap.stripe_colors[name]):
                        x, y = proj[s, j]
                        if c == dye and 0 <= x < cam.size[0] - 1 and 0 <= y < cam.size[1] - 1:
                            members.setdefault(lab[int(round(y)), int(round(x))], []).append((s, j))
                for region, pts in members.items():
                    if region and len(pts) == 1 and vis[pts[0]] >= min_visible:
                        errs.append(np.hypot(*(cen[region] - proj[pts[0]])))
    return np.array(errs)


def test_rendering_is_geometrically_exact(capture960):
    errs = _isolated_centroid_errors(capture960)
    assert len(errs) > 300
    # the bound: mean within 0.2 px of the projected truth for unoccluded stripes
    assert np.mean(errs) < 0.2, np.mean(errs)
    assert np.median(errs) < 0.15


def test_simulation_is_deterministic_and_physical(capture960):
    again = simulate(SynthOptions(frames=8, size=(960, 540), seed=5))
    np.testing.assert_array_equal(again.nodes, capture960.nodes)
    nodes = capture960.nodes
    seg = np.linalg.norm(np.diff(nodes, axis=2), axis=-1)
    np.testing.assert_allclose(seg[:, :, 2:], 0.01, atol=2e-3)  # bands may shorten a node gap slightly
    P = capture960.stripe_points
    spacing = np.linalg.norm(np.diff(P, axis=2), axis=-1)
    assert np.all(spacing <= 0.0401) and np.median(spacing) > 0.039  # 4 cm along the strand
    # hair stays out of the head
    head = capture960.head[:, None, None, :3]
    assert np.linalg.norm(nodes[:, :, 2:] - head, axis=-1).min() > 0.09 - 1e-3
    # the wind moves the hair: tips travel several centimetres over the clip
    assert np.linalg.norm(nodes[-1, :, -1] - nodes[0, :, -1], axis=-1).max() > 0.01


def test_written_session_and_truth(small_capture):
    s = Session(small_capture["session"])
    assert s.problems() == []
    assert s.n_frames == 12 and len(s.config.cameras) == 8
    assert not any("truth" in str(p) for p in small_capture["session"].rglob("*"))
    truth = small_capture["truth"]
    t3 = pd.read_parquet(truth / "points3d.parquet")
    t2 = pd.read_parquet(truth / "points2d.parquet")
    assert len(t3) == 12 * 13 * 6 and len(t2) == 8 * len(t3)
    assert t2.visible.between(0, 1).all() and 0.3 < t2.visible.mean() < 1
    with VideoReader(s.video_path("cam0")) as v:
        assert v.size == (640, 360) and v.frame_count == 12
        assert v._stream.codec_context.name == "h264" and v._stream.codec_context.pix_fmt == "yuv420p"
    labels = s.labels()
    assert set(labels.camera) == set(s.config.cameras) and (labels.frame == 0).all()
    # clicks land near the truth: the simulated user is a pixel or so off
    m = labels.merge(t2, on=["camera", "frame", "strand", "stripe"], suffixes=("", "_t"))
    assert np.median(np.hypot(m.x - m.x_t, m.y - m.y_t)) < 1.5


def test_label_cameras_subset(tmp_path):
    from hairlab.synth import synthesize

    p = synthesize(tmp_path, SynthOptions(frames=2, size=(320, 180), cameras=4, label_cameras=("cam0", "cam1")),
                   progress=False)
    labels = pd.read_csv(p["session"] / "labels" / "first_frame.csv")
    assert set(labels.camera) == {"cam0", "cam1"}
    with pytest.raises(FileExistsError):
        synthesize(tmp_path, SynthOptions(frames=2, size=(320, 180), cameras=4), progress=False)


def test_options_are_checked():
    with pytest.raises(ValueError, match="size"):
        SynthOptions(size=(63, 64))
    with pytest.raises(ValueError, match="frames"):
        SynthOptions(frames=0)


# -- studio-like captures ------------------------------------------------------------------------
def test_studio_options_validate_and_vary_with_the_seed():
    from hairlab.synth import studio_options

    with pytest.raises(ValueError, match="shutter"):
        SynthOptions(shutter=1.5)
    with pytest.raises(ValueError, match="band_jitter"):
        SynthOptions(band_jitter=0.02)
    with pytest.raises(ValueError, match="crf"):
        SynthOptions(crf=60)
    with pytest.raises(ValueError, match="strength"):
        studio_options(strength=3)
    a, b = studio_options(seed=1), studio_options(seed=2)
    assert a.studio and b.studio and not SynthOptions().studio
    assert a.shutter != b.shutter and a.specular != b.specular and a.crf > 16
    weak = studio_options(seed=1, strength=0.5)
    assert weak.shutter == pytest.approx(a.shutter / 2) and weak.backdrop < a.backdrop
    assert studio_options(seed=1, shutter=0.0).shutter == 0.0  # a given field overrides the drawn one


def test_hand_dyed_bands_truth_is_each_bands_centre():
    cap = simulate(SynthOptions(frames=3, size=(960, 540), seed=5, band_jitter=0.004))
    plain = simulate(SynthOptions(frames=3, size=(960, 540), seed=5))
    np.testing.assert_array_equal(cap.nodes, plain.nodes)  # the same scene, dyed differently
    shift = np.linalg.norm(cap.stripe_points - plain.stripe_points, axis=-1)
    assert 0.0005 < shift.max() <= 0.002 + 1e-9  # centres moved by up to half the jitter
    length = np.diff(cap.bands, axis=-1)[..., 0] * 0.01
    assert 0.016 - 1e-9 <= length.min() and length.max() <= 0.02 and length.std() > 0.0007
    spacing = np.linalg.norm(np.diff(cap.stripe_points, axis=2), axis=-1)
    assert spacing.std() > 0.0008  # uneven spacing, not 4 cm everywhere
    errs = _isolated_centroid_errors(cap, frames=(1,))
    assert len(errs) > 80 and np.median(errs) < 0.15, np.median(errs)  # the rendered band is centred on the truth


def test_studio_rendering_blur_backdrop_and_plate():
    from hairlab.synth import render_background, studio_options
    from hairlab.synth.render import _shutter_instants

    o = studio_options(seed=3, frames=4, size=(480, 270), cameras=3, wind=2.0)
    cap = simulate(o)
    img, vis = render_frame(cap, 0, 2)
    plate = render_background(cap, 0).astype(float)
    assert img.shape == (270, 480, 3) and vis.shape == (13, 6) and 0 < vis.mean() <= 1

    def shading(im):  # the backdrop's light and folds, without the sensor noise
        return cv2.GaussianBlur(cv2.cvtColor(im.astype(np.float32), cv2.COLOR_RGB2GRAY), (0, 0), 3).std()

    # a shaded backdrop, not a flat one; the plate holds no subject and no shadow
    flat = render_background(simulate(SynthOptions(frames=2, size=(480, 270), cameras=3, seed=3)), 0)
    assert shading(plate) > 1.8 * shading(flat)
    assert np.abs(img.astype(float) - plate).mean(axis=2).max() > 60
    # the shutter: several instants for fast hair, the same frame without it is sharper
    assert len(_shutter_instants(cap, 0, 2)) >= 2
    sharp = simulate(dataclasses.replace(o, shutter=0.0))
    s_img, _ = render_frame(sharp, 0, 2)

    def edges(im):
        g = cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(float)
        return np.abs(np.diff(g, axis=1)).mean()

    assert edges(img) < 0.97 * edges(s_img)


def test_studio_synth_cli(tmp_path):
    import json
    import subprocess
    import sys

    run = [sys.executable, "-m", "hairlab.cli", "-q", "synth"]
    r = subprocess.run([*run, tmp_path / "c", "--frames", "3", "--size", "320x180", "--cameras", "2", "--studio",
                        "--seed", "4", "--crf", "30"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    meta = json.loads((tmp_path / "c" / "truth" / "synth.json").read_text())
    assert meta["crf"] == 30 and meta["body"] and meta["shutter"] > 0 and meta["band_jitter"] > 0
    t3 = pd.read_parquet(tmp_path / "c" / "truth" / "points3d.parquet")
    assert len(t3) == 3 * 13 * 6
    r = subprocess.run([*run, tmp_path / "d", "--shutter", "2"], capture_output=True, text=True)
    assert r.returncode == 2 and "shutter" in r.stderr
