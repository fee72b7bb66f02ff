"""Reader: a session folder (or its hairlab.toml) -> one Points layer per camera.

The camera videos, detections and widgets arrive with the napari plugin issue;
this reader shows the named, tracked points of ``output/tracks2d.parquet``.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from hairlab.errors import HairlabError
from hairlab.session import Session

from .convert import face_colors, tracks_to_points


def get_reader(path):
    if isinstance(path, list):
        path = path[0]
    p = Path(path)
    if not ((p.is_dir() and (p / "hairlab.toml").exists()) or p.name == "hairlab.toml"):
        return None
    return read_session


def read_session(path):
    """Layer data tuples for a session: ``[(data, kwargs, "points"), ...]``."""
    if isinstance(path, list):
        path = path[0]
    s = Session(path)
    tracks_path = s.output("tracks2d")
    if not tracks_path.exists():
        raise HairlabError(tracks_path, "no tracks yet: run `hairlab run` on the session first")
    tracks = pd.read_parquet(tracks_path)
    layers = []
    for cam in s.config.cameras:
        data, features = tracks_to_points(tracks, cam)
        layers.append((data, {
            "name": f"{cam} points", "features": features, "face_color": face_colors(features, s.config.hair.stripe_colors),
            "text": {"string": "{strand}:{stripe}", "size": 8}, "size": 6,
            "metadata": {"hairlab_session": str(s.root), "camera": cam},
        }, "points"))
    return layers
