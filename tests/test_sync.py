"""Cameras not in sync: the common timeline, time-aligned triangulation, offsets found from the hair."""

import shutil
import tomllib
import warnings

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from hairlab.cli import main
from hairlab.config import config_from_dict
from hairlab.errors import HairlabError
from hairlab.evaluate import compare_points3d, oracle_tracks
from hairlab.io import read_parquet
from hairlab.pipeline import run_detect
from hairlab.session import Session
from hairlab.synth import SynthOptions, synthesize
from hairlab.tables import DETECTIONS, TRACKS2D, TRUTH2D, TRUTH3D, conform
from hairlab.timeline import align_tracks, coverage, sample_in_time
from hairlab.triangulate import triangulate

OFFSETS = {"cam2": 1.6, "cam3": -0.7}
FAULTY = SynthOptions(frames=16, size=(480, 270), cameras=4, seed=1, wind=1.5, offsets=OFFSETS, drop=(("cam1", 7),))


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    """A 4-camera capture with cam2 and cam3 off by +1.6 and -0.7 frames and cam1's frame 7 dropped, detected."""
    paths = synthesize(tmp_path_factory.mktemp("faulty"), FAULTY, progress=False)
    run_detect(paths["session"])
    return paths


@pytest.fixture(scope="module")
def synced(faulty, tmp_path_factory):
    """``hairlab sync --yes`` on a copy of the faulty session: (session, CLI output)."""
    dst = tmp_path_factory.mktemp("synced") / "session"
    shutil.copytree(faulty["session"], dst)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = CliRunner().invoke(main, ["-q", "sync", str(dst), "--yes", "--max-offset", "4"])
    assert result.exit_code == 0, result.output
    return dst, result.output


# -- the synthetic faults ------------------------------------------------------------------------
def test_synth_options_name_the_bad_parameter():
    with pytest.raises(ValueError, match="offsets: unknown camera 'cam9'"):
        SynthOptions(cameras=4, offsets={"cam9": 1.0})
    with pytest.raises(ValueError, match="offsets: cam0 is the reference"):
        SynthOptions(cameras=4, offsets={"cam0": 1.0})
    with pytest.raises(ValueError, match="drop: cam1 frame 0"):
        SynthOptions(cameras=4, frames=10, drop=(("cam1", 0),))
    with pytest.raises(ValueError, match="drop: unknown camera"):
        SynthOptions(cameras=4, drop=(("camX", 3),))
    with pytest.raises(ValueError, match="drop: dropped frames need mp4"):
        SynthOptions(cameras=4, drop=(("cam1", 3),), format="png")


def test_synth_renders_each_camera_at_its_instants(faulty):
    s = Session(faulty["session"])
    # the dropped frame is a gap in the timestamps, the video spans all 16 frames
    assert list(s.frame_indices("cam1")) == [i for i in range(16) if i != 7]
    assert s.frame_span("cam1") == 16 and s.n_frames == 16
    t2 = read_parquet(faulty["truth"] / "points2d.parquet", list(TRUTH2D))
    t3 = read_parquet(faulty["truth"] / "points3d.parquet", list(TRUTH3D))
    assert not ((t2.camera == "cam1") & (t2.frame == 7)).any()
    assert len(t3) == 16 * 13 * 6  # the truth stays on the reference's frames
    cams = s.calibration
    for cam, off in {"cam0": 0.0, **OFFSETS}.items():
        # camera cam's frame 5 is the instant 5 + offset: between truth frames, by the cubic of nodes_at
        g = t2[(t2.camera == cam) & (t2.frame == 5)].sort_values(["strand", "stripe"])
        at = t3[t3.frame == int(np.floor(5 + off))].sort_values(["strand", "stripe"])
        px = cams[cam].project(at[["x", "y", "z"]].to_numpy())
        d = np.hypot(*(g[["x", "y"]].to_numpy() - px).T)
        if off == 0:
            assert d.max() < 1e-6
        else:  # between frames, so not the frame before's projection: the hair moved
            assert np.median(d) > 0.05


