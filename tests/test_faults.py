"""Fault injection: broken copies of one valid session, each refused in one line with exit status 2.

Every case breaks a private copy of a small synthetic session that has been run
once, runs a command through the CLI and asserts: exit status 2, exactly one line
on stderr naming the file and the problem, no traceback, and every file under
``output/`` byte-identical to before. ``hairlab check`` must list the same problem.
"""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from click.testing import CliRunner

from hairlab.cli import main
from hairlab.synth import SynthOptions, synthesize

TINY = SynthOptions(frames=8, size=(320, 180), cameras=4, seed=3)


@pytest.fixture(scope="module")
def ran(tmp_path_factory) -> Path:
    """A 4-camera 320x180 session of 8 frames with the whole pipeline run (and corrections)."""
    from hairlab.pipeline import run

    out = tmp_path_factory.mktemp("faults")
    session = synthesize(out, TINY, progress=False)["session"]
    (session / "labels" / "corrections.csv").write_text(
        "camera,frame,strand,stripe,x,y,lost\ncam1,5,s03,2,200.5,100.25,\ncam2,6,s08,0,,,true\n")
    run(session)
    return session


@pytest.fixture
def session(ran, tmp_path) -> Path:
    dst = tmp_path / "session"
    shutil.copytree(ran, dst)
    return dst


def snapshot(session: Path) -> dict[str, bytes]:
    """Every file under output/ (hidden ones too), by relative path."""
    out = session / "output"
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def invoke(*args) -> "click.testing.Result":  # noqa: F821 (an annotation only)
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=True)


def assert_refused(result, *expected: str) -> str:
    """Exit 2, one line on stderr containing every `expected` piece, no traceback; returns the line."""
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("hairlab: error: ") and "Traceback" not in result.output
    for piece in expected:
        assert piece in lines[0], (piece, lines[0])
    return lines[0]


# -- breakers: each breaks a session copy and returns (command, the file, the problem) --------------------
def _toml(session: Path, name: str, edit) -> None:
    p = session / name
    data = tomllib.loads(p.read_text())
    edit(data)
    p.write_text(tomli_w.dumps(data))


def _csv(session: Path, name: str, text: str, *, append: bool = True) -> None:
    p = session / "labels" / name
    p.write_text((p.read_text() if append else "") + text)


