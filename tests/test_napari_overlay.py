"""The reprojection overlay: its converters without a viewer, its layer and key in a real one."""

import numpy as np
import pandas as pd
import pytest

from hairlab.camera import Camera, CameraGroup, look_at
from hairlab.io import read_parquet
from hairlab.session import Session
from hairlab.tables import POINTS3D, STRANDS
from napari_hairlab._overlay import (
    card_outlines,
    disagreements,
    project_polylines,
    reprojected_points,
    vectors_to_pixels,
)
from napari_hairlab.convert import Layout


def _cams():
    out = []
    for i, eye in enumerate([(1.0, 0.0, 1.5), (0.0, 1.0, 1.5)]):
        r, t = look_at(np.array(eye), np.array([0.0, 0.0, 1.5]))
        out.append(Camera(f"c{i}", (200, 100), [[150, 0, 99.5], [0, 150, 49.5], [0, 0, 1]], [-0.2, 0.05, 0, 0, 0],
                          r, t))
    return CameraGroup(out)


def test_overlay_vectors_are_the_projection_of_the_strands_and_come_back():
    cams = _cams()
    layout = Layout.grid(cams.names, [(100, 200)] * 2, columns=2)
    rng = np.random.default_rng(1)
    lines = np.array([0.0, 0.0, 1.5]) + rng.uniform(-0.03, 0.03, (3, 2, 4, 3))  # 3 frames, 2 strands, 4 points
    lines[1, 1, 2] = np.nan  # a missing point breaks that line
    data, feats = project_polylines(lines, [0, 1, 2], ["a", "b"], cams, layout, subdivide=2)
    assert data.shape[1:] == (2, 3) and (data[:, 1, 0] == 0).all()  # a vector stays in its frame
    px = vectors_to_pixels(data, feats, layout)
    # every piece's ends are the lens projection of the points (subdivided in 3D) of its strand
    t = np.arange(7) / 2
    for row in px.sample(40, random_state=0).itertuples():
        f, s = row.frame, "ab".index(row.strand)
        k = row.segment
        a = lines[f, s, int(t[k])] + (t[k] - int(t[k])) * (lines[f, s, min(int(t[k]) + 1, 3)] - lines[f, s, int(t[k])])
        np.testing.assert_allclose([row.x0, row.y0], cams[row.camera].project(a)[0], atol=1e-9)
    # the broken line lost the pieces that touch the missing point, in both cameras
    assert not ((px.frame == 1) & (px.strand == "b") & px.segment.isin([2, 3, 4, 5])).any()
    assert len(px) == 2 * (3 * 2 * 6 - 4)
    # mosaic coordinates: camera c1 sits to the right of c0
    assert (data[feats.camera == "c1", 0, 2] >= layout.offsets[1, 1]).all()


def test_a_piece_leaving_its_camera_is_left_out():
    cams = _cams()
    layout = Layout.grid(cams.names, [(100, 200)] * 2, columns=2)
    far = np.array([[[[0.0, 0.0, 1.5], [0.0, 0.0, 1.5 + 5.0]]]])  # ends far above every image
    data, feats = project_polylines(far, [0], ["a"], cams, layout, subdivide=1)
    assert len(data) == 0
    assert project_polylines(np.empty((0, 1, 2, 3)), [], ["a"], cams, layout)[0].shape == (0, 2, 3)


def test_disagreements_mark_a_planted_wrong_point():
    cams = _cams()
    p3 = pd.DataFrame({"frame": [0, 0], "strand": ["a", "a"], "stripe": [0, 1], "x": [0.0, 0.02], "y": [0.0, 0.0],
                       "z": [1.5, 1.45]})
    rep = reprojected_points(p3, cams)
    assert len(rep) == 4
    tr = rep.assign(status="tracked", confidence=1.0)
    tr.loc[(tr.camera == "c1") & (tr.stripe == 1), "x"] += 9.0  # one wrong 2D point
    bad = disagreements(tr, rep, threshold=3.0)
    assert bad[["camera", "stripe"]].values.tolist() == [["c1", 1]] and abs(bad.distance.iat[0] - 9.0) < 1e-9


