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
from ._common import KIND_COLORS, Take, tapered_widths
from ._common import curves as _curves

__all__ = ["write_usd", "read_usd_summary", "evaluate_basis_curve"]


def write_usd(path: str | os.PathLike, strands: "pd.DataFrame | Take", cards: pd.DataFrame | None, *, fps: float,
              curve_width: float = 0.002, taper: float = 0.5) -> Path:
    """Write strands (and cards) as an animated USD stage.

    Parameters
    ----------
    path : path-like
        ``.usda`` (text) or ``.usdc`` (binary).
    strands : pandas.DataFrame or Take
        :data:`~hairlab.tables.STRANDS`, or a :class:`~hairlab.export._common.Take` giving it
        (and the cards) a block of frames at a time (then `cards` is ignored).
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

    A ``.usda`` file is written a block of frames at a time: usd-core writes the stage's
    unanimated part, and the time samples are written as text block by block, so memory
    does not grow with the take. A ``.usdc`` (crate) file is made by usd-core's layer in
    memory: it holds every time sample of the take until it is saved.
    """
    path = Path(path)
    if path.suffix not in (".usda", ".usdc", ".usd"):
        raise ValueError(f"path: expected a .usda, .usdc or .usd file, got {path.name}")
    if fps <= 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    tapered_widths(2, curve_width, taper)  # checks both before anything is written
    take = strands if isinstance(strands, Take) else Take.of(strands, cards)
    if path.suffix == ".usda":
        return _write_usda_streamed(path, take, fps=fps, curve_width=curve_width, taper=taper)
    return _write_usd_stage(path, take, fps=fps, curve_width=curve_width, taper=taper)


def _whole(take: Take, key: str) -> pd.DataFrame | None:
    """A take's filled table of `key` (``"node"``: strands, ``"vertex"``: cards) in one piece, or None."""
    if not take.has(key):
        return None
    parts = list(take.blocks(key))
    return pd.concat(parts, ignore_index=True) if parts else None


def _static_stage(fps: float, start: float, end: float):
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    root = UsdGeom.Xform.Define(stage, "/Hair")
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().customLayerData = {"generator": "hairlab", "fps": float(fps)}
    return stage


def _define_curves(stage, kind: str, names: list[str], N: int, curve_width: float, taper: float):
    from pxr import Gf, Sdf, UsdGeom, Vt

    curves = UsdGeom.BasisCurves.Define(stage, f"/Hair/{kind.capitalize()}")
    curves.CreateTypeAttr(UsdGeom.Tokens.cubic)
    curves.CreateBasisAttr(UsdGeom.Tokens.catmullRom)
    curves.CreateWrapAttr(UsdGeom.Tokens.pinned)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray([N] * len(names)))
    widths = np.tile(tapered_widths(N, curve_width, taper), len(names)).astype(np.float32)
    curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy(widths))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    curves.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*KIND_COLORS[kind])]))
    curves.GetPrim().CreateAttribute("hairlab:strands", Sdf.ValueTypeNames.StringArray).Set(Vt.StringArray(names))
    return curves


def _define_cards(stage, names: list[str], V: int, st: np.ndarray):
    from pxr import Gf, Sdf, UsdGeom, Vt

    faces = card_faces(V // 2)
    idx = (faces[None] + V * np.arange(len(names))[:, None, None]).reshape(-1, 4)
    mesh = UsdGeom.Mesh.Define(stage, "/Hair/Cards")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(idx)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx.ravel().astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    prim_st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    prim_st.Set(Vt.Vec2fArray.FromNumpy(st.astype(np.float32)))
    mesh.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*KIND_COLORS["captured"])]))
    mesh.GetPrim().CreateAttribute("hairlab:strands", Sdf.ValueTypeNames.StringArray).Set(Vt.StringArray(names))
    return mesh


