"""Strands and hair cards to files a DCC tool or game engine opens.

- :func:`write_usd`: USD (``.usda`` text or ``.usdc`` binary, via usd-core) with
  time-sampled ``BasisCurves`` per strand kind (captured, densified, interior)
  and a time-sampled ``Mesh`` of the hair cards; Z up, metres,
  ``timeCodesPerSecond`` = the capture's frame rate. Maya, Blender, Houdini and
  Unreal read it.
- :func:`write_gltf`: glTF 2.0 binary (``.glb``, via pygltflib) for game engines: the
  cards as one skinned mesh, one joint chain per card (a joint per strand node,
  parented root to tip), animated by translation and rotation channels; vertex
  skinning reproduces the card mesh of every frame exactly.
- :func:`write_strands_csv`: the STRANDS table as CSV.

Each writer goes through a temporary file and a rename, so a failure leaves no
half-written file behind.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from .io import atomic_path, write_csv
from .strands import card_faces, card_frames
from .tables import STRAND_KINDS

__all__ = ["write_usd", "write_gltf", "write_strands_csv", "read_usd_summary", "gltf_skinned_positions"]

#: display colours of the strand kinds (linear RGB)
KIND_COLORS = {"captured": (0.85, 0.55, 0.25), "densified": (0.55, 0.35, 0.2), "interior": (0.3, 0.2, 0.12)}


def _exportable(df: pd.DataFrame, key: str) -> pd.DataFrame:
    """Drop strands never reconstructed; elsewhere a NaN position holds the nearest frame's."""
    ok = df.groupby("strand")["x"].transform("count") > 0
    df = df[ok].sort_values(["strand", key, "frame"])
    g = df.groupby(["strand", key])[["x", "y", "z"]]
    xyz = g.ffill().groupby([df.strand, df[key]]).bfill()
    return df.assign(**{c: xyz[c] for c in ("x", "y", "z")})


def _curves(strands: pd.DataFrame, kind: str):
    s = strands[strands.kind == kind].sort_values(["frame", "strand", "node"])
    if not len(s):
        return None
    frames = np.unique(s.frame.to_numpy())
    names = list(dict.fromkeys(s.sort_values("strand").strand))
    N = int(s.node.max()) + 1
    return frames, names, s[["x", "y", "z"]].to_numpy(dtype=np.float32).reshape(len(frames), len(names) * N, 3), N


