import dataclasses

import numpy as np
import pandas as pd
import pytest

from hairlab.config import HairConfig, TrackConfig, TriangulateConfig
from hairlab.session import Session
from hairlab.tables import TRACKS2D
from hairlab.track import snap_labels, track, track_nearest
from hairlab.triangulate import triangulate, triangulate_tracks


def _det(rows):
    return pd.DataFrame(rows, columns=["camera", "frame", "x", "y", "area", "color"])


def test_snap_prefers_the_stripes_dye_and_is_one_to_one():
    det = _det([("c", 0, 10.0, 10.0, 50, "red"), ("c", 0, 11.0, 10.0, 50, "green"),
                ("c", 0, 30.0, 30.0, 50, "red")])
    lab = pd.DataFrame({"camera": "c", "frame": 0, "strand": ["a", "b"], "stripe": [0, 0],
                        "x": [11.5, 12.0], "y": [10.0, 11.0]})
    out = snap_labels(lab, det, stripe_colors={"a": ["red"], "b": ["green"]}, tolerance=5)
    assert out.set_index("strand").loc["a", ["x", "y"]].tolist() == [10.0, 10.0]
    assert out.set_index("strand").loc["b", ["x", "y"]].tolist() == [11.0, 10.0]
    assert (out.status == "labelled").all()
    with pytest.warns(UserWarning, match="1 label"):
        far = lab.assign(x=[50.0, 12.0])
        out = snap_labels(far, det, stripe_colors={"a": ["red"], "b": ["green"]}, tolerance=5)
    assert out.set_index("strand").loc["a", "x"] == 50.0


def test_nearest_follows_and_loses():
    # one point moving 3 px per frame; it vanishes in frame 3 and comes back in frame 4
    rows = [("c", f, 10.0 + 3 * f, 20.0, 40, "red") for f in range(6) if f != 3]
    rows += [("c", f, 80.0, 80.0, 40, "red") for f in range(6)]  # a far distractor
    seeds = pd.DataFrame({"camera": ["c"], "frame": [0], "strand": ["s"], "stripe": [0],
                          "x": [10.0], "y": [20.0], "status": ["labelled"]})
    t = track_nearest(_det(rows), seeds, n_frames=6, max_distance=8)
    assert list(t.columns) == list(TRACKS2D)
    assert t.status.tolist() == ["labelled", "tracked", "tracked", "lost", "tracked", "tracked"]
    np.testing.assert_allclose(t.x.to_numpy()[[0, 1, 2, 4, 5]], [10, 13, 16, 22, 25])
    assert np.isnan(t.x.iloc[3])


def test_empty_inputs():
    empty_det = _det([])
    assert len(track(empty_det, pd.DataFrame(columns=["camera", "frame", "strand", "stripe", "x", "y"]),
                     hair=HairConfig(strands=[], stripe_colors={}), n_frames=5,
                     options=TrackConfig(method="nearest"))) == 0


def test_tracking_synthetic_first_frames(ran_capture):
    s = Session(ran_capture["session"])
    t = pd.read_parquet(s.output("tracks2d"))
    truth = pd.read_parquet(ran_capture["truth"] / "points2d.parquet")
    m = t.merge(truth, on=["camera", "frame", "strand", "stripe"], suffixes=("", "_t"))
    m["err"] = np.hypot(m.x - m.x_t, m.y - m.y_t)
    f0 = m[(m.frame == 0) & (m.status == "labelled")]
    assert len(f0) == len(s.labels())
    assert (f0.err < 3).mean() > 0.9  # the snapped labels sit on their stripes
    f1 = m[(m.frame == 1) & m.in_frame & (m.visible >= 0.5)]
    assert (f1.err < 3).mean() > 0.8  # most visible points hold through the next frame


def _truth_errors(tracks, truth2d):
    m = tracks.merge(truth2d, on=["camera", "frame", "strand", "stripe"], suffixes=("", "_t"))
    m["err"] = np.hypot(m.x - m.x_t, m.y - m.y_t)
    return m


