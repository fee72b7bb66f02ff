"""The 3D result reprojected into every camera of the mosaic: layers the user toggles (key O), made on first use.

For every camera and frame, the triangulated and cleaned strands (``output/strands.parquet``'s
captured strands, else the chain root-stripes of ``output/points3d.parquet``) are projected
with the camera's lens model (:meth:`hairlab.camera.Camera.project`) and drawn as cyan
polylines through the stripes, with a cyan cross on each reprojected stripe centre. Where a
tracked 2D point and the reprojection of its 3D point disagree by more than the review's
threshold (``[triangulate] outlier_threshold`` px), both are marked (hollow squares) and a
white line joins them. A third layer, ``card outlines`` (hidden until its eye is clicked),
draws each captured strand's hair card outline through the same cameras.

The converters are pure (tested without a viewer); the layer code is at the end. Segments
are napari Vectors (frame, row, col) in mosaic pixels, sliced per frame by napari; a
segment leaving its camera's image is left out, so nothing spills into a neighbour's tile.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from hairlab.camera import CameraGroup

from .convert import Layout

__all__ = ["project_polylines", "vectors_to_pixels", "reprojected_points", "disagreements", "overlay_layers",
           "toggle_overlay", "card_outlines", "OVERLAY_COLOR", "LINK_COLOR", "CARD_COLOR"]

#: the reprojection's colour: no dye, mark or backdrop has it
OVERLAY_COLOR = (0.0, 0.9, 1.0, 1.0)
#: the line from a tracked point to its reprojection, where they disagree
LINK_COLOR = (1.0, 1.0, 1.0, 1.0)
#: the card outlines' colour (a layer of its own, hidden until its eye is clicked)
CARD_COLOR = (1.0, 0.6, 0.15, 0.9)
KINDS = ("reprojection", "reprojected", "card outlines")


def project_polylines(polylines: np.ndarray, frames, names, cameras: CameraGroup, layout: Layout, *,
                      subdivide: int = 3) -> tuple[np.ndarray, pd.DataFrame]:
    """3D polylines projected into every camera of `layout`, as napari Vectors in the mosaic.

    Parameters
    ----------
    polylines : (F, S, K, 3) array
        K points per strand and frame (metres); NaN points break the line there.
    frames : (F,) ints
    names : (S,) str
    cameras : CameraGroup
    layout : Layout
    subdivide : int
        Pieces per 3D segment: a straight segment's image is curved by the lens.

    Returns
    -------
    data : (N, 2, 3) array
        napari Vectors: start (frame, row, col) and projection (0, d_row, d_col) per piece.
    features : pandas.DataFrame
        camera, frame, strand, segment (the piece's index along its polyline).
    """
    P = np.asarray(polylines, float)
    F, S, K, _ = P.shape
    n = max(int(subdivide), 1)
    t = np.arange(n * (K - 1) + 1) / n
    k0 = np.minimum(np.floor(t).astype(int), K - 2) if K > 1 else np.zeros(len(t), int)
    w = (t - k0)[None, None, :, None]
    a, b = P[:, :, k0], P[:, :, np.minimum(k0 + 1, K - 1)]
    with np.errstate(invalid="ignore"):  # a point beside a missing one is still drawn (NaN * 0 is NaN)
        dense = np.where(w == 0, a, np.where(w == 1, b, a * (1 - w) + b * w))  # (F, S, M, 3)
    M = dense.shape[2]
    fr = np.repeat(np.asarray(frames, np.int64), S * (M - 1))
    st = np.tile(np.repeat(np.asarray(names, dtype=object), M - 1), F)
    seg = np.tile(np.arange(M - 1), F * S)
    datas, feats = [], []
    for cam in cameras.cameras:
        if cam.name not in layout.cameras:
            continue
        uv = cam.project(dense.reshape(-1, 3)).reshape(F, S, M, 2)
        depth = cam.world_to_camera(dense.reshape(-1, 3))[:, 2].reshape(F, S, M)
        W, H = cam.size
        ok = np.isfinite(uv).all(-1) & (depth > 0) & (uv[..., 0] >= -0.5) & (uv[..., 0] <= W - 0.5) \
            & (uv[..., 1] >= -0.5) & (uv[..., 1] <= H - 0.5)
        a, b = uv[:, :, :-1].reshape(-1, 2), uv[:, :, 1:].reshape(-1, 2)
        keep = (ok[:, :, :-1] & ok[:, :, 1:]).ravel()
        names_c = np.full(keep.sum(), cam.name, dtype=object)
        r0, c0 = layout.to_mosaic(names_c, a[keep, 0], a[keep, 1])
        r1, c1 = layout.to_mosaic(names_c, b[keep, 0], b[keep, 1])
        f = fr[keep].astype(float)
        datas.append(np.stack([np.c_[f, r0, c0], np.c_[np.zeros_like(f), r1 - r0, c1 - c0]], axis=1))
        feats.append(pd.DataFrame({"camera": names_c.astype(str), "frame": fr[keep], "strand": st[keep].astype(str),
                                   "segment": seg[keep]}))
    if not datas:
        return np.empty((0, 2, 3)), pd.DataFrame({"camera": [], "frame": [], "strand": [], "segment": []})
    return np.concatenate(datas), pd.concat(feats, ignore_index=True)


def vectors_to_pixels(data: np.ndarray, features: pd.DataFrame, layout: Layout) -> pd.DataFrame:
    """Inverse of :func:`project_polylines`: camera, frame, strand, segment, x0, y0, x1, y1 (camera pixels)."""
    data = np.asarray(data, float).reshape(-1, 2, 3)
    cams = features.camera.astype(str).to_numpy()
    off = layout.offsets[layout.index(cams)].reshape(-1, 2) if len(cams) else np.zeros((0, 2))
    start, end = data[:, 0], data[:, 0] + data[:, 1]
    return pd.DataFrame({"camera": cams, "frame": np.rint(start[:, 0]).astype(np.int64),
                         "strand": features.strand.astype(str).to_numpy(), "segment": features.segment.to_numpy(),
                         "x0": start[:, 2] - off[:, 1], "y0": start[:, 1] - off[:, 0],
                         "x1": end[:, 2] - off[:, 1], "y1": end[:, 1] - off[:, 0]})


def reprojected_points(points3d: pd.DataFrame, cameras: CameraGroup) -> pd.DataFrame:
    """Every 3D stripe point projected into every camera: camera, frame, strand, stripe, x, y (in its image)."""
    rows = []
    p = points3d[points3d[["x", "y", "z"]].notna().all(axis=1)]
    xyz = p[["x", "y", "z"]].to_numpy(float)
    for cam in cameras.cameras:
        uv = cam.project(xyz)
        depth = cam.world_to_camera(xyz)[:, 2]
        W, H = cam.size
        ok = np.isfinite(uv).all(1) & (depth > 0) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & \
            (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
        rows.append(pd.DataFrame({"camera": cam.name, "frame": p.frame.to_numpy()[ok],
                                  "strand": p.strand.to_numpy()[ok], "stripe": p.stripe.to_numpy()[ok],
                                  "x": uv[ok, 0], "y": uv[ok, 1]}))
    if not rows:
        return pd.DataFrame(columns=["camera", "frame", "strand", "stripe", "x", "y"])
    return pd.concat(rows, ignore_index=True)


def disagreements(tracks2d: pd.DataFrame, reprojected: pd.DataFrame, *, threshold: float) -> pd.DataFrame:
    """Tracked 2D points farther than `threshold` px from their 3D point's reprojection.

    Returns
    -------
    pandas.DataFrame
        camera, frame, strand, stripe, x, y (the tracked point), rx, ry (the reprojection), distance (px).
    """
    key = ["camera", "frame", "strand", "stripe"]
    t = tracks2d[tracks2d.x.notna() & (tracks2d.status != "predicted")][key + ["x", "y"]]
    m = t.merge(reprojected.rename(columns={"x": "rx", "y": "ry"}), on=key, how="inner")
    m["distance"] = np.hypot(m.x - m.rx, m.y - m.ry)
    return m[m.distance > threshold].reset_index(drop=True)


def card_outlines(cards: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, list]:
    """(F, S, 2 N + 1, 3) closed outline of each captured strand's card (left edge root to tip, right edge back),
    its frames and strand names, from :data:`~hairlab.tables.CARDS`."""
    c = cards[cards.kind == "captured"].sort_values(["frame", "strand", "vertex"])
    if not len(c):
        return np.empty((0, 0, 0, 3)), np.zeros(0, np.int64), []
    frames = np.unique(c.frame.to_numpy())
    names = list(dict.fromkeys(c.strand))
    V = int(c.vertex.max()) + 1
    xyz = c[["x", "y", "z"]].to_numpy().reshape(len(frames), len(names), V, 3)
    ring = np.r_[np.arange(0, V, 2), np.arange(V - 1, 0, -2), 0]  # vertex 2k left, 2k + 1 right of node k
    return xyz[:, :, ring], frames, names


# -- layers --------------------------------------------------------------------------------------
def _polylines(session) -> tuple[np.ndarray, np.ndarray, list]:
    """(F, S, K, 3) cleaned strands (captured strands of strands.parquet) or the root-stripe chains."""
    from hairlab.view import load_scene

    scene = load_scene(session, densified=False, cards=False)
    path = scene.session.output_dir / "strands.parquet"
    if path.is_file():
        from hairlab.io import read_parquet
        from hairlab.tables import STRANDS

        st = read_parquet(path, list(STRANDS))
        st = st[st.kind == "captured"].sort_values(["frame", "strand", "node"])
        names = list(dict.fromkeys(st.strand))
        if len(st) and sorted(names) == sorted(scene.strand_names) and st.frame.nunique() == len(scene.frames):
            N = int(st.node.max()) + 1
            xyz = st[["x", "y", "z"]].to_numpy().reshape(len(scene.frames), len(names), N, 3)
            return xyz, scene.frames, names
    return scene.chain_all(), scene.frames, scene.strand_names


def overlay_layers(session, layout: Layout, tracks2d: pd.DataFrame | None, *, visible: bool = False) -> list:
    """napari layer data tuples: the reprojection (Vectors: skeleton pieces, and lines from disagreeing tracked
    points to their reprojection) and the reprojected stripes (Points: centres, and squares on both ends of
    each disagreement); [] before triangulation."""
    from hairlab.io import read_parquet
    from hairlab.session import Session
    from hairlab.tables import POINTS3D

    s = session if isinstance(session, Session) else Session(session)
    p3 = s.output("points3d")
    if not p3.is_file():
        return []
    cams = s.calibration
    lines, frames, names = _polylines(s)
    data, feats = project_polylines(lines, frames, names, cams, layout)
    pts = read_parquet(p3, list(POINTS3D))
    rep = reprojected_points(pts, cams)
    rep = rep[rep.camera.isin(layout.cameras)]
    colors = [OVERLAY_COLOR] * len(data)
    marks = np.empty((0, 3))
    if tracks2d is not None and len(tracks2d):
        bad = disagreements(tracks2d, rep, threshold=s.config.triangulate.outlier_threshold)
        bad = bad[bad.camera.isin(layout.cameras)]
        if len(bad):
            r0, c0 = layout.to_mosaic(bad.camera.to_numpy(), bad.x.to_numpy(), bad.y.to_numpy())
            r1, c1 = layout.to_mosaic(bad.camera.to_numpy(), bad.rx.to_numpy(), bad.ry.to_numpy())
            f = bad.frame.to_numpy(float)
            link = np.stack([np.c_[f, r0, c0], np.c_[np.zeros_like(f), r1 - r0, c1 - c0]], axis=1)
            data = np.concatenate([data, link])
            colors += [LINK_COLOR] * len(link)
            feats = pd.concat([feats, pd.DataFrame({"camera": bad.camera.astype(str), "frame": bad.frame,
                                                    "strand": bad.strand.astype(str), "segment": -1})],
                              ignore_index=True)  # segment -1: a tracked point's line to its reprojection
            marks = np.concatenate([np.c_[f, r0, c0], np.c_[f, r1, c1]])
    r, c = layout.to_mosaic(rep.camera.to_numpy(), rep.x.to_numpy(float), rep.y.to_numpy(float))
    centres = np.c_[rep.frame.to_numpy(float), r, c]
    meta = {"hairlab_session": str(s.root), "layout": layout.to_dict()}
    mtime = p3.stat().st_mtime
    point_data = np.concatenate([centres, marks]) if len(marks) else centres
    symbols = np.array(["disc"] * len(centres) + ["square"] * len(marks), dtype=object)
    face = np.array([OVERLAY_COLOR] * len(centres) + [(0.0, 0.0, 0.0, 0.0)] * len(marks))
    size = np.r_[np.full(len(centres), 3.5), np.full(len(marks), 16.0)]
    edge = np.array(colors) if len(colors) else OVERLAY_COLOR
    out = [(data, {"name": "reprojection", "features": feats, "edge_color": edge,
                   "edge_width": 1.0, "length": 1.0, "vector_style": "line", "visible": visible,
                   "metadata": meta | {"kind": "reprojection", "points3d_mtime": mtime}}, "vectors")]
    cards_path = s.output_dir / "cards.parquet"
    if cards_path.is_file():
        from hairlab.tables import CARDS

        ring, cframes, cnames = card_outlines(read_parquet(cards_path, list(CARDS)))
        if len(cnames):
            cdata, cfeats = project_polylines(ring, cframes, cnames, cams, layout, subdivide=1)
        if len(cnames) and len(cdata):  # napari takes no empty colour arrays
            out.append((cdata, {"name": "card outlines", "features": cfeats,
                                "edge_color": np.tile(CARD_COLOR, (len(cdata), 1)),
                                "edge_width": 1.0, "length": 1.0, "vector_style": "line", "visible": False,
                                "metadata": meta | {"kind": "card outlines"}}, "vectors"))
    if len(point_data):
        out.append((point_data, {"name": "reprojected stripes", "symbol": symbols, "face_color": face,
                                 "border_color": np.tile(OVERLAY_COLOR, (len(point_data), 1)), "border_width": 0.15,
                                 "size": size,
                                 "visible": visible, "metadata": meta | {"kind": "reprojected"}}, "points"))
    return out


def toggle_overlay(viewer) -> bool:
    """Show or hide the reprojection (rebuilt first if points3d changed since it was drawn); whether shown."""
    from ._layers import layers_of, layout_of
    from ._state import session_of, state_for

    have = layers_of(viewer)
    layer = have.get("reprojection")
    root = session_of(viewer)
    if root is None:
        return False
    show = not (layer is not None and layer.visible)
    if show:
        from hairlab.session import Session

        p3 = Session(root).output("points3d")
        stale = layer is None or (p3.is_file() and p3.stat().st_mtime != layer.metadata.get("points3d_mtime"))
        if stale:
            st = state_for(viewer)
            for kind in KINDS:
                if kind in have:
                    viewer.layers.remove(have[kind])
            for data, kw, kind in overlay_layers(root, layout_of(viewer), st.tracks if st else None, visible=True):
                getattr(viewer, f"add_{kind}")(data, **kw)
            return "reprojection" in layers_of(viewer)
    for kind in KINDS[:2] if show else KINDS:  # the card outlines only when their eye is clicked
        if kind in layers_of(viewer):
            layers_of(viewer)[kind].visible = show
    return show