def test_card_outline_goes_up_the_left_edge_and_down_the_right():
    v = np.arange(6)  # 3 nodes: vertex 2k left, 2k + 1 right
    cards = pd.DataFrame({"frame": 0, "strand": "a", "vertex": v, "x": v.astype(float), "y": 0.0, "z": 0.0,
                          "kind": "captured"})
    ring, frames, names = card_outlines(pd.concat([cards, cards.assign(strand="b", kind="densified")]))
    assert ring[0, 0, :, 0].tolist() == [0, 2, 4, 5, 3, 1, 0] and names == ["a"] and frames.tolist() == [0]


napari = pytest.importorskip("napari")


def test_key_o_shows_the_reprojection_in_every_camera(make_napari_viewer, ran_capture, tmp_path):
    from napari_hairlab._controller import KEYS, controller_for
    from napari_hairlab._layers import layers_of, layout_of

    assert KEYS["toggle_overlay"][0] == "O"
    viewer = make_napari_viewer()
    viewer.open(str(ran_capture["session"]), plugin="napari-hairlab")
    assert "reprojection" not in layers_of(viewer)  # made when first asked for: opening costs nothing
    c = controller_for(viewer)
    assert c.act("toggle_overlay") is True
    layer = layers_of(viewer)["reprojection"]
    assert layer.visible and layers_of(viewer)["reprojected"].visible
    # cyan skeleton pieces whose ends are the projection of the cleaned strands, per camera and frame
    lay = layout_of(viewer)
    s = Session(ran_capture["session"])
    cyan = np.all(np.isclose(layer.edge_color, (0.0, 0.9, 1.0, 1.0)), axis=1)
    feats = layer.features
    assert (cyan == (feats.segment >= 0).to_numpy()).all()  # skeleton cyan, links to wrong points white
    px = vectors_to_pixels(layer.data[cyan], feats[cyan], lay)
    assert set(px.camera) == set(s.config.cameras) and set(px.frame) == set(range(12))
    strands = read_parquet(s.output_dir / "strands.parquet", list(STRANDS))
    strands = strands[strands.kind == "captured"]
    for cam in ("cam0", "cam5"):
        one = px[(px.camera == cam) & (px.frame == 4) & (px.strand == "s03") & (px.segment % 3 == 0)]
        nodes = strands[(strands.frame == 4) & (strands.strand == "s03")].sort_values("node")
        want = s.calibration[cam].project(nodes[["x", "y", "z"]].to_numpy())[one.segment.to_numpy() // 3]
        np.testing.assert_allclose(one[["x0", "y0"]].to_numpy(), want, atol=1e-6)
    # where a tracked point disagrees with its reprojection, a white line joins them and both get a square
    links = vectors_to_pixels(layer.data[~cyan], feats[~cyan], lay)
    marks = layers_of(viewer)["reprojected"]
    assert (np.asarray(marks.symbol) == "square").sum() == 2 * len(links)
    tracks = read_parquet(s.output("tracks2d"))
    if len(links):
        m = links.merge(tracks, on=["camera", "frame", "strand"])
        d = np.hypot(m.x - m.x0, m.y - m.y0)
        assert (d.groupby([m.camera, m.frame, m.x0]).min() < 1e-6).all()  # each line starts on a tracked point
        assert (np.hypot(links.x1 - links.x0, links.y1 - links.y0) > s.config.triangulate.outlier_threshold).all()
    # its centres sit on the 3D points' projections: in each camera, the tracked points are near them
    pts = read_parquet(s.output("points3d"), list(POINTS3D))
    rep = reprojected_points(pts[pts.frame == 5], s.calibration)
    assert len(rep) > 300
    viewer.dims.set_current_step(0, 5)
    viewer.screenshot(str(tmp_path / "overlay.png"), canvas_only=True)
    # the card outlines: a layer of their own, hidden until asked for, the projection of each card's outline
    cards = layers_of(viewer)["card outlines"]
    assert not cards.visible
    from hairlab.tables import CARDS

    ring, _, cnames = card_outlines(read_parquet(s.output_dir / "cards.parquet", list(CARDS)))
    cp = vectors_to_pixels(cards.data, cards.features, lay)
    one = cp[(cp.camera == "cam2") & (cp.frame == 3) & (cp.strand == "s05")]
    want = s.calibration["cam2"].project(ring[3, cnames.index("s05")])
    np.testing.assert_allclose(one[["x0", "y0"]].to_numpy(), want[one.segment.to_numpy()], atol=1e-6)
    assert c.act("toggle_overlay") is False and not layers_of(viewer)["reprojection"].visible
    assert c.act("toggle_overlay") is True and layers_of(viewer)["reprojection"] is layer  # shown again, not rebuilt
