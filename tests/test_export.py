import numpy as np
import pandas as pd
import pytest

from hairlab.config import HairConfig, StrandsConfig
from hairlab.export import gltf_skinned_positions, read_usd_summary, write_gltf, write_strands_csv, write_usd
from hairlab.strands import build_cards, build_strands, head_center
from hairlab.synth import SynthOptions, simulate, truth_points3d


@pytest.fixture(scope="module")
def model():
    cap = simulate(SynthOptions(frames=8, size=(320, 180), cameras=2, seed=2))
    J = cap.stripe_points.shape[2]
    # the truth as if triangulated: every stripe measured
    pts = truth_points3d(cap).assign(reprojection_error=0.3, n_cameras=3, status="measured", cameras="a,b")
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
    usdc = read_usd_summary(write_usd(tmp_path / "hair.usdc", strands, None, fps=25.0))
    assert usdc["prims"]["Captured"]["curves"] == 13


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


def test_usd_curves_reach_root_and_tip_by_the_schema(model, tmp_path):
    """Evaluated as the BasisCurves schema defines it, every curve starts at its root and ends at its tip."""
    from pxr import Usd, UsdGeom

    from hairlab.export import evaluate_basis_curve

    strands, _, cards = model
    stage = Usd.Stage.Open(str(write_usd(tmp_path / "hair.usda", strands, cards, fps=30.0, curve_width=0.002,
                                         taper=0.5)))
    worst = {}
    for kind in ("captured", "densified", "interior"):
        c = UsdGeom.BasisCurves(stage.GetPrimAtPath(f"/Hair/{kind.capitalize()}"))
        basis, wrap = str(c.GetBasisAttr().Get()), str(c.GetWrapAttr().Get())
        assert (basis, wrap) == ("catmullRom", "pinned")
        counts = np.array(c.GetCurveVertexCountsAttr().Get())
        widths = np.array(c.GetWidthsAttr().Get())
        assert c.GetWidthsInterpolation() == "vertex" and len(widths) == counts.sum()
        np.testing.assert_allclose(widths[:12], 0.002 * (1 - 0.5 * np.linspace(0, 1, 12)), rtol=1e-6)
        for f in (0, 5):
            pts = np.array(c.GetPointsAttr().Get(f), dtype=float).reshape(len(counts), 12, 3)
            want = strands[(strands.kind == kind) & (strands.frame == f)].sort_values(["strand", "node"])
            want = want[["x", "y", "z"]].to_numpy().reshape(len(counts), 12, 3)
            for p, w in zip(pts, want):
                ev = evaluate_basis_curve(p, basis=basis, wrap=wrap)
                worst[kind] = max(worst.get(kind, 0.0), np.abs(ev[0] - w[0]).max(), np.abs(ev[-1] - w[-1]).max())
    assert max(worst.values()) < 1e-4  # 0.1 mm
    # the rule the old file broke: a nonperiodic catmullRom curve starts at its second point
    p = want[0]
    old = evaluate_basis_curve(p, wrap="nonperiodic")
    assert np.linalg.norm(old[0] - p[0]) > 0.01 and np.linalg.norm(old[0] - p[1]) < 1e-12


def test_evaluate_basis_curve_follows_the_schema():
    from hairlab.export import evaluate_basis_curve

    P = np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0], [3, 1, 0], [4, 0, 0.0]])
    for basis in ("catmullRom", "bspline"):
        ev = evaluate_basis_curve(P, basis=basis, wrap="pinned", samples=4)
        np.testing.assert_allclose(ev[[0, -1]], P[[0, -1]], atol=1e-12)
    cr = evaluate_basis_curve(P, basis="catmullRom", wrap="nonperiodic", samples=4)
    np.testing.assert_allclose(cr[::4], P[1:-1], atol=1e-12)  # catmullRom interpolates its inner points
    assert len(evaluate_basis_curve(P, wrap="periodic", samples=4)) == 5 * 4 + 1
    with pytest.raises(ValueError, match="wrap"):
        evaluate_basis_curve(P, wrap="open")


