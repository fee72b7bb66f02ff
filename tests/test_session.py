"""Bad input: one line naming the file and the problem, exit status 2, outputs intact."""

import shutil
import subprocess
import sys

import pandas as pd
import pytest

from hairlab.errors import HairlabError
from hairlab.session import Session

HAIRLAB = [sys.executable, "-m", "hairlab.cli"]


def hairlab(*args):
    return subprocess.run([*HAIRLAB, *map(str, args)], capture_output=True, text=True)


def _break_missing_video(s):
    (s / "videos" / "cam3.mp4").unlink()
    return "cam3.mp4: video file not found"


def _break_unreadable_video(s):
    (s / "videos" / "cam3.mp4").write_bytes(b"\x00garbage" * 100)
    return "cam3.mp4: not a readable video"


def _break_calibration_lacks_camera(s):
    text = (s / "calibration.toml").read_text().replace('name = "cam5"', 'name = "cam99"')
    (s / "calibration.toml").write_text(text)
    return "calibration.toml: lacks camera(s) cam5"


def _break_frame_counts(s):
    from hairlab.video import VideoReader, write_video

    with VideoReader(s / "videos" / "cam2.mp4") as v:
        frames = [img for _, img in v.frames(0, 5)]
    write_video(s / "videos" / "cam2.mp4", frames, 29.97)
    return "videos have different frame counts"


def _break_unknown_strand(s):
    p = s / "labels" / "first_frame.csv"
    df = pd.read_csv(p)
    df.loc[0, "strand"] = "s99"
    df.to_csv(p, index=False)
    return "first_frame.csv: row 2: unknown strand 's99'"


def _break_stripe_range(s):
    p = s / "labels" / "first_frame.csv"
    df = pd.read_csv(p)
    df.loc[3, "stripe"] = 6
    df.to_csv(p, index=False)
    return "first_frame.csv: row 5: stripe = '6' is not a stripe number 0..5"


def _break_toml(s):
    (s / "hairlab.toml").write_text((s / "hairlab.toml").read_text() + "\n[capture\n")
    return "hairlab.toml: not valid TOML"


def _break_unknown_key(s):
    text = (s / "hairlab.toml").read_text().replace("[hair]", "[hair]\ncolour_order = 1", 1)
    (s / "hairlab.toml").write_text(text)
    return "hairlab.toml: unknown key 'colour_order' in [hair]"


BREAKS = [_break_missing_video, _break_unreadable_video, _break_calibration_lacks_camera, _break_frame_counts,
          _break_unknown_strand, _break_stripe_range, _break_toml, _break_unknown_key]


@pytest.mark.parametrize("breaker", BREAKS, ids=lambda f: f.__name__[7:])
def test_bad_session_one_line_exit_2_outputs_kept(ran_capture, tmp_path, breaker):
    s = tmp_path / "session"
    shutil.copytree(ran_capture["session"], s)
    before = {p.name: p.read_bytes() for p in (s / "output").iterdir()}
    expected = breaker(s)
    r = hairlab("run", s, "--quiet")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("hairlab: error:")]
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    assert expected in errors[0], errors[0]
    assert {p.name: p.read_bytes() for p in (s / "output").iterdir()} == before
    # check lists the same problem
    c = hairlab("check", s)
    assert c.returncode == 2 and expected in (c.stdout + c.stderr)


def test_check_lists_every_problem(session_copy):
    _break_missing_video(session_copy)
    _break_unknown_strand(session_copy)
    _break_stripe_range(session_copy)
    problems = Session(session_copy).problems()
    assert len(problems) == 3
    assert all(p.startswith(str(session_copy)) for p in problems)


def test_corrupt_parquet_names_the_file(ran_capture, tmp_path):
    s = tmp_path / "session"
    shutil.copytree(ran_capture["session"], s)
    (s / "output" / "tracks2d.parquet").write_bytes(b"PAR1 not really")
    before = (s / "output" / "points3d.parquet").read_bytes()
    r = hairlab("triangulate", s, "-q")
    assert r.returncode == 2
    assert "tracks2d.parquet: not a readable Parquet file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert (s / "output" / "points3d.parquet").read_bytes() == before


def test_not_a_session(tmp_path):
    with pytest.raises(HairlabError, match="no hairlab.toml \\(not a hairlab session\\)"):
        Session(tmp_path)
    r = hairlab("run", tmp_path)
    assert r.returncode == 2 and "no hairlab.toml (not a hairlab session)" in r.stderr
