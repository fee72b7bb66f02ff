"""The plugin's pure converters, tested without a viewer."""

import numpy as np
import pandas as pd
import pytest

from hairlab.tables import LABELS, TRACKS2D, conform
from napari_hairlab._reader import get_reader, read_session
from napari_hairlab.convert import (
    DYE_COLORS,
    Layout,
    labels_to_points,
    place_labels,
    point_colors,
    point_symbols,
    points_to_labels,
    points_to_tracks,
    strand_codes,
    strand_face_colors,
    strand_palette,
    thin_labels,
    tracks_layer_to_tracks,
    tracks_to_points,
    tracks_to_tracks_layer,
)

LAYOUT = Layout.grid(["a", "b", "c"], [(100, 200)] * 3, columns=2)


def test_layout_places_cameras_in_a_grid_and_finds_them_again():
    assert LAYOUT.offsets.tolist() == [[0, 0], [0, 208], [104, 0]]  # 4 % gaps, rounded up to 8 px
    assert LAYOUT.shape == (204, 408)
    cam, x, y = LAYOUT.locate([50.0, 50.0, 150.0, 102.0, -1.0], [10.0, 250.0, 199.5, 10.0, 0.0])
    assert cam.tolist() == [0, 1, 2, -1, -1]  # -1: the gap between rows, and outside
    np.testing.assert_allclose(x[:3], [10.0, 42.0, 199.5])
    np.testing.assert_allclose(y[:3], [50.0, 50.0, 46.0])
    r, c = LAYOUT.to_mosaic(["b", "c"], [42.0, 199.5], [50.0, 46.0])
    assert r.tolist() == [50.0, 150.0] and c.tolist() == [250.0, 199.5]
    back = Layout.from_dict(LAYOUT.to_dict())
    assert back.cameras == LAYOUT.cameras and (back.offsets == LAYOUT.offsets).all()


def test_round_trip_swaps_axes_and_cameras_only_here():
    t = pd.DataFrame({"camera": ["a", "a", "b", "a"], "frame": [0, 1, 0, 2], "strand": ["s0", "s0", "s0", "s1"],
                      "stripe": [0, 0, 0, 3], "x": [10.5, 11.0, 3.0, np.nan], "y": [20.25, 21.0, 4.0, np.nan],
                      "status": ["labelled", "tracked", "labelled", "lost"], "confidence": [1.0, 0.8, 1.0, 0.0]})
    data, feats = tracks_to_points(t, LAYOUT)
    # (frame, row, col) in the mosaic; camera b sits 208 px to the right; the lost point is not drawn
    assert data.tolist() == [[0, 20.25, 10.5], [1, 21.0, 11.0], [0, 4.0, 211.0]]
    back = points_to_tracks(data, feats, LAYOUT)
    assert list(back.columns) == list(TRACKS2D)
    pd.testing.assert_frame_equal(back, conform(t.iloc[:3], TRACKS2D))
    assert len(points_to_tracks(np.empty((0, 3)), feats.iloc[:0], LAYOUT)) == 0


def test_labels_and_tracks_round_trip():
    lab = pd.DataFrame({"camera": ["a", "b", "a", "c"], "frame": [0, 0, 0, 0], "strand": ["s1", "s0", "s0", "s0"],
                        "stripe": [2, 0, 1, 1], "x": [5.5, 1.0, 7.25, np.nan], "y": [9.0, 2.0, 3.5, np.nan]})
    data, feats = labels_to_points(lab, LAYOUT)
    assert data.tolist() == [[0, 9.0, 5.5], [0, 2.0, 209.0], [0, 3.5, 7.25]]  # no position: not drawn
    pd.testing.assert_frame_equal(points_to_labels(data, feats, LAYOUT), conform(lab.iloc[:3], LABELS))
    assert len(points_to_labels(*labels_to_points(lab.iloc[:0], LAYOUT), LAYOUT)) == 0

    t = pd.DataFrame({"camera": ["a", "a", "a", "a", "b"], "frame": [1, 0, 0, 1, 0],
                      "strand": ["s0", "s0", "s1", "s1", "s0"], "stripe": 0, "x": [1.0, 2.0, 3.0, np.nan, 4.0],
                      "y": [4.0, 5.0, 6.0, np.nan, 7.0],
                      "status": ["tracked", "labelled", "labelled", "lost", "tracked"],
                      "confidence": [0.9, 1, 1, 0, 0.7]})
    order = [("s0", 0), ("s1", 0)]
    tdata, tfeats = tracks_to_tracks_layer(t, LAYOUT, order)
    # (track id, frame, row, col): ids count cameras x points
    assert tdata.tolist() == [[0, 0, 5.0, 2.0], [0, 1, 4.0, 1.0], [1, 0, 6.0, 3.0], [2, 0, 7.0, 212.0]]
    pd.testing.assert_frame_equal(tracks_layer_to_tracks(tdata, tfeats, LAYOUT),
                                  conform(t.iloc[[1, 0, 2, 4]], TRACKS2D))


