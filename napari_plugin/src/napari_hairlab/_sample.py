"""Sample data: a small synthetic session (hairlab.synth), detected, tracked and triangulated.

Eight 640x360 cameras, 20 frames, first-frame names in cam0 and cam1 only (the
two-view workflow). Made once per machine in the temporary folder, then reopened.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from hairlab.synth import SynthOptions, synthesize

from ._reader import read_session

SAMPLE = SynthOptions(frames=20, size=(640, 360), cameras=8, seed=11, label_cameras=("cam0", "cam1"))


def sample_session(folder=None) -> Path:
    """The sample session's folder, made (and run through track, triangulate, review) if not there yet."""
    from hairlab import pipeline

    root = Path(folder) if folder else Path(tempfile.gettempdir()) / "napari-hairlab-sample"
    session = root / "session"
    done = session / "output" / "review.csv"
    if not done.exists():
        paths = synthesize(root, SAMPLE, progress=False)
        session = paths["session"]
        for stage in (pipeline.run_detect, pipeline.run_track, pipeline.run_triangulate, pipeline.run_review):
            stage(session)
    return session


def make_sample_data():
    """napari sample-data contribution: the layers of :func:`sample_session`."""
    return read_session(str(sample_session()))
