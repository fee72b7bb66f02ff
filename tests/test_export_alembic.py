"""Alembic grooms (hairlab.export.alembic), read back with the same binding (alembic3d)."""

import numpy as np
import pytest

from hairlab.config import HairConfig, StrandsConfig
from hairlab.export import read_alembic, write_alembic
from hairlab.export.alembic import guide_weights
from hairlab.strands import build_strands, head_center
from hairlab.synth import SynthOptions, simulate, truth_points3d

NODES = 12


@pytest.fixture(scope="module")
def model():
    cap = simulate(SynthOptions(frames=6, size=(320, 180), cameras=2, seed=4))
    J = cap.stripe_points.shape[2]
    # the truth as if triangulated: every stripe measured
    pts = truth_points3d(cap).assign(reprojection_error=0.3, n_cameras=3, status="measured", cameras="a,b")
    hair = HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors, stripes_per_strand=J,
                      stripe_spacing=0.04)
    options = StrandsConfig(root_offset=0.03, nodes=NODES, densify=2, layers=1)
    strands, _, roots = build_strands(pts, hair=hair, options=options, return_parts=True)
    return strands, head_center(roots)


def _table(strands, kinds, frame):
    s = strands[strands.kind.isin(kinds) & (strands.frame == frame)]
    order = {k: i for i, k in enumerate(kinds)}
    return s.assign(_k=s.kind.map(order)).sort_values(["_k", "strand", "node"])


def test_groom_reads_back_with_every_attribute(model, tmp_path):
    strands, centers = model
    fps = 24.0
    path = write_alembic(tmp_path / "hair.abc", strands, fps=fps, centers=centers, width=0.002, taper=0.5)
    abc = read_alembic(path)
    assert set(abc) == {"guides", "strands"}
    kinds = {"guides": ("captured",), "strands": ("captured", "densified", "interior")}
    n_guides = strands[strands.kind == "captured"].strand.nunique()
    for name, obj in abc.items():
        S = strands[strands.kind.isin(kinds[name])].strand.nunique()
        assert obj["positions"].shape == (6, S * NODES, 3)  # one sample per frame
        np.testing.assert_allclose(obj["times"], np.arange(6) / fps)
        assert (obj["type"], obj["basis"]) == ("kLinear", "kNoBasis") and list(obj["counts"]) == [NODES] * S
        for f in (0, 3, 5):
            want = _table(strands, kinds[name], f)
            # Unreal's frame: centimetres, Z up, left-handed (y negated)
            np.testing.assert_allclose(obj["positions"][f], 100 * want[["x", "y", "z"]].to_numpy() * [1, -1, 1],
                                       atol=1e-4)
        assert obj["names"] == list(dict.fromkeys(_table(strands, kinds[name], 0).strand))
        # the general attributes and the geometry parameters, with the scopes Epic's specification names
        for key, scope, value in [("groom_version_major", "constant", [1]), ("groom_version_minor", "constant", [4]),
                                  ("groom_guide", "constant", [1 if name == "guides" else 0]),
                                  ("groom_group_id", "constant", [0])]:
            assert obj[key]["scope"] == scope and list(obj[key]["values"]) == value, key
        assert obj["groom_version_major"]["type"] == "int16_t" and obj["groom_group_id"]["type"] == "int32_t"
        assert obj["groom_group_name"]["values"] == ["hair"] and obj["groom_tool"]["values"] == ["hairlab"]
        w = obj["groom_width"]
        assert w["scope"] == "vertex"
        np.testing.assert_allclose(w["values"].reshape(S, NODES), np.tile(0.2 * (1 - 0.5 * np.linspace(0, 1, NODES)),
                                                                           (S, 1)), rtol=1e-6)
        np.testing.assert_allclose(obj["widths"], w["values"])
        uv = obj["groom_root_uv"]
        assert uv["scope"] == "uniform" and uv["values"].shape == (S, 2) and uv["type"] == "float32_t[2]"
        assert (uv["values"] >= 0).all() and (uv["values"] <= 1).all() and np.ptp(uv["values"][:, 0]) > 0.1
        ids = obj["groom_id"]
        assert ids["scope"] == "uniform" and ids["type"] == "int32_t"
    # groom_ids: unique over the file; the strands' closest guides name guide ids
    gid, sid = abc["guides"]["groom_id"]["values"], abc["strands"]["groom_id"]["values"]
    assert list(gid) == list(range(n_guides)) and len(set(sid) | set(gid)) == len(sid) + len(gid)
    closest, weights = abc["strands"]["groom_closest_guides"], abc["strands"]["groom_guide_weights"]
    assert closest["type"] == "int32_t[3]" and weights["type"] == "float32_t[3]"
    assert closest["scope"] == weights["scope"] == "uniform"
    assert set(closest["values"].ravel()) <= set(gid)
    np.testing.assert_allclose(weights["values"].sum(axis=1), 1, atol=1e-6)
    # the guides and weights are eq. 6 itself: on the captured and densified strands they rebuild every frame
    G = abc["guides"]["positions"].reshape(6, n_guides, NODES, 3)
    R = abc["strands"]["positions"].reshape(6, -1, NODES, 3)
    surface = [i for i, n in enumerate(abc["strands"]["names"]) if "/L" not in n]
    rebuilt = np.einsum("sk,fsknc->fsnc", weights["values"][surface], G[:, closest["values"][surface]])
    assert np.abs(rebuilt - R[:, surface]).max() < 1e-3  # cm (float32)
    assert len(surface) == 13 + 12 * 2


