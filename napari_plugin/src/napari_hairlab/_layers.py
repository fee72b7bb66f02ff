"""Keep the viewer's layers in step with a :class:`~._state.SessionState`, and find things in them.

Layers are updated in place (data, features, colours), so the user's layer settings
(visibility, opacity, zoom) survive a retrack. Names are drawn by a small ``labels``
layer that holds only the names that can be read at the current zoom and frame
(:func:`~napari_hairlab.convert.place_labels`), refreshed when the view, the frame or
the edits change.
"""

from __future__ import annotations

import contextlib
import itertools
import warnings
import weakref

import numpy as np
import pandas as pd

from ._reader import (
    meta,
    names_kwargs,
    names_layer,
    points_kwargs,
    points_layer,
    tracks_kwargs,
    tracks_layer,
)
from .convert import LOW_CONFIDENCE, Layout, labels_to_points, place_labels, tracks_to_points, tracks_to_tracks_layer

__all__ = ["layers_of", "layout_of", "camera_at", "world_point", "refresh_names", "refresh_tracks",
           "find_point", "follow_state", "show_frame_points", "show_frame_tracks", "ensure_marks", "tracks_payload",
           "update_text", "one_names_update", "show_selection", "show_proposals", "zoom_to_camera", "zoom_to_grid",
           "to_screen", "UI"]

#: per viewer: what the names' priorities depend on (selection, hover, recent edits, proposals)
UI: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
#: stamps of the names' updates, asked for and done (an update asked for soon is not done if one ran since)
_TEXTS = itertools.count()

_TEXT = {"string": "{label}", "size": 9, "color": (1.0, 1.0, 1.0, 1.0), "anchor": "upper_left",
         "translation": (0, -3, 5)}
#: a name's box on screen (px): about six characters of the text above
TEXT_BOX = (54.0, 13.0)
#: a point's radius on screen (px) that a name's plate keeps clear of, where it can (points are 9 px)
POINT_RADIUS = 5.0
#: white names on dark plates, so that a name reads on the white backdrop and on dark hair alike. A plate
#: is a row of squares in a layer of their own under the names (markers: a halo of shifted texts cost four
#: more texts);
#: screen px: the squares' side and step (a marker is drawn a pixel smaller than its size), the plates'
#: centre row from the text's anchor (napari puts the text just above it), the width of a character of
#: the names' font and the margin left and right
PLATE = {"side": 15.0, "step": 13.0, "row": -10.5, "char": 8.0, "pad": 3.0, "color": "#0000009e"}


def ui(viewer) -> dict:
    got = UI.get(viewer)
    if got is None:
        got = UI[viewer] = {"selected": [], "hover": None, "recent": [], "proposals": None, "texts": True,
                             "color_by": "dye"}
    return got


def layers_of(viewer) -> dict[str, object]:
    """kind -> layer for the layers the reader (or these functions) made."""
    return {layer.metadata["kind"]: layer for layer in viewer.layers
            if layer.metadata.get("hairlab_session") and layer.metadata.get("kind")}


def layout_of(viewer) -> Layout | None:
    for layer in viewer.layers:
        if "layout" in layer.metadata:
            return Layout.from_dict(layer.metadata["layout"])
    return None


def camera_at(viewer, position) -> tuple[str, float, float] | None:
    """The camera under a world `position` (frame, row, col) and the pixel (x, y) there; None if on no camera."""
    lay = layout_of(viewer)
    if lay is None:
        return None
    cam, x, y = lay.locate(position[-2], position[-1])
    return (lay.cameras[int(cam[0])], float(x[0]), float(y[0])) if cam[0] >= 0 else None


def world_point(viewer, camera: str, x: float, y: float, frame: int) -> np.ndarray:
    """World (frame, row, col) of pixel (`x`, `y`) of `camera`."""
    r, c = layout_of(viewer).to_mosaic([camera], [x], [y])
    return np.array([float(frame), r[0], c[0]])


