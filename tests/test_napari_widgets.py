"""The plugin driven as a user would, in a real viewer under a virtual display: real keys, real mouse events.

Open a synthetic session that has only videos and calibration; Run without names (a
one-line hint); detect; name two cameras the fast way (a click per strand, the rest
proposed); track; walk the review list with N; drag points (a 5 px nudge is kept, any
camera, whatever layer is active); mark lost, delete, undo and redo every kind of edit;
reopen after a crash and see what was on screen.
"""

import shutil

import numpy as np
import pandas as pd
import pytest

napari = pytest.importorskip("napari")

from hairlab.synth import SynthOptions, synthesize  # noqa: E402

TWO_VIEW = SynthOptions(frames=12, size=(640, 360), cameras=8, seed=11, label_cameras=("cam0", "cam1"))


@pytest.fixture(scope="module")
def two_view_capture(tmp_path_factory):
    return synthesize(tmp_path_factory.mktemp("twoview"), TWO_VIEW, progress=False)


@pytest.fixture
def fresh_session(two_view_capture, tmp_path):
    """The capture's session without names: the user is to make them. Returns (session, truth2d)."""
    dst = tmp_path / "session"
    shutil.copytree(two_view_capture["session"], dst)
    (dst / "labels" / "first_frame.csv").unlink()
    return dst, pd.read_parquet(two_view_capture["truth"] / "points2d.parquet")


@pytest.fixture(scope="module")
def tracked(two_view_capture, tmp_path_factory):
    """The capture run through detect, track, triangulate and review (names in cam0 and cam1)."""
    from hairlab import pipeline

    dst = tmp_path_factory.mktemp("tracked") / "session"
    shutil.copytree(two_view_capture["session"], dst)
    for stage in (pipeline.run_detect, pipeline.run_track, pipeline.run_triangulate, pipeline.run_review):
        stage(dst)
    return dst


def _alone(tracks, camera, frame, min_px=12.0, status="tracked"):
    """Points of `camera` at `frame` of `status` with no other point within `min_px` (a click there is
    unambiguous)."""
    at = tracks[(tracks.camera == camera) & (tracks.frame == frame) & tracks.x.notna()]
    d = np.hypot(at.x.to_numpy()[:, None] - at.x.to_numpy()[None], at.y.to_numpy()[:, None] - at.y.to_numpy()[None])
    np.fill_diagonal(d, np.inf)
    return at[(d.min(axis=1) > min_px) & (at.status == status).to_numpy()]


def _open(make_napari_viewer, root):
    from napari_hairlab import _testing as T
    from napari_hairlab._widgets import HairlabWidget

    viewer = make_napari_viewer(show=True)
    viewer.window.resize(1400, 900)
    viewer.open(str(root), plugin="napari-hairlab")
    dock = HairlabWidget(viewer)
    viewer.window.add_dock_widget(dock, name="hairlab")
    T.wait_until(lambda: False, 0.3)  # the first view settles (fitted, frame 0)
    return viewer, dock


