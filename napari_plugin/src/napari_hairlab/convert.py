"""hairlab tables <-> napari layer data, as pure functions with inverses.

napari orders point coordinates (frame, row, column) = (frame, y, x); hairlab
uses x = column, y = row. That swap happens here and nowhere else.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from hairlab.tables import DYES, LABELS, TRACKS2D, conform, empty

__all__ = ["tracks_to_points", "points_to_tracks", "labels_to_points", "points_to_labels",
           "tracks_to_tracks_layer", "tracks_layer_to_tracks", "face_colors", "point_colors", "dye_codes", "DYE_COLORS"]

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


#: below this confidence a tracked point gets a yellow ring (worth a look)
LOW_CONFIDENCE = 0.5
_RING = {"corrected": (1.0, 1.0, 1.0, 1.0), "labelled": (1.0, 1.0, 1.0, 1.0), "low": (1.0, 0.9, 0.0, 1.0)}


def point_colors(features: pd.DataFrame, stripe_colors: dict[str, list[str]]) -> tuple[np.ndarray, np.ndarray]:
    """(face, border) RGBA per tracked point: the dye; hollow where only predicted;
    a white ring where the user put it (labelled, corrected), a yellow one where confidence is low."""
    face = face_colors(features, stripe_colors)
    border = face.copy()
    if not len(features):
        return face, border
    status = features.status.to_numpy()
    face[status == "predicted", 3] = 0.0  # hollow: no detection there, only where the 3D point projects
    low = (status == "tracked") & (features.confidence.to_numpy(float) < LOW_CONFIDENCE)
    border[low] = _RING["low"]
    border[np.isin(status, ["corrected", "labelled"])] = _RING["corrected"]
    return face, border


def face_colors(features: pd.DataFrame, stripe_colors: dict[str, list[str]]) -> np.ndarray:
    """(N, 4) RGBA per point: the stripe's dye."""
    if not len(features):
        return np.empty((0, 4))
    dyes = [stripe_colors[s][int(j)] for s, j in zip(features.strand, features.stripe)]
    assert set(dyes) <= set(DYES)
    return np.array([DYE_COLORS[d] for d in dyes])


def dye_codes(features: pd.DataFrame, stripe_colors: dict[str, list[str]]) -> np.ndarray:
    """(N,) int per point: 0 red, 1 green, 2 blue (the index in :data:`hairlab.tables.DYES`)."""
    code = {d: i for i, d in enumerate(DYES)}
    return np.array([code[stripe_colors[s][int(j)]] for s, j in zip(features.strand, features.stripe)], dtype=int)


def labels_to_points(labels: pd.DataFrame, camera: str) -> tuple[np.ndarray, pd.DataFrame]:
    """One camera's first-frame names (:data:`~hairlab.tables.LABELS`) as napari Points data.

    Returns
    -------
    data : (N, 3) array
        (frame, y, x) per name.
    features : pandas.DataFrame
        strand, stripe per name.
    """
    lab = labels[labels.camera == camera] if len(labels) else labels
    if not len(lab):
        return np.empty((0, 3)), pd.DataFrame({"strand": pd.Series(dtype="str"), "stripe": pd.Series(dtype="int64")})
    data = np.column_stack([lab.frame.to_numpy(float), lab.y.to_numpy(float), lab.x.to_numpy(float)])
    return data, pd.DataFrame({"strand": lab.strand.astype(str).to_numpy(),
                               "stripe": lab.stripe.astype(np.int64).to_numpy()})


def points_to_labels(data: np.ndarray, features: pd.DataFrame, camera: str) -> pd.DataFrame:
    """Inverse of :func:`labels_to_points`: napari Points data back to LABELS rows."""
    data = np.asarray(data, dtype=float).reshape(-1, 3)
    if not len(data):
        return empty(LABELS)
    df = pd.DataFrame({"camera": camera, "frame": np.rint(data[:, 0]).astype(np.int64),
                       "strand": features.strand.astype(str).to_numpy(), "stripe": features.stripe.to_numpy(),
                       "x": data[:, 2], "y": data[:, 1]})
    return conform(df, LABELS)


def tracks_to_tracks_layer(tracks2d: pd.DataFrame, camera: str,
                           points: list[tuple[str, int]]) -> tuple[np.ndarray, pd.DataFrame]:
    """One camera's trajectories as napari Tracks data.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`.
    camera : str
    points : list of (strand, stripe)
        Every point of the hair, in order: track id = index in this list.

    Returns
    -------
    data : (N, 4) array
        (track id, frame, y, x), sorted by track then frame; lost points left out.
    features : pandas.DataFrame
        strand, stripe, status, confidence per row.
    """
    data, feats = tracks_to_points(tracks2d, camera)
    ids = {p: i for i, p in enumerate(points)}
    tid = np.array([ids[(s, int(j))] for s, j in zip(feats.strand, feats.stripe)], dtype=float)
    out = np.column_stack([tid, data]) if len(data) else np.empty((0, 4))
    order = np.lexsort((out[:, 1], out[:, 0])) if len(out) else np.arange(0)
    return out[order], feats.iloc[order].reset_index(drop=True)


def tracks_layer_to_tracks(data: np.ndarray, features: pd.DataFrame, camera: str) -> pd.DataFrame:
    """Inverse of :func:`tracks_to_tracks_layer`: napari Tracks data back to TRACKS2D rows."""
    data = np.asarray(data, dtype=float).reshape(-1, 4)
    return points_to_tracks(data[:, 1:], features, camera)
