"""Editing the user's names and corrections one click at a time (hairlab.labels)."""

import numpy as np
import pandas as pd
import pytest

from hairlab.labels import add_correction, name_point, next_unnamed, snap_click, unname_point, unnamed
from hairlab.tables import CORRECTIONS, LABELS, empty

COLORS = {"s00": ["red", "green", "blue"], "s01": ["green", "red", "blue"]}


def _det(rows):
    return pd.DataFrame(rows, columns=["camera", "frame", "x", "y", "area", "color"])


def test_snap_takes_the_nearest_stripe_of_the_right_dye():
    det = _det([("c", 0, 10.0, 10.0, 50, "green"), ("c", 0, 14.0, 10.0, 50, "red"), ("c", 0, 30.0, 10.0, 50, "red")])
    assert snap_click(12.5, 10.0, det, color="red") == (14.0, 10.0, True)  # the green one is nearer, wrong dye
    assert snap_click(12.5, 10.0, det, color="green") == (10.0, 10.0, True)
    assert snap_click(60.0, 10.0, det, color="red", tolerance=12) == (60.0, 10.0, False)  # too far: kept
    assert snap_click(1.0, 2.0, det.iloc[:0], color="red") == (1.0, 2.0, False)
    with pytest.raises(ValueError, match="tolerance"):
        snap_click(0, 0, det, color="red", tolerance=-1)


def test_naming_replaces_and_lists_what_is_left():
    lab = name_point(empty(LABELS), camera="cam0", frame=0, strand="s00", stripe=1, x=1.0, y=2.0)
    lab = name_point(lab, camera="cam1", frame=0, strand="s00", stripe=1, x=5.0, y=6.0)
    lab = name_point(lab, camera="cam0", frame=0, strand="s00", stripe=1, x=3.0, y=4.0)  # moved, not doubled
    assert list(lab.columns) == list(LABELS) and len(lab) == 2
    assert lab[lab.camera == "cam0"][["x", "y"]].values.tolist() == [[3.0, 4.0]]
    assert unnamed(lab, COLORS, "cam0") == [("s00", 0), ("s00", 2), ("s01", 0), ("s01", 1), ("s01", 2)]
    assert next_unnamed(lab, COLORS, "cam0", after=("s00", 0)) == ("s00", 2)
    assert next_unnamed(lab, COLORS, "cam0", after=("s01", 2)) == ("s00", 0)  # wraps round
    lab = unname_point(lab, camera="cam0", strand="s00", stripe=1)
    assert len(lab) == 1 and len(unnamed(lab, COLORS, "cam0")) == 6
    full = empty(LABELS)
    for s, dyes in COLORS.items():
        for j in range(len(dyes)):
            full = name_point(full, camera="cam2", frame=0, strand=s, stripe=j, x=0, y=0)
    assert next_unnamed(full, COLORS, "cam2") is None and unnamed(empty(LABELS), COLORS, "x")[0] == ("s00", 0)


def test_corrections_are_kept_and_the_latest_of_one_point_wins():
    c = add_correction(empty(CORRECTIONS), camera="cam0", frame=3, strand="s00", stripe=1, x=1.0, y=2.0)
    c = add_correction(c, camera="cam1", frame=3, strand="s00", stripe=1, lost=True)
    c = add_correction(c, camera="cam0", frame=3, strand="s00", stripe=1, x=7.0, y=8.0)
    assert list(c.columns) == list(CORRECTIONS) and len(c) == 2
    assert c[c.camera == "cam0"][["x", "y"]].values.tolist() == [[7.0, 8.0]]
    lost = c[c.camera == "cam1"].iloc[0]
    assert lost.lost and np.isnan(lost.x)
    with pytest.raises(ValueError, match="needs a position"):
        add_correction(c, camera="cam0", frame=1, strand="s00", stripe=0)