def truncated_faststart_video(s):
    import av

    src, dst = s / "videos" / "cam1.mp4", s / "videos" / "remuxed.mp4"
    with av.open(str(src)) as inp, av.open(str(dst), "w", format="mp4", options={"movflags": "faststart"}) as out:
        stream = out.add_stream_from_template(inp.streams.video[0])
        for packet in inp.demux(inp.streams.video[0]):
            if packet.dts is not None:
                packet.stream = stream
                out.mux(packet)
    data = dst.read_bytes()
    assert data[4:8] == b"ftyp" and b"moov" in data[:4096]  # the index is at the start
    src.write_bytes(data[: len(data) // 2])
    dst.unlink()
    return "run", "cam1.mp4", "frame 7 cannot be decoded: at most 3 of the 8 frames the container promises"


def background_of_other_size(s):
    from hairlab.video import write_video

    write_video(s / "videos" / "cam2_empty.mp4", [np.zeros((90, 160, 3), np.uint8)] * 4, 29.97)
    return "detect", "cam2_empty.mp4", "frame size 160x90 differs from camera cam2's video (320x180)"


def video_is_a_text_file(s):
    (s / "videos" / "cam0.mp4").write_text("not a video\n" * 20)
    return "run", "cam0.mp4", "not a readable video"


def _camera(s, index, **values):
    def edit(d):
        d[f"cam_{index}"].update(values)

    _toml(s, "calibration.toml", edit)


def calibration_nan_matrix(s):
    _camera(s, 1, matrix=[[float("nan"), 0, 160], [0, 300, 90], [0, 0, 1]])
    return "run", "calibration.toml", "camera cam1: matrix has values that are not finite"


def calibration_inf_translation(s):
    _camera(s, 2, translation=[0.0, float("inf"), 1.0])
    return "triangulate", "calibration.toml", "camera cam2: translation has values that are not finite"


def calibration_nan_rotation(s):
    _camera(s, 0, rotation=[float("nan"), 0.0, 0.0])
    return "track", "calibration.toml", "camera cam0: rotation has values that are not finite"


def calibration_zero_matrix(s):
    _camera(s, 3, matrix=[[0, 0, 0], [0, 0, 0], [0, 0, 0]])
    return "run", "calibration.toml", "camera cam3: focal lengths fx = 0, fy = 0 must be positive"


def calibration_singular_matrix(s):
    _camera(s, 3, matrix=[[300, 0, 160], [0, 300, 90], [300, 0, 160]])
    return "run", "calibration.toml", "camera cam3: matrix is not a camera matrix"


def calibration_negative_focal(s):
    _camera(s, 1, matrix=[[-300, 0, 160], [0, -300, 90], [0, 0, 1]])
    return "run", "calibration.toml", "camera cam1: focal lengths fx = -300, fy = -300 must be positive"


def calibration_principal_point_outside(s):
    _camera(s, 1, matrix=[[300, 0, 900], [0, 300, 90], [0, 0, 1]])
    return "run", "calibration.toml", "camera cam1: principal point (900, 90) is outside the 320x180 image"


def calibration_nan_distortion(s):
    _camera(s, 2, distortions=[float("nan"), 0, 0, 0, 0])
    return "run", "calibration.toml", "camera cam2: distortions has values that are not finite"


def calibration_matrix_wrong_shape(s):
    _camera(s, 1, matrix=[[300, 0, 160], [0, 300, 90]])
    return "run", "calibration.toml", "[cam_1] is not a valid camera"


def calibration_without_size(s):
    _toml(s, "calibration.toml", lambda d: d["cam_2"].pop("size"))
    return "run", "calibration.toml", "[cam_2] is not a valid camera (KeyError: 'size')"


def calibration_duplicate_camera(s):
    _toml(s, "calibration.toml", lambda d: d["cam_2"].update(name="cam1"))
    return "run", "calibration.toml", "duplicate names"


def background_video_missing(s):
    (s / "videos" / "cam3_empty.mp4").unlink()
    return "detect", "cam3_empty.mp4", "video file not found"


def _option(s, section, key, value):
    _toml(s, "hairlab.toml", lambda d: d.setdefault(section, {}).__setitem__(key, value))


def config_snap_tolerance_negative(s):
    _option(s, "labels", "snap_tolerance", -1.0)
    return "run", "hairlab.toml", "labels.snap_tolerance = -1.0 is outside its valid range [0, 1000] (px)"


def config_color_distance_zero(s):
    _option(s, "detect", "color_distance", 0.0)
    return "detect", "hairlab.toml", "detect.color_distance = 0.0 is outside its valid range (0, 100]"


def config_morph_kernel_zero(s):
    _option(s, "detect", "morph_kernel", 0)
    return "detect", "hairlab.toml", "detect.morph_kernel = 0 is outside its valid range [1, 51]"


def config_nodes_huge(s):
    _option(s, "strands", "nodes", 100000000)
    return "strands", "hairlab.toml", "strands.nodes = 100000000 is outside its valid range [2, 256]"


def config_gate_nan(s):
    _option(s, "track", "gate", float("nan"))
    return "track", "hairlab.toml", "track.gate = nan is outside its valid range (0, 10] (m)"


def config_fps_infinite(s):
    _option(s, "capture", "fps", float("inf"))
    return "export", "hairlab.toml", "capture.fps = inf is outside its valid range (0, 1000]"


def config_wrong_type(s):
    _option(s, "capture", "fps", "fast")
    return "run", "hairlab.toml", "capture.fps must be a number, got 'fast'"


def config_stereo_pair_unknown_camera(s):
    _option(s, "triangulate", "stereo_pair", ["cam0", "cam7"])
    return "triangulate", "hairlab.toml", "triangulate.stereo_pair must name two different cameras"


def config_section_not_a_table(s):
    _toml(s, "hairlab.toml", lambda d: d.update(detect=3))
    return "detect", "hairlab.toml", "[detect] must be a table"


def labels_missing(s):
    (s / "labels" / "first_frame.csv").unlink()
    return "run", "first_frame.csv", "file not found"


def labels_empty_file(s):
    (s / "labels" / "first_frame.csv").write_text("")
    return "track", "first_frame.csv", "no labels: name the first-frame points of at least two cameras"


def labels_empty_fields(s):
    _csv(s, "first_frame.csv", ",,,,,\n")
    return "run", "first_frame.csv", "row 202 has only empty fields"


def labels_blank_row(s):
    p = s / "labels" / "first_frame.csv"
    lines = p.read_text().splitlines(keepends=True)
    p.write_text("".join(lines[:5] + ["\n"] + lines[5:]))
    return "run", "first_frame.csv", "row 6 is blank"


def labels_extra_field(s):
    _csv(s, "first_frame.csv", "cam0,0,s00,0,10,10,7\n")
    return "run", "first_frame.csv", "row 202 has 7 fields, the header 6"


def _unlabelled(s) -> tuple[str, str, int]:
    """A (camera, strand, stripe) the session's labels do not name."""
    named = set(pd.read_csv(s / "labels" / "first_frame.csv")[["camera", "strand", "stripe"]].itertuples(index=False))
    return next((c, f"s{k:02d}", j) for c in ("cam3", "cam2") for k in range(13) for j in range(6)
                if (c, f"s{k:02d}", j) not in named)


def labels_outside_image(s):
    cam, strand, stripe = _unlabelled(s)
    _csv(s, "first_frame.csv", f"{cam},0,{strand},{stripe},5000,-300\n")
    return "run", "first_frame.csv", f"row 202: (5000, -300) is outside the 320x180 image of {cam}"


def labels_conflicting_duplicate(s):
    first = (s / "labels" / "first_frame.csv").read_text().splitlines()[1].split(",")
    _csv(s, "first_frame.csv", ",".join(first[:4] + ["20.5", "30.5"]) + "\n")
    return "run", "first_frame.csv", "row 202: s00 stripe 0 in cam0 at frame 0 is given again, differently from row 2"


def labels_at_another_frame(s):
    p = s / "labels" / "first_frame.csv"
    df = pd.read_csv(p)
    df.loc[9, "frame"] = 3
    df.to_csv(p, index=False)
    return "run", "first_frame.csv", "row 11: frame 3 is not the labelled frame 0"


def labels_half_stripe(s):
    p = s / "labels" / "first_frame.csv"
    text = p.read_text().splitlines()
    row = text[4].split(",")
    row[3] = "1.5"
    text[4] = ",".join(row)
    p.write_text("\n".join(text) + "\n")
    return "track", "first_frame.csv", "row 5: stripe = '1.5' is not a stripe number 0..5"


def labels_camera_empty(s):
    _csv(s, "first_frame.csv", ",0,s12,5,10,10\n")
    return "run", "first_frame.csv", "row 202: camera is empty"


def labels_x_not_a_number(s):
    _csv(s, "first_frame.csv", "cam0,0,s12,5,left,10\n")
    return "run", "first_frame.csv", "row 202: x = 'left' is not a number"


def labels_not_text(s):
    (s / "labels" / "first_frame.csv").write_bytes(bytes(range(256)) * 4)
    return "run", "first_frame.csv", "not a readable CSV file (not UTF-8 text)"


def labels_column_twice(s):
    p = s / "labels" / "first_frame.csv"
    text = p.read_text().splitlines()
    p.write_text("\n".join([text[0] + ",x"] + [ln + ",1" for ln in text[1:]]) + "\n")
    return "track", "first_frame.csv", "the header names a column twice"


def labels_missing_column(s):
    p = s / "labels" / "first_frame.csv"
    pd.read_csv(p).drop(columns="stripe").to_csv(p, index=False)
    return "detect", "first_frame.csv", "missing column(s) stripe"


def corrections_lost_maybe(s):
    _csv(s, "corrections.csv", "cam3,4,s01,1,,,maybe\n")
    return "run", "corrections.csv", "row 4: lost = 'maybe' is not true or false"


def corrections_without_lost_column(s):
    _csv(s, "corrections.csv", "camera,frame,strand,stripe,x,y\ncam1,5,s03,2,200.5,100.25\n", append=False)
    return "track", "corrections.csv", "missing column(s) lost"


def corrections_empty_fields(s):
    _csv(s, "corrections.csv", ",,,,,,\n")
    return "run", "corrections.csv", "row 4 has only empty fields"


def corrections_blank_row(s):
    _csv(s, "corrections.csv", "\ncam1,6,s03,2,201,100,false\n")
    return "track", "corrections.csv", "row 4 is blank"


def corrections_extra_field(s):
    _csv(s, "corrections.csv", "cam1,6,s03,2,201,100,false,1\n")
    return "track", "corrections.csv", "row 4 has 8 fields, the header 7"


def corrections_unknown_strand(s):
    _csv(s, "corrections.csv", "cam1,6,s42,2,20,30,false\n")
    return "run", "corrections.csv", "row 4: unknown strand 's42'"


def corrections_half_stripe(s):
    _csv(s, "corrections.csv", "cam1,6,s03,2.5,20,30,false\n")
    return "track", "corrections.csv", "row 4: stripe = '2.5' is not a stripe number 0..5"


def corrections_outside_image(s):
    _csv(s, "corrections.csv", "cam1,6,s03,2,-40,100,false\n")
    return "track", "corrections.csv", "row 4: (-40, 100) is outside the 320x180 image of cam1"


def corrections_frame_past_the_end(s):
    _csv(s, "corrections.csv", "cam1,8,s03,2,20,10,\n")
    return "track", "corrections.csv", "row 4: frame 8 is outside the video's frames 0..7"


def corrections_conflicting_duplicate(s):
    _csv(s, "corrections.csv", "cam1,5,s03,2,,,true\n")
    return "run", "corrections.csv", "row 4: s03 stripe 2 in cam1 at frame 5 is given again, differently from row 2"


def corrections_lost_with_position(s):
    _csv(s, "corrections.csv", "cam1,6,s04,2,20,30,true\n")
    return "track", "corrections.csv", "row 4: lost = true but a position is given"


def corrections_not_lost_without_position(s):
    _csv(s, "corrections.csv", "cam1,6,s04,2,,,false\n")
    return "track", "corrections.csv", "row 4: x is empty"


BREAKERS = [
    truncated_faststart_video, background_of_other_size, video_is_a_text_file,
    calibration_nan_matrix, calibration_inf_translation, calibration_nan_rotation, calibration_zero_matrix,
    calibration_singular_matrix, calibration_negative_focal, calibration_principal_point_outside,
    calibration_nan_distortion, calibration_matrix_wrong_shape, calibration_without_size, calibration_duplicate_camera,
    background_video_missing,
    config_snap_tolerance_negative, config_color_distance_zero, config_morph_kernel_zero, config_nodes_huge,
    config_gate_nan, config_fps_infinite, config_wrong_type, config_stereo_pair_unknown_camera,
    config_section_not_a_table,
    labels_missing, labels_empty_file,
    labels_empty_fields, labels_blank_row, labels_extra_field, labels_outside_image, labels_conflicting_duplicate,
    labels_at_another_frame, labels_half_stripe, labels_camera_empty, labels_x_not_a_number, labels_not_text,
    labels_column_twice, labels_missing_column,
    corrections_lost_maybe, corrections_without_lost_column, corrections_empty_fields, corrections_blank_row,
    corrections_extra_field, corrections_unknown_strand, corrections_half_stripe, corrections_outside_image,
    corrections_frame_past_the_end,
    corrections_conflicting_duplicate, corrections_lost_with_position, corrections_not_lost_without_position,
]


@pytest.mark.parametrize("breaker", BREAKERS, ids=lambda f: f.__name__)
def test_bad_input_refused_in_one_line_outputs_unchanged(session, breaker):
    before = snapshot(session)
    command, file, problem = breaker(session)
    assert_refused(invoke(command, session, "-q"), file, problem)
    assert snapshot(session) == before
    # check lists it too, one line naming the file, among the problems it finds
    c = invoke("check", session)
    assert c.exit_code == 2 and "Traceback" not in c.output
    listed = c.stdout.strip().splitlines()
    assert any(file in ln and problem in ln for ln in listed), c.stdout
    assert snapshot(session) == before


def test_check_lists_every_problem_at_once(session):
    _option(session, "labels", "snap_tolerance", -1.0)
    _option(session, "detect", "morph_kernel", 0)
    c = invoke("check", session)
    assert c.exit_code == 2
    assert c.stdout.strip().splitlines() == [
        f"{session / 'hairlab.toml'}: labels.snap_tolerance = -1.0 is outside its valid range [0, 1000] (px)",
        f"{session / 'hairlab.toml'}: detect.morph_kernel = 0 is outside its valid range [1, 51] (px)"]
    _option(session, "labels", "snap_tolerance", 12.0)
    _option(session, "detect", "morph_kernel", 3)
    calibration_negative_focal(session)
    labels_outside_image(session)
    labels_blank_row(session)
    corrections_lost_maybe(session)
    c = invoke("check", session)
    listed = c.stdout.strip().splitlines()
    assert c.exit_code == 2 and len(listed) == 4, c.stdout
    for name in ("calibration.toml", "first_frame.csv: row 6 is blank", "first_frame.csv: row 203: (5000, -300)",
                 "corrections.csv: row 4: lost = 'maybe'"):
        assert sum(name in ln for ln in listed) == 1, (name, listed)
    r = invoke("run", session, "-q")
    assert_refused(r, "calibration.toml", "(and 3 more problem(s): hairlab check lists them)")


def test_check_deep_decodes_every_frame(session):
    assert invoke("check", session, "--deep").exit_code == 0
    truncated_faststart_video(session)
    c = invoke("check", session, "--deep")
    assert c.exit_code == 2 and "cam1.mp4: decodes 2 of the 8 frames the container promises" in c.stdout, c.stdout


def test_valid_session_checks_ok_and_reruns_identically(session):
    """The checks change nothing for a valid session: the same outputs, byte for byte."""
    before = snapshot(session)
    assert invoke("check", session).exit_code == 0
    r = invoke("run", session, "-q")
    assert r.exit_code == 0, r.output
    assert snapshot(session) == before


# -- a failure half-way through a stage ----------------------------------------------------------
def test_failed_detection_leaves_output_as_it_was(session, monkeypatch):
    from hairlab import pipeline
    from hairlab.errors import HairlabError

    real = pipeline._detect_run  # one camera's chunks, one decoder (--workers 1)

    def damaged(run):
        video, camera = run[0][:2]
        if camera == "cam2":
            raise HairlabError(video, "decoding failed after frame 3 (Invalid data found when processing input)")
        yield from real(run)

    monkeypatch.setattr(pipeline, "_detect_run", damaged)
    (session / "output" / "color_models.json").write_text("{}")  # anything detection would rewrite
    before = snapshot(session)
    assert_refused(invoke("detect", session, "-q"), "cam2.mp4", "decoding failed after frame 3")
    after = snapshot(session)
    assert {k: v for k, v in after.items() if not k.startswith(".detections-parts")} == before


# -- the environment --------------------------------------------------------------------------------
def test_unwritable_output_folder(session, monkeypatch):
    import hairlab.io

    def refuse(*args, dir=None, **kw):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dir))

    monkeypatch.setattr(hairlab.io.tempfile, "mkstemp", refuse)
    before = snapshot(session)
    assert_refused(invoke("export", session, "-q"), f"{session / 'output'}: Permission denied (errno 13)")
    assert snapshot(session) == before


