"""The plugin's model (session state and edit history), without a viewer or Qt."""

import shutil

import numpy as np
import pandas as pd
import pytest

from hairlab.tables import DETECTIONS, conform
from napari_hairlab import _worker
from napari_hairlab._state import History, SessionState, drop_position


def test_history_undoes_and_redoes_in_order_and_a_new_edit_clears_redo():
    h = History(limit=3)
    for i in range(4):
        h.record(f"edit {i}", i)
    assert h.undo(4) == ("edit 3", 3) and h.undo(3) == ("edit 2", 2)
    assert h.redo(2) == ("edit 2", 3) and h.next_undo == "edit 2" and h.next_redo == "edit 3"
    h.record("edit 9", 3)
    assert h.redo(9) is None and h.next_redo is None
    assert [h.undo(None)[0] for _ in range(3)] == ["edit 9", "edit 2", "edit 1"]  # limit 3: edit 0 is gone
    assert h.undo(None) is None


@pytest.fixture
def unnamed(session_copy):
    """The small session without its names: (state, the names it had)."""
    names = pd.read_csv(session_copy / "labels" / "first_frame.csv")
    (session_copy / "labels" / "first_frame.csv").unlink()
    return SessionState(session_copy), names


def test_every_edit_undoes_and_redoes(unnamed):
    st, names = unnamed
    r = names[names.camera == "cam0"].iloc[0]
    st.name("cam0", 0, r.x + 1.5, r.y, r.strand, int(r.stripe), exact=True)
    assert len(st.labels) == 1 and st.labels.x[0] == r.x + 1.5
    rows = names[(names.camera == "cam1") & (names.strand == "s01")].assign(frame=0)
    rows.loc[rows.index[0], ["x", "y"]] = np.nan  # one of them: not visible in cam1
    st.name_many(rows, what="name s01 in cam1")
    assert len(st.labels) == len(rows) and len(st.not_visible) == 1
    st.unname("cam0", r.strand, int(r.stripe))
    st.mark_not_visible("cam0", "s02", 3)
    st.correct([{"camera": "cam2", "frame": 4, "strand": "s00", "stripe": 1, "x": 10.0, "y": 20.0, "lost": False},
                {"camera": "cam2", "frame": 5, "strand": "s00", "stripe": 1, "lost": True}])
    after = st.edits()
    assert len(st.corrections) == 2 and len(st.not_visible) == 2
    seen = []
    while (what := st.undo()) is not None:
        seen.append(what)
    assert len(seen) == 5 and seen[0].startswith("move s00:1 in cam2 frame 4, lose s00:1")
    assert not len(st.labels) and not len(st.not_visible) and not len(st.corrections)
    while st.redo() is not None:
        pass
    for a, b in zip(after.__dict__.values(), st.edits().__dict__.values()):
        pd.testing.assert_frame_equal(a, b)


def test_edits_signal_what_changed_and_autosave(unnamed):
    st, names = unnamed
    got = []
    st.labels_changed.connect(lambda: got.append("labels"))
    st.corrections_changed.connect(lambda: got.append("corrections"))
    st.name("cam0", 0, 10.0, 10.0, "s00", 0, exact=True)
    st.correct([{"camera": "cam0", "frame": 3, "strand": "s00", "stripe": 0, "lost": True}])
    st.undo()
    assert got == ["labels", "corrections", "corrections"]
    auto = st.autosave_dir
    assert pd.read_csv(auto / "first_frame.csv").x.tolist() == [10.0] and not st.saved
    again = SessionState(st.root)  # napari died here: the edits come back
    assert again.recovered and len(again.labels) == 1 and not len(again.corrections)
    paths = st.save()
    assert [p.name for p in paths] == ["first_frame.csv", "not_visible.csv", "corrections.csv"]
    assert not (auto / "first_frame.csv").exists() and not SessionState(st.root).recovered


def test_progress_reaches_the_total_with_not_visible_marks(unnamed):
    st, names = unnamed
    cam0 = names[names.camera == "cam0"].assign(frame=0)
    st.name_many(cam0, what="cam0")
    named, hidden, total = st.progress("cam0")
    assert (named, hidden) == (len(cam0), 0) and total == 78 and st.complete_cameras() == []
    rest = [p for p in st.points if p not in st.status("cam0")]
    st.name_many(pd.DataFrame({"camera": "cam0", "frame": 0, "strand": [s for s, _ in rest],
                               "stripe": [j for _, j in rest], "x": np.nan, "y": np.nan}), what="rest")
    assert st.progress("cam0") == (len(cam0), len(rest), 78) and st.complete_cameras() == ["cam0"]
    st.name("cam0", 0, 5.0, 5.0, *rest[0], exact=True)  # named after all: no longer "not visible"
    assert st.progress("cam0") == (len(cam0) + 1, len(rest) - 1, 78)


def test_a_short_drag_is_kept_a_long_one_snaps_and_shift_places_exactly():
    det = conform(pd.DataFrame({"camera": "c", "frame": 0, "x": [100.0, 130.0], "y": [50.0, 50.0], "area": 40,
                                "color": ["red", "green"]}), DETECTIONS)
    # tracked at the red stripe; the user nudges it 5 px: snapping would undo the move
    assert drop_position((100.0, 50.0), (105.0, 50.0), det, color="red", tolerance=12.0)[:2] == (105.0, 50.0)
    x, y, how = drop_position((60.0, 50.0), (102.0, 52.0), det, color="red", tolerance=12.0)
    assert (x, y) == (100.0, 50.0) and "onto the red stripe" in how
    x, y, how = drop_position((60.0, 50.0), (102.0, 52.0), det, color="red", tolerance=12.0, exact=True)
    assert (x, y) == (102.0, 52.0) and "exactly" in how
    x, y, how = drop_position((60.0, 50.0), (128.0, 50.0), det, color="red", tolerance=12.0)
    assert (x, y) == (128.0, 50.0) and "no red stripe within 12.0 px" in how  # the green one is not its dye