def test_a_new_session_is_named_the_fast_way_then_tracked(make_napari_viewer, fresh_session):
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import layers_of

    root, truth = fresh_session
    viewer, dock = _open(make_napari_viewer, root)
    ctl, pipe = dock.ctl, dock.pipeline
    # an unnamed session opens naming at frame 0, the Name tab forward, with a hint
    assert ctl.naming and viewer.dims.current_step[0] == 0 and dock.currentWidget() is dock.naming
    assert "click the first stripe you see" in dock.naming.status.text()
    # Run without names says what to do in one line (no traceback pop-up)
    pipe.checks["detect"].setChecked(False)
    assert pipe.run() is None and pipe.status.text().startswith("no names yet")
    # detect (it needs no names)
    for s in pipe.checks:
        pipe.checks[s].setChecked(s == "detect")
    pipe.run()
    assert T.wait_until(lambda: pipe.worker is None, 300)
    assert pipe.bar.value() == 100 and (root / "output" / "detections.parquet").exists()
    # name cam0 and cam1: a click per strand, the rest proposed, wrong ones fixed
    res = T.name_capture(viewer, ctl, truth, rng=np.random.default_rng(1))
    st = ctl.state
    assert res["actions"] <= 42 and res["names"] >= 80, res["why"]  # 13 x 6 in two cameras at 640x360 (112 by hand)
    assert res["names_right"] >= 0.95 * res["names"] and res["not_visible_right"] >= 0.9 * res["not_visible"]
    assert res["complete"] == ["cam0", "cam1"] and "cam0 and cam1 complete" in dock.naming.counts.text()
    from hairlab.tables import LABELS

    assert list(st.labels.columns) == list(LABELS)  # a proposal's diagnostics are not written as names
    assert ctl.act("next_unnamed") is None and "every point of" in dock.naming.status.text()  # U: all done
    assert not st.saved and (root / "labels" / ".autosave" / "first_frame.csv").exists()
    # track, triangulate, review: saves the names first, detects again with the colours they give
    for s in pipe.checks:
        pipe.checks[s].setChecked(s in ("track", "triangulate", "review"))
    before = {kind: id(layer) for kind, layer in layers_of(viewer).items()}
    pipe.run()
    T.wait_until(lambda: pipe.worker is None, 300)
    T.wait_until(lambda: False, 0.2)
    assert st.saved and (root / "output" / "color_models.json").exists() and len(st.review)
    assert {"points", "tracks"} <= set(layers_of(viewer))
    assert set(layers_of(viewer)["points"].features.camera) >= {"cam0", "cam1", "cam3"}  # named everywhere
    # the end of a Run updates the layers in place, never rebuilds them (benchmarks/napari_ux.py times it)
    assert all(id(layers_of(viewer)[kind]) == i for kind, i in before.items())


