"""The stage contract: every public stage called with its section's defaults does what ``hairlab run`` does."""

import dataclasses
import os

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from hairlab.cli import main
from hairlab.config import Config, load_config, save_config
from hairlab.detect import background_plate, detect_video, learn_color_model
from hairlab.io import read_csv, read_parquet
from hairlab.registry import OUTPUTS, STAGES
from hairlab.review import review_list
from hairlab.session import Session
from hairlab.smooth import smooth_kalman
from hairlab.strands import build_cards, build_strands, head_center
from hairlab.synth import SynthOptions, synthesize
from hairlab.tables import CARDS, DETECTION_SHAPE, DETECTIONS, POINTS3D, REVIEW, ROOTS, STRANDS, TRACKS2D, conform
from hairlab.track import track
from hairlab.triangulate import triangulate
from hairlab.video import VideoReader


@pytest.fixture(scope="module")
def ran(tmp_path_factory) -> Session:
    """A capture whose hairlab.toml leaves every option at its default, run by ``hairlab run``."""
    out = tmp_path_factory.mktemp("defaults")
    paths = synthesize(out, SynthOptions(frames=10, size=(480, 270), cameras=4, seed=2), progress=False)
    cfg = load_config(paths["config"])
    # synth writes [strands] root_offset; here every section but capture and hair is the default
    save_config(Config(capture=cfg.capture, hair=cfg.hair), paths["config"])
    result = CliRunner().invoke(main, ["-q", "run", str(paths["session"])])
    assert result.exit_code == 0, result.output
    return Session(paths["session"])


def _same(got: pd.DataFrame, written: pd.DataFrame, schema: dict, **kw) -> None:
    pd.testing.assert_frame_equal(conform(got.reset_index(drop=True), schema),
                                  conform(written.reset_index(drop=True), schema), **kw)


def _detections(s: Session) -> pd.DataFrame:
    """``detect`` from its public functions with ``DetectConfig()``: colours learnt from the labels, then each video."""
    cfg, labels = s.config, s.labels()
    tables = []
    for cam in cfg.cameras:
        plate = background_plate(s.path(cfg.capture.background[cam]))
        named = labels[labels.camera == cam]
        named = named[named.frame == named.frame.min()]
        with VideoReader(s.video_path(cam)) as v:
            image = v.read(int(named.frame.iloc[0]))
        dyes = [cfg.hair.stripe_colors[a][int(b)] for a, b in zip(named.strand, named.stripe)]
        model = learn_color_model(image, named.assign(color=dyes), background=plate)
        tables.append(detect_video(s.video_path(cam), camera=cam, background=plate, color_model=model))
    return pd.concat(tables, ignore_index=True)


def test_the_configuration_is_every_default(ran):
    cfg = ran.config
    assert cfg == Config(capture=cfg.capture, hair=cfg.hair)


def test_detect_with_defaults_is_the_run(ran):
    written = read_parquet(ran.output("detections"), list(DETECTIONS))
    _same(_detections(ran), written, {**DETECTIONS, **DETECTION_SHAPE})


def test_track_triangulate_review_strands_with_defaults_are_the_run(ran):
    s, hair = ran, ran.config.hair
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    tracks = track(det, s.labels(), hair=hair, n_frames=s.n_frames, cameras=s.calibration,
                   corrections=s.corrections())
    _same(tracks, read_parquet(s.output("tracks2d")), TRACKS2D)
    points = triangulate(tracks, s.calibration, hair=hair, n_frames=s.n_frames)
    points = smooth_kalman(points, s.calibration, fps=s.config.capture.fps, options=s.config.smooth)
    _same(points, read_parquet(s.output("points3d")), POINTS3D)
    from hairlab.agreement import AGREEMENT, agreement_table

    agreement = agreement_table(s)
    written = read_csv(s.output("agreement"))
    _same(agreement, written.assign(strand=written.strand.fillna("")), AGREEMENT, check_exact=False, rtol=1e-12)
    review = review_list(tracks, points, s.calibration, hair=hair, detections=det, agreement=agreement)
    # CSV: the written floats are read back to within an ulp
    _same(review, read_csv(s.output("review")), REVIEW, check_exact=False, rtol=1e-12)
    strands, _, roots = build_strands(points, hair=hair, return_parts=True)
    _same(strands, read_parquet(s.output("strands")), STRANDS)
    _same(roots, read_parquet(s.output("roots")), ROOTS)
    _same(build_cards(strands, head_center(roots)), read_parquet(s.output("cards")), CARDS)
    assert len(tracks) and np.isfinite(points.x).mean() > 0.9


def test_session_names_every_file_a_run_writes(ran):
    named = {ran.output(name).name for name in OUTPUTS}
    written = {p for p in os.listdir(ran.output_dir) if not p.startswith(".")}
    assert written <= named, written - named
    for stage in STAGES:  # each stage's outputs are named
        assert set(stage.writes) <= set(OUTPUTS), stage
    assert ran.output("usd").name == "hair.usda" and ran.output("usd").exists()
    usdc = dataclasses.replace(ran.config, export=dataclasses.replace(ran.config.export, usd_format="usdc"))
    ran.config = usdc
    try:
        assert ran.output("usd").name == "hair.usdc"
    finally:
        ran.config = load_config(ran.config_path)
    with pytest.raises(ValueError, match="name: unknown output 'hair'"):
        ran.output("hair")


