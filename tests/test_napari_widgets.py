"""The plugin's widgets driven as a user would, in a real viewer under a virtual display.

Open a synthetic session that has only videos and calibration; detect; name the
first-frame points of two cameras by clicking them; track; find a wrong point
through the review list; drag it onto its stripe; save; rerun; check the files.
"""

import shutil

import numpy as np
import pandas as pd
import pytest

napari = pytest.importorskip("napari")

from hairlab.synth import SynthOptions, synthesize  # noqa: E402

TWO_VIEW = SynthOptions(frames=16, size=(640, 360), cameras=8, seed=11, label_cameras=("cam0", "cam1"))


@pytest.fixture(scope="module")
def two_view_capture(tmp_path_factory):
    return synthesize(tmp_path_factory.mktemp("twoview"), TWO_VIEW, progress=False)


@pytest.fixture
def fresh_session(two_view_capture, tmp_path):
    """The capture's session without names: the user is to make them. Returns (session, clicks, truth)."""
    dst = tmp_path / "session"
    shutil.copytree(two_view_capture["session"], dst)
    clicks = pd.read_csv(dst / "labels" / "first_frame.csv")
    (dst / "labels" / "first_frame.csv").unlink()
    truth = pd.read_parquet(two_view_capture["truth"] / "points2d.parquet")
    return dst, clicks, truth


def _click(viewer, world):
    from napari.utils._test_utils import read_only_mouse_event
    from napari.utils.interactions import mouse_press_callbacks, mouse_release_callbacks

    mouse_press_callbacks(viewer, read_only_mouse_event(type="mouse_press", position=tuple(world), pos=(10, 10),
                                                        button=1))
    mouse_release_callbacks(viewer, read_only_mouse_event(type="mouse_release", position=tuple(world),
                                                          pos=(10, 10), button=1))


def _drag(layer, start, end):
    """A press on a point, a move, a release: napari's select-mode drag, as the canvas sends it."""
    from napari.utils._test_utils import read_only_mouse_event
    from napari.utils.interactions import mouse_move_callbacks, mouse_press_callbacks, mouse_release_callbacks

    kw = {"dims_displayed": [1, 2], "view_direction": None}
    mouse_press_callbacks(layer, read_only_mouse_event(type="mouse_press", position=tuple(start), **kw))
    mid = (np.asarray(start) + np.asarray(end)) / 2
    for p in (mid, end):
        mouse_move_callbacks(layer, read_only_mouse_event(type="mouse_move", is_dragging=True, position=tuple(p),
                                                          **kw))
    mouse_release_callbacks(layer, read_only_mouse_event(type="mouse_release", position=tuple(end), **kw))


def _wait(qtbot, widget, timeout=120_000):
    qtbot.waitUntil(lambda: widget.worker is None, timeout=timeout)


