"""The tidy tables that flow between stages, defined once.

Each stage owns one table with fixed columns::

    video -> DETECTIONS -> TRACKS2D (+ LABELS) -> POINTS3D -> STRANDS (+ ROOTS) -> CARDS

Column order and dtypes live here; every stage builds its output with
:func:`empty` / :func:`conform` so an empty result is still correctly typed.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

__all__ = [
    "DETECTIONS", "DETECTION_SHAPE", "TRACKS2D", "POINTS3D", "LABELS", "TRUTH3D", "TRUTH2D", "STRANDS", "ROOTS",
    "CARDS", "REVIEW", "CORRECTIONS", "NOT_VISIBLE",
    "STRAND_KINDS",
    "TRACKS2D_QUALITY", "OBSERVATION_FLAGS",
    "DYES", "TRACK_STATUS", "POINT_STATUS", "empty", "conform",
]

#: Dye names, in the order used for integer codes.
DYES = ("red", "green", "blue")

#: Status of a 2D track point: the user's (labelled, corrected), matched (tracked),
#: the reprojection of a point measured in other cameras (predicted), or none (lost).
TRACK_STATUS = ("labelled", "tracked", "corrected", "predicted", "lost")

#: Status of a 3D point: measured by triangulation, filled (spline, pattern or held), or never seen.
POINT_STATUS = ("measured", "interpolated", "pattern", "held", "missing")

# name -> dtype; "str" is pandas' string dtype.
DETECTIONS = {
    "camera": "str", "frame": "int64", "x": "float64", "y": "float64",
    "area": "int64", "color": "str",
}
#: what the default detector measures of each region besides its centroid (NaN from the paper's):
#: mean colour likelihood (0..1), long-axis angle from the x axis (radians), long / short axis
DETECTION_SHAPE = {"confidence": "float64", "orientation": "float64", "elongation": "float64"}
LABELS = {
    "camera": "str", "frame": "int64", "strand": "str", "stripe": "int64",
    "x": "float64", "y": "float64",
}
TRACKS2D = {
    "camera": "str", "frame": "int64", "strand": "str", "stripe": "int64",
    "x": "float64", "y": "float64", "status": "str", "confidence": "float64",
}
#: What the track stage says of each observation besides TRACKS2D (:mod:`hairlab.track.occlusion`): the shift
#: in pixels from the detection to the stripe's estimated centre (x + dx, y + dy is triangulated), its
#: weight in the triangulation (0: dropped) and why (one of :data:`OBSERVATION_FLAGS`). Tables without
#: these columns count every observation at its detection with weight 1.
TRACKS2D_QUALITY = {"dx": "float64", "dy": "float64", "weight": "float64", "flag": "str"}

#: Why an observation has the weight it has: seen whole (clean); partly hidden by other strands or the frame
#: edge (partial: shifted back to the band's centre, weighted by what is seen); too little seen (hidden),
#: seen in pieces (split), touching another strand's band of its dye (merged), all dropped; the user's own
#: point (user); not a measurement (predicted, lost).
OBSERVATION_FLAGS = ("clean", "partial", "hidden", "split", "merged", "user", "predicted", "lost")

#: the user's fixes (labels/corrections.csv): a position, or lost = true
CORRECTIONS = {
    "camera": "str", "frame": "int64", "strand": "str", "stripe": "int64",
    "x": "float64", "y": "float64", "lost": "bool",
}
#: the stripes the user says a camera cannot see in the first frame (labels/not_visible.csv)
NOT_VISIBLE = {"camera": "str", "strand": "str", "stripe": "int64"}
POINTS3D = {
    "frame": "int64", "strand": "str", "stripe": "int64",
    "x": "float64", "y": "float64", "z": "float64",
    "reprojection_error": "float64", "n_cameras": "int64", "status": "str",
    "cameras": "str",  # the cameras a point was triangulated from, comma-separated
}
#: Kind of a strand: captured (from stripes), densified (between neighbours, eq. 6), interior (eq. 7).
STRAND_KINDS = ("captured", "densified", "interior")

STRANDS = {
    "frame": "int64", "strand": "str", "node": "int64",
    "x": "float64", "y": "float64", "z": "float64", "kind": "str",
}
#: strand roots per frame, with the head motion (head frame -> world: p = R q + t) of that frame
ROOTS = {
    "frame": "int64", "strand": "str", "x": "float64", "y": "float64", "z": "float64",
    **{f"r{i}{j}": "float64" for i in range(3) for j in range(3)},
    "tx": "float64", "ty": "float64", "tz": "float64",
}
#: hair-card vertices: two per strand node (left, right edge), driven by joint = node
CARDS = {
    "frame": "int64", "strand": "str", "vertex": "int64", "joint": "int64",
    "x": "float64", "y": "float64", "z": "float64", "u": "float64", "v": "float64", "kind": "str",
}
#: the ranked list of 2D points most likely wrong (hairlab.review)
REVIEW = {
    "camera": "str", "frame": "int64", "strand": "str", "stripe": "int64", "x": "float64", "y": "float64",
    "score": "float64", "reason": "str", "reprojection_error": "float64", "jump": "float64",
    "spacing_error": "float64",
}
TRUTH3D = {
    "frame": "int64", "strand": "str", "stripe": "int64",
    "x": "float64", "y": "float64", "z": "float64",
}
TRUTH2D = {
    "camera": "str", "frame": "int64", "strand": "str", "stripe": "int64",
    "x": "float64", "y": "float64", "visible": "float64", "in_frame": "bool",
}


def _dtype(kind: str):
    return "str" if kind == "str" else np.dtype(kind)


def empty(schema: dict) -> pd.DataFrame:
    """An empty table with the columns and dtypes of `schema`."""
    return pd.DataFrame({c: pd.Series(dtype=_dtype(k)) for c, k in schema.items()})


def conform(df: pd.DataFrame, schema: dict) -> pd.DataFrame:
    """`df` with exactly the columns of `schema`, in order, cast to its dtypes.

    Extra columns are kept after the schema's columns (stages may add
    diagnostics); a missing column is a programming error.
    """
    missing = [c for c in schema if c not in df.columns]
    if missing:
        raise KeyError(f"table lacks columns {missing}")
    extra = [c for c in df.columns if c not in schema]
    out = df[list(schema) + extra].copy()
    for c, k in schema.items():
        if k == "str":
            out[c] = out[c].astype("str")
        else:
            out[c] = out[c].astype(k)
    return out.reset_index(drop=True)