def test_gltf_rotation_keys_never_flip_and_the_cards_have_a_material(model, tmp_path):
    import pygltflib

    from hairlab.export.gltf import continuous_quaternions, quaternion_flips

    strands, centers, _ = model
    path = write_gltf(tmp_path / "hair.glb", strands, centers, fps=30.0)
    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()
    anim = g.animations[0]
    flips = 0
    for ch in anim.channels:
        if ch.target.path != "rotation":
            continue
        a = g.accessors[anim.samplers[ch.sampler].output]
        q = np.frombuffer(blob, np.float32, a.count * 4, g.bufferViews[a.bufferView].byteOffset).reshape(-1, 4)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1, atol=1e-5)
        flips += quaternion_flips(q)
    assert flips == 0
    # the function: a flipped sequence comes back continuous, the same rotations
    rng = np.random.default_rng(0)
    q = rng.normal(size=(4, 20, 4)) * 0.05 + [0, 0, 0, 1.0]
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    signs = rng.choice([-1.0, 1.0], size=(4, 20, 1))
    fixed = continuous_quaternions(q * signs, axis=1)
    assert quaternion_flips(q * signs, axis=1) > 10 and quaternion_flips(fixed, axis=1) == 0
    np.testing.assert_allclose(np.abs((fixed * q).sum(-1)), 1, atol=1e-12)
    # a material whose texture the UVs map
    prim = g.meshes[0].primitives[0]
    mat = g.materials[prim.material]
    assert mat.doubleSided and mat.alphaMode == "MASK"
    tex = g.textures[mat.pbrMetallicRoughness.baseColorTexture.index]
    img = g.images[tex.source]
    assert img.mimeType == "image/png" and mat.pbrMetallicRoughness.baseColorTexture.texCoord == 0
    import cv2

    view = g.bufferViews[img.bufferView]
    png = cv2.imdecode(np.frombuffer(blob[view.byteOffset:view.byteOffset + view.byteLength], np.uint8),
                       cv2.IMREAD_UNCHANGED)
    assert png.shape[2] == 4 and png[:, png.shape[1] // 2, 3].min() > 200 and png[:, 0, 3].max() < 128


def _usd_values(path) -> dict:
    """Every attribute value of a USD file, its default and each time sample, and the stage's metadata."""
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    out = {"meta": (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond(),
                    dict(stage.GetRootLayer().customLayerData), str(stage.GetDefaultPrim().GetPath()))}
    for prim in stage.Traverse():
        for a in prim.GetAttributes():
            out[(str(prim.GetPath()), a.GetName(), "default")] = a.Get()
            for t in a.GetTimeSamples():
                out[(str(prim.GetPath()), a.GetName(), t)] = np.asarray(a.Get(t))
    return out


def _blocks(df: pd.DataFrame, size: int):
    """A table as blocks of `size` frames (a Take's source)."""
    return lambda: (df[(df.frame >= a) & (df.frame < a + size)] for a in range(0, int(df.frame.max()) + 1, size))


@pytest.mark.parametrize("size", [1, 3])
def test_usda_written_in_blocks_is_the_stage_written_whole(model, tmp_path, size):
    from hairlab.export._common import Take

    strands, _, cards = model
    whole = write_usd(tmp_path / "whole.usdc", strands, cards, fps=25)  # usd-core's layer, every sample in memory
    blocked = write_usd(tmp_path / "blocks.usda", Take(_blocks(strands, size), _blocks(cards, size)), None, fps=25)
    a, b = _usd_values(whole), _usd_values(blocked)
    assert set(a) == set(b) and len([k for k in a if k[-1] == 5]) == 8  # 4 prims x (points, extent) at frame 5
    for k in a:
        assert (a[k] == b[k]) if k == "meta" or k[-1] == "default" else np.array_equal(a[k], b[k]), k
    assert not list(tmp_path.glob(".*"))  # the samples' temporary files are gone


def test_a_block_boundary_fills_gaps_as_the_whole_take_does():
    from hairlab.export._common import Take, exportable

    t = pd.DataFrame({"frame": np.repeat(np.arange(6), 3), "strand": np.tile(["a", "b", "c"], 6),
                      "node": 0, "x": np.arange(18.0), "y": 1.0, "z": 2.0, "kind": "captured"})
    t.loc[(t.strand == "a") & (t.frame <= 3), "x"] = np.nan  # a: first seen in the second block
    t.loc[(t.strand == "b") & t.frame.isin([2, 3, 4]), "x"] = np.nan  # b: a gap across the boundary at 3
    t.loc[t.strand == "c", "x"] = np.nan  # c: never seen
    want = exportable(t, "node").sort_values(["frame", "strand"]).reset_index(drop=True)
    got = pd.concat(Take(_blocks(t, 3)).blocks("node")).sort_values(["frame", "strand"]).reset_index(drop=True)
    pd.testing.assert_frame_equal(got, want)
    assert set(got.strand) == {"a", "b"}
    assert (got[got.strand == "a"].x == 12.0).all() or got[got.strand == "a"].x.tolist()[:4] == [12.0] * 4
    assert got[(got.strand == "b") & got.frame.isin([2, 3, 4])].x.tolist() == [4.0] * 3  # frame 1's, held


def test_strands_csv_in_blocks_is_the_table_in_frame_order(model, tmp_path):
    from hairlab.export._common import Take

    strands = model[0].sort_values("frame", kind="stable")
    write_strands_csv(tmp_path / "whole.csv", strands)
    write_strands_csv(tmp_path / "blocks.csv", Take(_blocks(strands, 3)))
    assert (tmp_path / "whole.csv").read_text() == (tmp_path / "blocks.csv").read_text()
