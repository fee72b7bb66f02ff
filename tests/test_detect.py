import numpy as np
import pandas as pd
import pytest

from hairlab.config import DetectConfig
from hairlab.detect import background_plate, detect_frame, detect_video
from hairlab.session import Session
from hairlab.tables import DETECTION_SHAPE, DETECTIONS

PAPER = DetectConfig(method="paper")


@pytest.mark.parametrize("method", ["default", "paper"])
def test_empty_frame_gives_typed_empty_table(method):
    df = detect_frame(np.full((50, 60, 3), 235, np.uint8), options=DetectConfig(method=method))
    assert list(df.columns) == list(DETECTIONS) + list(DETECTION_SHAPE) and len(df) == 0
    assert df.frame.dtype == np.int64 and df.x.dtype == np.float64


def test_regions_colours_and_area_threshold():
    img = np.full((80, 80, 3), 235, np.uint8)
    img[10:20, 10:16] = (200, 30, 30)
    img[40:52, 30:40] = (30, 160, 60)
    img[60:70, 60:72] = (30, 60, 180)
    img[5:7, 70:72] = (200, 30, 30)  # 4 px speck: noise
    img[30:40, 60:70] = (45, 35, 30)  # dark undyed hair: not a stripe
    df = detect_frame(img, frame=3, camera="c", options=PAPER).sort_values("color")
    assert df.color.tolist() == ["blue", "green", "red"]
    assert (df.frame == 3).all() and (df.camera == "c").all()
    red = df[df.color == "red"].iloc[0]
    assert (red.x, red.y) == (12.5, 14.5)
    assert 50 <= red.area <= 60  # the median filter clips corners: the paper's morphological bias
    assert df.confidence.isna().all()  # the paper measures no shape

    # the default detector: the same regions, whole again, with their shape
    d = detect_frame(img, frame=3, camera="c").sort_values("color")
    assert d.color.tolist() == ["blue", "green", "red"]
    red = d[d.color == "red"].iloc[0]
    np.testing.assert_allclose((red.x, red.y), (12.5, 14.5), atol=1e-9)
    assert red.area == 60  # no pixel lost to the opening or the median filter
    assert abs(abs(red.orientation) - np.pi / 2) < 1e-6  # 10 rows x 6 columns: the long axis is vertical
    assert abs(red.elongation - np.sqrt((10 ** 2 - 1) / (6 ** 2 - 1))) < 1e-6
    assert 0.5 < red.confidence <= 1


def test_bad_input_names_parameter():
    with pytest.raises(ValueError, match="rgb"):
        detect_frame(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="background"):
        detect_frame(np.zeros((10, 10, 3), np.uint8), background=np.zeros((5, 5, 3), np.uint8))


def test_paper_detector_on_synthetic_video(small_capture):
    s = Session(small_capture["session"])
    cam = "cam1"
    plate = background_plate(s.path(s.config.capture.background[cam]))
    det = detect_video(s.video_path(cam), camera=cam, background=plate, options=PAPER)
    assert set(det.frame) == set(range(12))
    truth = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    t = truth[(truth.camera == cam) & truth.in_frame & (truth.visible >= 0.9)]
    colors = s.config.hair.stripe_colors
    t = t.assign(color=[colors[a][b] for a, b in zip(t.strand, t.stripe)])
    found, errs = 0, []
    for (f, c), g in t.groupby(["frame", "color"]):
        d = det[(det.frame == f) & (det.color == c)]
        if not len(d):
            continue
        dist = np.hypot(g.x.values[:, None] - d.x.values[None], g.y.values[:, None] - d.y.values[None]).min(1)
        found += int((dist < 2.0).sum())
        errs += list(dist[dist < 2.0])
    recall = found / len(t)
    # the paper's detector at 640x360: most well-visible stripes within 2 px, median well under a pixel
    assert recall > 0.85, recall
    assert np.median(errs) < 0.5
    # the white-backdrop model finds the same stripes as the plate
    det_w = detect_video(s.video_path(cam), camera=cam, stop=3, options=PAPER)
    det_p = det[det.frame < 3]
    assert abs(len(det_w) - len(det_p)) <= 0.05 * len(det_p) + 2