def _take(ran, tmp_path, name: str):
    """A copy of the run capture's session without its outputs (another take to run)."""
    import shutil

    dst = tmp_path / name
    shutil.copytree(ran.root, dst, ignore=shutil.ignore_patterns("output"))
    return dst


def test_several_takes_on_a_dask_cluster_one_failing(ran, tmp_path):
    distributed = pytest.importorskip("distributed")
    from hairlab.pipeline import RunFailure, RunReport, run_sessions

    good, bad = _take(ran, tmp_path, "take1"), _take(ran, tmp_path, "take2")
    (bad / "labels" / "first_frame.csv").unlink()
    done = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        results = run_sessions([bad, good, good], scheduler=c.scheduler_address, on_done=done.append)
    assert len(results) == 2 == len(done)  # a take named twice runs once; the results in the order given
    failure, report = results
    assert isinstance(failure, RunFailure) and failure.status == 2 and failure.session == bad.resolve()
    assert "first_frame.csv: file not found" in failure.message
    pts = read_parquet(good / "output" / "points3d.parquet")
    assert isinstance(report, RunReport) and report.frames == 10 and report.points == len(pts) == 780
    assert report.measured == (pts.status == "measured").sum() > 0.5 * report.points
    # the take run as a task is the take run alone
    _same(pts, read_parquet(ran.output("points3d")), POINTS3D)


def test_cli_runs_several_takes_and_reports_the_failed_one_at_the_end(ran, tmp_path):
    good, bad = _take(ran, tmp_path, "good"), _take(ran, tmp_path, "bad")
    (bad / "hairlab.toml").write_text("[capture\n")
    result = CliRunner().invoke(main, ["-q", "run", str(bad), str(good)])
    assert result.exit_code == 2
    out = result.stdout.splitlines()
    assert len(out) == 1 and out[0].startswith(f"{good.resolve()}: ok, 10 frames")
    err = [ln for ln in result.stderr.splitlines() if ln.startswith("hairlab: take")]
    assert len(err) == 1 and str(bad.resolve()) in err[0] and "hairlab.toml" in err[0]
    assert result.stderr.rstrip().endswith("1 of 2 take(s) failed")
    _same(read_parquet(good / "output" / "strands.parquet"), read_parquet(ran.output("strands")), STRANDS)


def test_workers_run_the_good_take_and_list_every_bad_configuration_naming_each_take(ran, tmp_path):
    """TAKE/session layout: one good take, one with an invalid hairlab.toml, one with none, with --workers."""
    good, bad, none = (_take(ran, tmp_path / t, "session") for t in ("A", "B", "C"))
    (bad / "hairlab.toml").write_text("[capture\n")
    (none / "hairlab.toml").unlink()
    labels = read_csv(good / "labels" / "first_frame.csv")
    labels.loc[0, "x"] += 200  # far from any dye: the tracker warns, and the warning must say which take
    labels.to_csv(good / "labels" / "first_frame.csv", index=False)
    result = CliRunner().invoke(main, ["run", "--workers", "2", str(bad), str(good), str(none), str(good)])
    assert result.exit_code == 2, result.output
    out = result.stdout.splitlines()
    assert len(out) == 1 and out[0].startswith(f"{good.resolve()}: ok, 10 frames")
    err = result.stderr.splitlines()
    takes = [ln for ln in err if ln.startswith("hairlab: take")]
    assert len(takes) == 2  # both bad takes, in the order given, each naming its file
    bad, none = bad.resolve(), none.resolve()
    assert takes[0].startswith(f"hairlab: take {bad}: error: {bad / 'hairlab.toml'}: not valid TOML")
    assert takes[1] == f"hairlab: take {none}: error: {none}: no hairlab.toml (not a hairlab session)"
    assert err[-1] == "hairlab: 2 of 3 take(s) failed"
    assert "hairlab: warning: A/session: given 2 times; runs once, the other(s) skipped" in err
    assert any(ln.startswith("hairlab: warning: A/session: ") and "label(s) had no detection" in ln for ln in err)
    # not a terminal: plain progress lines, each naming its take, no cursor moves
    assert "\x1b[" not in result.stderr and "\r" not in result.stderr
    assert "A/session: 7/7 stages, done in" in result.stderr[:result.stderr.index("hairlab: take")]
    assert "B/session: 0/7 stages, FAILED" in err and "C/session: 0/7 stages, FAILED" in err


def test_take_labels_are_the_shortest_distinguishing_paths(tmp_path):
    from hairlab.pipeline import _take_labels

    a, b, c = tmp_path / "x" / "T1" / "session", tmp_path / "y" / "T1" / "session", tmp_path / "T2"
    assert list(_take_labels([a, b, c]).values()) == ["x/T1/session", "y/T1/session", "T2"]
    assert list(_take_labels([tmp_path / "T1", tmp_path / "T2"]).values()) == ["T1", "T2"]
    assert list(_take_labels([a]).values()) == ["T1/session"]


