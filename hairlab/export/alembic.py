"""Alembic (``.abc``): the strands as a groom for Unreal Engine, following Epic's "Alembic for Grooms".

Written with alembic3d (the Alembic 1.8 Python bindings, PyAlembic, built as wheels
on PyPI; no other maintained binding installs from PyPI). The archive holds two
``ICurves`` objects under its top object, one groom group:

- ``guides``: the captured strands, ``groom_guide = 1``, the simulation guides;
- ``strands``: the render strands, every strand (captured, densified and interior),
  ``groom_guide = 0``; each carries the guides that drive it, taken from the
  densification itself (eq. 6): a captured strand is its own guide, a densified strand
  ``a~b.n`` is ``(1 - n / (d + 1)) a + n / (d + 1) b``, an interior layer follows the
  surface strand it lies under. ``groom_closest_guides`` holds the guides' ``groom_id``.

Both objects carry ``groom_version_major`` / ``groom_version_minor`` (1.4),
``groom_tool``, ``groom_group_id`` and ``groom_group_name`` (constant),
``groom_width`` (per vertex, narrowing from root to tip as the cards do; also the
curves' own widths), ``groom_root_uv`` and ``groom_id`` (per curve), the strands also
``groom_closest_guides`` and ``groom_guide_weights`` (per curve, 3 each). The strand
names are in each object's user property ``hairlab_strands``.

The curves are linear (the nodes are evenly spaced along the spline already), so
every importer draws them through all nodes, root to tip. Positions are
time-sampled, one sample per frame at the capture's rate (Unreal imports an animated
groom as a Groom Cache). By default the file is in Unreal's frame, so the groom importer's
default conversion (rotation 0, scale 1) puts the hair where hairlab's USD file lands in
Unreal: centimetres, Z up, left-handed (hairlab's y negated, as Unreal's USD and FBX
importers convert a right-handed Z-up scene). ``up="y"`` writes the right-handed Y-up frame
of Maya, Houdini and Blender's Alembic importer, (x, y, z) -> (x, z, -y).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pandas as pd

from ..io import atomic_path
from ._common import curves as _curves
from ._common import exportable as _exportable
from ._common import tapered_widths

__all__ = ["write_alembic", "read_alembic", "guide_weights", "GROOM_VERSION"]

#: the version of Epic's "Alembic for Grooms" specification the file follows
GROOM_VERSION = (1, 4)
#: file units per metre
UNITS = {"cm": 100.0, "m": 1.0, "mm": 1000.0}
#: hairlab's right-handed Z-up world to the file's axes: "z" is Unreal's left-handed Z-up world, y negated
#: as Unreal's own USD and FBX importers convert a right-handed Z-up scene; "y" the Y-up frame of Maya,
#: Houdini and Blender's Alembic importer
UP_AXES = {"z": np.diag([1.0, -1.0, 1.0]), "y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])}

_DENSIFIED = re.compile(r"^(?P<a>.+)~(?P<b>.+)\.(?P<n>\d+)$")
_INTERIOR = re.compile(r"^(?P<s>.+)/L(?P<r>\d+)$")


def guide_weights(names: list[str], guides: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The guides that drive each strand, as :func:`hairlab.strands.densify` made it.

    Parameters
    ----------
    names : list of str
        Strand names (captured ``s``, densified ``a~b.n``, interior ``s/Lr``).
    guides : list of str
        Names of the guide (captured) strands.

    Returns
    -------
    index : (S, 3) int array
        Indices into `guides` (unused slots repeat the first).
    weight : (S, 3) float array
        Their weights, summing to 1. A densified strand ``a~b.n`` of ``d`` per pair gets
        ``1 - n / (d + 1)`` on a and ``n / (d + 1)`` on b (eq. 6); an interior strand its
        surface strand's; a captured strand itself with weight 1.

    Examples
    --------
    >>> i, w = guide_weights(["s0", "s0~s1.1", "s0~s1.2", "s0~s1.2/L1"], ["s0", "s1"])
    >>> i.tolist(), w.round(3).tolist()[1]
    ([[0, 0, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0]], [0.667, 0.333, 0.0])
    """
    pos = {g: k for k, g in enumerate(guides)}
    per_pair: dict[tuple[str, str], int] = {}
    for n in names:
        m = _DENSIFIED.match(_INTERIOR.sub(r"\g<s>", n) if _INTERIOR.match(n) else n)
        if m and m["a"] in pos and m["b"] in pos:
            key = (m["a"], m["b"])
            per_pair[key] = max(per_pair.get(key, 0), int(m["n"]))
    d = max(per_pair.values(), default=0)  # densify's count is one for all pairs
    index = np.zeros((len(names), 3), dtype=np.int32)
    weight = np.zeros((len(names), 3), dtype=np.float64)
    for k, name in enumerate(names):
        surface = name
        while surface not in pos and _INTERIOR.match(surface):
            surface = _INTERIOR.match(surface)["s"]
        m = _DENSIFIED.match(surface)
        if surface in pos:
            index[k] = pos[surface]
            weight[k, 0] = 1.0
        elif m and m["a"] in pos and m["b"] in pos:
            t = int(m["n"]) / (d + 1)
            index[k] = (pos[m["a"]], pos[m["b"]], pos[m["a"]])
            weight[k, :2] = (1 - t, t)
        else:
            raise ValueError(f"strands: cannot tell which captured strands drive strand {name!r}")
    return index, weight