def test_parallel_chunked_and_resumed_runs_equal_the_serial_one(session_copy, monkeypatch):
    import hairlab.pipeline as pl

    serial = pd.read_parquet(pl.run_detect(session_copy, chunk_frames=1000))
    # two local workers, small chunks
    par = pd.read_parquet(pl.run_detect(session_copy, workers=2, chunk_frames=5))
    pd.testing.assert_frame_equal(serial, par)
    # interrupted half-way: the finished chunks are kept and not redone
    calls = []
    real = pl._detect_run

    def flaky(run):
        for task, table in real(run):
            calls.append(task)
            if len(calls) == 7:
                raise KeyboardInterrupt
            yield task, table

    monkeypatch.setattr(pl, "_detect_run", flaky)
    with pytest.raises(KeyboardInterrupt):
        pl.run_detect(session_copy, chunk_frames=4)
    parts = session_copy / "output" / ".detections-parts"
    assert len(list(parts.glob("*.parquet"))) == 6
    calls.clear()
    # one decoder per camera for all its chunks: every frame decoded once (per chunk, a decoder would
    # decode again the frames from the keyframe, and one past the chunk's end)
    from hairlab.video import VideoReader

    decoded, detecting = [], []
    index_of = VideoReader._index_of
    monkeypatch.setattr(VideoReader, "_index_of",
                        lambda self, f: (detecting and decoded.append(1), index_of(self, f))[1])

    def counted(run):  # (the colour models decode the named frame besides)
        detecting.append(run)
        for task, table in real(run):
            calls.append(task)
            yield task, table
        detecting.clear()

    monkeypatch.setattr(pl, "_detect_run", counted)
    again = pd.read_parquet(pl.run_detect(session_copy, chunk_frames=4))
    assert len(calls) == 8 * 3 - 6  # 8 cameras x 3 chunks of the 12 frames, minus the 6 done
    assert len(decoded) == 6 * 12  # the 6 cameras not done, 12 frames each
    pd.testing.assert_frame_equal(serial, again)
    assert not parts.exists()


def test_detect_ranges_equal_detect_video_per_range(small_capture):
    from hairlab.detect import detect_ranges

    s = Session(small_capture["session"])
    cam = s.config.cameras[1]
    ranges = [(0, 3), (3, 4), (4, 4), (4, 9), (9, None)]
    got = list(detect_ranges(s.video_path(cam), ranges, camera=cam, options=PAPER))
    assert [r for r, _ in got] == ranges
    for (a, b), table in got:
        alone = detect_video(s.video_path(cam), camera=cam, start=a, stop=b, options=PAPER)
        pd.testing.assert_frame_equal(table, alone)
    assert sum(len(t) for _, t in got) == len(detect_video(s.video_path(cam), camera=cam, options=PAPER)) > 0
    with pytest.raises(ValueError, match="ranges"):
        next(detect_ranges(s.video_path(cam), [(0, 3), (4, 6)], camera=cam))


def test_dask_cluster_gives_the_serial_result(session_copy):
    distributed = pytest.importorskip("distributed")
    from hairlab.pipeline import run_detect

    serial = pd.read_parquet(run_detect(session_copy))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        out = pd.read_parquet(run_detect(session_copy, scheduler=c.scheduler_address, chunk_frames=6))
    pd.testing.assert_frame_equal(serial, out)


