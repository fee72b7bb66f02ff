"""The user's input to tracking: first-frame names and corrections, edited one click at a time.

Pure functions on the two tables the user owns, :data:`~hairlab.tables.LABELS`
(``labels/first_frame.csv``) and :data:`~hairlab.tables.CORRECTIONS`
(``labels/corrections.csv``); each returns a new table. The napari plugin's
naming and correction widgets call them, and so can a notebook.

Examples
--------
>>> from hairlab.tables import LABELS, empty
>>> colors = {"s00": ["red", "green"], "s01": ["blue", "red"]}
>>> lab = name_point(empty(LABELS), camera="cam0", frame=0, strand="s00", stripe=0, x=10.0, y=20.0)
>>> unnamed(lab, colors, "cam0")
[('s00', 1), ('s01', 0), ('s01', 1)]
>>> next_unnamed(lab, colors, "cam0", after=("s00", 0))
('s00', 1)
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .tables import CORRECTIONS, LABELS, conform, empty

__all__ = ["snap_click", "name_point", "unname_point", "unnamed", "next_unnamed", "add_correction"]


def snap_click(x: float, y: float, detections: pd.DataFrame, *, color: str,
               tolerance: float = 12.0) -> tuple[float, float, bool]:
    """Move a click onto the nearest detected stripe of dye `color`.

    Parameters
    ----------
    x, y : float
        The click, pixels (x = column, y = row).
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` of the clicked camera and frame.
    color : str
        The dye of the stripe being named.
    tolerance : float
        Largest click-to-centroid distance in pixels (``[labels] snap_tolerance``).

    Returns
    -------
    x, y : float
        The centroid snapped to, or the click itself if none lies within `tolerance`.
    snapped : bool
    """
    if tolerance < 0:
        raise ValueError(f"tolerance: expected >= 0, got {tolerance}")
    d = detections[detections.color == color] if len(detections) else detections
    if not len(d):
        return float(x), float(y), False
    dist = np.hypot(d.x.to_numpy(float) - x, d.y.to_numpy(float) - y)
    i = int(np.argmin(dist))
    if dist[i] > tolerance:
        return float(x), float(y), False
    return float(d.x.iloc[i]), float(d.y.iloc[i]), True


def name_point(labels: pd.DataFrame, *, camera: str, frame: int, strand: str, stripe: int, x: float,
               y: float) -> pd.DataFrame:
    """`labels` with (`strand`, `stripe`) named at (`x`, `y`) in `camera`; an earlier name of it there is replaced.

    A point is named once per camera (tracking starts from its earliest label),
    so naming it again moves the name.
    """
    keep = conform(labels, LABELS) if len(labels) else empty(LABELS)
    keep = keep[~((keep.camera == camera) & (keep.strand == strand) & (keep.stripe == int(stripe)))]
    row = pd.DataFrame([{"camera": camera, "frame": int(frame), "strand": strand, "stripe": int(stripe),
                         "x": float(x), "y": float(y)}])
    out = pd.concat([keep, conform(row, LABELS)], ignore_index=True) if len(keep) else conform(row, LABELS)
    return conform(out.sort_values(["camera", "strand", "stripe"], kind="stable"), LABELS)


def unname_point(labels: pd.DataFrame, *, camera: str, strand: str, stripe: int) -> pd.DataFrame:
    """`labels` without the name of (`strand`, `stripe`) in `camera`."""
    if not len(labels):
        return empty(LABELS)
    lab = conform(labels, LABELS)
    return conform(lab[~((lab.camera == camera) & (lab.strand == strand) & (lab.stripe == int(stripe)))], LABELS)


def unnamed(labels: pd.DataFrame, stripe_colors: dict[str, list[str]], camera: str) -> list[tuple[str, int]]:
    """The (strand, stripe) points not yet named in `camera`, in strand order, root to tip."""
    named = set()
    if len(labels):
        mine = labels[labels.camera == camera]
        named = set(zip(mine.strand.astype(str), mine.stripe.astype(int)))
    return [(s, j) for s, dyes in stripe_colors.items() for j in range(len(dyes)) if (s, j) not in named]


def next_unnamed(labels: pd.DataFrame, stripe_colors: dict[str, list[str]], camera: str, *,
                 after: tuple[str, int] | None = None) -> tuple[str, int] | None:
    """The first point unnamed in `camera` that comes after `after` (wrapping round); None if all are named."""
    todo = unnamed(labels, stripe_colors, camera)
    if not todo:
        return None
    if after is None:
        return todo[0]
    order = [(s, j) for s, dyes in stripe_colors.items() for j in range(len(dyes))]
    rank = {p: i for i, p in enumerate(order)}
    start = rank.get((after[0], int(after[1])), -1)
    later = [p for p in todo if rank[p] > start]
    return later[0] if later else todo[0]


def add_correction(corrections: pd.DataFrame, *, camera: str, frame: int, strand: str, stripe: int,
                   x: float = np.nan, y: float = np.nan, lost: bool = False) -> pd.DataFrame:
    """`corrections` with one more: the point at (`x`, `y`), or `lost`, in `camera` at `frame`.

    A later correction of the same camera, frame and point replaces the earlier one
    (the user changed their mind); every other row is kept as it was.
    """
    if not lost and not (np.isfinite(x) and np.isfinite(y)):
        raise ValueError("x, y: a correction that is not lost needs a position")
    keep = conform(corrections, CORRECTIONS) if len(corrections) else empty(CORRECTIONS)
    same = (keep.camera == camera) & (keep.frame == int(frame)) & (keep.strand == strand) & (keep.stripe == int(stripe))
    row = conform(pd.DataFrame([{"camera": camera, "frame": int(frame), "strand": strand, "stripe": int(stripe),
                                 "x": np.nan if lost else float(x), "y": np.nan if lost else float(y),
                                 "lost": bool(lost)}]), CORRECTIONS)
    keep = keep[~same]
    return conform(pd.concat([keep, row], ignore_index=True) if len(keep) else row, CORRECTIONS)