#: per points layer: the symbols last given to it (napari converts symbols one by one, the slowest part
#: of an update of a whole take's points; most updates change none)
_SYMBOLS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _set_points(layer, data, kwargs) -> None:
    # data first (it resizes features), then the features and colours that go with it
    with layer.events.blocker_all():
        same = len(layer.data) == len(data)
        layer.data = data
        layer.features = kwargs["features"]
        if len(data):
            layer.face_color = kwargs["face_color"]
            layer.border_color = kwargs["border_color"]
            symbols = np.asarray(kwargs["symbol"], dtype=object)
            if not (same and np.array_equal(_SYMBOLS.get(layer, ()), symbols)):
                layer.symbol = symbols
                _SYMBOLS[layer] = symbols
    layer.refresh()


def _add(viewer, data, kwargs, kind: str):
    # above the cameras and their stripes, below the marks the widgets add
    layer = viewer.add_points(data, **kwargs) if kind != "tracks" else viewer.add_tracks(data, **kwargs)
    order = ["video", "stripes", "tracks", "names", "points", "proposals", "plates", "labels", "selection"]
    want = sorted(range(len(viewer.layers)), key=lambda i: order.index(viewer.layers[i].metadata.get("kind"))
                  if viewer.layers[i].metadata.get("kind") in order else len(order))
    if want != list(range(len(viewer.layers))):
        viewer.layers.move_multiple(want, 0)
    _no_thumbnail(layer)
    return layer


def refresh_names(viewer, state) -> None:
    """The ``names`` layer shows the state's first-frame names."""
    lay = layout_of(viewer)
    data, feats = labels_to_points(state.labels, lay)
    layer = layers_of(viewer).get("names")
    if layer is None:
        _add(viewer, data, names_layer(state.root, lay, feats, state.colors), "names")
    else:
        _set_points(layer, data, names_kwargs(feats, state.colors))


def tracks_payload(tracks, layout: Layout, points, stripe_colors) -> dict:
    """What the ``points`` and ``tracks`` layers need to show `tracks`: pure conversions, so a worker
    thread can make them and the UI thread only hands them over. The points are in frame order."""
    data, feats = tracks_to_points(tracks, layout)
    order = np.argsort(data[:, 0], kind="stable")
    data, feats = data[order], feats.iloc[order].reset_index(drop=True)
    tdata, tfeats = tracks_to_tracks_layer(tracks, layout, points)
    return {"points": (data, feats, points_kwargs(feats, stripe_colors)),
            "tracks": (tdata, tfeats, tracks_kwargs(tfeats, stripe_colors)["features"])}


def _rows(kw: dict, a: int, b: int) -> dict:
    """Points `a`:`b` of a points layer's keyword arguments (features, colours, symbols)."""
    out = {"features": kw["features"].iloc[a:b].reset_index(drop=True)}
    out.update({k: kw[k][a:b] for k in ("face_color", "border_color", "symbol") if k in kw})
    return out


def show_frame_points(viewer) -> None:
    """The ``points`` layer shows the tracked points of the current frame.

    With the dock, the layer holds one frame's points, not the take's: a retrack or a
    move updates a few hundred points whatever the length of the take (a whole take's
    points made each edit stall the viewer, and napari cannot hold a long take's).
    """
    whole, layer = ui(viewer).get("points_whole"), layers_of(viewer).get("points")
    if whole is None or layer is None:
        return
    data, kw, frames = whole
    f = int(viewer.dims.current_step[0]) if viewer.dims.ndim else 0
    a, b = np.searchsorted(frames, [f, f + 1])
    _set_points(layer, data[a:b], _rows(kw, a, b))


def _take_points(viewer, state, points) -> None:
    """Keep the take's tracked points (`points`: from :func:`tracks_payload`) and show the current frame's."""
    data, feats, kw = points
    by = ui(viewer).get("color_by", "dye")
    if by != "dye" and len(feats):  # the payload (made in a worker) is coloured by dye
        kw = points_kwargs(feats, state.colors, color_by=by)
    ui(viewer)["points_whole"] = (data, kw, np.rint(data[:, 0]).astype(int))
    have = layers_of(viewer)
    if "points" in have:
        show_frame_points(viewer)
        return
    if "names" in have:  # the tracked points show the names from now on
        have["names"].visible = False
    f = int(viewer.dims.current_step[0]) if viewer.dims.ndim else 0
    a, b = np.searchsorted(ui(viewer)["points_whole"][2], [f, f + 1])
    _add(viewer, data[a:b], points_layer(state.root, layout_of(viewer), feats.iloc[:0], state.colors)
         | _rows(kw, a, b), "points")