def test_compare_detections_scores_recall_false_and_error(small_capture):
    from hairlab.evaluate import compare_detections

    s = Session(small_capture["session"])
    colors = s.config.hair.stripe_colors
    truth = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    vis = truth[truth.in_frame & (truth.visible >= 0.5)]
    det = pd.DataFrame({"camera": vis.camera, "frame": vis.frame, "x": vis.x + 0.2, "y": vis.y, "area": 50,
                        "color": [colors[a][b] for a, b in zip(vis.strand, vis.stripe)]})
    noise = det.iloc[:10].assign(x=5.0, y=5.0)  # ten detections far from any stripe
    r = compare_detections(pd.concat([det, noise]), truth, stripe_colors=colors)
    assert r["recall"] > 0.999 and abs(r["median_px"] - 0.2) < 1e-9  # two same-dye stripes can coincide
    assert abs(r["false"] - 10 / (len(det) + 10)) < 1e-3 and abs(r["unmatched"] - r["false"]) < 2e-3
    half = compare_detections(det.iloc[::2], truth, stripe_colors=colors)
    assert abs(half["recall"] - 0.5) < 0.01 and half["false"] == 0.0

    # a detection on a visible stripe is that stripe's, though one hidden behind it lies nearer
    pair = pd.DataFrame({"camera": "cam0", "frame": 0, "strand": ["a", "b"], "stripe": 0, "x": [100.0, 103.0],
                         "y": 50.0, "visible": [1.0, 0.02], "in_frame": True})
    one = pd.DataFrame({"camera": ["cam0"], "frame": [0], "x": [102.5], "y": [50.0], "area": [50], "color": ["red"]})
    r = compare_detections(one, pair, stripe_colors={"a": ["red"], "b": ["red"]}, tolerance=5)
    assert r["recall"] == 1.0 and r["unmatched"] == 0.0 and abs(r["median_px"] - 2.5) < 1e-9


def test_region_of_interest_gives_the_full_frame_regions(small_capture):
    from hairlab.video import VideoReader

    s = Session(small_capture["session"])
    plate = background_plate(s.path(s.config.capture.background["cam3"]))
    with VideoReader(s.video_path("cam3")) as v:
        for _, img in v.frames(0, 6):
            for bg, o in ((None, PAPER), (plate, PAPER), (None, DetectConfig()), (plate, DetectConfig())):
                full = detect_frame(img, background=bg, roi=False, options=o)
                fast = detect_frame(img, background=bg, options=o)
                assert len(full) == len(fast) > 20
                assert (full.area.to_numpy() == fast.area.to_numpy()).all() and (full.color == fast.color).all()
                np.testing.assert_allclose(full[["x", "y"]], fast[["x", "y"]], atol=1e-9)
    assert len(detect_frame(np.full((90, 160, 3), 235, np.uint8))) == 0  # nothing dyed: no box, typed empty


def test_dye_labels_are_the_regions_detect_frame_measures(small_capture):
    import cv2

    from hairlab.detect import dye_labels
    from hairlab.video import VideoReader

    s = Session(small_capture["session"])
    with VideoReader(s.video_path("cam1")) as v:
        img = v.read(4)
    lab = dye_labels(img, options=PAPER)
    det = detect_frame(img, options=PAPER)
    for code, dye in enumerate(("red", "green", "blue"), start=1):
        n, _, stats, cents = cv2.connectedComponentsWithStats((lab == code).astype(np.uint8), connectivity=8)
        got = np.asarray(sorted(map(tuple, np.round(cents[1:], 6))))
        want = np.asarray(sorted(map(tuple, np.round(det[det.color == dye][["x", "y"]].to_numpy(), 6))))
        np.testing.assert_allclose(got, want, atol=1e-6)

    # the default detector's regions: every detection lies on a region of its dye
    lab = dye_labels(img)
    det = detect_frame(img)
    code = det.color.map({"red": 1, "green": 2, "blue": 3}).to_numpy()
    on = lab[np.rint(det.y).astype(int), np.rint(det.x).astype(int)]
    assert (on == code).mean() > 0.95  # (a split pair's centres can fall between its parts)


def _rect(img, x0, y0, x1, y1, color):
    img[y0:y1, x0:x1] = color


def test_default_splits_crossing_stripes_and_merges_a_cut_one():
    img = np.full((120, 200, 3), 235, np.uint8)
    red = (200, 30, 30)
    for x0 in (20, 60, 100):  # three lone stripes set the typical size
        _rect(img, x0, 10, x0 + 8, 26, red)
    _rect(img, 150, 10, 158, 26, red)
    _rect(img, 20, 70, 36, 78, red)      # two stripes of one dye crossing: an L of 2 x 128 px - overlap
    _rect(img, 32, 62, 40, 78, red)
    _rect(img, 100, 60, 108, 76, red)    # one stripe cut by a dark strand in front of it
    img[66:69, 96:112] = (40, 30, 25)
    d = detect_frame(img, options=DetectConfig(min_area=8))
    p = detect_frame(img, options=DetectConfig(method="paper", min_area=8))
    near = lambda df, x, y: np.hypot(df.x - x, df.y - y).min()  # noqa: E731
    assert len(d) == len(p) == 7  # 4 lone + 2 crossing + 1 cut; the paper: 4 + 1 middle + 2 halves
    assert near(d, 27.5, 73.5) < 2.5 and near(d, 35.5, 69.5) < 1  # both crossing stripes found
    assert near(p, 27.5, 73.5) > 3 and near(p, 35.5, 69.5) > 3  # the paper gives their middle
    assert near(d, 103.5, 67.5) < 1.0                     # the cut stripe is one point at its centre


