"""Writer: a hairlab Points layer back to hairlab CSV (the inverse of what the reader shows).

The ``names`` layer becomes first-frame labels (LABELS columns, ready to be
``labels/first_frame.csv``); the ``points`` layer becomes TRACKS2D rows. Each row's
camera comes from its features, its pixel position from the layout in the layer's
metadata.
"""

from __future__ import annotations

import pandas as pd

from hairlab.io import write_csv

from .convert import Layout, points_to_labels, points_to_tracks


def write_points(path: str, data, attributes: dict) -> list[str]:
    """npe2 single-layer writer for Points layers that came from a hairlab session."""
    meta = attributes.get("metadata") or {}
    features = attributes.get("features")
    if features is None:
        features = pd.DataFrame(attributes.get("properties") or {})
    if "layout" not in meta or not {"camera", "strand", "stripe"} <= set(features.columns):
        raise ValueError(f"{path}: only points layers of a hairlab session (with camera, strand and stripe) can be "
                         "written as hairlab CSV")
    layout = Layout.from_dict(meta["layout"])
    features = pd.DataFrame(features).reset_index(drop=True)
    if meta.get("kind") == "names" or "status" not in features.columns:
        table = points_to_labels(data, features, layout)
    else:
        table = points_to_tracks(data, features, layout)
    return [str(write_csv(table, path))]
