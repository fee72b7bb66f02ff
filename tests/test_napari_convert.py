"""The plugin's pure converters, tested without a viewer."""

import numpy as np
import pandas as pd

from hairlab.tables import TRACKS2D
from napari_hairlab._reader import get_reader, read_session
from napari_hairlab.convert import points_to_tracks, tracks_to_points


def test_round_trip_swaps_axes_only_here():
    t = pd.DataFrame({"camera": ["a", "a", "b", "a"], "frame": [0, 1, 0, 2], "strand": ["s0", "s0", "s0", "s1"],
                      "stripe": [0, 0, 0, 3], "x": [10.5, 11.0, 3.0, np.nan], "y": [20.25, 21.0, 4.0, np.nan],
                      "status": ["labelled", "tracked", "labelled", "lost"], "confidence": [1.0, 0.8, 1.0, 0.0]})
    data, feats = tracks_to_points(t, "a")
    assert data.tolist() == [[0, 20.25, 10.5], [1, 21.0, 11.0]]  # (frame, y, x); the lost point is not drawn
    back = points_to_tracks(data, feats, "a")
    assert list(back.columns) == list(TRACKS2D)
    pd.testing.assert_frame_equal(back, t.iloc[:2].reset_index(drop=True).astype(back.dtypes.to_dict()))
    assert len(points_to_tracks(np.empty((0, 3)), feats.iloc[:0], "a")) == 0


def test_reader_gives_image_labels_and_points_per_camera(ran_capture, tmp_path):
    assert get_reader(str(tmp_path)) is None
    reader = get_reader(str(ran_capture["session"]))
    layers = reader(str(ran_capture["session"]))
    assert [kind for _, _, kind in layers] == ["image", "labels", "points"] * 8
    data, kwargs, _ = layers[2]
    assert data.shape[1] == 3 and len(kwargs["face_color"]) == len(data)
    assert kwargs["translate"] == layers[0][1]["translate"] == layers[1][1]["translate"]
    assert read_session(str(ran_capture["session"] / "hairlab.toml"))[2][0].shape == data.shape
