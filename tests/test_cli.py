import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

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
    assert "error by status" in r.stdout and "measured 4+" in r.stdout
    r = hairlab("evaluate", session, session)  # the session given twice: no truth there
    assert r.returncode == 2 and "not a truth folder" in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr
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


def test_strands_and_export_commands(ran_capture, tmp_path):
    import shutil

    session = tmp_path / "s"
    shutil.copytree(ran_capture["session"], session)
    out = session / "output"
    # `run` made the strands, the cards and the USD file
    assert (out / "strands.parquet").exists() and (out / "hair.usda").exists()
    r = hairlab("strands", session, "-q")
    assert r.returncode == 0, r.stderr
    assert "13 captured, 12 densified, 0 interior strands x 16 nodes x 12 frames" in r.stdout
    st = pd.read_parquet(out / "strands.parquet")
    assert list(st.columns) == ["frame", "strand", "node", "x", "y", "z", "kind"]
    assert st[["x", "y", "z"]].notna().all().all()  # every frame filled
    r = hairlab("export", session, "--format", "gltf", "--format", "csv", "--format", "abc", "-q")
    assert r.returncode == 0, r.stderr
    assert (out / "hair.glb").stat().st_size > 10_000 and len(pd.read_csv(out / "strands.csv")) == len(st)
    from hairlab.export import read_alembic

    abc = read_alembic(out / "hair.abc")
    assert abc["strands"]["positions"].shape == (12, 25 * 16, 3) and len(abc["guides"]["names"]) == 13
    guides5 = st[(st.kind == "captured") & (st.frame == 5)].sort_values(["strand", "node"])
    np.testing.assert_allclose(abc["guides"]["positions"][5], 100 * guides5[["x", "y", "z"]].to_numpy() * [1, -1, 1],
                               atol=1e-4)  # Unreal's frame: cm, Z up, left-handed
    # bad input: one line naming the file, exit 2, nothing lost
    before = (out / "hair.usda").read_bytes()
    (out / "strands.parquet").write_text("not parquet")
    r = hairlab("export", session, "--format", "usd", "-q")
    assert r.returncode == 2 and "strands.parquet" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert (out / "hair.usda").read_bytes() == before
    # nothing made yet: the first missing input is named (strands, not cards)
    for name in ("strands", "cards", "roots"):
        (out / f"{name}.parquet").unlink(missing_ok=True)
    r = hairlab("export", session, "-q")
    assert r.returncode == 2 and "strands.parquet: file not found" in r.stderr, r.stderr


def test_corrections_file_is_input_and_never_rewritten(session_copy):
    corr = session_copy / "labels" / "corrections.csv"
    corr.write_text("camera,frame,strand,stripe,x,y,lost\ncam1,6,s03,2,200.5,100.25,\ncam4,7,s08,0,,,true\n")
    before = corr.read_bytes()
    r = hairlab("run", session_copy, "-q")
    assert r.returncode == 0, r.stderr
    assert corr.read_bytes() == before
    t = pd.read_parquet(session_copy / "output" / "tracks2d.parquet").set_index(["camera", "frame", "strand", "stripe"])
    a, b = t.loc[("cam1", 6, "s03", 2)], t.loc[("cam4", 7, "s08", 0)]
    assert a.status == "corrected" and (a.x, a.y) == (200.5, 100.25)
    assert b.status == "corrected" and pd.isna(b.x)
    # a bad correction: one line naming the file, exit 2, outputs kept
    out = (session_copy / "output" / "tracks2d.parquet").read_bytes()
    corr.write_text("camera,frame,strand,stripe,x,y,lost\ncam9,6,s03,2,200.5,100.25,\n")
    r = hairlab("track", session_copy, "-q")
    assert r.returncode == 2 and "corrections.csv" in r.stderr and "cam9" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert (session_copy / "output" / "tracks2d.parquet").read_bytes() == out


def test_methods_lists_every_stage_and_registered_method():
    from hairlab import registry

    r = hairlab("methods")
    assert r.returncode == 0, r.stderr
    for s in registry.STAGES:
        assert f"  {s.name} " in r.stdout
    for kind, (section, key) in registry.KINDS.items():
        for name, m in registry.methods(kind).items():
            assert f"{kind} ([{section}] {key}):" in r.stdout and f"  {name:<12} {m.summary}" in r.stdout


def test_a_warning_raised_twice_is_one_line(capsys):
    """The same warning from two places of one command (labels snapped by two stages) is said once."""
    from hairlab import cli

    cli._WARNED.clear()
    cli._one_line_warnings("1 label(s) had no detection", UserWarning, "a.py", 1)
    cli._one_line_warnings("1 label(s) had no detection", UserWarning, "b.py", 2)
    cli._one_line_warnings("another", UserWarning, "b.py", 3)
    assert capsys.readouterr().err == "hairlab: warning: 1 label(s) had no detection\nhairlab: warning: another\n"


def test_an_error_of_the_environment_without_a_file_has_one_prefix():
    from hairlab.cli import _os_error

    assert _os_error(OSError("Timed out trying to connect to tcp://127.0.0.1:1 after 30 s")) == \
        "Timed out trying to connect to tcp://127.0.0.1:1 after 30 s"
    assert _os_error(FileNotFoundError(2, "No such file or directory", "/x/y")) == \
        "/x/y: No such file or directory (errno 2)"


@pytest.mark.parametrize("args, says", [
    (["detect", "SESSION", "--workers", "zero"], "detect: Invalid value for '--workers'"),
    (["synth", "OUT", "--size", "960x"], "synth: Invalid value: expected WIDTHxHEIGHT"),
    (["trak"], "No such command 'trak'. Did you mean 'track'?"),
    (["export", "SESSION", "--format", "fbx"], "export: Invalid value for '--format': 'fbx' is not one of"),
    (["track"], "track: Missing argument 'SESSION'"),
])
def test_a_bad_option_is_one_line_with_exit_status_2(tmp_path, args, says):
    r = hairlab(*[str(tmp_path / a) if a in ("SESSION", "OUT") else a for a in args])
    assert r.returncode == 2 and r.stderr.startswith("hairlab: error: ") and says in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not r.stdout
