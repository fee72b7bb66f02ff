"""Writer: a hairlab Points layer back to hairlab CSV (the inverse of what the reader shows).

A ``cam0 labels`` layer becomes first-frame labels (LABELS columns, ready to be
``labels/first_frame.csv``); a ``cam0 points`` layer becomes TRACKS2D rows.
"""

from __future__ import annotations

import pandas as pd

from hairlab.io import write_csv

from .convert import points_to_labels, points_to_tracks


def write_points(path: str, data, attributes: dict) -> list[str]:
    """npe2 single-layer writer for Points layers that came from a hairlab session."""
    meta = attributes.get("metadata") or {}
    camera = meta.get("camera")
    features = attributes.get("features")
    if features is None:
        features = pd.DataFrame(attributes.get("properties") or {})
    if camera is None or not {"strand", "stripe"} <= set(features.columns):
        raise ValueError(f"{path}: only points layers of a hairlab session (with strand and stripe) can be "
                         "written as hairlab CSV")
    features = pd.DataFrame(features).reset_index(drop=True)
    if meta.get("kind") == "labels" or "status" not in features.columns:
        table = points_to_labels(data, features, camera)
    else:
        table = points_to_tracks(data, features, camera)
    return [str(write_csv(table, path))]