def test_multiview_beats_nearest_and_names_unlabelled_cameras(small_capture):
    from hairlab.detect import background_plate, detect_video
    from hairlab.session import Session

    s = Session(small_capture["session"])
    cfg = s.config
    det = pd.concat([detect_video(s.video_path(c), camera=c, options=cfg.detect,
                                  background=background_plate(s.path(cfg.capture.background[c])))
                     for c in cfg.cameras], ignore_index=True)
    truth = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    seen = truth[truth.in_frame & (truth.visible >= 0.5)]
    labels = s.labels()
    kw = dict(hair=cfg.hair, n_frames=s.n_frames)
    mv = track(det, labels, options=TrackConfig(method="multiview"), cameras=s.calibration, **kw)
    nn = track(det, labels, options=TrackConfig(method="nearest"), **kw)
    share = {name: (_truth_errors(t, seen).err < 3).mean() for name, t in (("multiview", mv), ("nearest", nn))}
    # at 640x360 a stripe is a few pixels: 3D matching still holds far more points than nearest
    assert share["multiview"] > 0.76 and share["multiview"] > share["nearest"] + 0.18, share  # measured 0.79 vs 0.56
    with pytest.raises(ValueError, match="cameras"):
        track(det, labels, options=TrackConfig(method="multiview"), **kw)


@pytest.mark.parametrize("pair", [("cam0", "cam1"), ("cam2", "cam3")])
def test_labels_in_two_adjacent_cameras_name_every_camera_in_3d(tracked_small, small_capture, pair):
    from hairlab.evaluate import compare_points3d

    s, det, kw = tracked_small
    cfg = s.config
    labels = s.labels()
    two = labels[labels.camera.isin(pair)]
    # many points are seen by one of the two cameras only (and whole strands' roots by neither)
    per_point = two.groupby(["strand", "stripe"]).camera.nunique()
    assert (per_point == 1).sum() >= 10
    out = {}
    for method in ("multiview", "nearest"):
        t = track(det, two, options=TrackConfig(method=method), **kw)
        pts = triangulate(t, s.calibration, hair=cfg.hair, n_frames=s.n_frames,
                          options=TriangulateConfig(method="robust", fill="spline"))
        out[method] = compare_points3d(pts, pd.read_parquet(small_capture["truth"] / "points3d.parquet"))["within"]
        if method == "multiview":  # names points in every camera (nearest: in the labelled ones only)
            assert set(t.camera) == set(cfg.cameras)
            assert set(t.status) <= {"labelled", "tracked", "predicted", "lost"}
    # measured: 0.999 and 0.990 (multiview; 1.000 and 0.992 before the leap gate) against 0.29 and 0.33 (nearest)
    assert out["multiview"] >= 0.985 and out["nearest"] < 0.5, out