def test_every_edit_undoes_with_the_keys(make_napari_viewer, tracked, tmp_path):
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import layers_of, world_point, zoom_to_camera

    root = tmp_path / "session"
    shutil.copytree(tracked, root)
    viewer, dock = _open(make_napari_viewer, root)
    ctl = dock.ctl
    st = ctl.state
    before = st.tracks.set_index(["camera", "frame", "strand", "stripe"]).sort_index()
    viewer.layers.selection.active = layers_of(viewer)["video"]  # no points layer active: drags work anyway
    # 1. a 5 px drag in cam5 is kept where the user put it
    viewer.dims.set_current_step(0, 6)
    zoom_to_camera(viewer, "cam5")
    viewer.scene.camera.zoom *= 2  # closer, to correct
    T.wait_until(lambda: False, 0.2)
    t = st.tracks
    free = _alone(t, "cam5", 6)
    r = free.iloc[0]
    T.drag(viewer, world_point(viewer, "cam5", r.x, r.y, 6), world_point(viewer, "cam5", r.x + 5, r.y, 6))
    assert T.wait_until(lambda: ctl.worker is None and len(st.corrections) == 1, 120)
    c = st.corrections.iloc[0]
    assert (c.camera, c.frame, c.strand, c.stripe) == ("cam5", 6, r.strand, r.stripe)
    assert 4.0 < c.x - r.x < 6.0 and abs(c.y - r.y) < 1.0  # not snapped back onto the stripe it left
    assert "where dropped" in dock.correction.status.text() or "retracked" in dock.correction.status.text()
    disk = pd.read_parquet(root / "output" / "tracks2d.parquet").set_index(["camera", "frame", "strand", "stripe"])
    assert disk.loc[("cam5", 6, r.strand, r.stripe), "status"] == "corrected"  # written with the edit
    # 2. click selects, L marks lost; Ctrl+Z takes it back, Ctrl+Shift+Z again
    q = free.iloc[1]
    T.click(viewer, world_point(viewer, "cam5", q.x, q.y, 6))
    assert ctl.selected["strand"] == q.strand and ctl.selected["stripe"] == q.stripe
    T.key(viewer, "L")
    assert T.wait_until(lambda: ctl.worker is None, 60) and st.corrections.lost.sum() == 1
    T.key(viewer, "Ctrl+Z")
    assert T.wait_until(lambda: ctl.worker is None, 60) and st.corrections.lost.sum() == 0
    T.key(viewer, "Ctrl+Shift+Z")
    assert T.wait_until(lambda: ctl.worker is None, 60) and st.corrections.lost.sum() == 1
    # 3. Delete on a selected point is an edit of the session (lost), undoable
    p = free.iloc[2]
    T.click(viewer, world_point(viewer, "cam5", p.x, p.y, 6))
    T.key(viewer, "Delete")
    assert T.wait_until(lambda: ctl.worker is None, 60) and st.corrections.lost.sum() == 2
    T.key(viewer, "Ctrl+Z")
    # 4. names: at the naming frame, Delete on a name removes it, H marks the target not visible; both undo
    viewer.dims.set_current_step(0, 0)
    zoom_to_camera(viewer, "cam0")
    viewer.scene.camera.zoom *= 2
    T.wait_until(lambda: ctl.worker is None, 60)
    n0 = len(st.labels)
    lab = _alone(st.tracks, "cam0", 0, status="labelled").iloc[0]
    T.click(viewer, world_point(viewer, "cam0", lab.x, lab.y, 0))
    T.key(viewer, "Delete")
    assert len(st.labels) == n0 - 1 and "Ctrl+Z brings it back" in dock.correction.status.text()
    T.key(viewer, "Ctrl+Z")
    assert len(st.labels) == n0
    ctl.set_target(("s12", 5))
    T.hover(viewer, world_point(viewer, "cam0", 5.0, 5.0, 0))
    T.key(viewer, "H")
    assert st.status("cam0").get(("s12", 5)) == "not visible"
    T.key(viewer, "Ctrl+Z")
    assert ("s12", 5) not in st.status("cam0") or st.status("cam0")[("s12", 5)] == "named"
    # 5. undo the first drag too: the tracks are exactly what they were, on screen and on disk
    while st.corrections.shape[0]:
        T.key(viewer, "Ctrl+Z")
        T.wait_until(lambda: ctl.worker is None, 60)
    assert T.wait_until(lambda: ctl.worker is None, 60)
    T.wait_until(lambda: False, 0.2)
    now = st.tracks.set_index(["camera", "frame", "strand", "stripe"]).sort_index()
    pd.testing.assert_frame_equal(now[["x", "y", "status"]], before[["x", "y", "status"]])
    disk = pd.read_parquet(root / "output" / "tracks2d.parquet").set_index(["camera", "frame", "strand", "stripe"])
    pd.testing.assert_frame_equal(disk.sort_index()[["x", "y", "status"]], before[["x", "y", "status"]])
    # N walks the review list: its frame, its camera, the point selected
    T.key(viewer, "N")
    row = st.review.iloc[0]
    assert viewer.dims.current_step[0] == row.frame and ctl.selected["camera"] == row.camera
    T.key(viewer, "Ctrl+S")
    assert st.saved and (root / "labels" / "corrections.csv").exists()


def test_a_reopen_after_a_crash_shows_the_retracked_state(make_napari_viewer, tracked, tmp_path):
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import find_point, layers_of, world_point, zoom_to_camera

    root = tmp_path / "session"
    shutil.copytree(tracked, root)
    viewer, dock = _open(make_napari_viewer, root)
    ctl, st = dock.ctl, dock.ctl.state
    viewer.dims.set_current_step(0, 5)
    zoom_to_camera(viewer, "cam2")
    T.wait_until(lambda: False, 0.2)
    t = st.tracks
    r = _alone(t, "cam2", 5).iloc[0]
    T.drag(viewer, world_point(viewer, "cam2", r.x, r.y, 5), world_point(viewer, "cam2", r.x - 30, r.y + 20, 5),
           shift=True)  # Shift: exactly where dropped
    assert T.wait_until(lambda: ctl.worker is None and len(st.corrections) == 1, 120)
    shown = st.tracks.set_index(["camera", "frame", "strand", "stripe"]).sort_index()
    viewer.close()  # napari dies: nothing saved by hand

    viewer2, dock2 = _open(make_napari_viewer, root)
    st2 = dock2.ctl.state
    assert st2.recovered and len(st2.corrections) == 1
    c = st2.corrections.iloc[0]
    assert (c.x, c.y) == pytest.approx((r.x - 30, r.y + 20), abs=1.5)
    again = st2.tracks.set_index(["camera", "frame", "strand", "stripe"]).sort_index()
    pd.testing.assert_frame_equal(again[["x", "y", "status"]], shown[["x", "y", "status"]])
    pts = layers_of(viewer2)["points"]
    viewer2.dims.set_current_step(0, 5)
    # the layer holds the shown frame's points only (a long take's would not fit), all of them
    assert set(np.rint(pts.data[:, 0])) == {5.0}
    assert len(pts.data) == (again.xs(5, level="frame").x.notna()).sum()
    i = find_point(pts, 5, "cam2", r.strand, int(r.stripe))
    assert pts.features.status.iloc[i] == "corrected"  # the screen shows the user's edit at once