def test_a_stop_after_one_take_keeps_its_ok_line_and_says_what_finished(ran, tmp_path):
    import signal
    import subprocess
    import sys

    first, second = _take(ran, tmp_path / "T1", "session"), _take(ran, tmp_path / "T2", "session")
    proc = subprocess.Popen([sys.executable, "-m", "hairlab.cli", "-q", "run", str(first), str(second)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()  # printed as the first take ends, while the second runs
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert line.startswith(f"{first.resolve()}: ok, 10 frames") and rest == ""
    assert proc.returncode == 128 + signal.SIGINT, err
    assert err.splitlines()[-2:] == [
        "hairlab: stopped with 1 of 2 take(s) finished (1 ok, 0 failed); the other 1 did not finish",
        "hairlab: stopped by SIGINT; finished work is kept (run again to resume)"]
    assert (first / "output" / "strands.parquet").exists() and not (second / "output" / "strands.parquet").exists()


@pytest.mark.parametrize("block_frames", [1, 4])
def test_strands_review_and_export_in_blocks_write_what_the_whole_tables_give(ran, tmp_path, block_frames):
    """The blocked stages (blocks of 1 and 4 of the 10 frames) write the files of the whole tables."""
    import shutil

    from pxr import Usd

    from hairlab.export import write_usd
    from hairlab.pipeline import run_export, run_review, run_strands

    dst = tmp_path / "session"
    shutil.copytree(ran.root, dst)
    s = Session(dst)
    run_strands(s, block_frames=block_frames)
    for name in ("strands", "roots", "cards"):
        pd.testing.assert_frame_equal(read_parquet(s.output(name)), read_parquet(ran.output(name)))
    run_review(s, block_frames=block_frames)
    pd.testing.assert_frame_equal(read_csv(s.output("review")), read_csv(ran.output("review")))
    run_export(s, ["usd", "csv"], block_frames=block_frames)
    strands, cards = read_parquet(s.output("strands")), read_parquet(s.output("cards"))
    whole = write_usd(tmp_path / "whole.usdc", strands, cards, fps=s.config.capture.fps)
    a, b = Usd.Stage.Open(str(whole)), Usd.Stage.Open(str(s.output("usd")))
    n = 0
    for prim in a.Traverse():
        for attr in prim.GetAttributes():
            other = b.GetPrimAtPath(prim.GetPath()).GetAttribute(attr.GetName())
            assert attr.GetTimeSamples() == other.GetTimeSamples(), attr.GetPath()
            for t in attr.GetTimeSamples():
                assert np.array_equal(np.asarray(attr.Get(t)), np.asarray(other.Get(t))), (attr.GetPath(), t)
                n += 1
    assert n == 10 * 2 * 3  # points and extent of Captured, Densified and Cards in each frame
    from hairlab.export import write_strands_csv

    want = write_strands_csv(tmp_path / "whole.csv", strands.sort_values("frame", kind="stable"))
    assert s.output("csv").read_text() == want.read_text()


@pytest.mark.parametrize("block_frames", [1, 3])
def test_track_and_triangulate_in_blocks_write_what_the_whole_take_gives(ran, tmp_path, block_frames):
    """Issue 21: the track and triangulate stages read, track and triangulate a block of frames at a time (blocks
    of 1 and 3 of the 10 frames) and write the tables of the whole take's functions."""
    import shutil

    from hairlab.pipeline import run_track, run_triangulate
    from hairlab.registry import method
    from hairlab.track import track
    from hairlab.triangulate import triangulate

    dst = tmp_path / "session"
    shutil.copytree(ran.root, dst)
    s = Session(dst)
    cfg = s.config
    run_track(s, block_frames=block_frames)
    assert not [p for p in s.output_dir.iterdir() if p.name.startswith(".track-")]  # the spilled tracks are gone
    whole = track(read_parquet(s.output("detections")), s.labels(), hair=cfg.hair, n_frames=s.n_frames,
                  cameras=s.calibration, options=cfg.track, snap_tolerance=cfg.labels.snap_tolerance,
                  outlier_threshold=cfg.triangulate.outlier_threshold, corrections=s.corrections(),
                  band_width=cfg.agreement.width, band_length=cfg.agreement.band_length)
    got = read_parquet(s.output("tracks2d"))
    key = ["frame", "camera", "strand", "stripe"]
    assert len(got) == 10 * len(cfg.cameras) * len(cfg.hair.points)
    pd.testing.assert_frame_equal(got.sort_values(key).reset_index(drop=True),
                                  whole.sort_values(key).reset_index(drop=True))
    run_triangulate(s, block_frames=block_frames)
    pts = triangulate(whole, s.calibration, hair=cfg.hair, n_frames=s.n_frames, options=cfg.triangulate)
    pts = method("smoother", cfg.smooth.method).load()(pts, s.calibration, fps=cfg.capture.fps, options=cfg.smooth)
    pd.testing.assert_frame_equal(read_parquet(s.output("points3d")), pts.reset_index(drop=True))