def refresh_tracks(viewer, state, payload: dict | None = None, *, later=lambda fn, **_: fn()) -> None:
    """The ``points`` and ``tracks`` layers show the state's tracks (made if missing).

    `payload`: from :func:`tracks_payload` (made here if not given); ``later(fn, key=...,
    after_draw=True)`` runs the trajectories' update at a coming turn of the event loop,
    after the draw of the new points and names, so that no turn does both.
    """
    if state.tracks is None:
        return
    lay, have = layout_of(viewer), layers_of(viewer)
    payload = payload or tracks_payload(state.tracks, lay, state.points, state.colors)
    _take_points(viewer, state, payload["points"])
    tdata, tfeats, tkw = payload["tracks"]
    if not len(tdata):
        return
    if "tracks" not in have:
        t = _add(viewer, tdata, tracks_layer(state.root, lay, tfeats, state.colors), "tracks")
        if ui(viewer).get("color_by", "dye") != "dye":
            _color_tracks(t, state.colors, ui(viewer)["color_by"])
        if "points_whole" not in ui(viewer):  # with the dock, the layer holds the frames round the current one
            return
    later(lambda: _take_tracks(viewer, state, payload["tracks"]), key="trajectories", after_draw=True)


#: frames of trajectories the ``tracks`` layer holds beyond the current frame's tails, on either side: a
#: move within them changes nothing, a move past them takes the frames round the new one
TRACK_MARGIN = 16


def _take_tracks(viewer, state, tracks) -> None:
    """Keep the take's trajectories (`tracks`: from :func:`tracks_payload`) and show those round the
    current frame (the whole take's, when the points layer holds the whole take: no dock)."""
    tdata, _, tkw = tracks
    windowed = ui(viewer).get("points_whole") is not None  # as the points: with the dock
    ui(viewer)["tracks_whole"] = (tdata, tkw, np.rint(tdata[:, 1]).astype(int), state.colors) if windowed else None
    ui(viewer).pop("tracks_window", None)
    if windowed:
        show_frame_tracks(viewer)
    elif "tracks" in layers_of(viewer):
        _set_tracks(layers_of(viewer)["tracks"], tdata, tkw, state.colors, ui(viewer).get("color_by", "dye"))


def show_frame_tracks(viewer) -> None:
    """The ``tracks`` layer holds the trajectories of the frames round the current one.

    Like the points (:func:`show_frame_points`): a retrack updates a few dozen frames'
    trajectories whatever the length of the take, and a long take's never sit in napari
    at once. The layer draws each point's last ``tail_length`` frames; it holds
    :data:`TRACK_MARGIN` more on either side, so most moves change nothing.
    """
    got, layer = ui(viewer).get("tracks_whole"), layers_of(viewer).get("tracks")
    if got is None or layer is None:
        return
    tdata, tkw, frames, colors = got
    f = int(viewer.dims.current_step[0]) if viewer.dims.ndim else 0
    tail = int(layer.tail_length)
    win = ui(viewer).get("tracks_window")
    if win is not None and win[0] <= max(f - tail, 0) and f <= win[1]:
        return
    lo, hi = max(f - tail - TRACK_MARGIN, 0), f + TRACK_MARGIN
    keep = (frames >= lo) & (frames <= hi)
    if not keep.any():  # napari holds no empty tracks layer; a track of one vertex draws nothing
        keep[:1] = True
    _set_tracks(layer, tdata[keep], tkw[keep].reset_index(drop=True), colors, ui(viewer).get("color_by", "dye"))
    ui(viewer)["tracks_window"] = (lo, hi)