def test_name_track_review_correct_save_rerun(make_napari_viewer, qtbot, fresh_session, tmp_path):
    from hairlab.session import Session
    from napari_hairlab._layers import camera_layers, find_point, world_point
    from napari_hairlab._widgets import HairlabWidget

    root, clicks, truth = fresh_session
    viewer = make_napari_viewer()
    viewer.open(str(root), plugin="napari-hairlab")
    dock = HairlabWidget(viewer)
    viewer.window.add_dock_widget(dock, name="hairlab")
    naming, review, correct, pipe, save = dock.naming, dock.review, dock.correction, dock.pipeline, dock.saving
    assert naming.state is not None and naming.state.root == Session(root).root

    # 1. detect (no names needed for that)
    assert pipe.stages()[0] == "detect"
    for s in ("track", "triangulate", "review"):
        pipe.checks[s].setChecked(False)
    pipe.run()
    _wait(qtbot, pipe)
    assert pipe.bar.value() == 100 and (root / "output" / "detections.parquet").exists()

    # 2. name the first-frame points of cam0 and cam1 by clicking near them (a few px off)
    naming.active.setChecked(True)
    rng = np.random.default_rng(0)
    for r in clicks.itertuples():
        naming.set_target(r.strand, r.stripe)  # picked from the "unnamed" list
        off = rng.uniform(-3, 3, 2)
        _click(viewer, world_point(viewer, r.camera, r.x + off[0], r.y + off[1], 0))
    st = naming.state
    assert len(st.labels) == len(clicks) and set(st.labels.camera) == {"cam0", "cam1"}
    t0 = truth[truth.frame == 0].set_index(["camera", "strand", "stripe"])
    named = st.labels.set_index(["camera", "strand", "stripe"])
    err = np.hypot(*(named[["x", "y"]].to_numpy() - t0.loc[named.index, ["x", "y"]].to_numpy()).T)
    assert np.median(err) < 0.5  # snapped onto the stripes, not where clicked
    assert naming.todo.count() == len(st.points) - (clicks.camera == naming.camera.currentText()).sum()
    assert len(camera_layers(viewer)["cam0"]["labels"].data) == (clicks.camera == "cam0").sum()
    assert not st.saved and (root / "labels" / ".autosave" / "first_frame.csv").exists()  # autosaved
    naming.active.setChecked(False)

    # 3. track, triangulate, review (saves the names first)
    for s in ("track", "triangulate", "review"):
        pipe.checks[s].setChecked(True)
    pipe.checks["detect"].setChecked(False)
    pipe.run()
    _wait(qtbot, pipe)
    assert (root / "labels" / "first_frame.csv").exists() and st.saved
    assert (root / "output" / "color_models.json").exists()  # detected again, with the colours of the names
    assert {"points", "tracks"} <= set(camera_layers(viewer)["cam3"])  # named in cam3 too, by reprojection
    assert len(st.review)

    # 4. the review list leads to a point that really is wrong (or, when tracking made no mistake
    # among the problems it lists, to one the user moves onto another stripe of its dye all the same)
    tr = truth.set_index(["camera", "frame", "strand", "stripe"])
    colors = Session(root).config.hair.stripe_colors
    found = fallback = None
    for _ in range(30):
        row = review.next_problem()
        pts = camera_layers(viewer)[row["camera"]]["points"]
        i = next(iter(pts.selected_data), None)
        if i is None:
            continue
        assert viewer.dims.current_step[0] == row["frame"] and viewer.layers.selection.active is pts
        f, y, x = pts.data[i]
        want = tr.loc[(row["camera"], row["frame"], row["strand"], row["stripe"])]
        same_frame = pts.data[:, 0] == f
        others = np.hypot(pts.data[same_frame, 2] - x, pts.data[same_frame, 1] - y)
        alone = (others < 3).sum() == 1  # a drag from here grabs this point, not one on top of it
        if want.visible >= 0.5 and np.hypot(x - want.x, y - want.y) > 8 and alone:
            found = (row, pts, i, want)
            break
        if fallback is None and alone:
            dye = colors[row["strand"]][int(row["stripe"])]
            near = truth[(truth.camera == row["camera"]) & (truth.frame == row["frame"]) & (truth.visible >= 0.9)
                         & (truth.strand != row["strand"])]
            near = near[[colors[a][int(b)] == dye for a, b in zip(near.strand, near.stripe)]]
            d = np.hypot(near.x - x, near.y - y)
            if len(near) and (d > 8).any():
                fallback = (review.current, near[d > 8].loc[d[d > 8].idxmin()])
    if found is None:
        assert fallback is not None, "no problem in the review list to correct"
        row = review.go_to(fallback[0])  # back to it: its frame, its point selected
        pts = camera_layers(viewer)[row["camera"]]["points"]
        found = (row, pts, next(iter(pts.selected_data)), fallback[1])
    row, pts, i, want = found

    # 5. drag it onto its stripe: a correction, snapped, retracked from there
    start = pts.data_to_world(pts.data[i])
    _drag(pts, start, pts.data_to_world((row["frame"], want.y + 1.5, want.x - 1.0)))
    qtbot.waitUntil(lambda: len(st.corrections) == 1, timeout=5000)
    _wait(qtbot, correct)
    c = st.corrections.iloc[0]
    assert (c.camera, c.frame, c.strand, c.stripe) == (row["camera"], row["frame"], row["strand"], row["stripe"])
    assert np.hypot(c.x - want.x, c.y - want.y) < 1.0 and not c.lost
    j = find_point(pts, row["frame"], row["strand"], row["stripe"])
    assert pts.features.status.iloc[j] == "corrected"
    np.testing.assert_allclose(pts.data[j, 1:], [c.y, c.x])
    assert "retracked" in correct.status.text()

    # 6. save
    save.save()
    saved = pd.read_csv(root / "labels" / "corrections.csv")
    assert len(saved) == 1 and saved.strand[0] == row["strand"] and not (root / "labels" / ".autosave" /
                                                                        "corrections.csv").exists()
    assert len(pd.read_csv(root / "labels" / "first_frame.csv")) == len(clicks)

    # 7. the rerun (hairlab's own pipeline) keeps the correction and agrees with what the plugin shows
    shown = st.tracks.set_index(["camera", "frame", "strand", "stripe"]).sort_index()
    pipe.checks["triangulate"].setChecked(False)
    pipe.checks["review"].setChecked(False)
    pipe.run()
    _wait(qtbot, pipe)
    rerun = pd.read_parquet(root / "output" / "tracks2d.parquet").set_index(
        ["camera", "frame", "strand", "stripe"]).sort_index()
    key = (row["camera"], row["frame"], row["strand"], row["stripe"])
    assert rerun.loc[key, "status"] == "corrected"
    np.testing.assert_allclose(rerun.loc[key, ["x", "y"]].to_numpy(float), [c.x, c.y])
    pd.testing.assert_frame_equal(shown[["x", "y", "status"]], rerun[["x", "y", "status"]])

    shot = viewer.screenshot(str(tmp_path / "plugin.png"), canvas_only=False)
    assert shot.shape[1] > 800


