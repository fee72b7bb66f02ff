"""Shared synthetic captures: made once per test run with hairlab.synth."""

import shutil
from pathlib import Path

import pytest

from hairlab.synth import SynthOptions, synthesize

SMALL = SynthOptions(frames=12, size=(640, 360), cameras=8, seed=3)


@pytest.fixture(scope="session")
def small_capture(tmp_path_factory) -> dict[str, Path]:
    """An 8-camera 640x360 capture of 12 frames: paths ``session`` and ``truth``."""
    out = tmp_path_factory.mktemp("small")
    return synthesize(out, SMALL, progress=False)


@pytest.fixture
def session_copy(small_capture, tmp_path) -> Path:
    """A private copy of the small session, free to break."""
    dst = tmp_path / "session"
    shutil.copytree(small_capture["session"], dst)
    return dst


@pytest.fixture(scope="session")
def ran_capture(small_capture, tmp_path_factory) -> dict[str, Path]:
    """The small capture with the whole pipeline run on a copy of it."""
    from hairlab.pipeline import run

    dst = tmp_path_factory.mktemp("ran") / "session"
    shutil.copytree(small_capture["session"], dst)
    run(dst)
    return {"session": dst, "truth": small_capture["truth"]}