def _set_tracks(layer, data, features, stripe_colors, by: str) -> None:
    with warnings.catch_warnings():  # new data drops the features for a moment: napari warns
        warnings.simplefilter("ignore", UserWarning)
        layer.data = data
    layer.features = features
    _color_tracks(layer, stripe_colors, by)


def _no_thumbnail(layer) -> None:
    """Keep `layer`'s thumbnail in the layer list as it is.

    napari redraws every layer's thumbnail at each slice and refresh, and the layer list
    repaints its row: for the mosaic's layers that was about a tenth of a time-slider move,
    for a picture nobody reads while scrubbing.
    """
    layer._update_thumbnail = lambda *_, **__: None


def _color_tracks(layer, stripe_colors, by: str) -> None:
    """Colour the ``tracks`` layer by dye or strand."""
    from ._reader import dye_colormap, strand_colormap

    prop = "dye_level" if by == "dye" else "strand_level"
    if prop not in layer.features:
        return
    layer.colormaps_dict = {"dye_level": dye_colormap(), "strand_level": strand_colormap(stripe_colors, layer.features)}
    layer.color_by = prop


def set_color_by(viewer, state, by: str) -> None:
    """Colour the tracked points and the trajectories by `by` ("dye" or "strand"); kept across refreshes."""
    from .convert import COLOR_BY

    if by not in COLOR_BY:
        raise ValueError(f"by: expected one of {', '.join(COLOR_BY)}, got {by!r}")
    ui(viewer)["color_by"] = by
    have = layers_of(viewer)
    whole = ui(viewer).get("points_whole")
    if whole is not None and state is not None and len(whole[0]):
        data, kw, frames = whole
        ui(viewer)["points_whole"] = (data, points_kwargs(kw["features"], state.colors, color_by=by), frames)
        show_frame_points(viewer)
    t = have.get("tracks")
    if t is not None and len(t.data) and state is not None:
        _color_tracks(t, state.colors, by)  # the window's colours; a new window takes ui's color_by


def find_point(layer, frame: int, camera: str, strand: str, stripe: int) -> int | None:
    """Index of (`camera`, `strand`, `stripe`) at `frame` in a ``points`` or ``names`` layer; None if absent."""
    if not len(layer.data):
        return None
    f = layer.features
    hit = np.flatnonzero((np.rint(layer.data[:, 0]) == frame) & (f.camera.astype(str).to_numpy() == camera)
                         & (f.strand.astype(str).to_numpy() == strand)
                         & (f.stripe.astype(int).to_numpy() == int(stripe)))
    return int(hit[0]) if len(hit) else None


# -- marks the widgets put on top ------------------------------------------------------------
#: the marks' layers: a thick ring of a colour no dye has, hollow so the stripe under it shows
MARK_STYLE = {
    "proposals": {"size": 17, "border_color": "magenta", "canvas_size_limits": (13, 26)},
    "selection": {"size": 24, "border_color": "#ffd900", "canvas_size_limits": (20, 36)},
}


def ensure_marks(viewer) -> None:
    """Make the layers of the marks (proposals, selection), of the names' texts and of the cameras' names,
    if missing."""
    have = layers_of(viewer)
    lay = layout_of(viewer)
    if lay is None:
        return
    root = next(iter(have.values())).metadata["hairlab_session"]
    active = viewer.layers.selection.active
    for kind, style in MARK_STYLE.items():
        if kind not in have:
            _add(viewer, np.empty((0, 3)), {"name": kind, "face_color": "transparent", "border_width": 0.22,
                                            **style, "metadata": meta(root, kind, lay)}, kind)
    if "plates" not in have:  # the names' plates: a row of squares under each name
        _add(viewer, np.empty((0, 3)), {"name": "names (plates)", "size": 1, "symbol": "square",
                                        "face_color": PLATE["color"], "border_width": 0,
                                        "canvas_size_limits": (0, 10000),
                                        "features": pd.DataFrame({"name": pd.Series(dtype=int)}),
                                        "metadata": meta(root, "plates", lay)}, "plates")
    if "labels" not in have:  # each name's text, on its plate's first square (a point of its own: no text is
        # drawn for the plate's other squares, each of which costs the renderer as much as a name)
        _add(viewer, np.empty((0, 3)), {"name": "names (text)", "size": 1, "face_color": "transparent",
                                        "border_width": 0, "text": _TEXT,
                                        "features": pd.DataFrame({"label": pd.Series(dtype=str)}),
                                        "metadata": meta(root, "labels", lay)}, "labels")
    if "camera_names" not in have:  # which tile is which camera: its name above its top-left corner
        corner = lay.offsets.astype(float) - [2.0, 0.0]
        _add(viewer, corner, {"name": "camera names", "size": 1, "face_color": "transparent", "border_width": 0,
                              "text": {"string": "{camera}", "size": 12, "color": (1.0, 0.85, 0.2, 1.0),
                                       "anchor": "lower_left"},
                              "features": pd.DataFrame({"camera": pd.Series(list(lay.cameras), dtype=str)}),
                              "metadata": meta(root, "camera_names", lay)}, "camera_names")
    if active is not None:  # adding a layer makes it the active one: keep the user's
        viewer.layers.selection.active = active


