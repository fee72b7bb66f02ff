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
