import subprocess
import sys

import pandas as pd

HAIRLAB = [sys.executable, "-m", "hairlab.cli"]


def hairlab(*args, **kw):
    return subprocess.run([*HAIRLAB, *map(str, args)], capture_output=True, text=True, **kw)


def test_help_lists_every_stage():
    r = hairlab("--help")
    assert r.returncode == 0
    for cmd in ("synth", "run", "detect", "track", "triangulate", "check", "evaluate"):
        assert cmd in r.stdout


def test_synth_run_evaluate_end_to_end(tmp_path):
    r = hairlab("synth", tmp_path / "cap", "--frames", "6", "--size", "480x270", "--cameras", "4", "--seed", "2")
    assert r.returncode == 0, r.stderr
    assert "rendering" in r.stderr  # a progress bar unless --quiet
    session = tmp_path / "cap" / "session"
    assert hairlab("check", session).returncode == 0
    r = hairlab("run", session, "--quiet")
    assert r.returncode == 0, r.stderr
    assert "rendering" not in r.stderr and "%|" not in r.stderr
    assert "reprojection" in r.stdout and "cameras           4" in r.stdout
    pts = pd.read_parquet(session / "output" / "points3d.parquet")
    assert len(pts) == 6 * 13 * 6
    r = hairlab("evaluate", session, tmp_path / "cap" / "truth")
    assert r.returncode == 0 and "within 20 mm" in r.stdout
    # stages one by one give the same result
    for stage in ("detect", "track", "triangulate"):
        assert hairlab(stage, session, "-q").returncode == 0
    again = pd.read_parquet(session / "output" / "points3d.parquet")
    pd.testing.assert_frame_equal(pts, again)


def test_synth_refuses_to_overwrite(tmp_path):
    args = ("synth", tmp_path, "--frames", "2", "--size", "160x90", "--cameras", "2", "-q")
    assert hairlab(*args).returncode == 0
    r = hairlab(*args)
    assert r.returncode == 2 and "already holds a session" in r.stderr
    assert hairlab(*args, "--force").returncode == 0
    r = hairlab("synth", tmp_path / "x", "--size", "big")
    assert r.returncode == 2 and "WIDTHxHEIGHT" in r.stderr