def test_a_session_closed_and_opened_again_in_the_same_window_starts_afresh(make_napari_viewer, tracked, tmp_path):
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import layers_of, zoom_to_camera

    root = tmp_path / "session"
    shutil.copytree(tracked, root)
    viewer, dock = _open(make_napari_viewer, root)
    first = dock.ctl.state
    assert dock.currentWidget() is dock.review  # a tracked session opens for proofreading
    viewer.dims.set_current_step(0, 3)
    zoom_to_camera(viewer, "cam0")
    T.wait_until(lambda: False, 0.3)
    shown = len(layers_of(viewer)["labels"].data)
    assert shown > 0
    r = first.labels.iloc[0]
    first.unname(r.camera, r.strand, int(r.stripe))
    T.key(viewer, "Ctrl+S")  # saved: nothing for the autosave to bring back
    assert first.saved and not first.recovered
    viewer.layers.clear()  # the user closes the session's layers
    assert dock.ctl.state is None
    viewer.open(str(root), plugin="napari-hairlab")
    viewer.dims.set_current_step(0, 3)
    zoom_to_camera(viewer, "cam0")
    T.wait_until(lambda: False, 0.3)
    st = dock.ctl.bind()
    assert st is not None and st is not first and not st.recovered  # read afresh from the files
    assert len(st.labels) == len(first.labels)  # what was saved
    have = layers_of(viewer)
    for kind in ("labels", "plates", "camera_names", "selection", "proposals", "points", "names"):
        assert kind in have, kind  # the names' texts, the marks and the cameras' names are back
    assert len(have["labels"].data) == shown  # the same names, drawn as before
    T.key(viewer, "T")
    assert len(have["labels"].data) == 0  # T toggles the new layers' names
    T.key(viewer, "T")
    assert len(have["labels"].data) == shown


def test_the_tracks_layer_holds_the_frames_round_the_shown_one(make_napari_viewer, tracked, monkeypatch):
    from napari_hairlab import _layers
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import layers_of, ui
    from napari_hairlab.convert import tracks_to_tracks_layer

    monkeypatch.setattr(_layers, "TRACK_MARGIN", 1)  # the capture is short: a window of a few frames
    viewer, dock = _open(make_napari_viewer, tracked)
    st = dock.ctl.state
    layer = layers_of(viewer)["tracks"]
    tail = int(layer.tail_length)
    whole, _ = tracks_to_tracks_layer(st.tracks, _layers.layout_of(viewer), st.points)
    windows = {}
    for f in (0, 11, 10, 4):
        viewer.dims.set_current_step(0, f)
        T.wait_until(lambda: False, 0.05)
        held = np.rint(layer.data[:, 1])
        lo, hi = ui(viewer)["tracks_window"]
        assert held.min() >= lo and held.max() <= hi and hi - lo <= tail + 2 * 1
        assert lo <= max(f - tail, 0) and hi >= f  # every tail drawn at f is held
        # ... and drawn as the whole take's trajectories would be
        want = whole[(whole[:, 1] >= max(f - tail, 0)) & (whole[:, 1] <= f)]
        got = layer.data[(held >= max(f - tail, 0)) & (held <= f)]
        np.testing.assert_allclose(got, want)
        windows[f] = (lo, hi)
    assert windows[10] == windows[11]  # a move within the window changes nothing
    assert windows[4] != windows[11]