def _set_marks(viewer, kind: str, data: np.ndarray) -> None:
    layer = layers_of(viewer)[kind]
    if len(data) or len(layer.data):
        with layer.events.blocker_all():
            layer.data = data.reshape(-1, 3)
            if len(data):  # new points would take napari's current colours, not the mark's
                layer.face_color = "transparent"
                layer.border_color = MARK_STYLE[kind]["border_color"]
        layer.refresh()


def show_selection(viewer, items: list[tuple[str, int, float, float]]) -> None:
    """Ring the selected points ((camera, frame, x, y) each) in yellow."""
    u = ui(viewer)
    u["selected_xy"] = [world_point(viewer, c, x, y, f) for c, f, x, y in items if np.isfinite([x, y]).all()]
    _set_marks(viewer, "selection", np.array(u["selected_xy"]))


def show_proposals(viewer, rows: pd.DataFrame | None) -> None:
    """Show proposed names (LABELS rows; NaN x, y are "not visible") as magenta rings, or none."""
    ui(viewer)["proposals"] = rows
    seen = rows[rows.x.notna()] if rows is not None and len(rows) else None
    if seen is None or not len(seen):
        data = np.empty((0, 3))
    else:
        r, c = layout_of(viewer).to_mosaic(seen.camera.to_numpy(), seen.x.to_numpy(float), seen.y.to_numpy(float))
        data = np.c_[seen.frame.to_numpy(float), r, c]
    _set_marks(viewer, "proposals", data)
    update_text(viewer)  # the proposed names ("s00:3?") are drawn with the others, in the same draw


# -- names that can be read --------------------------------------------------------------------
def _view(viewer):
    scene = getattr(viewer, "scene", None)  # napari >= 0.9
    return scene.camera if scene is not None else viewer.camera


