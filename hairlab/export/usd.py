"""USD: strands as time-sampled ``BasisCurves`` and the cards as a time-sampled ``Mesh``.

Z up, metres, ``timeCodesPerSecond`` = the capture's frame rate; Maya, Blender,
Houdini and Unreal read it. The curves are catmullRom with ``wrap = "pinned"``: by
the schema a nonperiodic cubic curve runs from its second point to its
second-to-last, a pinned one from the first to the last, so every strand starts at
its root and ends at its tip (:func:`evaluate_basis_curve` applies the schema's rule).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from ..io import atomic_path
from ..strands import card_faces
from ..tables import STRAND_KINDS
from ._common import KIND_COLORS, tapered_widths
from ._common import curves as _curves
from ._common import exportable as _exportable

__all__ = ["write_usd", "read_usd_summary", "evaluate_basis_curve"]


def write_usd(path: str | os.PathLike, strands: pd.DataFrame, cards: pd.DataFrame | None, *, fps: float,
              curve_width: float = 0.002, taper: float = 0.5) -> Path:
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
        Curve width at the root (metres).
    taper : float
        Width at the tip as a fraction of the root width; widths are per vertex and
        narrow linearly from root to tip, as the cards do (``[strands] card_taper``).

    Returns
    -------
    Path
        `path`.

    Prims: ``/Hair`` (Xform, the default prim) holding ``Captured``, ``Densified``,
    ``Interior`` (``BasisCurves``, catmullRom, ``wrap = "pinned"``, one curve per
    strand from root to tip, widths per vertex, the strand names in the
    ``hairlab:strands`` attribute) and ``Cards`` (``Mesh`` with ``primvars:st``).
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, Vt

    path = Path(path)
    if path.suffix not in (".usda", ".usdc", ".usd"):
        raise ValueError(f"path: expected a .usda, .usdc or .usd file, got {path.name}")
    if fps <= 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    tapered_widths(2, curve_width, taper)  # checks both before anything is written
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
            curves.CreateWrapAttr(UsdGeom.Tokens.pinned)
            curves.CreateCurveVertexCountsAttr(Vt.IntArray([N] * len(names)))
            widths = np.tile(tapered_widths(N, curve_width, taper), len(names)).astype(np.float32)
            curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(widths))
            curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
            curves.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*KIND_COLORS[kind])]))
            curves.GetPrim().CreateAttribute("hairlab:strands", Sdf.ValueTypeNames.StringArray).Set(
                Vt.StringArray(names))
            attr = curves.CreatePointsAttr()
            extent = curves.CreateExtentAttr()
            for f, p in zip(fr, pts):
                ok = np.isfinite(p).all(axis=1)
                p = np.where(ok[:, None], p, 0.0).astype(np.float32)
                attr.Set(Vt.Vec3fArray.FromNumpy(p), Usd.TimeCode(float(f)))
                lo, hi = p.min(axis=0) - 0.5 * curve_width, p.max(axis=0) + 0.5 * curve_width
                box = Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))])
                extent.Set(box, Usd.TimeCode(float(f)))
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


#: the USD schema's catmullRom basis (rows: weights of the 4 control points for 1, t, t^2, t^3)
_CATMULL_ROM = 0.5 * np.array([[0, 2, 0, 0], [-1, 0, 1, 0], [2, -5, 4, -1], [-1, 3, -3, 1]], dtype=float)
_BSPLINE = np.array([[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]], dtype=float) / 6


def evaluate_basis_curve(points: np.ndarray, *, basis: str = "catmullRom", wrap: str = "pinned",
                         samples: int = 8) -> np.ndarray:
    """One cubic ``BasisCurves`` curve evaluated as the USD schema defines it.

    Parameters
    ----------
    points : (n, 3) array
        The curve's control points (n >= 4, or n >= 2 for ``wrap="pinned"``).
    basis : {"catmullRom", "bspline"}
    wrap : {"nonperiodic", "pinned", "periodic"}
        ``nonperiodic``: segments of 4 consecutive points, step 1, so the curve runs from
        the second point to the second-to-last. ``pinned``: the schema's phantom end
        points (``2 P0 - P1`` and ``2 Pn-1 - Pn-2``) are added first, so a catmullRom
        curve runs from the first point to the last. ``periodic``: the points wrap.
    samples : int
        Points per segment (the segment's end is the next one's start).

    Returns
    -------
    (m, 3) array
        Points along the curve, from its start to its end.
    """
    P = np.asarray(points, dtype=float)
    M = {"catmullRom": _CATMULL_ROM, "bspline": _BSPLINE}.get(basis)
    if M is None:
        raise ValueError(f"basis: expected 'catmullRom' or 'bspline', got {basis!r}")
    if wrap == "pinned":
        P = np.concatenate([2 * P[:1] - P[1:2], P, 2 * P[-1:] - P[-2:-1]])
    elif wrap == "periodic":
        P = np.concatenate([P, P[:3]])
    elif wrap != "nonperiodic":
        raise ValueError(f"wrap: expected 'nonperiodic', 'pinned' or 'periodic', got {wrap!r}")
    if len(P) < 4:
        raise ValueError(f"points: a cubic curve needs at least 4 control points, got {len(points)}")
    t = np.linspace(0, 1, samples + 1)
    T = np.stack([np.ones_like(t), t, t ** 2, t ** 3], axis=1) @ M  # (samples + 1, 4)
    seg = np.lib.stride_tricks.sliding_window_view(P, 4, axis=0).transpose(0, 2, 1)  # (segments, 4, 3)
    out = np.einsum("tk,skc->stc", T, seg)
    return np.concatenate([out[:, :-1].reshape(-1, 3), out[-1, -1:]])


def _usd_exporter(path, strands, *, roots, cards, fps, card_width, card_taper, options):
    """The ``"usd"`` exporter (registered in :mod:`hairlab.registry`): :func:`write_usd`, curves and cards."""
    return write_usd(path, strands, cards, fps=fps, taper=card_taper)