def test_default_parts_stripes_side_by_side_by_their_shades():
    """Two large stripes of one dye side by side, one in front (another shade), are two points;
    one large stripe of one shade stays one, and two small stripes with backdrop between stay two."""
    img = np.full((140, 260, 3), 235, np.uint8)
    for x0 in (10, 40, 200, 230):  # lone stripes, 20 x 32 = 640 px: the typical size
        _rect(img, x0, 10, x0 + 20, 42, (200, 30, 30))
    _rect(img, 60, 60, 80, 92, (200, 30, 30))   # behind: 53 % visible
    _rect(img, 70, 62, 90, 94, (150, 22, 22))   # in front, in shade (the same chromaticity)
    _rect(img, 150, 60, 178, 95, (200, 30, 30))  # one near stripe, 980 px, of one shade
    d = detect_frame(img)
    red = d[d.color == "red"]
    pair = red[(red.x > 55) & (red.x < 95) & (red.y > 55)]
    near = lambda df, x, y: np.hypot(df.x - x, df.y - y).min()  # noqa: E731
    assert len(pair) == 2 and near(pair, 80, 78) < 5 and near(pair, 70, 76) < 5  # (one point between them before)
    assert np.ptp(pair.x) > 8  # parted across the short axis, the way the two lie
    one = red[(red.x > 140) & (red.x < 190) & (red.y > 55)]
    assert len(one) == 1 and near(one, 163.5, 77) < 0.5

    img = np.full((60, 200, 3), 235, np.uint8)
    for x0 in (20, 60, 100, 140):  # lone stripes, 8 x 16 = 128 px
        _rect(img, x0, 5, x0 + 8, 21, (200, 30, 30))
    _rect(img, 40, 40, 46, 48, (200, 30, 30))  # two small stripes, backdrop between
    _rect(img, 54, 40, 60, 48, (200, 30, 30))
    d = detect_frame(img, options=DetectConfig(min_area=8))
    small = d[d.y > 30]
    assert len(small) == 2 and near(small, 42.5, 43.5) < 0.5 and near(small, 56.5, 43.5) < 0.5


def test_default_sizes_stripes_by_the_upper_quartile_not_the_fragments():
    """Fragments of hidden stripes pull a frame's median region down; a near stripe 1.7 times
    that median, of one shade, stays one point, as does a near rectangle twice as large, and two
    stripes of two strands end to end are still two."""
    img = np.full((180, 420, 3), 235, np.uint8)
    red = (200, 30, 30)
    for i in range(8):  # fragments, 15 x 20 = 300 px
        _rect(img, 10 + 40 * i, 10, 25 + 40 * i, 30, red)
    for i in range(5):  # lone stripes, 20 x 32 = 640 px
        _rect(img, 10 + 40 * i, 60, 30 + 40 * i, 92, red)
    _rect(img, 250, 60, 275, 92, red)     # a near stripe, 25 x 32 = 800 px
    _rect(img, 320, 60, 340, 92, red)     # two stripes end to end, one over the other's end, side by
    _rect(img, 326, 84, 346, 116, red)    # side by 6 px: 1072 px, not a rectangle
    _rect(img, 250, 120, 290, 148, red)   # a nearer stripe, 40 x 28 = 1120 px
    d = detect_frame(img)
    near = lambda df, x, y: np.hypot(df.x - x, df.y - y).min()  # noqa: E731
    assert len(d) == 8 + 5 + 2 + 2
    one = d[(d.x > 240) & (d.x < 300) & (d.y > 50)]
    assert len(one) == 2 and near(one, 262, 75.5) < 0.5 and near(one, 269.5, 133.5) < 0.5
    pair = d[d.x > 310]
    assert len(pair) == 2 and near(pair, 329.5, 75.5) < 2.5 and near(pair, 335.5, 99.5) < 2.5

    # a near stripe, long along its strand, is one; two side by side, of one shade, make a
    # squarer rectangle and are two
    img = np.full((120, 300, 3), 235, np.uint8)
    for x0 in (10, 40, 70, 100):  # lone stripes, 20 x 32 = 640 px
        _rect(img, x0, 10, x0 + 20, 42, red)
        _rect(img, x0, 70, x0 + 20, 102, red)
    _rect(img, 150, 10, 174, 58, red)   # 24 x 48 = 1152 px
    _rect(img, 200, 60, 220, 92, red)   # two 20 x 32 side by side: 40 x 32
    _rect(img, 220, 60, 240, 92, red)
    d = detect_frame(img)
    assert len(d) == 8 + 1 + 2
    assert near(d, 161.5, 33.5) < 0.5 and near(d, 209.5, 75.5) < 1 and near(d, 229.5, 75.5) < 1