def _candidates(viewer, frame: int) -> pd.DataFrame:
    """The points whose names could be drawn at `frame`: camera, strand, stripe, row, col, priority."""
    u, have = ui(viewer), layers_of(viewer)
    parts = []
    src = have.get("points") if "points" in have and have["points"].visible else have.get("names")
    if src is not None and len(src.data):
        at = np.rint(src.data[:, 0]) == frame
        f = src.features[at]
        pr = np.where(f.stripe.to_numpy() == 0, 50.0, 0.0) - f.stripe.to_numpy()  # roots name their strands
        if "confidence" in f:
            pr = pr + np.where((f.status.to_numpy() == "tracked") & (f.confidence.to_numpy() < LOW_CONFIDENCE),
                               300.0, 0.0)
        parts.append(pd.DataFrame({"camera": f.camera.to_numpy(), "strand": f.strand.to_numpy(),
                                   "stripe": f.stripe.to_numpy(), "row": src.data[at, 1], "col": src.data[at, 2],
                                   "priority": pr, "suffix": ""}))
    prop = u.get("proposals")
    if prop is not None and len(prop):
        p = prop[prop.x.notna() & (prop.frame == frame)]
        if len(p):
            r, c = layout_of(viewer).to_mosaic(p.camera.to_numpy(), p.x.to_numpy(float), p.y.to_numpy(float))
            parts.append(pd.DataFrame({"camera": p.camera.to_numpy(), "strand": p.strand.to_numpy(),
                                       "stripe": p.stripe.to_numpy(), "row": r, "col": c, "priority": 400.0,
                                       "suffix": "?"}))
    if not parts:
        return pd.DataFrame(columns=["camera", "strand", "stripe", "row", "col", "priority", "suffix"])
    out = pd.concat(parts, ignore_index=True)
    recent = set(u.get("recent", []))
    if recent:
        out.loc[[k in recent for k in zip(out.camera, out.strand, out.stripe)], "priority"] += 200.0
    for key, bonus in ((u.get("hover"), 500.0),):
        if key is not None:
            out.loc[(out.camera == key[0]) & (out.strand == key[1]) & (out.stripe == key[2]), "priority"] += bonus
    for xy in u.get("selected_xy", []):
        if int(round(xy[0])) == frame:
            out.loc[np.hypot(out.row - xy[1], out.col - xy[2]) < 1.0, "priority"] += 1000.0
    return out


@contextlib.contextmanager
def one_names_update(viewer):
    """Within the block, :func:`update_text` waits, and runs once at its end (if asked for).

    An action that changes several things (names, proposals, the selection) redraws the
    names once, before the draw that shows it all.
    """
    u = ui(viewer)
    u["batch"] = u.get("batch", 0) + 1
    try:
        yield
    finally:
        u["batch"] -= 1
        if not u["batch"] and u.pop("texts_due", False):
            update_text(viewer)


def update_text(viewer) -> None:
    """Draw the names that can be read at this zoom and frame, most important first, none overlapping."""
    have = layers_of(viewer)
    if not have or layout_of(viewer) is None:
        return
    u = ui(viewer)
    if u.get("batch"):
        u["texts_due"] = True
        return
    u["texts_drawn"] = next(_TEXTS)
    frame = int(viewer.dims.current_step[0]) if viewer.dims.ndim else 0
    cand = _candidates(viewer, frame) if u["texts"] else _candidates(viewer, frame).iloc[:0]
    zoom = float(_view(viewer).zoom)
    # only the names in and round the view: each text drawn costs the renderer (its glyphs redone at every
    # change), and at one camera's zoom most of the mosaic is out of sight
    box = u["texts_box"] = _visible_box(viewer, grow=TEXT_MARGIN)
    cand = cand[(cand.row.to_numpy(float) >= box[0]) & (cand.row.to_numpy(float) <= box[1])
                & (cand.col.to_numpy(float) >= box[2]) & (cand.col.to_numpy(float) <= box[3])]
    keep, where = place_labels(cand.row.to_numpy(float), cand.col.to_numpy(float), cand.priority.to_numpy(float),
                               width=TEXT_BOX[0] / zoom, height=TEXT_BOX[1] / zoom, offsets=plate_offsets(zoom),
                               clearance=POINT_RADIUS / zoom)
    shown, where = cand[keep], where[keep]
    layer = have.get("labels")
    if layer is None:
        return
    data = np.c_[np.full(len(shown), float(frame)), shown.row.to_numpy(float), shown.col.to_numpy(float)]
    labels = [f"{s}:{j}{x}" for s, j, x in zip(shown.strand, shown.stripe, shown.suffix)]
    # a layer the user hid is not sliced, so its texts cannot be set (they are when it is shown again)
    if not layer.visible:
        return
    centres, first, side = plate_squares(data.reshape(-1, 3), [len(t) for t in labels], zoom, where=where)
    plates = have.get("plates")
    if plates is not None:
        with plates.events.blocker_all():
            plates.data = centres
            plates.features = pd.DataFrame({"name": np.repeat(np.arange(len(first)),
                                                              np.diff(np.r_[first, len(centres)]))})
            if len(centres):
                plates.size = side
                plates.face_color = PLATE["color"]
        plates.refresh()
    with layer.events.blocker_all():
        layer.data = centres[first]
        layer.features = pd.DataFrame({"label": pd.Series(labels, dtype=str)})
        # the text's point is its plate's first square: move the text back to where the name goes
        layer.text.translation = -np.r_[0.0, PLATE["row"], PLATE["side"] / 2 - PLATE["pad"]] / zoom
    layer.text.refresh(layer.features)
    layer.refresh()


