import numpy as np
import pandas as pd
import pytest

from hairlab.config import HairConfig, StrandsConfig
from hairlab.export import gltf_skinned_positions, read_usd_summary, write_gltf, write_strands_csv, write_usd
from hairlab.strands import build_cards, build_strands, head_center
from hairlab.synth import SynthOptions, simulate


@pytest.fixture(scope="module")
def model():
    cap = simulate(SynthOptions(frames=8, size=(320, 180), cameras=2, seed=2))
    P = cap.stripe_points
    F, S, J, _ = P.shape
    pts = pd.DataFrame({
        "frame": np.repeat(np.arange(F), S * J), "strand": np.tile(np.repeat(cap.strand_names, J), F),
        "stripe": np.tile(np.arange(J), F * S), "x": P[..., 0].ravel(), "y": P[..., 1].ravel(),
        "z": P[..., 2].ravel(), "reprojection_error": 0.3, "n_cameras": 3, "status": "measured", "cameras": "a,b",
    })
    hair = HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors, stripes_per_strand=J)
    options = StrandsConfig(root_offset=0.03, nodes=12, densify=2, layers=1, card_width=0.02, card_taper=0.5)
    strands, _, roots = build_strands(pts, hair=hair, options=options, return_parts=True)
    centers = head_center(roots)
    return strands, centers, build_cards(strands, centers, options=options)


def test_usd_reads_back_with_one_sample_per_frame(model, tmp_path):
    from pxr import Usd, UsdGeom

    strands, _, cards = model
    path = write_usd(tmp_path / "hair.usda", strands, cards, fps=29.97)
    info = read_usd_summary(path)
    assert info["timeCodesPerSecond"] == pytest.approx(29.97) and info["metersPerUnit"] == 1.0
    assert info["upAxis"] == "Z"
    assert info["prims"]["Captured"] == {"curves": 13, "samples": 8}
    assert info["prims"]["Densified"] == {"curves": 24, "samples": 8}
    assert info["prims"]["Interior"] == {"curves": 37, "samples": 8}
    assert info["prims"]["Cards"] == {"faces": (13 + 24 + 37) * 11, "samples": 8}
    stage = Usd.Stage.Open(str(path))
    curves = UsdGeom.BasisCurves(stage.GetPrimAtPath("/Hair/Captured"))
    p3 = np.array(curves.GetPointsAttr().Get(3))
    want = strands[(strands.kind == "captured") & (strands.frame == 3)].sort_values(["strand", "node"])
    np.testing.assert_allclose(p3, want[["x", "y", "z"]].to_numpy(), atol=1e-6)
    assert list(curves.GetPrim().GetAttribute("hairlab:strands").Get())[:2] == ["s00", "s01"]
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == 7
    # binary crate too
    assert read_usd_summary(write_usd(tmp_path / "hair.usdc", strands, None, fps=25.0))["prims"]["Captured"]["curves"] == 13


def test_gltf_skinning_reproduces_the_cards(model, tmp_path):
    import pygltflib

    strands, centers, cards = model
    path = write_gltf(tmp_path / "hair.glb", strands, centers, fps=29.97, width=0.02, taper=0.5)
    g = pygltflib.GLTF2().load(str(path))
    S = strands.strand.nunique()
    assert len(g.skins[0].joints) == S * 12 and len(g.animations[0].channels) == 2 * S * 12
    for k in (0, 4, 7):
        got = gltf_skinned_positions(path, k)
        want = cards[cards.frame == k].sort_values(["strand", "vertex"])[["x", "y", "z"]].to_numpy()
        assert np.abs(got - want).max() < 1e-5  # float32 storage


def test_writers_are_atomic_and_check_their_input(model, tmp_path):
    strands, centers, cards = model
    target = tmp_path / "hair.usda"
    target.write_text("previous result")
    with pytest.raises(ValueError, match="fps"):
        write_usd(target, strands, cards, fps=0)
    assert target.read_text() == "previous result"
    with pytest.raises(ValueError, match=r"\.glb"):
        write_gltf(tmp_path / "hair.gltf", strands, centers, fps=30)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hair.usda"]  # no temporary left behind
    csv = write_strands_csv(tmp_path / "strands.csv", strands)
    back = pd.read_csv(csv)
    assert list(back.columns) == ["frame", "strand", "node", "x", "y", "z", "kind"] and len(back) == len(strands)
