"""Keep the viewer's layers in step with a :class:`~._state.SessionState` (and find things in them).

Layers are updated in place (data, features, colours), so the user's layer settings
(visibility, opacity, zoom) survive a retrack.
"""

from __future__ import annotations

import warnings
import weakref

import numpy as np

from ._lazy import full_resolution
from ._reader import labels_kwargs, labels_layer, points_kwargs, points_layer, tracks_kwargs, tracks_layer
from .convert import labels_to_points, tracks_to_points, tracks_to_tracks_layer

__all__ = ["camera_layers", "camera_at", "world_point", "refresh_labels", "refresh_tracks", "find_point"]

def camera_layers(viewer) -> dict[str, dict[str, object]]:
    """camera -> {kind: layer} for the layers the reader (or these functions) made."""
    out: dict[str, dict[str, object]] = {}
    for layer in viewer.layers:
        cam, kind = layer.metadata.get("camera"), layer.metadata.get("kind")
        if cam and kind:
            out.setdefault(cam, {})[kind] = layer
    return out


def camera_at(viewer, position) -> tuple[str, float, float] | None:
    """The camera under a world `position` (frame, y, x) and the pixel (x, y) there; None if on no camera."""
    for cam, layers in camera_layers(viewer).items():
        video = layers.get("video")
        if video is None:
            continue
        d = np.asarray(video.world_to_data(position), float)
        h, w = full_resolution(video).shape[1:3]
        if 0 <= d[-2] < h and 0 <= d[-1] < w:
            return cam, float(d[-1]), float(d[-2])
    return None


def world_point(viewer, camera: str, x: float, y: float, frame: int) -> np.ndarray:
    """World (frame, y, x) of pixel (`x`, `y`) of `camera`."""
    video = camera_layers(viewer)[camera]["video"]
    return np.asarray(video.data_to_world((frame, y, x)), float)


def _set_points(layer, data, kwargs) -> None:
    # data first (it resizes features), then the features and colours that go with it
    layer.data = data
    layer.features = kwargs["features"]
    if len(data):
        layer.face_color = kwargs["face_color"]
        layer.border_color = kwargs["border_color"]
    layer.refresh()


def refresh_labels(viewer, state) -> None:
    """Each camera's ``labels`` layer shows the state's first-frame names."""
    for cam, layers in camera_layers(viewer).items():
        layer = layers.get("labels")
        data, feats = labels_to_points(state.labels, cam)
        kw = labels_kwargs(feats, state.colors)
        if layer is None:
            viewer.add_points(data, **labels_layer(cam, state.root, layers["video"].translate, feats, state.colors))
        else:
            _set_points(layer, data, kw)


def refresh_tracks(viewer, state, *, guard=None) -> None:
    """Each camera's ``points`` and ``tracks`` layers show the state's tracks (made if missing).

    `guard`: a context manager entered while layer data is replaced (so edit handlers ignore it).
    """
    import contextlib

    if state.tracks is None:
        return
    guard = guard or contextlib.nullcontext
    for cam, layers in camera_layers(viewer).items():
        video = layers.get("video")
        if video is None:
            continue
        data, feats = tracks_to_points(state.tracks, cam)
        kw = points_kwargs(feats, state.colors)
        with guard():
            if "points" in layers:
                _set_points(layers["points"], data, kw)
            else:
                if "labels" in layers:  # the tracked points show the names from now on
                    layers["labels"].visible = False
                viewer.add_points(data, **points_layer(cam, state.root, video.translate, feats, state.colors))
        tdata, tfeats = tracks_to_tracks_layer(state.tracks, cam, state.points)
        if not len(tdata):
            continue
        if "tracks" in layers:
            t = layers["tracks"]
            with warnings.catch_warnings():  # new data drops the features for a moment: napari warns
                warnings.simplefilter("ignore", UserWarning)
                t.data = tdata
            t.features = tracks_kwargs(tfeats, state.colors)["features"]
            t.color_by = "dye"
        else:
            viewer.add_tracks(tdata, **tracks_layer(cam, state.root, video.translate, tfeats, state.colors))


def find_point(layer, frame: int, strand: str, stripe: int) -> int | None:
    """Index of (`strand`, `stripe`) at `frame` in a ``points`` or ``labels`` layer; None if absent."""
    if not len(layer.data):
        return None
    f = layer.features
    hit = np.flatnonzero((np.rint(layer.data[:, 0]) == frame) & (f.strand.astype(str).to_numpy() == strand)
                         & (f.stripe.astype(int).to_numpy() == int(stripe)))
    return int(hit[0]) if len(hit) else None


_FOLLOWING: "weakref.WeakSet" = weakref.WeakSet()

#: names are drawn only when a camera is at least this wide on screen (smaller, they are unreadable)
TEXT_MIN_SCREEN_WIDTH = 420


def _view(viewer):
    scene = getattr(viewer, "scene", None)  # napari >= 0.9
    return scene.camera if scene is not None else viewer.camera


def update_text(viewer) -> None:
    """Show the names of the camera at the centre of the view, when it is large enough to read them.

    Drawing text is the dearest part of a redraw, and text over a camera shown a few
    hundred pixels wide is unreadable: the other cameras go without.
    """
    cam_model = _view(viewer)
    cy, cx = np.asarray(cam_model.center, float)[-2:]
    for cam, layers in camera_layers(viewer).items():
        video = layers.get("video")
        if video is None:
            continue
        h, w = full_resolution(video).shape[1:3]
        ty, tx = np.asarray(video.translate, float)[-2:]
        central = ty <= cy < ty + h and tx <= cx < tx + w
        readable = cam_model.zoom * w >= TEXT_MIN_SCREEN_WIDTH
        tracked = "points" in layers
        for kind in ("points", "labels"):
            layer = layers.get(kind)
            if layer is not None:
                want = central and readable and (kind == "points" or not tracked)
                if layer.text.visible != want:
                    layer.text.visible = want


def follow_view(viewer) -> None:
    """Keep :func:`update_text` in step with the view (once per viewer)."""
    if viewer in _FOLLOWING:
        return
    _FOLLOWING.add(viewer)
    cam_model = _view(viewer)
    cam_model.events.zoom.connect(lambda e: update_text(viewer))
    cam_model.events.center.connect(lambda e: update_text(viewer))
    viewer.layers.events.inserted.connect(lambda e: update_text(viewer))
    update_text(viewer)