def test_synth_cli_offsets_and_drop_options(tmp_path):
    def one_line(*args):
        r = CliRunner().invoke(main, ["-q", "synth", str(tmp_path / "x"), *args])
        assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
        return r.output.strip()

    assert one_line("--offsets", "cam1=oops") == "hairlab: error: --offsets: expected CAM=FRAMES, got 'cam1=oops'"
    assert "--drop: unknown camera 'cam5'" in one_line("--cameras", "2", "--drop", "cam5:3")
    # duplicates are refused, not silently merged or overwritten
    assert one_line("--offsets", "cam2=1,cam2=2") == "hairlab: error: --offsets: cam2 given twice"
    assert one_line("--drop", "cam1:2", "--drop", "cam1:2,3") == "hairlab: error: --drop: cam1 frame 2 given twice"
    assert one_line("--drop", "cam1:4,4") == "hairlab: error: --drop: cam1 frame 4 given twice"
    assert not (tmp_path / "x").exists()


# -- the common timeline ---------------------------------------------------------------------------
def test_sample_in_time_is_exact_on_cubics_and_keeps_gaps():
    f = np.arange(8.0)
    series = np.stack([2 * f - 1, 0.5 * f**2], axis=1)  # a line and a parabola
    t = np.array([0.0, 1.25, 3.5, 6.9, 7.0])
    got = sample_in_time(series, t)
    assert np.allclose(got[:, 0], 2 * t - 1)
    inner = (t >= 1) & (t <= 6)  # both neighbours either side known: exact on a parabola
    assert np.allclose(got[inner, 1], 0.5 * t[inner] ** 2)
    gap = series.copy()
    gap[4] = np.nan
    g = sample_in_time(gap, np.array([3.5, 4.0, 4.5, 5.5, 2.0, -0.1, 7.1]))
    assert np.isnan(g[:3]).all()  # beside the missing frame, on it
    assert np.allclose(g[3], [10.0, 15.1875])  # 5..6 known: the slope at 5 from 5..6 (its other neighbour missing)
    assert np.isfinite(g[4]).all() and np.isnan(g[5:]).all()  # outside the frames
    # one-sided: a time is missing only where its nearest frame is; beside it, the nearer frame's own side
    # extrapolated (a quadratic through three frames: exact on the parabola, a line through two: on the line)
    t = np.array([3.5, 3.4, 4.0, 4.4, 4.6, 5.5, -0.4, -0.6, 7.4, 7.6, 2.0])
    o = sample_in_time(gap, t, one_sided=True)
    assert np.isnan(o[[2, 3, 7, 9]]).all()  # nearest frame missing (4) or beyond half a frame past an end
    inner = [1, 4, 6, 8]
    assert np.allclose(o[inner, 0], 2 * t[inner] - 1) and np.allclose(o[inner, 1], 0.5 * t[inner] ** 2)
    assert np.allclose(o[[0, 5, 10]], g[[0, 3, 4]], equal_nan=True)  # elsewhere as before (3.5: a tie, missing)
    short = gap[3:6].copy()  # frames 3, 4 (missing), 5 only: 5.4 from 5 alone is 5's value plus nothing to go on
    assert np.isnan(sample_in_time(short, np.array([1.6]), one_sided=True)).all()
    # ... but within 0.05 frame (a camera in sync, its offset estimated within a few thousandths), it stands
    assert np.allclose(sample_in_time(short, np.array([1.96, 2.03]), one_sided=True), short[[2, 2]])