def _root_uv(roots: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Root UVs by projecting the roots onto a sphere about the head centre (u: azimuth, v: from the top)."""
    d = roots - center
    r = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
    u = (np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi)) % 1.0
    v = np.arccos(np.clip(d[:, 2] / r, -1, 1)) / np.pi
    return np.stack([u, v], axis=1)


def write_alembic(path: str | os.PathLike, strands: pd.DataFrame, *, fps: float, centers: np.ndarray | None = None,
                  width: float = 0.002, taper: float = 0.5, units: str = "cm", up: str = "z",
                  group_name: str = "hair") -> Path:
    """Write the strands as an animated Alembic groom (Epic's "Alembic for Grooms").

    Parameters
    ----------
    path : path-like
        The ``.abc`` file.
    strands : pandas.DataFrame
        :data:`~hairlab.tables.STRANDS`; needs captured strands (the guides).
    fps : float
        Frames per second: frame f is sampled at time ``f / fps``.
    centers : (F, 3) array, optional
        Head centre per frame (:func:`hairlab.strands.head_center`), for the root UVs;
        default the centroid of the first frame's roots.
    width : float
        Strand width at the root (metres).
    taper : float
        Width at the tip as a fraction of `width`.
    units : {"cm", "m", "mm"}
        File units (Unreal reads centimetres).
    up : {"z", "y"}
        The file's frame: ``"z"`` Unreal's (Z up, left-handed: (x, y, z) -> (x, -y, z)),
        ``"y"`` Maya's, Houdini's and Blender's ((x, y, z) -> (x, z, -y)).
    group_name : str
        ``groom_group_name`` of the one groom group.

    Returns
    -------
    Path
        `path`.
    """
    import imath
    from alembic3d import Abc, AbcCoreAbstract
    from alembic3d import AbcGeom as G

    path = Path(path)
    if path.suffix != ".abc":
        raise ValueError(f"path: expected an .abc file, got {path.name}")
    if fps <= 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    if units not in UNITS:
        raise ValueError(f"units: expected one of {', '.join(UNITS)}, got {units!r}")
    if up not in UP_AXES:
        raise ValueError(f"up: expected 'z' or 'y', got {up!r}")
    tapered_widths(2, width, taper)
    strands = _exportable(strands, "node")
    g = _curves(strands, "captured")
    if g is None:
        raise ValueError("strands: no captured strands (the groom's guides) to export")
    r = _curves(strands, ("captured", "densified", "interior"))
    frames, guide_names, guide_xyz, N = g
    _, strand_names, strand_xyz, _ = r
    idx, wts = guide_weights(strand_names, guide_names)
    A = UP_AXES[up] * UNITS[units]
    w = (tapered_widths(N, width, taper) * UNITS[units]).astype(np.float32)
    if centers is None:
        center = guide_xyz[0].reshape(-1, N, 3)[:, 0].mean(axis=0)
    else:
        center = np.asarray(centers, dtype=float).reshape(-1, 3)[0]
    # time sampling: uniform when the frames are consecutive
    if len(frames) > 1 and not np.all(np.diff(frames) == 1):
        times = AbcCoreAbstract.TimeVector()
        for f in frames:
            times.append(float(f) / fps)
        acyclic = AbcCoreAbstract.TimeSamplingType(AbcCoreAbstract.TimeSamplingType.kAcyclic)
        ts = AbcCoreAbstract.TimeSampling(acyclic, times)
    else:
        ts = AbcCoreAbstract.TimeSampling(1.0 / fps, float(frames[0]) / fps)

    def param(arb, cls, sample_cls, name, values, scope, extent=1):
        p = cls(arb, name, False, scope, extent)
        p.set(sample_cls(values, scope))

    def ints(values, kind):
        a = kind(len(values))
        for k, v in enumerate(values):
            a[k] = int(v)
        return a

    def strings(values):
        a = imath.StringArray(len(values))
        for k, v in enumerate(values):
            a[k] = str(v)
        return a

    def write_curves(top, ti, name, names, xyz, guide, ids, closest=None, weights=None):
        S = len(names)
        obj = G.OCurves(top, name, ti)
        schema = obj.getSchema()
        arb = schema.getArbGeomParams()
        C, U, V = G.GeometryScope.kConstantScope, G.GeometryScope.kUniformScope, G.GeometryScope.kVertexScope
        param(arb, G.OInt16GeomParam, G.OInt16GeomParamSample, "groom_version_major",
              ints([GROOM_VERSION[0]], imath.ShortArray), C)
        param(arb, G.OInt16GeomParam, G.OInt16GeomParamSample, "groom_version_minor",
              ints([GROOM_VERSION[1]], imath.ShortArray), C)
        param(arb, G.OStringGeomParam, G.OStringGeomParamSample, "groom_tool", strings(["hairlab"]), C)
        param(arb, G.OInt16GeomParam, G.OInt16GeomParamSample, "groom_guide", ints([guide], imath.ShortArray), C)
        param(arb, G.OInt32GeomParam, G.OInt32GeomParamSample, "groom_group_id", ints([0], imath.IntArray), C)
        param(arb, G.OStringGeomParam, G.OStringGeomParamSample, "groom_group_name", strings([group_name]), C)
        param(arb, G.OFloatGeomParam, G.OFloatGeomParamSample, "groom_width",
              imath.FloatArrayFromBuffer(np.tile(w, S)), V)
        roots = xyz[0].reshape(S, N, 3)[:, 0].astype(float)
        param(arb, G.OV2fGeomParam, G.OV2fGeomParamSample, "groom_root_uv",
              imath.V2fArrayFromBuffer(_root_uv(roots, center).astype(np.float32)), U)
        param(arb, G.OInt32GeomParam, G.OInt32GeomParamSample, "groom_id", imath.IntArrayFromBuffer(ids), U)
        if closest is not None:
            param(arb, G.OV3iGeomParam, G.OV3iGeomParamSample, "groom_closest_guides",
                  imath.V3iArrayFromBuffer(np.ascontiguousarray(closest, dtype=np.int32)), U)
            param(arb, G.OV3fGeomParam, G.OV3fGeomParamSample, "groom_guide_weights",
                  imath.V3fArrayFromBuffer(np.ascontiguousarray(weights, dtype=np.float32)), U)
        Abc.OStringArrayProperty(schema.getUserProperties(), "hairlab_strands").setValue(strings(names))
        counts = imath.IntArrayFromBuffer(np.full(S, N, dtype=np.int32))
        widths = G.OFloatGeomParamSample(imath.FloatArrayFromBuffer(np.tile(w, S)), V)
        for p in xyz:
            p = (p.astype(np.float64) @ A.T).astype(np.float32)
            p = np.ascontiguousarray(np.where(np.isfinite(p), p, 0.0))
            # basis "none" (the binding's default is Bezier, which Blender then reads as Bezier handles)
            schema.set(G.OCurvesSchemaSample(imath.V3fArrayFromBuffer(p), counts, G.CurveType.kLinear,
                                             G.CurvePeriodicity.kNonPeriodic, widths, G.OV2fGeomParamSample(),
                                             G.ON3fGeomParamSample(), G.BasisType.kNoBasis))

    with atomic_path(path, suffix=".tmp.abc") as tmp:
        def write():  # every Alembic object must be gone before the archive is closed and renamed
            archive = Abc.OArchive(str(tmp))
            ti = archive.addTimeSampling(ts)
            top = archive.getTop()
            G_ids = np.arange(len(guide_names), dtype=np.int32)
            write_curves(top, ti, "guides", guide_names, guide_xyz, 1, G_ids)
            S_ids = np.arange(len(strand_names), dtype=np.int32) + len(guide_names)
            write_curves(top, ti, "strands", strand_names, strand_xyz, 0, S_ids, G_ids[idx], wts)

        write()
    return path


def read_alembic(path: str | os.PathLike) -> dict:
    """What an Alembic groom holds, read back with alembic3d: per ``ICurves`` object its attributes.

    Returns
    -------
    dict
        Per object name: ``positions`` (samples, points, 3) array in file units,
        ``counts`` (curves,) points per curve, ``times`` (samples,) seconds,
        ``type`` / ``wrap`` / ``basis`` (the curve type, periodicity and basis names), ``names`` (the
        ``hairlab_strands`` user property), ``widths`` (the curves' own, per vertex),
        and per ``groom_*`` geometry parameter a dict of ``values`` (array) and ``scope``
        (``"constant"``, ``"uniform"`` or ``"vertex"``).
    """
    from alembic3d import Abc
    from alembic3d import AbcGeom as G

    def values(arb, name, header):
        dtype = str(header.getDataType())
        base, extent = dtype.split("[")[0], int(dtype.split("[")[1].rstrip("]")) if "[" in dtype else 1
        cls = {("int16_t", 1): G.IInt16GeomParam, ("int32_t", 1): G.IInt32GeomParam,
               ("float32_t", 1): G.IFloatGeomParam, ("string", 1): G.IStringGeomParam,
               ("float32_t", 2): G.IV2fGeomParam, ("int32_t", 3): G.IV3iGeomParam,
               ("float32_t", 3): G.IV3fGeomParam}[(base, extent)]
        p = cls(arb, name)
        scope = {G.GeometryScope.kConstantScope: "constant", G.GeometryScope.kUniformScope: "uniform",
                 G.GeometryScope.kVertexScope: "vertex"}.get(p.getScope(), "other")
        vals = p.getIndexedValue().getVals()
        if base == "string":
            return {"values": [str(v) for v in vals], "scope": scope, "type": dtype}
        return {"values": np.array([tuple(v) if extent > 1 else v for v in vals]), "scope": scope, "type": dtype}

    out = {}
    archive = Abc.IArchive(str(path))
    top = archive.getTop()
    for k in range(top.getNumChildren()):
        h = top.getChildHeader(k)
        if not G.ICurves.matches(h):
            continue
        schema = G.ICurves(top, h.getName()).getSchema()
        n = schema.getNumSamples()
        ts = schema.getTimeSampling()
        # select samples by their time: the binding reads a plain int as a time too
        times = [ts.getSampleTime(i) for i in range(n)]
        samples = [schema.getValue(Abc.ISampleSelector(float(t))) for t in times]
        first = samples[0]
        obj = {
            "positions": np.stack([np.array(s.getPositions()) for s in samples]),
            "counts": np.array(first.getCurvesNumVertices()),
            "times": np.array(times),
            "type": str(first.getType()), "wrap": str(first.getWrap()), "basis": str(first.getBasis()),
            "widths": np.array(schema.getWidthsParam().getExpandedValue().getVals()),
        }
        user = schema.getUserProperties()
        if user.valid() and user.getPropertyHeader("hairlab_strands") is not None:
            obj["names"] = [str(v) for v in Abc.IStringArrayProperty(user, "hairlab_strands").getValue()]
        arb = schema.getArbGeomParams()
        for i in range(arb.getNumProperties()):
            header = arb.getPropertyHeader(i)
            obj[header.getName()] = values(arb, header.getName(), header)
        out[h.getName()] = obj
    return out


def _alembic_exporter(path, strands, *, roots, cards, fps, card_width, card_taper, options):
    """The ``"abc"`` exporter (registered in :mod:`hairlab.registry`): :func:`write_alembic`, an Unreal groom."""
    from ..strands import head_center

    return write_alembic(path, strands, fps=fps, centers=head_center(roots), taper=card_taper,
                         units=options.abc_units, up=options.abc_up)