def test_units_and_up_axis(model, tmp_path):
    strands, centers = model
    zup = read_alembic(write_alembic(tmp_path / "a.abc", strands, fps=30, centers=centers))["guides"]["positions"]
    yup = read_alembic(write_alembic(tmp_path / "b.abc", strands, fps=30, centers=centers, units="m", up="y"))
    yup = yup["guides"]["positions"]
    g0 = _table(strands, ("captured",), 0)[["x", "y", "z"]].to_numpy()
    np.testing.assert_allclose(yup[0], g0 @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]), atol=1e-6)  # (x, z, -y)
    np.testing.assert_allclose(yup[..., 0], zup[..., 0] / 100, atol=1e-6)
    np.testing.assert_allclose(yup[..., 1], zup[..., 2] / 100, atol=1e-6)  # height is y
    np.testing.assert_allclose(yup[..., 2], zup[..., 1] / 100, atol=1e-6)  # Unreal's y is already negated


def test_guide_weights_follow_the_densification():
    i, w = guide_weights(["a", "b", "a~b.1", "a~b.2", "a~b.3", "b/L1", "a~b.1/L2"], ["a", "b"])
    assert i[:2, 0].tolist() == [0, 1] and w[:2, 0].tolist() == [1, 1]
    np.testing.assert_allclose(w[2:5, :2], [[0.75, 0.25], [0.5, 0.5], [0.25, 0.75]])
    assert i[5, 0] == 1 and w[5, 0] == 1 and i[6, :2].tolist() == [0, 1] and w[6, 0] == 0.75
    with pytest.raises(ValueError, match="x~y.1"):
        guide_weights(["x~y.1"], ["a", "b"])


def test_bad_input_leaves_nothing_behind(model, tmp_path):
    strands, _ = model
    target = tmp_path / "hair.abc"
    target.write_bytes(b"previous result")
    with pytest.raises(ValueError, match="fps"):
        write_alembic(target, strands, fps=0)
    with pytest.raises(ValueError, match="units"):
        write_alembic(target, strands, fps=30, units="inch")
    with pytest.raises(ValueError, match="captured"):
        write_alembic(target, strands[strands.kind != "captured"], fps=30)
    with pytest.raises(ValueError, match=r"\.abc"):
        write_alembic(tmp_path / "hair.usda", strands, fps=30)
    assert target.read_bytes() == b"previous result" and [p.name for p in tmp_path.iterdir()] == ["hair.abc"]


@pytest.mark.skipif(not __import__("os").environ.get("HAIRLAB_BLENDER_PYTHON"),
                    reason="set HAIRLAB_BLENDER_PYTHON to an interpreter with bpy (benchmarks/dcc_import.py)")
def test_blender_imports_the_exports_where_hairlab_put_them():
    """Optional: Blender's own USD and Alembic importers (bpy) put every point within 0.001 mm."""
    import os
    import re
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).parents[1] / "benchmarks" / "dcc_import.py"
    r = subprocess.run([sys.executable, str(script), "--blender-python", os.environ["HAIRLAB_BLENDER_PYTHON"],
                        "--frames", "8"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    errors = {tuple(m.group(1, 2)): float(m.group(3)) for m in
              re.finditer(r"^\s+(usd|abc_m_yup)\s+(\w+)\s+\{.*'max_error_mm': ([0-9.e+-]+)\}", r.stdout, re.M)}
    assert len(errors) == 5 and max(errors.values()) < 1e-3, r.stdout
    assert "hair_card" in r.stdout  # the glTF material came through