def test_align_tracks_moves_a_camera_to_the_reference_instants():
    frames = np.arange(10)
    rows = []
    for cam, off in (("a", 0.0), ("b", 0.4)):
        # a point moving 3 px per reference frame: camera b's frame k is the instant k + 0.4
        x = 100 + 3.0 * (frames + off)
        rows.append(pd.DataFrame({"camera": cam, "frame": frames, "strand": "s", "stripe": 0, "x": x, "y": 50.0,
                                  "status": "tracked", "confidence": 1.0}))
    tracks = conform(pd.concat(rows), TRACKS2D)
    tracks.loc[(tracks.camera == "b") & (tracks.frame == 5), ["x", "y"]] = np.nan  # b dropped frame 5
    out = align_tracks(tracks, {"a": 0.0, "b": 0.4}, 10)
    b = out[out.camera == "b"].set_index("frame")
    ok = b.x.notna()
    assert np.allclose(b.x[ok], 100 + 3.0 * b.index[ok])  # every instant where b sees it is the reference's
    # a gap stays a gap: b's frame 5 is missing where it is the nearest (reference 5), as it would be in sync;
    # beside it (reference 6 is b's 5.6) and half a frame before b's first frame, the nearer frames' motion
    assert not ok[5] and ok.drop(5).all()
    assert (b.status[~ok] == "lost").all()
    pd.testing.assert_frame_equal(out[out.camera == "a"].reset_index(drop=True),
                                  tracks[tracks.camera == "a"].reset_index(drop=True))


def test_config_offsets_are_checked():
    base = {"capture": {"fps": 30.0, "videos": {"cam0": "a.mp4", "cam1": "b.mp4"}},
            "hair": {"strands": ["s"], "stripe_colors": {"s": ["red"] * 6}}}
    ok = config_from_dict({**base, "capture": {**base["capture"], "offsets": {"cam1": -2.25}}})
    assert ok.capture.offsets == {"cam1": -2.25}
    assert config_from_dict(base).capture.offsets == {}
    with pytest.raises(HairlabError, match="capture.offsets names camera 'cam7'"):
        config_from_dict({**base, "capture": {**base["capture"], "offsets": {"cam7": 1.0}}})
    with pytest.raises(HairlabError, match="cam0, the first camera of capture.videos, is the reference"):
        config_from_dict({**base, "capture": {**base["capture"], "offsets": {"cam0": 1.0}}})
    with pytest.raises(HairlabError, match="capture.offsets.cam1 must be a number, got true$"):  # TOML's spelling
        config_from_dict({**base, "capture": {**base["capture"], "offsets": {"cam1": True}}})


def test_coverage_and_check_tell_what_overlaps(faulty, tmp_path):
    cov = coverage({"a": np.arange(10), "b": np.r_[0:4, 6:12]}, {"b": -1.5})
    b = cov.set_index("camera").loc["b"]
    assert (b.span, b.frames, b.dropped, b.dropped_frames, b["first"], b["last"]) == (12, 10, 2, "4-5", -1.5, 9.5)
    dst = tmp_path / "session"
    shutil.copytree(faulty["session"], dst)
    text = (dst / "hairlab.toml").read_text() + "\n[capture.offsets]\ncam2 = 1.6\ncam3 = -0.7\n"
    (dst / "hairlab.toml").write_text(text)
    r = CliRunner().invoke(main, ["-q", "check", str(dst)])
    assert r.exit_code == 0, r.output
    assert "cam1: offset +0.000, frames 0-15 at reference 0.00..15.00, 1 dropped (7)" in r.output
    assert "overlap: reference frames 2-14 are seen by every camera" in r.output
    # a camera in sync within a few thousandths: no "-0.00"
    (dst / "hairlab.toml").write_text(text.replace("cam2 = 1.6", "cam1 = -0.0031\ncam2 = 1.6"))
    r = CliRunner().invoke(main, ["-q", "check", str(dst)])
    assert "cam1: offset -0.003, frames 0-15 at reference 0.00..15.00, 1 dropped (7)" in r.output, r.output


