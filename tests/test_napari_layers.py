"""The plugin's layers in a real viewer: colour by strand (key C)."""

import numpy as np
import pytest

napari = pytest.importorskip("napari")


def test_key_c_colours_points_and_trajectories_by_strand_and_back(make_napari_viewer, ran_capture, tmp_path):
    from hairlab.plots import strand_rgb
    from hairlab.session import Session
    from napari_hairlab import _testing as T
    from napari_hairlab._controller import KEYS, controller_for
    from napari_hairlab._layers import layers_of, ui
    from napari_hairlab.convert import DYE_COLORS

    assert KEYS["toggle_colors"][0] == "C"
    viewer = make_napari_viewer()
    viewer.open(str(ran_capture["session"]), plugin="napari-hairlab")
    controller_for(viewer)
    strands = Session(ran_capture["session"]).config.hair.strands
    viewer.dims.set_current_step(0, 5)
    from napari_hairlab._layers import zoom_to_camera

    zoom_to_camera(viewer, "cam0")  # a camera filling the canvas: the screenshots show the points
    pts, tracks = layers_of(viewer)["points"], layers_of(viewer)["tracks"]
    dye_face = np.array(pts.face_color)
    dye_border = np.array(pts.border_color)
    viewer.screenshot(str(tmp_path / "by_dye.png"), canvas_only=True)
    T.key(viewer, "C")  # the real key, through napari's key bindings
    assert ui(viewer)["color_by"] == "strand"
    feats = pts.features
    face, border = np.array(pts.face_color), np.array(pts.border_color)
    want = strand_rgb(feats.strand.astype(str), strands)
    assert (face[:, 3] == 1).all()
    np.testing.assert_allclose(face[:, :3], want, atol=1e-6)
    np.testing.assert_array_equal(border, dye_border)  # dark outline, orange rings kept
    predicted = (feats.status == "predicted").to_numpy()
    symbols = np.array([str(getattr(s, "value", s)) for s in np.atleast_1d(pts.symbol)])
    assert predicted.any() and (symbols[predicted] == "cross").all()  # told apart by its shape
    assert tracks.color_by == "strand_level"
    # each trajectory's vertices in its strand's colour
    tcol = np.asarray(tracks.track_colors)
    assert len(tcol) == len(tracks.data)
    np.testing.assert_allclose(tcol[:, :3], strand_rgb(tracks.features.strand.astype(str), strands), atol=1e-3)
    viewer.screenshot(str(tmp_path / "by_strand.png"), canvas_only=True)
    T.key(viewer, "C")
    assert ui(viewer)["color_by"] == "dye" and tracks.color_by == "dye_level"
    np.testing.assert_array_equal(np.array(pts.face_color), dye_face)
    dyes = np.array([DYE_COLORS[d][:3] for d in ("red", "green", "blue")])
    np.testing.assert_allclose(np.asarray(tracks.track_colors)[:, :3], dyes[tracks.features.dye.to_numpy(int)],
                               atol=1e-3)