def test_colour_model_follows_the_camera_not_the_ratio_rule():
    from hairlab.detect import ColorModel, learn_color_model

    img = np.full((100, 160, 3), 225, np.uint8)
    green = (85, 130, 100)     # a green stripe through a magenta cast: G/(R+G+B) = 0.41 < 0.5
    skin = (200, 150, 120)     # skin, and a shadowed dark red: other chromaticities
    for x0 in (10, 40, 70):
        _rect(img, x0, 10, x0 + 8, 26, green)
    _rect(img, 110, 10, 130, 40, skin)
    _rect(img, 10, 60, 18, 76, green)
    names = pd.DataFrame({"x": [13.5, 43.5, 73.5], "y": [17.5] * 3, "color": "green"})
    model = learn_color_model(img, names)
    assert set(model.mean) == {"green"} and ColorModel.from_dict(model.to_dict()) == model
    with_model = detect_frame(img, color_model=model)
    assert len(with_model) == 4 and (with_model.color == "green").all()  # every green stripe, not the skin
    assert len(detect_frame(img, options=PAPER)) == 0  # the ratio rule sees none of them
    assert learn_color_model(img, names.iloc[:0]) is None


def test_default_beats_paper_on_a_synthetic_capture(small_capture, tmp_path):
    import shutil

    from hairlab.evaluate import compare_detections
    from hairlab.pipeline import color_models, run_detect

    s = Session(small_capture["session"])
    colors = s.config.hair.stripe_colors
    truth = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    truth = truth[truth.frame < 6]
    models = color_models(s)
    assert set(models) == set(s.config.cameras)  # every camera is labelled in this capture
    scores = {}
    for o in (PAPER, DetectConfig()):
        det = pd.concat([detect_video(s.video_path(c), camera=c, options=o, stop=6, color_model=models.get(c))
                         for c in s.config.cameras])
        scores[o.method] = compare_detections(det, truth, stripe_colors=colors, tolerance=5)
    paper, default = scores["paper"], scores["default"]
    assert default["recall"] > paper["recall"] + 0.03 and default["recall"] > 0.95, scores
    assert default["false"] <= 0.01 and default["median_px"] < 0.35, scores
    # the pipeline learns the models from the labels and keeps them beside the table
    dst = tmp_path / "s"
    shutil.copytree(small_capture["session"], dst)
    run_detect(dst, chunk_frames=50)
    import json

    saved = json.loads((dst / "output" / "color_models.json").read_text())
    assert set(saved) == set(s.config.cameras) and set(saved["cam0"]["mean"]) == {"red", "green", "blue"}