def test_edits_survive_a_crash(make_napari_viewer, fresh_session):
    """Names autosave on every click; a new viewer on the session brings them back unsaved."""
    from hairlab.pipeline import run_detect
    from napari_hairlab._layers import camera_layers, world_point
    from napari_hairlab._widgets import NamingWidget, SaveWidget

    root, clicks, _ = fresh_session
    run_detect(root)
    viewer = make_napari_viewer()
    viewer.open(str(root), plugin="napari-hairlab")
    naming = NamingWidget(viewer)
    naming.active.setChecked(True)
    for r in clicks[clicks.camera == "cam1"].head(5).itertuples():
        naming.set_target(r.strand, r.stripe)
        _click(viewer, world_point(viewer, "cam1", r.x, r.y, 0))
    assert not (root / "labels" / "first_frame.csv").exists()  # not saved ...
    viewer.close()  # ... and the session "crashes" here

    viewer2 = make_napari_viewer()
    viewer2.open(str(root), plugin="napari-hairlab")
    saving = SaveWidget(viewer2)
    assert saving.state.recovered and len(saving.state.labels) == 5
    assert "recovered" in saving.status.text()
    assert len(camera_layers(viewer2)["cam1"]["labels"].data) == 5
    saving.save()
    assert len(pd.read_csv(root / "labels" / "first_frame.csv")) == 5


def test_click_outside_the_cameras_and_without_a_session(make_napari_viewer, fresh_session):
    from napari_hairlab._widgets import NamingWidget, ReviewWidget

    viewer = make_napari_viewer()
    naming = NamingWidget(viewer)
    assert naming.click((0, 10, 10)) is None and "open a hairlab session" in naming.status.text()
    assert ReviewWidget(viewer).next_problem() is None
    root, _, _ = fresh_session
    viewer.open(str(root), plugin="napari-hairlab")
    assert naming.state is not None  # bound when the session's layers arrived
    assert naming.click((0, -500, -500)) is None and "inside one of the cameras" in naming.status.text()


def test_sample_data_opens_a_tracked_two_view_session(make_napari_viewer, monkeypatch, tmp_path):
    import tempfile

    from napari_hairlab._layers import camera_layers

    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path))
    viewer = make_napari_viewer()
    viewer.open_sample("napari-hairlab", "session")
    layers = camera_layers(viewer)
    assert len(layers) == 8 and all({"video", "stripes", "labels", "points", "tracks"} <= set(v) for v in layers.values())
    root = tmp_path / "napari-hairlab-sample" / "session"
    names = pd.read_csv(root / "labels" / "first_frame.csv")
    assert set(names.camera) == {"cam0", "cam1"}
    assert (root / "output" / "review.csv").exists()
    assert len(layers["cam5"]["points"].data) > 0  # named in cam5 by reprojection
