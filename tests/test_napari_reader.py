"""The plugin's reader in a real viewer (virtual display): every camera in one lazy mosaic, one slider."""

import numpy as np
import pandas as pd
import pytest

napari = pytest.importorskip("napari")


def test_session_opens_as_one_mosaic_of_lazy_cameras(make_napari_viewer, ran_capture, tmp_path):
    from hairlab.detect import dye_labels
    from hairlab.session import Session
    from hairlab.video import VideoReader
    from napari_hairlab._layers import layers_of, layout_of, zoom_to_camera
    from napari_hairlab._lazy import Mosaic, full_resolution, levels, outline_codes
    from napari_hairlab._reader import STRIPE_CONTOUR

    s = Session(ran_capture["session"])
    viewer = make_napari_viewer()
    viewer.open(str(ran_capture["session"]), plugin="napari-hairlab")
    cams = s.config.cameras
    layers = layers_of(viewer)
    assert set(layers) == {"video", "stripes", "tracks", "names", "points"}  # five layers for eight cameras
    video, stripes, points = layers["video"], layers["stripes"], layers["points"]
    assert all(isinstance(m, Mosaic) for m in levels(video) + levels(stripes))  # lazy at every level
    lay = layout_of(viewer)
    assert lay.cameras == tuple(cams) and len({tuple(o) for o in lay.offsets}) == len(cams)
    t2 = pd.read_parquet(s.output("tracks2d"))
    assert len(points.data) == t2.x.notna().sum() and set(points.features.camera) == set(cams)
    assert len(layers["names"].data) == len(s.labels())
    assert set(layers["tracks"].features.dye) <= {0.0, 1.0, 2.0}
    # one slider for all, starting at 0; frame-accurate where napari looks
    assert viewer.dims.range[0].stop == s.n_frames - 1
    full = full_resolution(video)
    viewer.dims.set_current_step(0, 7)
    with VideoReader(s.video_path("cam2")) as r:
        want = r.read(7)
    i = cams.index("cam2")
    (ty, tx), (h, w) = lay.offsets[i], lay.sizes[i]
    np.testing.assert_array_equal(full[7, ty:ty + h, tx:tx + w], want)
    src = full_resolution(stripes).sources[i]
    regions = dye_labels(want, background=src.background, options=s.config.detect, color_model=src.color_model)
    # the regions' outlines, made once per cached tile (napari's own contour is off)
    np.testing.assert_array_equal(full_resolution(stripes)[7, ty:ty + h, tx:tx + w],
                                  outline_codes(regions, STRIPE_CONTOUR))
    assert stripes.contour == 0 and (regions > 0).sum() > (outline_codes(regions, STRIPE_CONTOUR) > 0).sum() > 0
    assert src.color_model is not None  # as detection learnt it
    # zoomed on one camera, only that camera is decoded for a new frame
    zoom_to_camera(viewer, "cam5")
    for level in levels(video):
        level._tiles.clear()
    decoded = [len(src._cache) for src in full.sources]
    viewer.dims.set_current_step(0, 9)
    viewer.screenshot(canvas_only=True)  # a multiscale layer reads its data when the view is drawn
    grew = [len(src._cache) - n for src, n in zip(full.sources, decoded)]
    assert grew[cams.index("cam5")] >= 1 and sum(grew) <= 2  # cam5 (and a neighbour the view touches)
    predicted = points.features.status.to_numpy() == "predicted"
    symbols = np.array([str(getattr(s, "value", s)) for s in np.atleast_1d(points.symbol)])
    assert (symbols[predicted] == "cross").all() and (symbols[~predicted] != "cross").all()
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


def test_mosaic_levels_compose_only_what_is_asked(small_capture):
    from napari_hairlab._lazy import Mosaic, VideoArray, mosaic_levels
    from napari_hairlab.convert import Layout

    paths = [small_capture["session"] / "videos" / f"cam{i}.mp4" for i in range(3)]
    videos = [VideoArray(p) for p in paths]
    lay = Layout.grid(["a", "b", "c"], [v.shape[1:3] for v in videos], columns=2)
    full = Mosaic(videos, lay.offsets, lay.shape, fill=60)
    assert full.shape == (videos[0].shape[0], *lay.shape, 3)
    box = full[4, 10:50, lay.offsets[1, 1] - 5:lay.offsets[1, 1] + 20]
    np.testing.assert_array_equal(box[:, :5], 60)  # the gap
    np.testing.assert_array_equal(box[:, 5:], videos[1][4][10:50, :20])
    assert len(videos[2]._cache) == 0  # camera c was not in the box: not decoded
    crop = full[:, 10:50, 0:30]  # napari crops first, then picks the frame
    np.testing.assert_array_equal(crop[4], videos[0][4][10:50, :30])
    levels = mosaic_levels(videos, lay.offsets, lay.shape, smallest=500)
    assert [m.factor for m in levels] == [1, 2, 4, 8]  # 1344 px wide: halved to 500 at most, then the preview
    assert levels[1].shape[1:3] == (-(-lay.shape[0] // 2), -(-lay.shape[1] // 2))
    assert [m.preview for m in levels] == [False, False, False, True]
    for v in videos:
        v.clear()
    videos[0][3]
    thumb = levels[-1][5]  # the preview decodes nothing: camera a shows frame 3, the others nothing yet
    assert [len(v.cached()) for v in videos] == [1, 0, 0] and thumb[:40, :80].std() > 5
    small = levels[1][4]
    assert small.shape == levels[1].shape[1:] and abs(float(small[:180, :320].mean()) - float(videos[0][4].mean())) < 1
    with pytest.raises(TypeError):
        np.asarray(full)


def test_outlines_are_naparis_contours():
    # the stripes layer draws outlines made with each cached tile: they must be what napari's
    # Labels.contour drew, at every thickness, including at the image's edges
    from napari.layers.labels._labels_utils import get_contours

    from napari_hairlab._lazy import outline_codes

    rng = np.random.default_rng(3)
    codes = np.zeros((120, 160), np.uint8)
    for _ in range(30):
        y, x = rng.integers(-5, 115), rng.integers(-5, 155)
        codes[max(y, 0):y + rng.integers(2, 16), max(x, 0):x + rng.integers(2, 16)] = rng.integers(1, 4)
    for thickness in (1, 2, 3):
        np.testing.assert_array_equal(outline_codes(codes, thickness), get_contours(codes, thickness, 0))
    assert outline_codes(np.zeros((0, 0), np.uint8), 2).shape == (0, 0)