def test_time_aligned_triangulation_costs_no_accuracy(faulty):
    """With every identity right: the offsets ignored, and the tracks interpolated to the reference instants."""
    s = Session(faulty["session"])
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    t2 = read_parquet(faulty["truth"] / "points2d.parquet", list(TRUTH2D))
    t3 = read_parquet(faulty["truth"] / "points3d.parquet", list(TRUTH3D))
    tracks = oracle_tracks(det, t2, stripe_colors=s.config.hair.stripe_colors)
    err = {}
    for label, off in (("ignored", {}), ("aligned", OFFSETS)):
        a = align_tracks(tracks, off, 16) if off else tracks
        pts = triangulate(a, s.calibration, hair=s.config.hair, n_frames=16, options=s.config.triangulate)
        frames = range(2, 15)  # where every camera sees
        err[label] = compare_points3d(pts[pts.frame.isin(frames)], t3[t3.frame.isin(frames)])
    assert err["aligned"]["measured_median_mm"] < 1.0
    assert err["aligned"]["measured_median_mm"] < 0.75 * err["ignored"]["measured_median_mm"]
    assert err["aligned"]["measured_rmse_mm"] < 0.6 * err["ignored"]["measured_rmse_mm"]


# -- sync -------------------------------------------------------------------------------------------
def test_sync_finds_the_offsets_and_writes_them(synced):
    dst, output = synced
    written = tomllib.loads((dst / "hairlab.toml").read_text())["capture"]["offsets"]
    assert set(written) <= {"cam1", "cam2", "cam3"}
    for cam, true in {"cam1": 0.0, **OFFSETS}.items():
        assert abs(written.get(cam, 0.0) - true) < 0.1, (cam, written)
        assert f"{cam}  " in output and " +- " in output
    assert (dst / "output" / "sync.png").stat().st_size > 10_000
    assert Session(dst).offsets["cam2"] == pytest.approx(1.6, abs=0.1)


def test_sync_asks_before_replacing_offsets(synced, monkeypatch):
    import hairlab.sync

    dst, _ = synced
    before = (dst / "hairlab.toml").read_text()
    names = Session(dst).config.cameras
    found = hairlab.sync.SyncResult("cam0", {c: 0.5 * (c != "cam0") for c in names}, {c: 0.01 for c in names},
                                    pd.DataFrame())
    # what the estimate is does not matter here (the test above runs it): only the asking
    monkeypatch.setattr(hairlab.sync, "sync_session", lambda *a, **k: found)
    monkeypatch.setattr("hairlab.cli._interactive", lambda: True)  # as at a terminal
    r = CliRunner().invoke(main, ["-q", "sync", str(dst)], input="n\n")
    assert r.exit_code == 0, r.output
    assert "replace them?" in r.output and "offsets not written" in r.output
    assert (dst / "hairlab.toml").read_text() == before
    r = CliRunner().invoke(main, ["-q", "sync", str(dst)], input="y\n")
    assert r.exit_code == 0 and "written" in r.output
    assert Session(dst).offsets["cam1"] == 0.5
    (dst / "hairlab.toml").write_text(before)  # as it was, for the next test


def test_pipeline_on_the_synced_session(synced, faulty):
    """track on the common timeline + triangulate at the reference instants: mm accuracy, dropped frame a gap."""
    from hairlab.pipeline import run_track, run_triangulate

    dst, _ = synced
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_track(dst)
        run_triangulate(dst)
    s = Session(dst)
    tracks = read_parquet(s.output("tracks2d"), list(TRACKS2D))
    gap = tracks[(tracks.camera == "cam1") & (tracks.frame == 7)]
    assert set(gap.status) <= {"lost", "predicted"}  # no frame, nothing measured there (a prediction at most)
    assert ((tracks.camera == "cam1") & (tracks.frame == 8) & (tracks.status == "tracked")).sum() > 20
    pts = read_parquet(s.output("points3d"), [])
    t3 = read_parquet(faulty["truth"] / "points3d.parquet", list(TRUTH3D))
    r = compare_points3d(pts[pts.frame.between(2, 14)], t3[t3.frame.between(2, 14)])
    # the same with the offsets ignored (frame i of every video taken as the same instant)
    plain = dst.parent / "plain"
    shutil.copytree(faulty["session"], plain)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_track(plain)
        run_triangulate(plain)
    p = read_parquet(Session(plain).output("points3d"), [])
    q = compare_points3d(p[p.frame.between(2, 14)], t3[t3.frame.between(2, 14)])
    # 480x270 and 4 cameras: a pixel is 2 mm, and the tracker keeps only part of the points
    assert r["measured_median_mm"] < 3.0 and r["measured_median_mm"] < 0.3 * q["measured_median_mm"]
    assert r["within"] >= q["within"]


