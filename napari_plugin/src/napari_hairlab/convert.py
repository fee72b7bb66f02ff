"""hairlab tables <-> napari layer data, as pure functions with inverses.

napari orders point coordinates (frame, row, column) = (frame, y, x); hairlab
uses x = column, y = row. That swap happens here and nowhere else.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from hairlab.tables import DYES, TRACKS2D, conform, empty

__all__ = ["tracks_to_points", "points_to_tracks", "DYE_COLORS"]

#: face colour per dye (RGBA), and for lost points
DYE_COLORS = {"red": (0.95, 0.15, 0.15, 1.0), "green": (0.1, 0.85, 0.25, 1.0), "blue": (0.2, 0.4, 1.0, 1.0)}
_FEATURES = ["strand", "stripe", "status", "confidence"]


def tracks_to_points(tracks2d: pd.DataFrame, camera: str) -> tuple[np.ndarray, pd.DataFrame]:
    """One camera's TRACKS2D rows as napari Points data.

    Returns
    -------
    data : (N, 3) array
        (frame, y, x) per point; lost points (NaN x, y) are left out.
    features : pandas.DataFrame
        strand, stripe, status, confidence per point.
    """
    t = tracks2d[(tracks2d.camera == camera) & tracks2d.x.notna() & tracks2d.y.notna()]
    if "confidence" not in t.columns:  # tables written before the column existed
        t = t.assign(confidence=1.0)
    data = np.column_stack([t.frame.to_numpy(float), t.y.to_numpy(float), t.x.to_numpy(float)]) \
        if len(t) else np.empty((0, 3))
    return data, t[_FEATURES].reset_index(drop=True)


def points_to_tracks(data: np.ndarray, features: pd.DataFrame, camera: str) -> pd.DataFrame:
    """Inverse of :func:`tracks_to_points`: napari Points data back to TRACKS2D rows."""
    data = np.asarray(data, dtype=float).reshape(-1, 3)
    if not len(data):
        return empty(TRACKS2D)
    df = pd.DataFrame({"camera": camera, "frame": np.rint(data[:, 0]).astype(np.int64),
                       "strand": features.strand.to_numpy(), "stripe": features.stripe.to_numpy(),
                       "x": data[:, 2], "y": data[:, 1], "status": features.status.to_numpy(),
                       "confidence": features.confidence.to_numpy() if "confidence" in features else 1.0})
    return conform(df, TRACKS2D)


def face_colors(features: pd.DataFrame, stripe_colors: dict[str, list[str]]) -> np.ndarray:
    """(N, 4) RGBA per point: the stripe's dye."""
    if not len(features):
        return np.empty((0, 4))
    dyes = [stripe_colors[s][int(j)] for s, j in zip(features.strand, features.stripe)]
    assert set(dyes) <= set(DYES)
    return np.array([DYE_COLORS[d] for d in dyes])