def test_full_disk(session, monkeypatch):
    def fill(self, path, *args, **kw):
        Path(path).write_bytes(b"PAR1" + b"\0" * 100)  # part of it made it
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(pd.DataFrame, "to_parquet", fill)
    before = snapshot(session)
    assert_refused(invoke("triangulate", session, "-q"),
                   f"{session / 'output' / 'points3d.parquet'}: No space left on device (errno 28)")
    assert snapshot(session) == before  # the temporary file is gone, the old output kept


def test_output_is_a_file(session):
    shutil.rmtree(session / "output")
    (session / "output").write_text("not a folder")
    assert_refused(invoke("detect", session, "-q"), str(session / "output"), "(errno 17)")
    assert (session / "output").read_text() == "not a folder"


# -- locks and leftovers ------------------------------------------------------------------------------
def test_a_live_writer_locks_the_session(session):
    lock = session / "output" / ".hairlab.lock"
    lock.write_text('{"pid": 1, "host": "%s", "started": "2026-01-01 10:00:00 UTC"}' % os.uname().nodename)
    before = snapshot(session)
    assert_refused(invoke("run", session, "-q"), ".hairlab.lock",
                   "being written by hairlab process 1 on", "since 2026-01-01 10:00:00 UTC")
    assert snapshot(session) == before