def write_usd(path: str | os.PathLike, strands: pd.DataFrame, cards: pd.DataFrame | None, *, fps: float,
              curve_width: float = 0.002) -> Path:
    """Write strands (and cards) as an animated USD stage.

    Parameters
    ----------
    path : path-like
        ``.usda`` (text) or ``.usdc`` (binary).
    strands : pandas.DataFrame
        :data:`~hairlab.tables.STRANDS`.
    cards : pandas.DataFrame or None
        :data:`~hairlab.tables.CARDS`, or None for no card mesh.
    fps : float
        Frames per second: ``timeCodesPerSecond``; frame f is time code f.
    curve_width : float
        Curve width (metres).

    Returns
    -------
    Path
        `path`.

    Prims: ``/Hair`` (Xform, the default prim) holding ``Captured``, ``Densified``,
    ``Interior`` (``BasisCurves``, catmullRom, one curve per strand, the strand names
    in the ``hairlab:strands`` attribute) and ``Cards`` (``Mesh`` with ``primvars:st``).
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    if path.suffix not in (".usda", ".usdc", ".usd"):
        raise ValueError(f"path: expected a .usda, .usdc or .usd file, got {path.name}")
    if fps <= 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    strands = _exportable(strands, "node")
    cards = _exportable(cards, "vertex") if cards is not None else None
    with atomic_path(path, suffix=".tmp" + path.suffix) as tmp:  # USD picks the format by extension
        os.unlink(tmp)  # CreateNew makes the file itself
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        frames = np.unique(strands.frame.to_numpy()) if len(strands) else np.array([0])
        stage.SetStartTimeCode(float(frames.min()))
        stage.SetEndTimeCode(float(frames.max()))
        root = UsdGeom.Xform.Define(stage, "/Hair")
        stage.SetDefaultPrim(root.GetPrim())
        stage.GetRootLayer().customLayerData = {"generator": "hairlab", "fps": float(fps)}
        for kind in STRAND_KINDS:
            c = _curves(strands, kind)
            if c is None:
                continue
            fr, names, pts, N = c
            curves = UsdGeom.BasisCurves.Define(stage, f"/Hair/{kind.capitalize()}")
            curves.CreateTypeAttr(UsdGeom.Tokens.cubic)
            curves.CreateBasisAttr(UsdGeom.Tokens.catmullRom)
            curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
            curves.CreateCurveVertexCountsAttr(Vt.IntArray([N] * len(names)))
            curves.CreateWidthsAttr(Vt.FloatArray([curve_width]))
            curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
            curves.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*KIND_COLORS[kind])]))
            curves.GetPrim().CreateAttribute("hairlab:strands", Sdf.ValueTypeNames.StringArray).Set(
                Vt.StringArray(names))
            attr = curves.CreatePointsAttr()
            extent = curves.CreateExtentAttr()
            for f, p in zip(fr, pts):
                ok = np.isfinite(p).all(axis=1)
                p = np.where(ok[:, None], p, 0.0).astype(np.float32)
                attr.Set(Vt.Vec3fArray.FromNumpy(p), Usd.TimeCode(float(f)))
                lo, hi = p.min(axis=0) - curve_width, p.max(axis=0) + curve_width
                extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]), Usd.TimeCode(float(f)))
        if cards is not None and len(cards):
            c = cards.sort_values(["frame", "strand", "vertex"])
            fr = np.unique(c.frame.to_numpy())
            names = list(dict.fromkeys(c.sort_values("strand").strand))
            V = int(c.vertex.max()) + 1
            pts = c[["x", "y", "z"]].to_numpy(dtype=np.float32).reshape(len(fr), len(names) * V, 3)
            faces = card_faces(V // 2)
            idx = (faces[None] + V * np.arange(len(names))[:, None, None]).reshape(-1, 4)
            mesh = UsdGeom.Mesh.Define(stage, "/Hair/Cards")
            mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(idx)))
            mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx.ravel().astype(np.int32)))
            mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
            mesh.CreateDoubleSidedAttr(True)
            first = c[c.frame == fr[0]]
            st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                          UsdGeom.Tokens.vertex)
            st.Set(Vt.Vec2fArray.FromNumpy(first[["u", "v"]].to_numpy(dtype=np.float32)))
            mesh.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*KIND_COLORS["captured"])]))
            mesh.GetPrim().CreateAttribute("hairlab:strands", Sdf.ValueTypeNames.StringArray).Set(Vt.StringArray(names))
            attr = mesh.CreatePointsAttr()
            extent = mesh.CreateExtentAttr()
            for f, p in zip(fr, pts):
                p = np.where(np.isfinite(p), p, 0.0).astype(np.float32)
                attr.Set(Vt.Vec3fArray.FromNumpy(p), Usd.TimeCode(float(f)))
                extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, p.min(0))), Gf.Vec3f(*map(float, p.max(0)))]),
                           Usd.TimeCode(float(f)))
        stage.GetRootLayer().Save()
        del stage
    return path


def read_usd_summary(path: str | os.PathLike) -> dict:
    """What a USD file written by :func:`write_usd` holds: per prim its curve count and time samples."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    out = {"timeCodesPerSecond": stage.GetTimeCodesPerSecond(), "metersPerUnit": UsdGeom.GetStageMetersPerUnit(stage),
           "upAxis": str(UsdGeom.GetStageUpAxis(stage)), "prims": {}}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.BasisCurves):
            c = UsdGeom.BasisCurves(prim)
            out["prims"][prim.GetName()] = {"curves": len(c.GetCurveVertexCountsAttr().Get()),
                                            "samples": len(c.GetPointsAttr().GetTimeSamples())}
        elif prim.IsA(UsdGeom.Mesh):
            m = UsdGeom.Mesh(prim)
            out["prims"][prim.GetName()] = {"faces": len(m.GetFaceVertexCountsAttr().Get()),
                                            "samples": len(m.GetPointsAttr().GetTimeSamples())}
    return out


# ---------------------------------------------------------------------------
# glTF
# ---------------------------------------------------------------------------
#: glTF is Y-up: (x, y, z) -> (x, z, -y), a -90 degree turn about x
_Z_TO_Y = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
_Z_TO_Y_QUAT = [-float(np.sqrt(0.5)), 0.0, 0.0, float(np.sqrt(0.5))]


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat().reshape(*R.shape[:-2], 4)  # x, y, z, w