def test_the_review_list_holds_every_problem_of_a_long_take(qtbot):
    from hairlab.tables import REVIEW, conform, empty
    from napari_hairlab._widgets import ReviewTable

    n = 5000  # a long take's (the list showed its first 500, filled cell by cell at each Run's end)
    rev = conform(pd.DataFrame({"camera": [f"cam{i % 8}" for i in range(n)], "frame": np.arange(n) // 8,
                                "strand": [f"s{i % 13:02d}" for i in range(n)], "stripe": np.arange(n) % 6,
                                "x": 1.0, "y": 2.0, "score": np.linspace(9, 1, n), "reason": "jump",
                                "reprojection_error": 0.5, "jump": 3.0, "spacing_error": 0.1}), REVIEW)
    model = ReviewTable()
    model.set_review(rev)
    assert (model.rowCount(), model.columnCount()) == (n, 5)
    last = [model.data(model.index(n - 1, j)) for j in range(5)]
    assert last == ["cam7", str((n - 1) // 8), f"s{(n - 1) % 13:02d}:{(n - 1) % 6}", "jump", "1.0"]
    model.set_review(empty(REVIEW))
    assert model.rowCount() == 0


def test_names_are_legible_at_every_zoom(make_napari_viewer, tracked, tmp_path):
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import (
        PLATE,
        POINT_RADIUS,
        TEXT_BOX,
        layers_of,
        layout_of,
        to_screen,
        zoom_to_camera,
        zoom_to_grid,
    )

    viewer, dock = _open(make_napari_viewer, tracked)
    texts = layers_of(viewer)["labels"]
    counts = {}
    for name, view in (("grid", lambda: zoom_to_grid(viewer)), ("camera", lambda: zoom_to_camera(viewer, "cam3")),
                       ("4x", lambda: setattr(viewer.scene.camera, "zoom", viewer.scene.camera.zoom * 4))):
        view()
        T.wait_until(lambda: False, 0.2)
        plates = layers_of(viewer)["plates"]
        x, y = to_screen(viewer, texts.data[:, 1], texts.data[:, 2])  # each name's text: its plate's first square
        assert (texts.features.label.to_numpy() != "").all()  # a text for each name, none for the plates
        overlap = (np.abs(x[:, None] - x[None]) < TEXT_BOX[0]) & (np.abs(y[:, None] - y[None]) < TEXT_BOX[1])
        assert overlap.sum() == len(x)  # no two names on top of each other
        # each name on a plate as wide as its text (squares TEXT_BOX[1] or so apart, on the name's row)
        which = plates.features.name.to_numpy()
        per_name = np.bincount(which, minlength=len(x))
        chars = texts.features.label.str.len().to_numpy()
        assert (per_name >= np.ceil(chars * PLATE["char"] / PLATE["step"]) - 1).all()
        first = np.r_[0, np.flatnonzero(np.diff(which)) + 1]
        np.testing.assert_allclose(plates.data[first], texts.data)  # the text sits on its plate's first square
        counts[name] = len(x)
        if name == "4x":  # where there is room, a name's plate keeps off the other points
            pts = layers_of(viewer)["points"]
            px, py = to_screen(viewer, pts.data[:, 1], pts.data[:, 2])
            sx, sy = to_screen(viewer, plates.data[:, 1], plates.data[:, 2])
            half = PLATE["side"] / 2 + POINT_RADIUS - 1
            near = (np.abs(px[:, None] - sx[None]) < half) & (np.abs(py[:, None] - sy[None]) < half)  # (P, squares)
            over = np.bincount(which, weights=near.any(axis=0), minlength=len(x)) > 0
            assert np.mean(over) <= 0.05, np.mean(over)
        viewer.screenshot(str(tmp_path / f"{name}.png"), canvas_only=False)
    assert counts["camera"] >= 10 and counts["camera"] >= counts["grid"]
    # at 4x only the names in and round the view are drawn (every text costs each draw); a pan brings the
    # names of where it goes
    h, w = viewer.canvas.size
    x, y = to_screen(viewer, texts.data[:, 1], texts.data[:, 2])
    assert len(x) and (np.abs(x - w / 2) <= w).all() and (np.abs(y - h / 2) <= h).all()
    lay = layout_of(viewer)
    i = int(lay.index(["cam6"])[0])
    viewer.scene.camera.center = tuple(lay.offsets[i] + lay.sizes[i] / 2)  # a pan, at the same zoom, to cam6
    T.wait_until(lambda: False, 0.2)
    cam = layers_of(viewer)["labels"].data
    x, y = to_screen(viewer, cam[:, 1], cam[:, 2])
    assert len(x) and (np.abs(x - w / 2) <= w).all() and (np.abs(y - h / 2) <= h).all()
    T.key(viewer, "T")
    T.wait_until(lambda: False, 0.1)
    assert len(texts.data) == 0 and len(layers_of(viewer)["plates"].data) == 0  # T hides the names


def test_a_click_names_the_stripe_its_dye_says_unless_the_target_was_picked(make_napari_viewer, fresh_session):
    from hairlab import pipeline
    from napari_hairlab import _testing as T
    from napari_hairlab._layers import world_point

    root, truth = fresh_session
    pipeline.run_detect(root)
    viewer, dock = _open(make_napari_viewer, root)
    ctl = dock.ctl
    t = truth[(truth.frame == 0) & (truth.camera == "cam0") & truth.in_frame & (truth.visible > 0.9)]
    strand = next(s for s in ctl.state.colors if {1, 2} <= set(t[t.strand == s].stripe))
    dyes = ctl.state.colors[strand]
    assert dyes[1] != dyes[0]

    def click_stripe(j):
        r = t[(t.strand == strand) & (t.stripe == j)].iloc[0]
        T.click(viewer, world_point(viewer, "cam0", r.x + 1.0, r.y - 1.0, 0))
        assert T.wait_until(lambda: not ctl.proposing, 60)
        return r

    # the target came by itself (stripe 0): a click on stripe 1, another dye, names stripe 1
    ctl.set_target((strand, 0), chosen=False)
    r = click_stripe(1)
    p = ctl.proposals
    mine = p[(p.camera == "cam0") & (p.stripe == 1)]
    assert ctl.target == (strand, 1) and np.hypot(mine.x.iloc[0] - r.x, mine.y.iloc[0] - r.y) < 2.0
    dock.ctl.act("discard")
    # a target the user picked is named as picked, whatever the dye
    ctl.set_target((strand, 0))
    r = click_stripe(2)
    p = ctl.proposals
    mine = p[(p.camera == "cam0") & (p.stripe == 0)]
    assert ctl.target == (strand, 0) and ctl.target_chosen
    assert np.hypot(mine.x.iloc[0] - r.x, mine.y.iloc[0] - r.y) < ctl.state.config.labels.snap_tolerance + 2


def test_click_outside_the_cameras_and_without_a_session(make_napari_viewer, fresh_session):
    from napari_hairlab._widgets import HairlabWidget, ReviewWidget

    viewer = make_napari_viewer()
    dock = HairlabWidget(viewer)
    assert dock.ctl.click((0, 10, 10)) is None and "open a hairlab session" in dock.naming.status.text()
    assert ReviewWidget(viewer).next_problem() is None
    root, _ = fresh_session
    viewer.open(str(root), plugin="napari-hairlab")
    assert dock.ctl.state is not None  # bound when the session's layers arrived
    assert dock.ctl.click((0, -500, -500)) is None and "inside one of the cameras" in dock.naming.status.text()


def test_sample_data_opens_a_tracked_two_view_session(make_napari_viewer, monkeypatch, tmp_path):
    import tempfile

    from napari_hairlab._layers import layers_of

    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    viewer = make_napari_viewer()
    viewer.open_sample("napari-hairlab", "session")
    layers = layers_of(viewer)
    assert {"video", "stripes", "names", "points", "tracks"} <= set(layers)
    root = tmp_path / "napari-hairlab-sample" / "session"
    names = pd.read_csv(root / "labels" / "first_frame.csv")
    assert set(names.camera) == {"cam0", "cam1"}
    assert (root / "output" / "review.csv").exists()
    assert (layers["points"].features.camera == "cam5").any()  # named in cam5 by reprojection