@pytest.mark.parametrize("whose", ["dead", "reused"])
def test_a_dead_writers_lock_and_temporaries_are_taken_over(session, whose):
    out = session / "output"
    if whose == "dead":
        done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
        owner = '"pid": %s' % done.stdout.strip()
    else:  # the pid of a live process that started after the lock was taken: not its writer
        owner = '"pid": 1, "ticks": "-1"'
    (out / ".hairlab.lock").write_text('{%s, "host": "%s", "started": "x"}' % (owner, os.uname().nodename))
    left = [out / ".hair.usda.k3j_x9a2.tmp.usda", out / ".hair.glb.ab12cd34.tmp", out / ".strands.csv.zz99yy88.tmp"]
    for p in left:
        p.write_bytes(b"half")
    r = invoke("export", session, "-q")
    assert r.exit_code == 0, r.output
    assert not any(p.exists() for p in left) and not (out / ".hairlab.lock").exists()


# -- interrupts -------------------------------------------------------------------------------------
def _children(pid: int) -> set[int]:
    """Every descendant of `pid` (Linux /proc)."""
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            kids = (task / "children").read_text().split() if (task / "children").exists() else []
            for k in map(int, kids):
                if k not in out:
                    out.add(k)
                    todo.append(k)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def _start_detect(session: Path):
    proc = subprocess.Popen([sys.executable, "-m", "hairlab.cli", "detect", str(session), "--workers", "2",
                             "--chunk", "1", "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while len(_children(proc.pid)) < 3 and time.monotonic() < deadline:  # two workers and the resource tracker
        time.sleep(0.05)
    kids = _children(proc.pid)
    assert len(kids) >= 3 and proc.poll() is None, kids
    return proc, kids


def _gone(pids, timeout=10.0) -> bool:
    deadline = time.monotonic() + timeout
    while any(map(_alive, pids)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not any(map(_alive, pids))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL], ids=lambda s: s.name)
def test_stopping_detection_ends_its_workers(session, sig):
    shutil.rmtree(session / "output" / ".detections-parts", ignore_errors=True)
    before = (session / "output" / "detections.parquet").read_bytes()
    proc, kids = _start_detect(session)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == -9 if sig == signal.SIGKILL else proc.returncode == 128 + sig, err
    assert _gone(kids), [k for k in kids if _alive(k)]
    assert (session / "output" / "detections.parquet").read_bytes() == before
    if sig != signal.SIGKILL:
        stopped = f"hairlab: stopped by {sig.name}; finished work is kept (run again to resume)"
        assert err.strip().splitlines() == [stopped]  # no traceback, no leaked-semaphore warning
        assert "Traceback" not in err and not (session / "output" / ".hairlab.lock").exists()
    r = invoke("detect", session, "-q")  # the next run takes a dead run's lock over and finishes
    assert r.exit_code == 0, r.output
    assert (session / "output" / "detections.parquet").read_bytes() == before


# -- random mutations (seeded): whatever a cell holds, the verdict is one line per problem or a clean table
CELLS = ["", " ", "nan", "inf", "-inf", "-1", "1e9", "1.5", "0", "3", "7", "abc", "cam9", "s99", "true", "maybe",
         '"1,2"', "é", "0x10", "1_0", "  12  ", "1e1", " cam1 ", "s02 ", "3.0", "1"]


def _mutations(text: str, rng, n: int):
    lines = text.splitlines()
    for _ in range(n):
        rows = [ln.split(",") for ln in lines]
        for _ in range(rng.integers(1, 3)):
            r = int(rng.integers(1, len(rows)))
            rows[r][int(rng.integers(len(rows[r])))] = CELLS[int(rng.integers(len(CELLS)))]
        yield "\n".join(",".join(r) for r in rows) + "\n"


@pytest.mark.parametrize("name", ["first_frame.csv", "corrections.csv"])
def test_random_cells_give_one_line_problems_or_a_valid_table(session, name):
    from hairlab.errors import HairlabError
    from hairlab.session import Session

    path = session / "labels" / name
    s = Session(session)
    rng = np.random.default_rng(17)
    read = s.labels if name == "first_frame.csv" else s.corrections
    refused = 0
    for text in _mutations(path.read_text(), rng, 120):
        path.write_text(text)
        problems = s.problems()
        assert all(p.startswith(f"{path}: ") and "\n" not in p for p in problems), problems
        if problems:
            refused += 1
            with pytest.raises(HairlabError):
                read()
        else:
            table = read()
            assert table[["x", "y"]].stack().map(np.isfinite).all() if name == "first_frame.csv" else True
            assert table.frame.between(0, TINY.frames - 1).all() and table.stripe.between(0, 5).all()
    assert 0 < refused < 120  # some mutations are harmless (a value replaced by a valid one)


def test_corrections_read_as_written(session):
    from hairlab.session import Session

    _csv(session, "corrections.csv", "camera,frame,strand,stripe,x,y,lost\n cam1 ,5, s03 ,2,200.5,100.25,\n"
         "cam2,6,s08,0,,,1\ncam3,7,s08,1,10,20,0\n", append=False)
    c = Session(session).corrections()
    assert list(c.camera) == ["cam1", "cam2", "cam3"] and list(c.strand) == ["s03", "s08", "s08"]
    assert list(c.lost) == [False, True, False]  # "1" beside "" and "0" (pandas: the float 1.0) is lost


def test_random_option_values_are_refused_in_one_line_or_in_range():
    from hairlab.config import _RANGES, config_from_dict
    from hairlab.errors import HairlabErrors

    rng = np.random.default_rng(5)
    values = [-1, 0, 1, 3, 2**40, -0.5, 0.5, 1.5, 1e9, float("nan"), float("inf"), float("-inf"), True, "3"]
    keys = sorted(k for k in _RANGES if k != ("hair", "stripes_per_strand"))  # that one also needs the colours
    for _ in range(300):
        section, key = keys[int(rng.integers(len(keys)))]
        value = values[int(rng.integers(len(values)))]
        d = {"capture": {"fps": 29.97, "videos": {"cam0": "a.mp4", "cam1": "b.mp4"}},
             "hair": {"strands": ["s00"], "stripe_colors": {"s00": ["red"] * 6}}}
        d.setdefault(section, {})[key] = value
        try:
            cfg = config_from_dict(d, "hairlab.toml")
        except HairlabErrors as exc:
            assert len(exc.lines) == 1 and exc.lines[0].startswith(f"hairlab.toml: {section}.{key}"), exc.lines
            continue
        got = getattr(getattr(cfg, section), key)
        low, high = _RANGES[section, key][:2]
        assert np.isfinite(got) and low <= got <= high, (section, key, value)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_second_writer_is_refused_while_detection_runs(session):
    shutil.rmtree(session / "output" / ".detections-parts", ignore_errors=True)
    before = (session / "output" / "tracks2d.parquet").read_bytes()
    proc, kids = _start_detect(session)
    try:
        assert_refused(invoke("track", session, "-q"), ".hairlab.lock", f"being written by hairlab process {proc.pid}")
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
    assert _gone(kids) and (session / "output" / "tracks2d.parquet").read_bytes() == before