def write_gltf(path: str | os.PathLike, strands: pd.DataFrame, centers: np.ndarray, *, fps: float,
               width: float = 0.02, taper: float = 0.5) -> Path:
    """Write skinned, animated hair cards as binary glTF 2.0 (``.glb``).

    Parameters
    ----------
    path : path-like
        The ``.glb`` file.
    strands : pandas.DataFrame
        :data:`~hairlab.tables.STRANDS`; every strand becomes a card.
    centers : (F, 3) array
        Head centre per frame (cards face away from it).
    fps : float
    width, taper : float
        As :func:`hairlab.strands.build_cards`.

    Returns
    -------
    Path

    The bind pose is the first frame. Joint ``k`` of a card sits at node k with axes
    (side, tangent, normal); joint 0 is a child of the scene's ``hair`` node, joint
    k a child of joint k - 1. Node names are ``"<strand>:<k>"``. glTF is Y-up: the
    ``hair`` node rotates hairlab's Z-up world into it.
    """
    import pygltflib as g

    path = Path(path)
    if path.suffix != ".glb":
        raise ValueError(f"path: expected a .glb file, got {path.name}")
    if fps <= 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    strands = _exportable(strands, "node")
    if not len(strands):
        raise ValueError("strands: no strands to export")
    frames, names, xyz, axes = card_frames(strands, centers)
    F, S, N, _ = xyz.shape
    xyz = np.where(np.isfinite(xyz), xyz, 0.0)
    axes = np.where(np.isfinite(axes), axes, np.eye(3))
    # world matrices of the joints (F, S, N, 4, 4)
    W = np.zeros((F, S, N, 4, 4))
    W[..., :3, :3] = axes
    W[..., :3, 3] = xyz
    W[..., 3, 3] = 1.0
    # local = parent^-1 world (parent of joint 0: the hair node, which holds the Z-up -> Y-up turn)
    Winv = np.linalg.inv(W)
    local = W.copy()
    local[:, :, 1:] = Winv[:, :, :-1] @ W[:, :, 1:]
    tr = local[..., :3, 3].astype(np.float32)
    rot = _quat_xyzw(local[..., :3, :3]).astype(np.float32)
    # bind pose vertices (first frame): node +- half width along the side axis
    v = np.linspace(0, 1, N)
    half = 0.5 * width * (1 - (1 - taper) * v)
    side0 = axes[0, ..., 0]
    verts = np.stack([xyz[0] - half[None, :, None] * side0, xyz[0] + half[None, :, None] * side0], axis=2)
    verts = (verts.reshape(S * 2 * N, 3) @ _Z_TO_Y[:3, :3].T).astype(np.float32)
    normals = (np.repeat(axes[0, ..., 2], 2, axis=1).reshape(-1, 3) @ _Z_TO_Y[:3, :3].T).astype(np.float32)
    uv = np.tile(np.stack([np.tile([0.0, 1.0], N), 1.0 - np.repeat(v, 2)], axis=1), (S, 1)).astype(np.float32)
    joints = np.repeat(np.arange(S * N).reshape(S, N), 2, axis=1).reshape(-1)
    joints4 = np.zeros((len(joints), 4), np.uint16)
    joints4[:, 0] = joints
    weights = np.zeros((len(joints), 4), np.float32)
    weights[:, 0] = 1.0
    faces = card_faces(N)
    tris = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
    idx = (tris[None] + 2 * N * np.arange(S)[:, None, None]).reshape(-1).astype(np.uint32)
    # joint world in glTF = turn @ W, so the inverse bind matrix is (turn @ W_bind)^-1; column-major
    ibm = np.linalg.inv(_Z_TO_Y @ W[0]).reshape(S * N, 4, 4).transpose(0, 2, 1).astype(np.float32)
    times = ((frames - frames[0]) / fps).astype(np.float32)

    blobs, views, accessors = [], [], []

    def add(arr, kind, ctype, target=None, minmax=False):
        arr = np.ascontiguousarray(arr)
        offset = sum(len(b) for b in blobs)
        data = arr.tobytes()
        pad = (-len(data)) % 4
        blobs.append(data + b"\0" * pad)
        views.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target))
        count = arr.shape[0]
        acc = g.Accessor(bufferView=len(views) - 1, componentType=ctype, count=count, type=kind)
        if minmax:
            flat = arr.reshape(count, -1)
            acc.min = flat.min(axis=0).tolist()
            acc.max = flat.max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    a_pos = add(verts, g.VEC3, g.FLOAT, g.ARRAY_BUFFER, minmax=True)
    a_nrm = add(normals, g.VEC3, g.FLOAT, g.ARRAY_BUFFER)
    a_uv = add(uv, g.VEC2, g.FLOAT, g.ARRAY_BUFFER)
    a_j = add(joints4, g.VEC4, g.UNSIGNED_SHORT, g.ARRAY_BUFFER)
    a_w = add(weights, g.VEC4, g.FLOAT, g.ARRAY_BUFFER)
    a_idx = add(idx, g.SCALAR, g.UNSIGNED_INT, g.ELEMENT_ARRAY_BUFFER)
    a_ibm = add(ibm, g.MAT4, g.FLOAT)
    a_t = add(times, g.SCALAR, g.FLOAT, minmax=True)

    nodes = [g.Node(name="hair", rotation=_Z_TO_Y_QUAT, children=[])]
    joint_ids = []
    samplers, channels = [], []
    for s in range(S):
        for k in range(N):
            nid = len(nodes)
            nodes.append(g.Node(name=f"{names[s]}:{k}", translation=tr[0, s, k].tolist(),
                                rotation=rot[0, s, k].tolist(), children=[]))
            (nodes[0] if k == 0 else nodes[nid - 1]).children.append(nid)
            joint_ids.append(nid)
            for path_name, data in (("translation", tr[:, s, k]), ("rotation", rot[:, s, k])):
                a = add(data, g.VEC3 if path_name == "translation" else g.VEC4, g.FLOAT)
                samplers.append(g.AnimationSampler(input=a_t, output=a, interpolation="LINEAR"))
                channels.append(g.AnimationChannel(sampler=len(samplers) - 1,
                                                   target=g.AnimationChannelTarget(node=nid, path=path_name)))
    mesh_node = len(nodes)
    nodes.append(g.Node(name="hair_cards", mesh=0, skin=0))
    gltf = g.GLTF2(
        asset=g.Asset(generator="hairlab", version="2.0"),
        scene=0,
        scenes=[g.Scene(nodes=[0, mesh_node])],
        nodes=nodes,
        meshes=[g.Mesh(name="hair_cards", primitives=[g.Primitive(
            attributes=g.Attributes(POSITION=a_pos, NORMAL=a_nrm, TEXCOORD_0=a_uv, JOINTS_0=a_j, WEIGHTS_0=a_w),
            indices=a_idx, mode=g.TRIANGLES)])],
        skins=[g.Skin(name="hair", joints=joint_ids, inverseBindMatrices=a_ibm, skeleton=0)],
        animations=[g.Animation(name="capture", samplers=samplers, channels=channels)],
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=sum(len(b) for b in blobs))],
    )
    gltf.set_binary_blob(b"".join(blobs))
    with atomic_path(path) as tmp:
        gltf.save_binary(str(tmp))
    return path