def test_a_point_labelled_in_one_camera_is_found_on_its_ray():
    from hairlab.synth import HEAD_CENTER, make_cameras
    from hairlab.track.first_frame import place_single_labels

    cams = make_cameras(8, (960, 540), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    # three strands of 6 stripes hanging in front of cam0, 4 cm apart; one dye for all (the worst case)
    roots = HEAD_CENTER + np.array([[0.12, -0.05, 0.0], [0.12, 0.0, 0.0], [0.12, 0.05, 0.0]])
    X = (roots[:, None, :] - np.arange(6)[None, :, None] * np.array([0.0, 0.0, 0.04])).reshape(-1, 3)
    X += rng.normal(0, 0.002, X.shape)
    M, C = len(X), len(cams)
    dye = np.array(["red"] * M)
    chains = [np.arange(6 * k, 6 * k + 6) for k in range(3)]
    uv = np.stack([c.project(X) for c in cams.cameras])  # (C, M, 2)
    seed = np.full((C, M, 2), np.nan)
    seed[0] = uv[0]                       # every point labelled in cam0 ...
    seed[1, :6] = uv[1, :6]               # ... and the first strand in cam1 too
    known = np.full((M, 3), np.nan)
    known[:6] = X[:6]
    # detections: the truth in every camera except the labelling one, plus same-dye clutter
    dets = {}
    for ci in range(1, C):
        clutter = rng.uniform([0, 0], [960, 540], (40, 2))
        dets[ci, "red"] = np.vstack([uv[ci][np.isfinite(uv[ci]).all(1)], clutter])
    out = place_single_labels(known, seed, cams, dets, dye, chains, 0.04)
    err_mm = 1000 * np.linalg.norm(out[6:] - X[6:], axis=1)
    assert np.isfinite(err_mm).all() and err_mm.max() < 3.0, err_mm.round(2)
    np.testing.assert_array_equal(out[:6], known[:6])  # known points are left alone
    # with no other camera's detection, a lone label stays unknown rather than guessed
    none = place_single_labels(known, seed, cams, {}, dye, chains, 0.04)
    assert np.isnan(none[6:]).all()


@pytest.fixture(scope="module")
def windy_capture(tmp_path_factory):
    """A harder capture: strong wind and a moving head, 640x360, 24 frames."""
    from hairlab.synth import SynthOptions, synthesize

    return synthesize(tmp_path_factory.mktemp("windy"),
                      SynthOptions(frames=24, size=(640, 360), wind=2.0, head_motion=1.0, seed=5), progress=False)


def test_identity_in_3d_on_a_windy_capture_with_a_moving_head(windy_capture):
    from hairlab.evaluate import compare_points3d
    from hairlab.pipeline import run_detect

    s = Session(windy_capture["session"])
    cfg = s.config
    run_detect(s)
    det = pd.read_parquet(s.output("detections"))
    truth = pd.read_parquet(windy_capture["truth"] / "points3d.parquet")
    within = {}
    for method in ("multiview", "nearest"):
        t = track(det, s.labels(), hair=cfg.hair, n_frames=s.n_frames, options=TrackConfig(method=method),
                  cameras=s.calibration)
        pts = triangulate(t, s.calibration, hair=cfg.hair, n_frames=s.n_frames,
                          options=TriangulateConfig(method="robust", fill="spline"))
        within[method] = compare_points3d(pts, truth)["within"]
    assert within["multiview"] > 0.85 and within["multiview"] > within["nearest"] + 0.3, within  # measured 0.88 vs 0.32


@pytest.fixture(scope="module")
def tracked_small(small_capture):
    """The small capture's detections and a finished multi-view tracker."""
    import shutil
    import tempfile

    from hairlab.pipeline import run_detect

    tmp = tempfile.mkdtemp()
    s = Session(shutil.copytree(small_capture["session"], f"{tmp}/s"))
    run_detect(s)
    det = pd.read_parquet(s.output("detections"))
    cfg = s.config
    kw = dict(hair=cfg.hair, n_frames=s.n_frames, cameras=s.calibration)
    return s, det, kw


def _a_wrong_point(tracks, truth2d, frame_min=4):
    m = _truth_errors(tracks[tracks.status == "tracked"], truth2d[truth2d.visible >= 0.5])
    bad = m[(m.err > 6) & (m.frame >= frame_min)].sort_values("frame")
    return bad.iloc[0] if len(bad) else None


def test_a_correction_holds_and_is_retracked_like_a_full_run(tracked_small, small_capture):
    from hairlab.track import make_tracker

    s, det, kw = tracked_small
    labels = s.labels()
    trk = make_tracker(det, labels, **kw)
    trk.run()
    before = trk.tracks()
    truth = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    bad = _a_wrong_point(before, truth)
    if bad is not None:
        t = truth.set_index(["camera", "frame", "strand", "stripe"]).loc[(bad.camera, bad.frame, bad.strand,
                                                                          bad.stripe)]
        # the user drags the point onto its stripe (the plugin snaps the drag to the detection there)
        d = det[(det.camera == bad.camera) & (det.frame == bad.frame)]
        near = d.iloc[int(np.argmin(np.hypot(d.x - t.x, d.y - t.y)))]
    else:  # tracking made no mistake here: the user moves a right point onto the next stripe of its dye,
        # which must hold all the same
        ok = before[(before.status == "tracked") & (before.frame >= 4)].sort_values(["frame", "camera"])
        bad = ok.iloc[len(ok) // 2]
        dye = kw["hair"].stripe_colors[bad.strand][int(bad.stripe)]
        d = det[(det.camera == bad.camera) & (det.frame == bad.frame) & (det.color == dye)]
        near = d.iloc[int(np.argsort(np.hypot(d.x - bad.x, d.y - bad.y).to_numpy())[1])]
    corr = pd.DataFrame([{"camera": bad.camera, "frame": int(bad.frame), "strand": bad.strand,
                          "stripe": int(bad.stripe), "x": near.x, "y": near.y, "lost": False}])
    changed = trk.correct(corr)
    after = trk.tracks()
    # it holds at its frame
    row = after.set_index(["camera", "frame", "strand", "stripe"]).loc[(bad.camera, bad.frame, bad.strand, bad.stripe)]
    assert row.status == "corrected" and (row.x, row.y) == (near.x, near.y) and row.confidence == 1.0
    # frames before it are not redone; the retracked ones are what was returned
    assert changed.frame.min() == bad.frame
    pd.testing.assert_frame_equal(before[before.frame < bad.frame].reset_index(drop=True),
                                  after[after.frame < bad.frame].reset_index(drop=True))
    # and the result is the one a full run with the correction gives
    full = track(det, labels, options=TrackConfig(method="multiview"), corrections=corr, **kw)
    pd.testing.assert_frame_equal(full[list(TRACKS2D)].reset_index(drop=True), after.reset_index(drop=True))


def test_set_corrections_takes_a_correction_back_as_if_it_never_was(tracked_small):
    from hairlab.track import make_tracker

    s, det, kw = tracked_small
    trk = make_tracker(det, s.labels(), **kw)
    trk.run()
    before = trk.tracks()
    ok = before[(before.status == "tracked") & (before.frame == 6)].iloc[3]
    moved = pd.DataFrame([{"camera": ok.camera, "frame": 6, "strand": ok.strand, "stripe": int(ok.stripe),
                           "x": ok.x + 6.0, "y": ok.y, "lost": False},
                          {"camera": ok.camera, "frame": 8, "strand": ok.strand, "stripe": int(ok.stripe),
                           "x": np.nan, "y": np.nan, "lost": True}])
    changed = trk.set_corrections(moved)
    assert changed.frame.min() == 6 and (trk.tracks().status == "corrected").sum() == 2
    assert not len(trk.set_corrections(moved))  # the same set again: nothing to redo
    trk.set_corrections(moved.iloc[:1])  # the second is taken back
    assert (trk.tracks().status == "corrected").sum() == 1
    changed = trk.set_corrections(moved.iloc[:0])  # and the first (an undo)
    assert changed.frame.min() == 6
    pd.testing.assert_frame_equal(trk.tracks(), before)


def test_a_lost_correction_and_the_nearest_tracker(tracked_small):
    s, det, kw = tracked_small
    labels = s.labels()
    cam, strand = "cam2", "s05"
    corr = pd.DataFrame([{"camera": cam, "frame": 5, "strand": strand, "stripe": 1, "x": np.nan, "y": np.nan,
                          "lost": True}])
    mv = track(det, labels, options=TrackConfig(method="multiview"), corrections=corr, **kw).set_index(
        ["camera", "frame", "strand", "stripe"])
    r = mv.loc[(cam, 5, strand, 1)]
    assert r.status == "corrected" and np.isnan(r.x)
    nn = track(det, labels, options=TrackConfig(method="nearest"), corrections=corr.assign(lost=False, x=100.0, y=50.0),
               hair=kw["hair"], n_frames=kw["n_frames"]).set_index(
        ["camera", "frame", "strand", "stripe"])
    assert nn.loc[(cam, 5, strand, 1)].status == "corrected" and nn.loc[(cam, 5, strand, 1)].x == 100.0
    # tracking continues from the correction: the next frame starts from (100, 50)
    assert nn.loc[(cam, 6, strand, 1)].status in ("tracked", "lost")


def test_statuses_and_confidence(tracked_small):
    from hairlab.tables import TRACK_STATUS

    s, det, kw = tracked_small
    t = track(det, s.labels(), options=TrackConfig(method="multiview"), **kw)
    assert set(t.status) <= set(TRACK_STATUS)
    assert {"labelled", "tracked", "predicted"} <= set(t.status)
    assert (t.loc[t.status == "labelled", "confidence"] == 1).all()
    assert t.loc[t.status == "tracked", "confidence"].between(0, 1).all()
    assert (t.loc[t.status.isin(["lost", "predicted"]), "confidence"] == 0).all()
    assert t.loc[t.status == "predicted", "x"].notna().all() and t.loc[t.status == "lost", "x"].isna().all()


def test_a_strand_nobody_labelled_is_found_between_its_neighbours(tracked_small, small_capture):
    from hairlab.evaluate import point_errors

    s, det, kw = tracked_small
    cfg = s.config
    labels = s.labels()
    truth = pd.read_parquet(small_capture["truth"] / "points3d.parquet")
    for hidden, pair in (("s05", None), ("s07", ("cam0", "cam1"))):
        lab = labels[labels.strand != hidden]
        if pair:
            lab = lab[lab.camera.isin(pair)]
        t = track(det, lab, options=TrackConfig(method="multiview"), **kw)
        pts = triangulate(t, s.calibration, hair=cfg.hair, n_frames=s.n_frames,
                          options=TriangulateConfig(method="robust", fill="spline"))
        e = point_errors(pts, truth)
        share = (e[e.strand == hidden].error_mm <= 20).mean()
        overall = (e.error_mm <= 20).mean()
        # measured: 1.00 and 1.00 for the hidden strand, 1.00 and 1.00 overall
        assert share >= 0.9 and overall >= 0.98, (hidden, share, overall)


def test_discover_strands_follows_the_dye_sequence_and_the_order_round_the_head():
    from hairlab.synth import HEAD_CENTER, make_cameras
    from hairlab.track.first_frame import discover_strands

    cams = make_cameras(8, (960, 540), np.random.default_rng(0))
    rng = np.random.default_rng(2)
    # five strands round the front of the head, 6 stripes each; the middle one (index 2) nobody labelled
    az = np.radians([-40, -20, 0, 20, 40])
    roots = HEAD_CENTER + 0.12 * np.c_[np.cos(az), np.sin(az), np.zeros(5)]
    X = (roots[:, None, :] - np.arange(6)[None, :, None] * np.array([0.0, 0.0, 0.04])).reshape(-1, 3)
    X += rng.normal(0, 0.001, X.shape)
    dyes = ["red", "green", "blue"]
    dye = np.array([dyes[(i + j) % 3] for i in range(5) for j in range(6)])
    chains = [np.arange(6 * i, 6 * i + 6) for i in range(5)]
    known = X.copy()
    known[chains[2]] = np.nan
    # the unexplained detections: the hidden strand's, in every camera that faces it, plus clutter
    free = {}
    for ci, cam in enumerate(cams.cameras):
        inside = cam.world_to_camera(X[chains[2]])[:, 2] > 0
        for d in dyes:
            sel = inside & (dye[chains[2]] == d)
            free[ci, d] = np.vstack([cam.project(X[chains[2]][sel]), rng.uniform([0, 0], [960, 540], (5, 2))])
    found = discover_strands(known, free, free, cams, dye, chains, [2], 0.04)
    assert sorted(found) == list(chains[2])
    err_mm = 1000 * np.array([np.linalg.norm(found[m] - X[m]) for m in chains[2]])
    assert err_mm.max() < 3.0, err_mm.round(2)
    # the same stripes cannot be strand 1's (known) nor a strand with another dye sequence
    other = discover_strands(known, free, free, cams, np.roll(dye, 6), chains, [2], 0.04)
    assert len(other) == 0 or all(np.linalg.norm(other[m] - X[m]) > 0.01 for m in other)


def test_partly_hidden_observations_are_shifted_back_or_down_weighted(tracked_small, small_capture):
    """Issue 21: what other strands hide of each band, predicted from the reconstruction, fixes the
    tracked points whose centroid is not their stripe's centre, and the 3D error falls."""
    from hairlab.evaluate import oracle_tracks, point_errors
    from hairlab.tables import OBSERVATION_FLAGS, TRACKS2D_QUALITY
    from hairlab.track import observation_quality

    s, det, kw = tracked_small
    cfg = s.config
    truth2d = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    truth3d = pd.read_parquet(small_capture["truth"] / "points3d.parquet")
    tracks = oracle_tracks(det, truth2d, stripe_colors=cfg.hair.stripe_colors)  # identities right
    q = observation_quality(tracks, s.calibration, hair=cfg.hair, n_frames=s.n_frames, options=cfg.track)
    assert list(q.columns) == list(TRACKS2D) + list(TRACKS2D_QUALITY) and len(q) == len(tracks)
    assert set(q.flag) <= set(OBSERVATION_FLAGS) and q.weight.between(0, 1).all()
    key = ["camera", "frame", "strand", "stripe"]
    m = q.merge(truth2d, on=key, suffixes=("", "_t"))
    before = np.hypot(m.x - m.x_t, m.y - m.y_t)
    after = np.hypot(m.x + m.dx - m.x_t, m.y + m.dy - m.y_t)
    off = before > 1.0  # about a third of a stripe's width off at this size
    # most points off their stripe's centre are flagged; the clean ones are right; shifts put points back
    assert (m.flag[off] != "clean").mean() > 0.8
    assert (before[m.flag == "clean"] > 1.0).mean() < 0.25 * off.mean()
    part = (m.flag == "partial").to_numpy()
    assert part.sum() > 100 and np.median(after[part]) < 0.8 * np.median(before[part])
    counted = (m.weight >= 0.5).to_numpy()
    assert (after[counted] > 1.0).mean() < 0.35 * off.mean()
    # and in 3D: the median error of the measured points falls by a quarter or more with every view at its
    # weight (as the occlusion pass triangulates); the default triangulation, which weights views by their
    # residuals too (view_scale), already takes some of the off-centre views' pull away, and still gains
    errs = {}
    for scale in (0.0, cfg.triangulate.view_scale):
        options = dataclasses.replace(cfg.triangulate, view_scale=scale)
        for name, t in (("before", tracks), ("after", q)):
            pts = triangulate_tracks(t, s.calibration, hair=cfg.hair, n_frames=s.n_frames, options=options)
            e = point_errors(pts, truth3d)
            errs[name, scale] = e.error_mm[e.status == "measured"].median()
    assert errs["after", 0.0] < 0.75 * errs["before", 0.0], errs
    w = cfg.triangulate.view_scale  # measured: 0.55 -> 0.36 mm at 0, 0.37 -> 0.32 mm by default
    assert errs["after", w] < 0.95 * errs["before", w] and errs["after", w] <= errs["after", 0.0], errs


@pytest.mark.parametrize("occluder_y, split", [(0.0075, False), (0.0, True)])
def test_band_visibility_of_a_band_behind_another_strand(occluder_y, split):
    """A strand 10 cm nearer the camera crosses a band: the hidden share, the shift of what is seen, and
    a band cut in two (in camera coordinates: x right, y down, z ahead)."""
    from hairlab.camera import Camera
    from hairlab.track.occlusion import band_visibility

    f = 800.0
    cam = Camera("c", (640, 480), np.array([[f, 0, 319.5], [0, f, 239.5], [0, 0, 1]]), np.zeros(5), np.zeros(3),
                 np.zeros(3))
    s = np.array([-0.04, 0.0, 0.04])
    behind = np.stack([np.zeros(3), s, np.full(3, 1.0)], axis=1)  # hanging down, stripe 1 at the centre
    front = np.stack([s, np.full(3, occluder_y), np.full(3, 0.9)], axis=1)  # across, in front
    X = np.concatenate([behind, front])[None]  # (1 frame, 2 strands x 3 stripes, 3)
    dyes = np.array(["red", "green", "blue", "blue", "red", "green"])
    vis, shift, cut, touching, _ = band_visibility(X, cam, n_strands=2, spacing=0.04, band_width=0.012,
                                                   band_length=0.02, dyes=dyes)
    assert not touching.any() and np.allclose(vis[0, 3:], 1.0)               # nothing hides the front strand
    assert bool(cut[0, 1]) is split
    if not split:
        # the ribbon hides the band from y = 0.0015 * (1.0 / 0.9) to its end at 0.01: 42 % of it; what is
        # seen is centred 4.2 mm above the band's centre
        hidden_from = 0.0015 / 0.9
        assert abs(vis[0, 1] - (hidden_from + 0.01) / 0.02) < 0.06
        assert abs(shift[0, 1, 1] - f * (hidden_from - 0.01) / 2) < 0.3 * f * 0.0042 and abs(shift[0, 1, 0]) < 0.1
    else:
        assert vis[0, 1] < 0.6


@pytest.fixture(scope="module")
def tracked_with_losses(tracked_small):
    """The small capture tracked whole, with points lost across the boundaries of blocks of 1 and 5 frames."""
    s, det, kw = tracked_small
    cfg = s.config
    # two dyes vanish in every camera over frames 4..6 (followed by the chain, then found again), and one
    # camera sees nothing from frame 2 on
    hide = (det.frame.between(4, 6) & det.color.isin(["red", "green"])) | ((det.camera == "cam2") & (det.frame >= 2))
    det = det[~hide].reset_index(drop=True)
    opts = dict(options=cfg.track, snap_tolerance=cfg.labels.snap_tolerance, corrections=s.corrections(),
                band_width=cfg.agreement.width, band_length=cfg.agreement.band_length, **kw)
    return s, det, opts, track(det, s.labels(), **opts)


@pytest.mark.parametrize("block_frames", [1, 5])
def test_tracks_in_blocks_are_the_whole_takes(tracked_with_losses, block_frames, tmp_path, monkeypatch):
    """Issue 21: the tracker run block by block (its 3D state carried over each boundary, the occlusion
    passes judged a block at a time, the bands predicted a few frames at a time) gives the whole take's tracks."""
    from hairlab.track import occlusion, track_blocks

    monkeypatch.setattr(occlusion, "_CHUNK", 3)  # the whole take's were predicted 32 frames at a time

    s, det, opts, whole = tracked_with_losses
    key = ["frame", "camera", "strand", "stripe"]
    assert (whole.status == "lost").sum() > 20 and (whole.flag == "partial").sum() > 20
    assert whole.frame.min() == 0 and whole.frame.max() == s.n_frames - 1

    def read(a, b):
        return det[(det.frame >= a) & (det.frame < b)]

    parts = list(track_blocks(read, s.labels(), block_frames=block_frames, spill=tmp_path, **opts))
    assert not list(tmp_path.iterdir())  # the spilled tracks are gone
    assert len(parts) == -(-s.n_frames // block_frames)
    for i, p in enumerate(parts):  # each block its own frames (a block reads its own row groups)
        assert p.frame.between(i * block_frames, (i + 1) * block_frames - 1).all()
    got = pd.concat(parts, ignore_index=True)
    pd.testing.assert_frame_equal(got.sort_values(key).reset_index(drop=True),
                                  whole.sort_values(key).reset_index(drop=True))

def _lure(det, truth2d, truth3d, cameras, hair, point, frames, views, offset):
    """Detections where `point` is seen only as a same-dye distractor `offset` (metres, world) from it, in
    `views` (camera indices) over `frames`: two views that agree on a wrong place."""
    strand, stripe = point
    dye = hair.stripe_colors[strand][stripe]
    det = det.copy()
    t2 = truth2d[(truth2d.strand == strand) & (truth2d.stripe == stripe) & truth2d.frame.isin(frames)]
    drop = np.zeros(len(det), bool)
    for r in t2.itertuples():  # the stripe's own detections go
        drop |= ((det.camera == r.camera) & (det.frame == r.frame) & (det.color == dye)
                 & (np.hypot(det.x - r.x, det.y - r.y) < 4)).to_numpy()
    det = det[~drop]
    t3 = truth3d[(truth3d.strand == strand) & (truth3d.stripe == stripe)].set_index("frame")
    add = []
    for f in frames:
        X = t3.loc[f, ["x", "y", "z"]].to_numpy(float)[None] + (offset[f] if isinstance(offset, dict) else offset)
        for ci in views:
            u, v = cameras.cameras[ci].project(X)[0]
            add.append({"camera": cameras.names[ci], "frame": f, "x": u, "y": v, "area": 60, "color": dye})
    return pd.concat([det, pd.DataFrame(add)], ignore_index=True).astype({c: det[c].dtype for c in det.columns})


def test_a_two_view_lure_does_not_carry_into_later_frames(tracked_small, small_capture):
    # frames 5-7: a stripe's own detections are gone and two cameras see a same-dye distractor 2 cm away (the
    # two views agree with each other). The per-stripe leap gate refuses the leap onto the lure where it starts
    # (measured: 1.1 mm in frame 5 against 20 mm without the gate); a lure that stays is taken later, once the
    # gate of a point lost for frames has widened (measured: 3 lure views against 6), and the point is back on
    # its stripe a frame after its detections return
    from hairlab.track.multiview import make_tracker

    s, det, kw = tracked_small
    truth2d = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    truth3d = pd.read_parquet(small_capture["truth"] / "points3d.parquet")
    point, lure, after = ("s04", 3), range(5, 8), list(range(8, s.n_frames))
    lured = _lure(det, truth2d, truth3d, s.calibration, kw["hair"], point, lure, views=(0, 1),
                  offset=np.array([0.02, 0.0, 0.0]))
    t3 = truth3d[(truth3d.strand == point[0]) & (truth3d.stripe == point[1])].set_index("frame")
    out = {}
    for name, leap, doubt in (("gated", {}, 0.1), ("ungated", {"floor": 100.0}, 100.0)):
        trk = make_tracker(lured, s.labels(), **kw)
        trk.leap_options, trk.doubt_factor = leap, doubt
        trk.run()
        m = trk._pos[point]
        e = 1000 * np.linalg.norm(trk.X[:, m] - t3[["x", "y", "z"]].to_numpy(float), axis=1)
        tr = trk.tracks()
        taken = tr[(tr.strand == point[0]) & (tr.stripe == point[1]) & tr.frame.isin(lure) & (tr.status == "tracked")]
        out[name] = {"lure_views": len(taken), "during_mm": e[list(lure)].round(1), "after_mm": e[after].round(1)}
    assert out["ungated"]["lure_views"] >= 5 and out["ungated"]["during_mm"][0] > 15, out  # the test can fail
    assert out["gated"]["during_mm"][0] < 3, out  # the leap onto the lure is refused where it starts
    assert out["gated"]["lure_views"] < out["ungated"]["lure_views"], out
    assert np.max(out["gated"]["after_mm"][1:]) < 3, out  # and nothing is carried once the stripe is seen again


def test_many_views_stand_against_a_wrong_prediction(tracked_small, small_capture):
    # frames 3-5: a stripe's own detections are gone and two cameras see a same-dye distractor drifting away
    # from it (5, 12, 20 mm: each step within the gate, so the point follows it and takes its velocity). In
    # frame 6 the stripe is back in every camera that sees it, ~28 mm from where that velocity puts it. Those
    # views stand (measured: 0.2 mm, 5 views); refusing every leap, as a gate that trusts its prediction
    # would, loses the point there (measured: lost in frame 6, held 20 mm off; back the frame after)
    from hairlab.track.multiview import make_tracker

    s, det, kw = tracked_small
    truth2d = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    truth3d = pd.read_parquet(small_capture["truth"] / "points3d.parquet")
    point, lure = ("s04", 3), range(3, 6)
    drift = {3: np.array([0.005, 0, 0]), 4: np.array([0.012, 0, 0]), 5: np.array([0.020, 0, 0])}
    lured = _lure(det, truth2d, truth3d, s.calibration, kw["hair"], point, lure, views=(0, 1), offset=drift)
    t3 = truth3d[(truth3d.strand == point[0]) & (truth3d.stripe == point[1])].set_index("frame")
    out = {}
    for name, refuse in (("ours", 2), ("refuse every leap", 100)):
        trk = make_tracker(lured, s.labels(), **kw)
        trk.refuse_views, trk.trust_views = refuse, (4 if refuse == 2 else 100)
        trk.run()
        m = trk._pos[point]
        e = 1000 * np.linalg.norm(trk.X[:, m] - t3[["x", "y", "z"]].to_numpy(float), axis=1)
        out[name] = {"lured_mm": e[5].round(1), "back_mm": e[6].round(1), "views": int(trk.n_used[6, m]),
                     "after_mm": e[7:].round(1)}
    assert out["ours"]["lured_mm"] > 10, out  # the lure was followed: the prediction into frame 6 is wrong
    assert out["ours"]["back_mm"] < 3 and out["ours"]["views"] >= 4, out
    assert np.max(out["ours"]["after_mm"]) < 5, out  # measured: 2.5 mm at most
    # the test can fail: a gate that trusts its prediction loses the point
    assert out["refuse every leap"]["views"] == 0 and out["refuse every leap"]["back_mm"] > 10, out


def test_three_views_stand_where_the_strand_vouches_for_them(tracked_small, small_capture):
    # frame 6: a well-measured stripe is seen by three cameras only, and its state going in is 15 mm off
    # (a gust the prediction missed): the three views leap beyond the gate of a firm prediction. Their
    # segments to the stripe's neighbours keep their measured lengths, so they stand (measured: 0.2 mm);
    # without that check the leap is refused and the point lost there (measured: 15.8 mm off)
    from hairlab.track.multiview import make_tracker

    s, det, kw = tracked_small
    truth2d = pd.read_parquet(small_capture["truth"] / "points2d.parquet")
    truth3d = pd.read_parquet(small_capture["truth"] / "points3d.parquet")
    point, f = ("s04", 2), 6
    dye = kw["hair"].stripe_colors[point[0]][point[1]]
    seen = truth2d[(truth2d.strand == point[0]) & (truth2d.stripe == point[1]) & (truth2d.frame == f)
                   & truth2d.in_frame & (truth2d.visible >= 0.9)].sort_values("camera")
    drop = np.zeros(len(det), bool)
    for r in seen.iloc[3:].itertuples():  # all but three cameras lose the stripe in frame f
        drop |= ((det.camera == r.camera) & (det.frame == f) & (det.color == dye)
                 & (np.hypot(det.x - r.x, det.y - r.y) < 4)).to_numpy()
    t3 = truth3d[(truth3d.strand == point[0]) & (truth3d.stripe == point[1])].set_index("frame")
    out = {}
    for name, tolerance in (("ours", None), ("no strand check", 0.0)):
        trk = make_tracker(det[~drop], s.labels(), **kw)
        if tolerance is not None:
            trk.seg_tolerance = tolerance
        trk.run()
        m = trk._pos[point]
        firm = bool(min(trk.n_used[f - 1, m], trk.n_used[f - 2, m]) >= trk.firm_views)
        trk.X[f - 1, m] += np.array([0.0, 0.015, 0.0])  # the state going into frame f is off: no velocity either
        trk.P2[f - 1, m] = trk.X[f - 1, m]
        trk._run_from(f)
        e = 1000 * np.linalg.norm(trk.X[f, m] - t3.loc[f, ["x", "y", "z"]].to_numpy(float))
        out[name] = {"firm": firm, "views": int(trk.n_used[f, m]), "err_mm": round(float(e), 1)}
    assert out["ours"]["firm"] and out["ours"]["views"] == 3, out  # the case is the one meant
    assert out["ours"]["err_mm"] < 3, out
    assert out["no strand check"]["views"] == 0 and out["no strand check"]["err_mm"] > 10, out  # it can fail