def _curve_samples(p: np.ndarray, curve_width: float):
    """A frame's curve points (NaN as 0) and its extent, float32."""
    ok = np.isfinite(p).all(axis=1)
    p = np.where(ok[:, None], p, 0.0).astype(np.float32)
    lo, hi = p.min(axis=0) - 0.5 * curve_width, p.max(axis=0) + 0.5 * curve_width
    return p, np.array([lo, hi], dtype=np.float32)


def _card_samples(p: np.ndarray):
    p = np.where(np.isfinite(p), p, 0.0).astype(np.float32)
    return p, np.array([p.min(0), p.max(0)], dtype=np.float32)


def _card_arrays(c: pd.DataFrame, names: list[str], V: int):
    """Card frames (F,) and vertices (F, S * V, 3) of a block, in the mesh's order."""
    c = c.sort_values(["frame", "strand", "vertex"])
    fr = np.unique(c.frame.to_numpy())
    return fr, c[["x", "y", "z"]].to_numpy(dtype=np.float32).reshape(len(fr), len(names) * V, 3)


def _card_layout(take: Take):
    """Card strands (sorted), vertices per card, and the first frame's texture coordinates; None if no cards."""
    if not take.has("vertex"):
        return None
    names, V, st = sorted(take.strands_present("vertex")), 0, None
    for c in take.raw("vertex"):
        if len(c):
            V = max(V, int(c.vertex.max()) + 1)
    if not names:
        return None
    for c in take.blocks("vertex"):
        if len(c):
            c = c.sort_values(["frame", "strand", "vertex"])
            st = c[c.frame == c.frame.iloc[0]][["u", "v"]].to_numpy(dtype=np.float32)
            break
    return names, V, st


def _write_usd_stage(path: Path, take: Take, *, fps, curve_width, taper) -> Path:
    """The whole stage through usd-core's API, in memory until saved (``.usdc``)."""
    from pxr import Gf, Usd, Vt

    strands = _whole(take, "node")
    if strands is None:
        strands = pd.DataFrame({"frame": pd.Series(dtype="int64")})
    with atomic_path(path, suffix=".tmp" + path.suffix) as tmp:  # USD picks the format by extension
        os.unlink(tmp)  # CreateNew makes the file itself
        frames = np.unique(strands.frame.to_numpy()) if len(strands) else np.array([0])
        mem = _static_stage(fps, float(frames.min()), float(frames.max()))
        stage = Usd.Stage.CreateNew(str(tmp))
        stage.GetRootLayer().TransferContent(mem.GetRootLayer())
        for kind in STRAND_KINDS if len(strands) else ():
            c = _curves(strands, kind)
            if c is None:
                continue
            fr, names, pts, N = c
            curves = _define_curves(stage, kind, names, N, curve_width, taper)
            attr = curves.CreatePointsAttr()
            extent = curves.CreateExtentAttr()
            for f, p in zip(fr, pts):
                p, box = _curve_samples(p, curve_width)
                attr.Set(Vt.Vec3fArray.FromNumpy(p), Usd.TimeCode(float(f)))
                extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, b)) for b in box]), Usd.TimeCode(float(f)))
        layout = _card_layout(take)
        if layout is not None:
            names, V, st = layout
            cards = _whole(take, "vertex")
            mesh = _define_cards(stage, names, V, st)
            attr = mesh.CreatePointsAttr()
            extent = mesh.CreateExtentAttr()
            for f, p in zip(*_card_arrays(cards, names, V)):
                p, box = _card_samples(p)
                attr.Set(Vt.Vec3fArray.FromNumpy(p), Usd.TimeCode(float(f)))
                extent.Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, b)) for b in box]), Usd.TimeCode(float(f)))
        stage.GetRootLayer().Save()
        del stage
    return path


_ROW = "(%.9g, %.9g, %.9g)"  # 9 significant digits give every float32 back exactly


def _sample_line(frame: int, p: np.ndarray) -> str:
    return f"            {int(frame)}: [" + ", ".join(map(_ROW.__mod__, map(tuple, p.tolist()))) + "],\n"