def test_sync_without_a_terminal_says_so_in_one_line(synced, monkeypatch):
    import hairlab.sync

    dst, _ = synced
    before = (dst / "hairlab.toml").read_text()

    def never(*a, **k):
        raise AssertionError("nobody can answer: the offsets are not computed for nothing")

    monkeypatch.setattr(hairlab.sync, "sync_session", never)
    r = CliRunner().invoke(main, ["-q", "sync", str(dst)], input="")  # stdin is no terminal here
    assert r.exit_code == 2, r.output
    assert r.output.strip() == (f"hairlab: error: offsets not written: {dst / 'hairlab.toml'} already has offsets "
                                f"(use --yes to replace them)")
    assert (dst / "hairlab.toml").read_text() == before


def test_write_offsets_keeps_comments_and_rounds(synced):
    from hairlab.sync import write_offsets

    dst, _ = synced
    before = (dst / "hairlab.toml").read_text()
    path = dst / "hairlab.toml"
    text = "# measured by hand\n" + before.replace("[capture]", "[capture]  # the rig", 1)
    path.write_text(text)
    write_offsets(dst, {"cam0": 0.0, "cam1": -0.0031, "cam2": 1.61234, "cam3": -0.70049},
                  uncertainty={"cam0": 0.0, "cam1": 0.005, "cam2": 0.012, "cam3": 0.0004})
    new = path.read_text()
    assert new.startswith("# measured by hand\n") and "[capture]  # the rig" in new
    got = tomllib.loads(new)["capture"]["offsets"]
    # in sync within its uncertainty: 0; else its uncertainty's first digit and one more
    assert got == {"cam1": 0.0, "cam2": 1.612, "cam3": -0.7005}
    assert new.count("[capture.offsets]") == 1
    # the rest of the file is as it was, line for line
    strip = [ln for ln in new.splitlines() if not ln.startswith("cam")]
    assert [ln for ln in text.splitlines() if not ln.startswith("cam")] == strip
    path.write_text(before)


def test_max_offset_is_a_limit(faulty, monkeypatch):
    """cam2 is +1.6 frames off: searched within 1 frame it is not found (no estimate beyond the range)."""
    from hairlab.sync import estimate_offsets, points_on_timeline

    s = Session(faulty["session"])
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pts = points_on_timeline(s, {**{c: 0.0 for c in s.config.cameras}, **OFFSETS}, det)
        wide = estimate_offsets(pts, det, s.calibration, hair=s.config.hair, n_frames=16, max_offset=3)
        narrow = estimate_offsets(pts, det, s.calibration, hair=s.config.hair, n_frames=16, max_offset=1)
    assert wide.offsets["cam2"] == pytest.approx(1.6, abs=0.1)
    assert np.isnan(narrow.offsets["cam2"])
    assert "outside the searched +-1 frames" in "\n".join(narrow.lines())
    assert abs(narrow.offsets["cam3"] + 0.7) < 0.1  # within the range: found as before


def _trim_video(src, dst, n):
    """The first `n` frames of `src`, re-encoded to `dst` (a camera that stopped recording sooner)."""
    import av

    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        vin = inp.streams.video[0]
        vout = out.add_stream("libx264", rate=vin.average_rate)
        vout.width, vout.height, vout.pix_fmt = vin.width, vin.height, "yuv420p"
        vout.options = {"crf": "16"}
        for i, frame in enumerate(inp.decode(vin)):
            if i == n:
                break
            img = frame.to_ndarray(format="rgb24")
            out.mux(vout.encode(av.VideoFrame.from_ndarray(img, format="rgb24")))
        out.mux(vout.encode(None))