@pytest.mark.parametrize("in_process", [True, False], ids=["worker process", "this thread"])
def test_retracking_writes_the_tracks_and_an_undone_correction_is_taken_back(ran_capture, tmp_path, monkeypatch,
                                                                            in_process):
    root = tmp_path / "session"
    shutil.copytree(ran_capture["session"], root)
    monkeypatch.setattr(_worker, "enabled", in_process)
    st = SessionState(root)
    before = st.tracks.set_index(["camera", "frame", "strand", "stripe"]).sort_index()
    st.retrack()  # builds the tracker from the names: the same tracks as the pipeline's
    pd.testing.assert_frame_equal(st.tracks.set_index(["camera", "frame", "strand", "stripe"]).sort_index(), before)
    key = ("cam3", 5, "s04", 2)
    old = before.loc[key]
    st.correct([{"camera": "cam3", "frame": 5, "strand": "s04", "stripe": 2, "x": old.x + 5.0, "y": old.y,
                 "lost": False}])
    tracks, frames, _ = st.retrack()
    assert frames.start == 5 and frames.stop > 5
    disk = pd.read_parquet(root / "output" / "tracks2d.parquet").set_index(["camera", "frame", "strand", "stripe"])
    assert disk.loc[key, "status"] == "corrected" and disk.loc[key, "x"] == pytest.approx(old.x + 5.0)
    st.set_tracks(tracks, frames)
    assert st.tracks_outdated() is False
    st.undo()
    tracks, frames, _ = st.retrack()
    back = tracks.set_index(["camera", "frame", "strand", "stripe"]).sort_index()
    pd.testing.assert_frame_equal(back, before)  # exactly as before the correction
    disk = pd.read_parquet(root / "output" / "tracks2d.parquet").set_index(["camera", "frame", "strand", "stripe"])
    pd.testing.assert_frame_equal(disk.sort_index(), before)


def test_the_worker_process_retracks_as_this_thread_does_through_renames_and_a_lost_worker(ran_capture, tmp_path,
                                                                                           monkeypatch):
    """The worker holds each session's tracker: new names and a lost worker still give this thread's tables."""
    from napari_hairlab.convert import Layout

    states = {}
    for mode in ("process", "thread"):
        root = tmp_path / mode
        shutil.copytree(ran_capture["session"], root)
        states[mode] = SessionState(root)
    cams = states["thread"].cameras
    lay = Layout.grid(cams, [(540, 960)] * len(cams))

    def both(edit, *, fresh=None):
        out = {}
        for mode, st in states.items():
            monkeypatch.setattr(_worker, "enabled", mode == "process")
            edit(st)
            tracks, frames, payload = st.retrack(layout=lay)
            st.set_tracks(tracks, frames, payload)
            out[mode] = tracks, frames, payload
        (a, fa, pa), (b, fb, pb) = out["process"], out["thread"]
        pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True))
        if fresh is None:
            assert fa == fb
        else:  # one of them built its tracker now: every frame
            built, kept = (fa, fb) if fresh == "process" else (fb, fa)
            assert built is None and kept is not None and len(kept)  # the other retracked only what changed
        np.testing.assert_array_equal(pa["points"][0], pb["points"][0])
        np.testing.assert_array_equal(pa["tracks"][0], pb["tracks"][0])
        return a.set_index(["camera", "frame", "strand", "stripe"])

    t0 = states["thread"].tracks
    r = t0[(t0.camera == "cam3") & (t0.frame == 5)].iloc[2]
    key = ("cam3", 5, r.strand, int(r.stripe))
    move = {"camera": "cam3", "frame": 5, "strand": r.strand, "stripe": int(r.stripe), "x": r.x + 5.0, "y": r.y,
            "lost": False}
    _worker.prepare(states["process"])  # as the plugin does on opening: the worker builds the tracker now
    got = both(lambda st: st.correct([move]), fresh="thread")  # only the thread builds one at the first retrack
    assert got.loc[key, "status"] == "corrected" and got.loc[key, "x"] == pytest.approx(r.x + 5.0)
    got = both(lambda st: st.correct([dict(move, x=r.x + 7.0)]))  # incremental in both
    assert got.loc[key, "x"] == pytest.approx(r.x + 7.0)
    n = states["thread"].labels.iloc[0]
    both(lambda st: st.unname(n.camera, n.strand, int(n.stripe)))  # new names: new trackers
    both(lambda st: st.undo())
    _worker.restart()  # a lost worker: the next call sends the names and tracks again
    got = both(lambda st: st.correct([dict(move, frame=7, lost=True)]), fresh="process")
    lost = got.loc[("cam3", 7, r.strand, int(r.stripe))]
    assert lost.status == "corrected" and np.isnan(lost.x)  # the user's "lost": no position
    assert states["process"].tracker is None and states["thread"].tracker is not None  # where each tracker lives


def test_an_error_in_the_worker_process_reaches_the_caller_as_a_one_line_error(ran_capture, tmp_path):
    from hairlab.errors import HairlabError

    root = tmp_path / "session"
    shutil.copytree(ran_capture["session"], root)
    st = SessionState(root)
    assert _worker.enabled and st.detections() is not None  # read here once, and kept
    (root / "output" / "detections.parquet").write_bytes(b"not parquet")  # the worker reads its own copy
    with pytest.raises(HairlabError, match=r"detections\.parquet: not a readable Parquet file"):
        st.retrack()