class _Samples:
    """One time-sampled attribute's ``.timeSamples`` dictionary, written to its own temporary text file."""

    def __init__(self, folder: Path, decl: str):
        import tempfile

        fd, name = tempfile.mkstemp(prefix=".usda-samples.", suffix=".tmp", dir=folder)
        self.path = Path(name)
        self.file = os.fdopen(fd, "w")
        self.decl = decl

    def add(self, frame, p: np.ndarray) -> None:
        self.file.write(_sample_line(frame, p))

    def copy_to(self, out) -> None:
        import shutil

        self.file.close()
        out.write(f"        {self.decl}.timeSamples = {{\n")
        with open(self.path) as f:
            shutil.copyfileobj(f, out, 1 << 20)
        out.write("        }\n")

    def remove(self) -> None:
        self.file.close()
        self.path.unlink(missing_ok=True)


def _write_usda_streamed(path: Path, take: Take, *, fps, curve_width, taper) -> Path:
    """A ``.usda`` stage whose time samples are written a block at a time (see :func:`write_usd`)."""
    samples: dict[str, dict[str, _Samples]] = {}
    layout: dict[str, tuple] = {}  # prim -> (names, N)
    lo = hi = None
    cards = _card_layout(take)
    try:
        for block in take.blocks("node"):
            if not len(block):
                continue
            lo = int(block.frame.min()) if lo is None else min(lo, int(block.frame.min()))
            hi = int(block.frame.max()) if hi is None else max(hi, int(block.frame.max()))
            for kind in STRAND_KINDS:
                c = _curves(block, kind)
                if c is None:
                    continue
                fr, names, pts, N = c
                if kind not in layout:
                    layout[kind] = (names, N)
                    samples[kind] = {"points": _Samples(path.parent, "point3f[] points"),
                                     "extent": _Samples(path.parent, "float3[] extent")}
                elif layout[kind] != (names, N):
                    raise ValueError(f"strands: the {kind} strands or their nodes change between frames")
                for f, p in zip(fr, pts):
                    p, box = _curve_samples(p, curve_width)
                    samples[kind]["points"].add(f, p)
                    samples[kind]["extent"].add(f, box)
        if cards is not None:
            names, V, st = cards
            samples["cards"] = {"points": _Samples(path.parent, "point3f[] points"),
                                "extent": _Samples(path.parent, "float3[] extent")}
            for block in take.blocks("vertex"):
                if not len(block):
                    continue
                for f, p in zip(*_card_arrays(block, names, V)):
                    p, box = _card_samples(p)
                    samples["cards"]["points"].add(f, p)
                    samples["cards"]["extent"].add(f, box)
        stage = _static_stage(fps, float(lo if lo is not None else 0), float(hi if hi is not None else 0))
        for kind in STRAND_KINDS:
            if kind in layout:
                _define_curves(stage, kind, *layout[kind], curve_width, taper)
        if cards is not None:
            _define_cards(stage, cards[0], cards[1], cards[2])
        text = stage.GetRootLayer().ExportToString()
        with atomic_path(path, suffix=".tmp" + path.suffix) as tmp, open(tmp, "w") as out:
            pos = 0
            for prim, attrs in samples.items():
                head = f'def {"Mesh" if prim == "cards" else "BasisCurves"} "{prim.capitalize()}"\n    {{\n'
                at = text.index(head, pos) + len(head)
                out.write(text[pos:at])
                for s in attrs.values():
                    s.copy_to(out)
                pos = at
            out.write(text[pos:])
    finally:
        for attrs in samples.values():
            for s in attrs.values():
                s.remove()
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
    """The ``"usd"`` exporter (registered in :mod:`hairlab.registry`): :func:`write_usd`, curves and cards.
    `strands` may be a :class:`~hairlab.export._common.Take` (flag ``streams``: written block by block)."""
    return write_usd(path, strands, cards, fps=fps, taper=card_taper)