#: names are drawn this share of the view beyond each of its sides, so that a pan redraws them only once it
#: goes further
TEXT_MARGIN = 0.5


def _visible_box(viewer, *, grow: float = 0.0) -> tuple[float, float, float, float]:
    """Rows and columns (row0, row1, col0, col1) of the mosaic in the canvas, `grow` of its size added on each
    side."""
    cam = _view(viewer)
    h, w = _canvas_size(viewer)
    zoom = float(cam.zoom)
    cy, cx = np.asarray(cam.center, float)[-2:]
    dh, dw = (0.5 + grow) * h / zoom, (0.5 + grow) * w / zoom
    return cy - dh, cy + dh, cx - dw, cx + dw


def _view_left_names_box(viewer) -> bool:
    """Whether the view reaches past the region the names were last drawn for."""
    box = ui(viewer).get("texts_box")
    if box is None:
        return True
    r0, r1, c0, c1 = _visible_box(viewer)
    return r0 < box[0] or r1 > box[1] or c0 < box[2] or c1 > box[3]


def plate_offsets(zoom: float) -> np.ndarray:
    """(4, 2) where a name's box (:data:`TEXT_BOX`) is centred from its point at `zoom`, in data px (row, col), in
    order of preference: above right (the plate of :func:`plate_squares`), above left, below right, below left."""
    row = _TEXT["translation"][1] + PLATE["row"] / zoom
    col = _TEXT["translation"][2] + (TEXT_BOX[0] / 2 - PLATE["pad"]) / zoom
    return np.array([[row, col], [row, -col], [-row, col], [-row, -col]])


def plate_squares(data: np.ndarray, chars, zoom: float, *, where=None) -> tuple[np.ndarray, np.ndarray, float]:
    """The squares of the plates under names at `data` (frame, row, col each: the points they name) of
    `chars` characters each, at `zoom` (screen px per data px): their centres (N, 3), the index of each
    plate's first square, and their side (data px).

    `where` (N,): each plate's place round its point, as in :func:`plate_offsets` (default: 0, above
    right); a plate on the left or below is the one above right mirrored through its point, its text
    with it.
    """
    side, step = PLATE["side"], PLATE["step"]
    width = np.asarray(chars, float) * PLATE["char"] + 2 * PLATE["pad"]
    n = np.maximum(np.ceil((width - side) / step).astype(int) + 1, 1)
    which = np.repeat(np.arange(len(n)), n)
    k = np.arange(len(which)) - np.repeat(np.cumsum(n) - n, n)  # the square's place in its plate
    out = data[which] + np.asarray(_TEXT["translation"], float)
    out[:, 1] += PLATE["row"] / zoom
    out[:, 2] += (side / 2 - PLATE["pad"] + k * step) / zoom
    if where is not None and len(which):
        where = np.asarray(where, int)[which]
        # mirrored through the point: the plate's centre row, and its span of columns, the other side of it
        below, left = np.isin(where, (2, 3)), np.isin(where, (1, 3))
        out[below, 1] -= 2 * (_TEXT["translation"][1] + PLATE["row"] / zoom)
        span = (side + (n[which] - 1) * step) / zoom  # the plate's width
        out[left, 2] -= 2 * (_TEXT["translation"][2] - PLATE["pad"] / zoom) + span[left]
    return out.reshape(-1, 3), np.cumsum(n) - n, side / zoom