def test_sync_starts_from_zeros_where_check_sends_the_user(faulty, tmp_path):
    """Unequal lengths and no offsets, or a broken offsets value: sync runs from offsets 0, saying so."""
    from hairlab.sync import open_for_sync

    short = tmp_path / "short"
    shutil.copytree(faulty["session"], short)
    _trim_video(faulty["session"] / "videos" / "cam3.mp4", short / "videos" / "cam3.mp4", 14)
    with pytest.raises(HairlabError, match="hairlab sync finds them"):
        assert Session(short).n_frames
    s, note = open_for_sync(short)
    assert "videos differ in length and there is no [capture.offsets]: starting from offsets 0" in note
    assert s.offsets == {"cam0": 0.0, "cam1": 0.0, "cam2": 0.0, "cam3": 0.0} and s.n_frames == 16

    broken = tmp_path / "broken"
    shutil.copytree(faulty["session"], broken)
    toml = broken / "hairlab.toml"
    toml.write_text(toml.read_text() + '\n[capture.offsets]\ncam2 = "two"\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = CliRunner().invoke(main, ["-q", "sync", str(broken), "--yes", "--max-offset", "3"])
    assert r.exit_code == 0, r.output
    assert (f"hairlab: {toml}: [capture.offsets] is not valid (capture.offsets.cam2 must be a number, got 'two'): "
            f"starting from offsets 0") in r.output
    written = Session(broken).offsets
    assert written["cam2"] == pytest.approx(1.6, abs=0.1) and written["cam3"] == pytest.approx(-0.7, abs=0.1)
    # anything else wrong is still said first
    toml.write_text(toml.read_text().replace("[capture.offsets]", "[capture.offsets]\ncam9 = 1.0"))
    toml.write_text(toml.read_text().replace("fps = ", "fps = -", 1))
    r = CliRunner().invoke(main, ["-q", "sync", str(broken), "--yes"])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output


def test_labels_before_the_tracking_start_name_one_camera_so(faulty):
    from hairlab.timeline import track_on_timeline

    s = Session(faulty["session"])
    cfg = s.config
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    # cam3 is -0.7 frame off: its labelled frame 0 is the reference's instant -0.7, before the start
    with pytest.warns(UserWarning, match=r"labels of cam3 name an instant before the tracking start \(reference "
                                         r"frame 0\): that camera is named from the others"):
        track_on_timeline(det, s.labels(), offsets={"cam0": 0.0, "cam1": 0.0, **OFFSETS},
                          spans={c: s.frame_span(c) for c in cfg.cameras}, hair=cfg.hair, cameras=s.calibration,
                          options=cfg.track, snap_tolerance=cfg.labels.snap_tolerance,
                          outlier_threshold=cfg.triangulate.outlier_threshold)


def test_stated_uncertainty_covers_the_true_error(synced):
    """Each camera's printed offset lies within 3 of its printed uncertainties of the truth, and the
    uncertainty is not inflated past use (below the goal's 0.05 frame)."""
    import re

    _, output = synced
    got = {m[1]: (float(m[2]), float(m[3])) for m in re.finditer(r"^(cam\d)\s+([+-]\d+\.\d+) \+- (\d+\.\d+)",
                                                                 output, re.M)}
    assert set(got) >= {"cam1", "cam2", "cam3"}, output
    for cam, true in {"cam1": 0.0, **OFFSETS}.items():
        value, sigma = got[cam]
        # the printed offset is rounded to 3 decimals: half a unit of the last one counts too
        assert abs(value - true) <= 3 * sigma + 0.0005, (cam, value, sigma)
        assert 0 < sigma < 0.05, (cam, sigma)
