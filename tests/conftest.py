"""Shared synthetic captures: made once per test run with hairlab.synth."""

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from hairlab.synth import SynthOptions, synthesize

SMALL = SynthOptions(frames=12, size=(640, 360), cameras=8, seed=3)


def exact_tracks(cap) -> pd.DataFrame:
    """TRACKS2D-like rows of a simulated capture's (:func:`hairlab.synth.simulate`) stripe centres projected
    into every camera: each point tracked, exactly where it is."""
    P = cap.stripe_points
    F, S, J, _ = P.shape
    rows = []
    for cam in cap.cameras.cameras:
        uv = cam.project(P.reshape(-1, 3)).reshape(F, S, J, 2)
        rows.append(pd.DataFrame({
            "camera": cam.name, "frame": np.repeat(np.arange(F), S * J),
            "strand": np.tile(np.repeat(cap.strand_names, J), F), "stripe": np.tile(np.arange(J), F * S),
            "x": uv[..., 0].ravel(), "y": uv[..., 1].ravel(), "status": "tracked"}))
    return pd.concat(rows, ignore_index=True)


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