def follow_state(viewer, state, later=lambda fn, **_: fn()) -> None:
    """Keep the layers in step with `state`, and the names with the view (once per viewer and state).

    `later(fn, key=...)`: runs `fn` soon, once per `key` however often it is asked within one
    turn of the event loop (the names are redrawn once per action, not once per change).
    """
    ref = weakref.ref(viewer)

    def texts(*_):
        # soon (a wheel's zoom steps, a hover): once however often asked, unless drawn since the ask
        if ref() is not None:
            asked = next(_TEXTS)
            later(lambda: update_text(ref()) if ref() is not None and ui(ref()).get("texts_drawn", -1) < asked
                  else None, key="texts")

    def on(fn):
        def run(*a):
            if ref() is not None:
                fn(ref(), *a)
                update_text(ref())  # now: the draw that shows an edit or a retrack shows its names
        return run

    ensure_marks(viewer)
    for layer in layers_of(viewer).values():
        _no_thumbnail(layer)
    if state.tracks is not None:  # from now on the points and tracks layers hold the current frame's
        payload = tracks_payload(state.tracks, layout_of(viewer), state.points, state.colors)
        _take_points(viewer, state, payload["points"])
        if len(payload["tracks"][0]):
            _take_tracks(viewer, state, payload["tracks"])
    state.labels_changed.connect(on(lambda v: refresh_names(v, state)))
    state.tracks_changed.connect(on(lambda v, frames, payload=None: refresh_tracks(v, state, payload, later=later)))
    layers_of(viewer)["proposals"].events.data.connect(texts)
    if "labels" in layers_of(viewer):
        names = layers_of(viewer)["labels"]
        names.events.visible.connect(texts)
        if "plates" in layers_of(viewer):  # the plates show and hide with their names
            plates = layers_of(viewer)["plates"]
            names.events.visible.connect(lambda *_: setattr(plates, "visible", names.visible))
    _view(viewer).events.zoom.connect(texts)
    _view(viewer).events.center.connect(lambda *_: texts() if ref() is not None and _view_left_names_box(ref())
                                        else None)
    canvas = getattr(viewer, "canvas", None)  # napari >= 0.9: a bigger canvas shows more of the mosaic
    if canvas is not None:
        canvas.events.size.connect(texts)
    # on a new frame at once, not at the next turn: the draw that shows the frame then shows its names
    # (deferred, a move drew the canvas twice)
    viewer.dims.events.current_step.connect(lambda *_: (show_frame_points(ref()), show_frame_tracks(ref()),
                                                         update_text(ref())) if ref() is not None else None)


# -- views -------------------------------------------------------------------------------------
def _canvas_size(viewer) -> tuple[float, float]:
    """Height, width of the canvas in screen pixels."""
    canvas = getattr(viewer, "canvas", None)  # napari >= 0.9
    size = canvas.size if canvas is not None else getattr(viewer, "_canvas_size", (600, 800))
    return float(size[0]), float(size[1])


def to_screen(viewer, rows, cols) -> tuple[np.ndarray, np.ndarray]:
    """Canvas pixels (x right, y down) of world positions (`rows`, `cols`) in the 2D view."""
    cam = _view(viewer)
    h, w = _canvas_size(viewer)
    cy, cx = np.asarray(cam.center, float)[-2:]
    return (np.asarray(cols, float) - cx) * cam.zoom + w / 2, (np.asarray(rows, float) - cy) * cam.zoom + h / 2


def zoom_to_camera(viewer, camera: str | list[str]) -> None:
    """Fill the canvas with one camera (or the box round several)."""
    lay = layout_of(viewer)
    i = lay.index([camera] if isinstance(camera, str) else camera)
    lo, hi = lay.offsets[i].min(axis=0), (lay.offsets[i] + lay.sizes[i]).max(axis=0)
    (h, w), (ch, cw) = hi - lo, _canvas_size(viewer)
    cam = _view(viewer)
    cam.center = tuple((lo + hi) / 2)
    cam.zoom = 0.98 * min(ch / h, cw / w)


def zoom_to_grid(viewer) -> None:
    """Every camera in view."""
    lay = layout_of(viewer)
    h, w = lay.shape
    ch, cw = _canvas_size(viewer)
    cam = _view(viewer)
    cam.center = (h / 2, w / 2)
    cam.zoom = 0.97 * min(ch / h, cw / w)