def test_full_hd_regions_found_at_half_resolution_are_measured_at_full(tmp_path):
    """A 1920x1080 view: regions found on a quarter of the pixels give the stripes the full-resolution
    search gives, with the same sub-pixel centroids (both measured on full-resolution pixels)."""
    import dataclasses

    from hairlab.detect import learn_color_model
    from hairlab.synth import SynthOptions, render_frame, simulate

    cap = simulate(SynthOptions(frames=1, size=(1920, 1080), cameras=8, seed=4))
    ci = 2
    img, visible = render_frame(cap, ci, 0)
    cam = cap.cameras.cameras[ci]
    X = cap.stripe_points[0].reshape(-1, 3)
    uv = cam.project(X)
    colors = np.array([c for s in cap.strand_names for c in cap.stripe_colors[s]])
    seen = visible.ravel() >= 0.5
    names = pd.DataFrame({"x": uv[seen, 0], "y": uv[seen, 1], "color": colors[seen]})
    model = learn_color_model(img, names)
    assert model.stripe_area >= DetectConfig().coarse_area  # full-HD stripes: the coarse search is on
    coarse = detect_frame(img, color_model=model)
    full = detect_frame(img, color_model=model, options=DetectConfig(coarse_area=0))

    def score(det):
        err = []
        for (x, y), c in zip(uv[seen], colors[seen]):
            d = det[det.color == c]
            err.append(np.hypot(d.x - x, d.y - y).min() if len(d) else np.inf)
        err = np.array(err)
        return (err <= 10).mean(), np.median(err[err <= 10])

    (rc, mc), (rf, mf) = score(coarse), score(full)
    assert rc >= 0.97 and rc >= rf - 0.02, (rc, rf)   # measured 1.00 and 1.00 (median 0.152 and 0.153 px)
    assert mc <= 0.35 and abs(mc - mf) < 0.05, (mc, mf)
    # the same stripes: nearly every coarse centroid is a full-resolution one, within a tenth of a pixel
    d = np.hypot(coarse.x.to_numpy()[:, None] - full.x.to_numpy()[None],
                 coarse.y.to_numpy()[:, None] - full.y.to_numpy()[None]).min(axis=1)
    assert (d < 0.1).mean() > 0.85, (d < 0.1).mean()  # measured 0.94
    # the model remembers the stripe size (colour models are saved as JSON)
    from hairlab.detect import ColorModel

    assert ColorModel.from_dict(model.to_dict()).stripe_area == model.stripe_area
    assert dataclasses.replace(model, stripe_area=None).to_dict().get("stripe_area") is None


def test_background_median_kernel_is_numpys():
    from hairlab.detect import _engine

    rng = np.random.default_rng(0)
    for n in (1, 4, 15):
        stack = rng.integers(0, 256, (n, 7, 9, 3)).astype(np.uint8)
        np.testing.assert_array_equal(_engine.median_u8(stack), np.median(stack, axis=0).astype(np.uint8))


def test_compiled_kmeans_gives_opencvs_labels():
    import cv2

    from hairlab.detect import _engine

    rng = np.random.default_rng(3)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.1)
    cases = 0
    for n, k in ((40, 2), (500, 3), (3000, 4), (20000, 4), (7, 3)):
        for shape in ("blobs", "grid", "empty part"):
            if shape == "grid":  # pixel centres, many points equally far from two centres
                side = int(np.ceil(np.sqrt(n)))
                pts = np.stack(np.divmod(np.arange(n), side), axis=1)[:, ::-1].astype(np.float32) + 700
            else:
                centres = rng.uniform(0, 1900, (k, 2))
                pts = (centres[rng.integers(0, k, n)] + rng.normal(0, 15, (n, 2))).astype(np.float32)
            start = np.minimum(np.argsort(np.argsort(pts[:, 0])) * k // n, k - 1).astype(np.int32)
            if shape == "empty part":
                start[start == k - 1] = 0  # OpenCV's rule for an empty part: the farthest point of the largest
            _, want, _ = cv2.kmeans(pts, k, start.reshape(-1, 1).copy(), crit, 1, cv2.KMEANS_USE_INITIAL_LABELS)
            got = _engine.kmeans_labels(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), k, start,
                                        20, 0.1 ** 2)
            assert np.array_equal(got, want.ravel()), (n, k, shape, int((got != want.ravel()).sum()))
            cases += 1
    assert cases == 15


def test_short_plates_take_the_median_without_a_stack():
    from hairlab.detect.frames import _median_few

    rng = np.random.default_rng(5)
    for n in (1, 2, 3):
        frames = [rng.integers(0, 256, (7, 9, 3)).astype(np.uint8) for _ in range(n)]
        np.testing.assert_array_equal(_median_few(frames), np.median(np.stack(frames), axis=0).astype(np.uint8))