def test_marks_show_on_their_own_dye_and_say_who_put_them_there():
    colors = {"s0": ["red", "green", "blue", "red"]}
    f = pd.DataFrame({"strand": "s0", "stripe": [0, 1, 2, 3], "status": ["labelled", "tracked", "predicted", "tracked"],
                      "confidence": [1.0, 0.9, 0.0, 0.1]})
    face, border = point_colors(f, colors)
    np.testing.assert_allclose(face[0], DYE_COLORS["red"])
    assert face[:, 3].min() == 1  # every point filled with its dye; a predicted one is a cross (point_symbols)
    np.testing.assert_allclose(border[3], (1.0, 0.55, 0.0, 1.0))  # low confidence: an orange ring
    for i in (0, 1, 2):  # a dark outline, unlike any dye and the white backdrop
        assert border[i, :3].max() < 0.1 and np.abs(border[i] - face[i])[:3].max() > 0.75
    # the user's: a diamond; no detection: a cross, told apart by its shape on any dye
    assert point_symbols(f).tolist() == ["diamond", "disc", "cross", "disc"]


def test_colour_by_strand_is_the_3d_views_palette_and_keeps_the_marks():
    from hairlab.plots import strand_rgb

    colors = {"s2": ["red"] * 2, "s0": ["green"] * 2, "s1": ["blue"] * 2}  # [hair] strands order: s2, s0, s1
    f = pd.DataFrame({"strand": ["s2", "s0", "s1", "s0", "s1", "s2"], "stripe": [0, 0, 1, 1, 0, 1],
                      "status": ["tracked", "tracked", "predicted", "tracked", "labelled", "corrected"],
                      "confidence": [1.0, 0.9, 0.0, 0.1, 1.0, 1.0]})
    face, border = point_colors(f, colors, color_by="strand")
    want = strand_rgb(f.strand, list(colors))
    np.testing.assert_allclose(face[:, :3], want)  # the colour hairlab view --color-by strand gives
    np.testing.assert_allclose(strand_face_colors(f, colors)[:, :3], want)
    # neighbours round the head apart, one colour per strand whatever its dyes
    rgb = strand_rgb(list(colors), list(colors))
    assert np.abs(rgb[1:] - rgb[:-1]).max(axis=1).min() > 0.3
    assert (face[0] == face[5]).all() and np.abs(face[0] - face[1]).max() > 0.3
    # the marks as by dye: dark outline, orange low confidence, a cross where predicted, diamonds
    assert face[:, 3].min() == 1
    np.testing.assert_allclose(border[3], (1.0, 0.55, 0.0, 1.0))
    for i in (0, 1, 2, 4, 5):
        assert border[i, :3].max() < 0.1
    assert point_symbols(f).tolist() == ["disc", "disc", "cross", "disc", "diamond", "diamond"]
    by_dye = point_colors(f, colors)
    np.testing.assert_allclose(by_dye[0][0], DYE_COLORS["red"])
    with pytest.raises(ValueError, match="color_by"):
        point_colors(f, colors, color_by="nope")
    assert strand_codes(f, colors).tolist() == [0, 1, 2, 1, 2, 0]
    assert strand_codes(f.assign(strand=["zz", "s0", "s1", "s0", "s1", "s2"]), colors)[0] == 3  # unknown: after
    # the trajectories' step map: each code's level lands in its strand's colour (napari maps levels as they are)
    codes = strand_codes(f, colors)
    cmap, controls, levels = strand_palette(colors, codes)
    assert len(controls) == len(cmap) + 1 and levels.min() >= 0 and levels.max() <= 1
    got = cmap[np.minimum(np.searchsorted(controls, levels, side="right") - 1, len(cmap) - 1)]
    np.testing.assert_allclose(got[:, :3], strand_rgb(f.strand, list(colors)))
    from napari.utils.colormaps import Colormap  # the map napari builds from them agrees

    np.testing.assert_allclose(Colormap(cmap, interpolation="zero", controls=controls).map(levels)[:, :3],
                               got[:, :3], atol=1e-6)
    assert strand_face_colors(f.iloc[:0], colors).shape == (0, 4)


def test_names_are_thinned_so_none_overlap():
    rng = np.random.default_rng(0)
    rows, cols = rng.uniform(0, 300, 400), rng.uniform(0, 300, 400)
    pri = rng.uniform(0, 1, 400)
    pri[7] = 10.0
    keep = thin_labels(rows, cols, pri, width=40.0, height=12.0)
    assert keep[7]  # the most important is always drawn
    r, c = rows[keep], cols[keep]
    overlap = (np.abs(r[:, None] - r[None]) < 12.0) & (np.abs(c[:, None] - c[None]) < 40.0)
    assert overlap.sum() == keep.sum()  # only with themselves
    assert keep.sum() >= 0.8 * (300 / 40) * (300 / 12) / 2  # and the canvas is not left empty
    assert thin_labels(rows, cols, pri, width=0.01, height=0.01).all()  # far apart at a high zoom: every name
    assert not thin_labels(np.zeros(0), np.zeros(0), np.zeros(0), width=1.0, height=1.0).size


