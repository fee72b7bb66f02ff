"""glTF 2.0 binary (``.glb``) for game engines: skinned, animated hair cards.

The cards are one skinned mesh with a textured material (the UVs map a strand
texture across and along each card), one joint chain per card (a joint per strand
node, parented root to tip), animated by translation and rotation channels; vertex
skinning reproduces the card mesh of every frame exactly. Rotation keys keep the
sign of their neighbours (q and -q are the same rotation, but an engine
interpolating from q to a neighbouring -q turns the long way round).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from ..io import atomic_path
from ..strands import card_faces, card_frames, head_center
from ._common import KIND_COLORS
from ._common import exportable as _exportable

__all__ = ["write_gltf", "gltf_skinned_positions", "continuous_quaternions", "quaternion_flips"]


#: glTF is Y-up: (x, y, z) -> (x, z, -y), a -90 degree turn about x
_Z_TO_Y = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
_Z_TO_Y_QUAT = [-float(np.sqrt(0.5)), 0.0, 0.0, float(np.sqrt(0.5))]


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat().reshape(*R.shape[:-2], 4)  # x, y, z, w


def continuous_quaternions(q: np.ndarray, *, axis: int = 0) -> np.ndarray:
    """Quaternions with the sign that keeps each one on its predecessor's side.

    q and -q are the same rotation; of the two, each key gets the one whose dot
    product with the previous key (along `axis`) is not negative, so linear or
    spherical interpolation between neighbouring keys takes the short way.

    Parameters
    ----------
    q : (..., T, ..., 4) array
        Quaternions, any component order; `axis` runs over time.

    Returns
    -------
    array like `q`
    """
    q = np.moveaxis(np.asarray(q), axis, 0)
    if len(q) < 2:
        return np.moveaxis(q.copy(), 0, axis)
    # flipping key t flips its dot product with both neighbours, so the sign of key t is
    # the running product of the raw signs up to t
    step = np.where((q[1:] * q[:-1]).sum(-1) < 0, -1.0, 1.0)
    sign = np.concatenate([np.ones_like(step[:1]), np.cumprod(step, axis=0)])
    return np.moveaxis(q * sign[..., None].astype(q.dtype), 0, axis)


def quaternion_flips(q: np.ndarray, *, axis: int = 0) -> int:
    """How many neighbouring key pairs (along `axis`) have a negative dot product (q next to about -q)."""
    q = np.moveaxis(np.asarray(q), axis, 0)
    return int(((q[1:] * q[:-1]).sum(-1) < 0).sum())


def _strand_texture(size: tuple[int, int] = (32, 128)) -> bytes:
    """PNG of one strand card: hair colour darkening toward the root, alpha fading at the edges.

    u runs across the card (0 / 1 at its edges), v from the tip (0) to the root (1), as the
    mesh's TEXCOORD_0.
    """
    import cv2

    w, h = size
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    base = np.array(KIND_COLORS["captured"])
    srgb = np.where(base <= 0.0031308, 12.92 * base, 1.055 * base ** (1 / 2.4) - 0.055)
    shade = (1.0 - 0.35 * v)[:, None, None]  # darker toward the root
    rgb = np.broadcast_to(srgb * shade, (h, w, 3))
    alpha = np.broadcast_to(np.clip(1.0 - np.abs(2 * u - 1) ** 4, 0, 1)[None, :], (h, w))
    rgba = np.concatenate([rgb, alpha[..., None]], axis=2)
    ok, png = cv2.imencode(".png", np.round(255 * rgba[..., [2, 1, 0, 3]]).astype(np.uint8))  # OpenCV is BGR(A)
    assert ok
    return png.tobytes()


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
    ``hair`` node rotates hairlab's Z-up world into it. Rotation keys never flip sign
    between neighbouring frames (:func:`continuous_quaternions`). The mesh has one
    material, ``hair_card``: a double-sided, alpha-masked base colour texture (a PNG in
    the file) that the cards' UVs map, hair colour across each card with soft edges.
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
    rot = continuous_quaternions(_quat_xyzw(local[..., :3, :3]), axis=0).astype(np.float32)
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
    png = _strand_texture()
    offset = sum(len(b) for b in blobs)
    blobs.append(png + b"\0" * ((-len(png)) % 4))
    views.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=len(png)))
    v_png = len(views) - 1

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
            indices=a_idx, mode=g.TRIANGLES, material=0)])],
        materials=[g.Material(
            name="hair_card", doubleSided=True, alphaMode="MASK", alphaCutoff=0.5,
            pbrMetallicRoughness=g.PbrMetallicRoughness(
                baseColorTexture=g.TextureInfo(index=0, texCoord=0), metallicFactor=0.0, roughnessFactor=0.6))],
        textures=[g.Texture(sampler=0, source=0)],
        images=[g.Image(bufferView=v_png, mimeType="image/png", name="hair_card")],
        samplers=[g.Sampler(magFilter=g.LINEAR, minFilter=g.LINEAR_MIPMAP_LINEAR, wrapS=g.CLAMP_TO_EDGE,
                            wrapT=g.CLAMP_TO_EDGE)],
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


def _gltf_exporter(path, strands, *, roots, cards, fps, card_width, card_taper, options):
    """The ``"gltf"`` exporter (registered in :mod:`hairlab.registry`): :func:`write_gltf`, skinned cards."""
    return write_gltf(path, strands, head_center(roots), fps=fps, width=card_width, taper=card_taper)