def write_strands_csv(path: str | os.PathLike, strands: pd.DataFrame) -> Path:
    """The STRANDS table as CSV (frame, strand, node, x, y, z, kind), atomically."""
    write_csv(strands, path)
    return Path(path)


def gltf_skinned_positions(path: str | os.PathLike, keyframe: int) -> np.ndarray:
    """Card vertex positions (hairlab's Z-up world) of a :func:`write_gltf` file at one keyframe.

    Evaluates the file the way an engine does: the animated joint hierarchy, the
    inverse bind matrices and the vertex weights. For checking an export.

    Returns
    -------
    (V, 3) array
    """
    import pygltflib as g
    from scipy.spatial.transform import Rotation

    gl = g.GLTF2().load(str(path))
    blob = gl.binary_blob()
    sizes = {g.SCALAR: 1, g.VEC2: 2, g.VEC3: 3, g.VEC4: 4, g.MAT4: 16}
    dtypes = {g.FLOAT: np.float32, g.UNSIGNED_SHORT: np.uint16, g.UNSIGNED_INT: np.uint32}

    def data(i):
        a = gl.accessors[i]
        v = gl.bufferViews[a.bufferView]
        n = sizes[a.type]
        arr = np.frombuffer(blob, dtype=dtypes[a.componentType], count=a.count * n, offset=v.byteOffset)
        return arr.reshape(a.count, n) if n > 1 else arr

    local = {}
    for i, node in enumerate(gl.nodes):
        M = np.eye(4)
        if node.rotation is not None:
            M[:3, :3] = Rotation.from_quat(node.rotation).as_matrix()
        if node.translation is not None:
            M[:3, 3] = node.translation
        local[i] = M
    anim = gl.animations[0]
    for ch in anim.channels:
        val = data(anim.samplers[ch.sampler].output)[keyframe]
        M = local[ch.target.node]
        if ch.target.path == "translation":
            M[:3, 3] = val
        else:
            M[:3, :3] = Rotation.from_quat(val).as_matrix()
    world = {}

    def visit(i, parent):
        world[i] = parent @ local[i]
        for c in gl.nodes[i].children or []:
            visit(c, world[i])

    for root in gl.scenes[0].nodes:
        visit(root, np.eye(4))
    skin = gl.skins[0]
    ibm = data(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    J = np.stack([world[j] @ ibm[k] for k, j in enumerate(skin.joints)])
    prim = gl.meshes[0].primitives[0]
    pos = data(prim.attributes.POSITION).astype(np.float64)
    joints = data(prim.attributes.JOINTS_0)[:, 0]
    out = np.einsum("vij,vj->vi", J[joints], np.c_[pos, np.ones(len(pos))])[:, :3]
    return out @ _Z_TO_Y[:3, :3]  # back to Z-up (the turn is orthonormal: inverse = transpose)
