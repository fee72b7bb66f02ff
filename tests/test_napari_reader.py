"""The plugin's reader in a real viewer (virtual display): every camera, lazily, on one time slider."""

import numpy as np
import pandas as pd
import pytest

napari = pytest.importorskip("napari")


def test_session_opens_as_a_grid_of_lazy_cameras(make_napari_viewer, ran_capture, tmp_path):
    from hairlab.detect import dye_labels
    from hairlab.session import Session
    from hairlab.video import VideoReader
    from napari_hairlab._lazy import StripeLabels, VideoArray

    s = Session(ran_capture["session"])
    viewer = make_napari_viewer()
    viewer.open(str(ran_capture["session"]), plugin="napari-hairlab")
    cams = s.config.cameras
    assert len(viewer.layers) == 5 * len(cams)  # video, stripes, names, tracked points, trajectories
    images = [l for l in viewer.layers if isinstance(l.data, VideoArray)]
    labels = [l for l in viewer.layers if isinstance(l.data, StripeLabels)]
    points = [l for l in viewer.layers if l.name.endswith(" points")]
    names = [l for l in viewer.layers if l.name.endswith(" labels")]
    tracks = [l for l in viewer.layers if l.name.endswith(" tracks")]
    assert [l.name for l in images] == cams and len(labels) == len(points) == len(names) == len(tracks) == len(cams)
    lab = s.labels()
    assert sum(len(l.data) for l in names) == len(lab)
    assert all(type(l).__name__ == "Tracks" for l in tracks)
    t2 = pd.read_parquet(s.output("tracks2d"))
    cam2_seen = t2[(t2.camera == "cam2") & t2.x.notna()]
    assert len(tracks[cams.index("cam2")].data) == len(cam2_seen)
    assert set(tracks[cams.index("cam2")].features.dye) <= {0.0, 1.0, 2.0}
    # nothing decoded up front beyond what is on screen
    assert all(len(l.data._cache) <= 2 for l in images)
    # one slider for all; cameras side by side
    assert viewer.dims.range[0].stop == s.n_frames - 1
    offsets = {tuple(np.round(l.translate[1:])) for l in images}
    assert len(offsets) == len(cams)
    viewer.dims.set_current_step(0, 7)
    with VideoReader(s.video_path("cam2")) as r:
        want = r.read(7)
    cam2 = images[cams.index("cam2")]
    np.testing.assert_array_equal(cam2.data[7], want)  # frame-accurate
    np.testing.assert_array_equal(labels[cams.index("cam2")].data[7],
                                  dye_labels(want, background=labels[cams.index("cam2")].data.background,
                                             options=s.config.detect,
                                             color_model=labels[cams.index("cam2")].data.color_model))
    assert labels[cams.index("cam2")].data.color_model is not None  # as detection learnt it
    p = points[cams.index("cam2")]
    assert {"strand", "stripe", "status", "confidence"} <= set(p.features.columns)
    hollow = p.features.status.to_numpy() == "predicted"
    assert (p.face_color[hollow, 3] == 0).all() and (p.face_color[~hollow, 3] > 0).all()
    shot = viewer.screenshot(str(tmp_path / "viewer.png"), canvas_only=True)
    assert shot.std() > 10  # the videos are drawn


def test_lazy_video_reads_forward_without_seeking(small_capture):
    from hairlab.video import VideoReader
    from napari_hairlab._lazy import VideoArray

    path = small_capture["session"] / "videos" / "cam0.mp4"
    v = VideoArray(path, cache=3)
    with VideoReader(path) as r:
        frames = {i: img for i, img in r.frames()}
    for i in (0, 1, 2, 3, 9, 4, 11):
        np.testing.assert_array_equal(v[i], frames[i])
    assert len(v._cache) == 3 and v.shape == (len(frames), *frames[0].shape)
    np.testing.assert_array_equal(v[2:4, 10:20, 5], np.stack([frames[2], frames[3]])[:, 10:20, 5])
    with pytest.raises(TypeError):
        np.asarray(v)