def test_thinning_is_the_plain_greedy_pass_by_priority():
    def greedy(rows, cols, pri, w, h):  # the definition, in O(N^2)
        keep = np.zeros(len(rows), bool)
        for i in np.argsort(-pri, kind="stable"):
            k = np.flatnonzero(keep)
            keep[i] = not ((np.abs(rows[k] - rows[i]) < h) & (np.abs(cols[k] - cols[i]) < w)).any()
        return keep

    rng = np.random.default_rng(3)
    for _ in range(60):
        n = int(rng.integers(1, 250))
        rows, cols = rng.uniform(0, 400, n), rng.uniform(0, 700, n)
        pri = rng.integers(0, 4, n).astype(float)  # many ties: the stable order decides
        w, h = rng.uniform(4, 90), rng.uniform(3, 30)
        assert (thin_labels(rows, cols, pri, width=w, height=h) == greedy(rows, cols, pri, w, h)).all()


def test_names_move_to_a_side_where_they_cover_no_other_point():
    # boxes 40 x 12 centred above right of their points, or above left, below right, below left
    offsets = [(-8.0, 22.0), (-8.0, -22.0), (8.0, 22.0), (8.0, -22.0)]
    rows, cols = np.array([100.0, 92.0, 300.0]), np.array([100.0, 125.0, 300.0])  # point 1 sits in 0's first place
    keep, where = place_labels(rows, cols, np.array([2.0, 1.0, 0.0]), width=40.0, height=12.0, offsets=offsets,
                               clearance=3.0)
    assert keep.all()
    assert where[0] != 0 and where[2] == 0  # 0 goes elsewhere; 2, alone, stays above right
    boxes = np.c_[rows + np.take(offsets, where, axis=0)[:, 0], cols + np.take(offsets, where, axis=0)[:, 1]]
    for i, (y, x) in enumerate(boxes):  # no box over another point, nor over another box
        others = np.arange(3) != i
        assert not ((np.abs(rows[others] - y) < 6 + 3) & (np.abs(cols[others] - x) < 20 + 3)).any()
        assert not ((np.abs(boxes[others, 0] - y) < 12) & (np.abs(boxes[others, 1] - x) < 40)).any()
    # with no room on any side, a name still goes where no other name is (above right)
    rng = np.random.default_rng(1)
    r, c = rng.uniform(0, 60, 300), rng.uniform(0, 200, 300)  # denser than the boxes
    k2, w2 = place_labels(r, c, rng.uniform(0, 1, 300), width=40.0, height=12.0, offsets=offsets, clearance=3.0)
    assert k2.any() and (w2[k2] == 0).all()
    # no offsets, no clearance: the thinning
    k3, _ = place_labels(r, c, np.zeros(300), width=40.0, height=12.0)
    assert (k3 == thin_labels(r, c, np.zeros(300), width=40.0, height=12.0)).all()


def test_reader_gives_one_layer_per_kind_for_all_cameras(ran_capture, tmp_path):
    from napari_hairlab._lazy import Mosaic

    assert get_reader(str(tmp_path)) is None
    layers = get_reader(str(ran_capture["session"]))(str(ran_capture["session"]))
    assert [kw["name"] for _, kw, _ in layers] == ["cameras", "stripes", "tracks", "names", "points"]
    assert [kind for _, _, kind in layers] == ["image", "labels", "tracks", "points", "points"]
    image = layers[0][0]  # a pyramid of lazy mosaics, so napari reads only what is on screen
    assert layers[0][1]["multiscale"] and [m.factor for m in image] == [1, 2]  # full size and the preview
    assert all(isinstance(level, Mosaic) for level in image)
    data, kwargs, _ = layers[4]
    assert data.shape[1] == 3 and len(kwargs["face_color"]) == len(data)
    assert set(kwargs["features"].camera) == set(layers[0][1]["metadata"]["layout"]["cameras"])
    assert read_session(str(ran_capture["session"] / "hairlab.toml"))[4][0].shape == data.shape


def test_writer_gives_hairlab_csv(tmp_path):
    from hairlab.io import read_csv
    from napari_hairlab._writer import write_points

    data = np.array([[0, 9.0, 5.5], [0, 3.5, 215.25]])
    feats = pd.DataFrame({"camera": ["a", "b"], "strand": ["s1", "s0"], "stripe": [2, 1]})
    meta = {"layout": LAYOUT.to_dict()}
    out = write_points(str(tmp_path / "names.csv"), data, {"metadata": {**meta, "kind": "names"}, "features": feats})
    back = read_csv(out[0], list(LABELS))
    assert back.camera.tolist() == ["a", "b"] and back.x.tolist() == [5.5, 7.25] and back.y.tolist() == [9, 3.5]
    tracked = feats.assign(status=["tracked", "corrected"], confidence=[0.5, 1.0])
    out = write_points(str(tmp_path / "points.csv"), data, {"metadata": {**meta, "kind": "points"},
                                                            "features": tracked})
    assert read_csv(out[0], list(TRACKS2D)).status.tolist() == ["tracked", "corrected"]
    with pytest.raises(ValueError, match="only points layers of a hairlab session"):
        write_points(str(tmp_path / "x.csv"), data, {"metadata": {}, "features": pd.DataFrame()})
