"""The plugin's pure converters, tested without a viewer."""

import numpy as np
import pandas as pd

from hairlab.tables import LABELS, TRACKS2D, conform
from napari_hairlab._reader import get_reader, read_session
from napari_hairlab.convert import (DYE_COLORS, labels_to_points, point_colors, points_to_labels, points_to_tracks,
                                    tracks_layer_to_tracks, tracks_to_points, tracks_to_tracks_layer)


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
    assert [kind for _, _, kind in layers] == ["image", "labels", "points", "points", "tracks"] * 8
    assert [kw["name"] for _, kw, _ in layers[:5]] == ["cam0", "cam0 stripes", "cam0 labels", "cam0 points",
                                                       "cam0 tracks"]
    data, kwargs, _ = layers[3]
    assert data.shape[1] == 3 and len(kwargs["face_color"]) == len(data)
    assert kwargs["translate"] == layers[0][1]["translate"] == layers[1][1]["translate"]
    assert read_session(str(ran_capture["session"] / "hairlab.toml"))[3][0].shape == data.shape


def test_labels_and_tracks_round_trip():
    lab = pd.DataFrame({"camera": ["a", "b", "a"], "frame": [0, 0, 0], "strand": ["s1", "s0", "s0"],
                        "stripe": [2, 0, 1], "x": [5.5, 1.0, 7.25], "y": [9.0, 2.0, 3.5]})
    data, feats = labels_to_points(lab, "a")
    assert data.tolist() == [[0, 9.0, 5.5], [0, 3.5, 7.25]]
    pd.testing.assert_frame_equal(points_to_labels(data, feats, "a"),
                                  conform(lab[lab.camera == "a"], LABELS))
    assert len(points_to_labels(*labels_to_points(lab, "zz"), "zz")) == 0

    t = pd.DataFrame({"camera": "a", "frame": [1, 0, 0, 1], "strand": ["s0", "s0", "s1", "s1"],
                      "stripe": [0, 0, 0, 0], "x": [1.0, 2.0, 3.0, np.nan], "y": [4.0, 5.0, 6.0, np.nan],
                      "status": ["tracked", "labelled", "labelled", "lost"], "confidence": [0.9, 1, 1, 0]})
    order = [("s0", 0), ("s1", 0)]
    tdata, tfeats = tracks_to_tracks_layer(t, "a", order)
    assert tdata.tolist() == [[0, 0, 5.0, 2.0], [0, 1, 4.0, 1.0], [1, 0, 6.0, 3.0]]  # (id, frame, y, x)
    back = tracks_layer_to_tracks(tdata, tfeats, "a")
    want = conform(t.iloc[[1, 0, 2]], TRACKS2D)
    pd.testing.assert_frame_equal(back, want)


def test_point_colours_say_who_put_it_there():
    colors = {"s0": ["red", "green", "blue", "red"]}
    f = pd.DataFrame({"strand": "s0", "stripe": [0, 1, 2, 3], "status": ["labelled", "tracked", "predicted", "tracked"],
                      "confidence": [1.0, 0.9, 0.0, 0.1]})
    face, border = point_colors(f, colors)
    np.testing.assert_allclose(face[0], DYE_COLORS["red"])
    assert face[2, 3] == 0 and face[[0, 1, 3], 3].min() == 1  # predicted: hollow
    np.testing.assert_allclose(border[3], (1.0, 0.9, 0.0, 1.0))  # low confidence: a yellow ring
    np.testing.assert_allclose(border[0], (1, 1, 1, 1))  # the user's: white
    np.testing.assert_allclose(border[1], DYE_COLORS["green"])


def test_writer_gives_hairlab_csv(tmp_path):
    from hairlab.io import read_csv
    from napari_hairlab._writer import write_points

    data = np.array([[0, 9.0, 5.5], [0, 3.5, 7.25]])
    feats = pd.DataFrame({"strand": ["s1", "s0"], "stripe": [2, 1]})
    out = write_points(str(tmp_path / "cam0_labels.csv"), data, {"metadata": {"camera": "cam0", "kind": "labels"},
                                                                 "features": feats})
    back = read_csv(out[0], list(LABELS))
    assert back.camera.tolist() == ["cam0", "cam0"] and back.x.tolist() == [5.5, 7.25] and back.y.tolist() == [9, 3.5]
    tracked = feats.assign(status=["tracked", "corrected"], confidence=[0.5, 1.0])
    out = write_points(str(tmp_path / "cam0_points.csv"), data, {"metadata": {"camera": "cam0", "kind": "points"},
                                                                 "features": tracked})
    assert read_csv(out[0], list(TRACKS2D)).status.tolist() == ["tracked", "corrected"]
    import pytest

    with pytest.raises(ValueError, match="only points layers of a hairlab session"):
        write_points(str(tmp_path / "x.csv"), data, {"metadata": {}, "features": pd.DataFrame()})
