"""Reader: a session folder (or its hairlab.toml) -> every camera in one mosaic, one layer per kind.

The cameras sit side by side in a grid (:class:`~napari_hairlab.convert.Layout`); each
kind of thing is one layer for all of them, so a time-slider move slices a handful of
layers instead of five per camera, and a click or drag works in whichever camera the
cursor is in:

- ``cameras``: every camera's video as one multiscale RGB image, decoded lazily frame
  by frame (:class:`~napari_hairlab._lazy.Mosaic` over :class:`~napari_hairlab._lazy.VideoArray`):
  at grid zoom napari reads the small levels, zoomed in only the cameras on screen;
- ``stripes``: the detected stripe regions the same way (:class:`~napari_hairlab._lazy.StripeLabels`);
- ``tracks``: the trajectories (the last few frames' tails), when tracked;
- ``names``: the user's first-frame names (diamonds: the dye inside a dark outline);
- ``points``: the tracked points of ``output/tracks2d.parquet``, when tracked, with
  features camera, strand, stripe, status, confidence; marks as in
  :data:`~napari_hairlab.convert.MARKS` (the dock's legend shows them).

Every layer's metadata holds the session folder, its kind and the layout.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from hairlab.session import Session

from ._lazy import StripeLabels, VideoArray, mosaic_levels
from .convert import (
    Layout,
    dye_codes,
    labels_to_points,
    point_colors,
    point_symbols,
    strand_codes,
    strand_palette,
    tracks_to_points,
    tracks_to_tracks_layer,
)

#: Labels colours of the dye codes 1, 2, 3
#: the detected stripes are outlined (STRIPE_CONTOUR px, made with each cached tile) in pale tints of their
#: dyes: a fill in the dye itself vanished on the stripe it covers, an outline in a tint shows on it and still
#: says which dye was found
LABEL_COLORS = {0: (0, 0, 0, 0), 1: (1.0, 0.72, 0.72, 1.0), 2: (0.72, 1.0, 0.72, 1.0), 3: (0.72, 0.84, 1.0, 1.0),
                None: (0, 0, 0, 0)}
STRIPE_CONTOUR = 2
POINT_SIZE = 9
NAME_SIZE = 13
#: grey between the cameras: tells them apart from the white backdrop
GAP_GREY = 60


def get_reader(path):
    if isinstance(path, list):
        path = path[0]
    p = Path(path)
    if not ((p.is_dir() and (p / "hairlab.toml").exists()) or p.name == "hairlab.toml"):
        return None
    return read_session


def saved_color_models(s: Session) -> dict:
    """camera -> ColorModel that detection learnt (``output/color_models.json``), if it did."""
    from hairlab.detect import ColorModel

    p = s.output("color_models")
    if not p.exists():
        return {}
    try:
        return {c: ColorModel.from_dict(d) for c, d in json.loads(p.read_text()).items()}
    except (ValueError, KeyError) as exc:
        warnings.warn(f"{p}: unreadable colour models, ignored ({exc})", stacklevel=2)
        return {}


def meta(root, kind: str, layout: Layout) -> dict:
    """The metadata every hairlab layer carries."""
    return {"hairlab_session": str(root), "kind": kind, "layout": layout.to_dict()}


def points_kwargs(features: pd.DataFrame, stripe_colors, *, color_by: str = "dye") -> dict:
    """Features, colours and symbols of the ``points`` layer (also used to refresh it); `color_by`:
    "dye" or "strand" (:func:`~napari_hairlab.convert.point_colors`)."""
    if not len(features):  # napari takes no empty colour arrays
        return {"features": features}
    face, border = point_colors(features, stripe_colors, color_by=color_by)
    return {"features": features, "face_color": face, "border_color": border, "symbol": point_symbols(features)}


def names_kwargs(features: pd.DataFrame, stripe_colors) -> dict:
    """The same for the ``names`` layer: the user's diamonds."""
    return points_kwargs(features.assign(status="labelled", confidence=1.0), stripe_colors) | {"features": features}


def tracks_kwargs(features: pd.DataFrame, stripe_colors) -> dict:
    """The ``tracks`` layer's features: ``dye`` and ``strand_code`` (integer codes), and the levels
    (0..1) of its two colour maps, ``dye_level`` and ``strand_level``."""
    dye = dye_codes(features, stripe_colors)
    strand = strand_codes(features, stripe_colors)
    return {"features": features.assign(dye=dye.astype(float), strand_code=strand.astype(float),
                                        dye_level=dye / 2.0, strand_level=strand_palette(stripe_colors, strand)[2])}


def names_layer(root, layout: Layout, features: pd.DataFrame, stripe_colors) -> dict:
    """Keyword arguments of the ``names`` (first-frame names) Points layer."""
    return {"name": "names", **names_kwargs(features, stripe_colors), "border_width": 0.12, "size": NAME_SIZE,
            "canvas_size_limits": (4, 22), "metadata": meta(root, "names", layout)}  # dots at grid zoom, not blobs


def points_layer(root, layout: Layout, features: pd.DataFrame, stripe_colors) -> dict:
    """Keyword arguments of the ``points`` (tracked points) Points layer."""
    return {"name": "points", **points_kwargs(features, stripe_colors), "border_width": 0.2, "size": POINT_SIZE,
            "canvas_size_limits": (3, 18), "metadata": meta(root, "points", layout)}


def tracks_layer(root, layout: Layout, features: pd.DataFrame, stripe_colors) -> dict:
    """Keyword arguments of the ``tracks`` (trajectories) Tracks layer."""
    kw = tracks_kwargs(features, stripe_colors)
    return {"name": "tracks", **kw, "color_by": "dye_level",
            "colormaps_dict": {"dye_level": dye_colormap(), "strand_level": strand_colormap(stripe_colors,
                                                                                              kw["features"])},
            "tail_length": 8, "head_length": 0, "tail_width": 2,
            "blending": "translucent", "metadata": meta(root, "tracks", layout)}


def dye_colormap():
    from napari.utils.colormaps import Colormap

    from .convert import DYE_COLORS

    return Colormap(np.array([DYE_COLORS[d] for d in ("red", "green", "blue")]), name="hairlab dyes",
                    interpolation="zero", controls=np.array([0.0, 1 / 3, 2 / 3, 1.0]))


def strand_colormap(stripe_colors, features: pd.DataFrame):
    """The ``tracks`` layer's colour map of ``strand_level``: each strand its colour."""
    from napari.utils.colormaps import Colormap

    codes = features.strand_code.to_numpy(int) if "strand_code" in features and len(features) else np.zeros(0, int)
    colors, controls, _ = strand_palette(stripe_colors, codes)
    return Colormap(colors, name="hairlab strands", interpolation="zero", controls=controls)


def session_layout(s: Session, videos: dict) -> Layout:
    cams = s.config.cameras
    return Layout.grid(cams, [videos[c].shape[1:3] for c in cams])


def read_session(path):
    """Layer data tuples for a session: the cameras, their stripes, names and (if tracked) points and tracks."""
    from ._state import SessionState

    if isinstance(path, list):
        path = path[0]
    st = SessionState(path)  # the names as the plugin will edit them (an unsaved autosave included)
    s, colors = st.session, st.colors
    cfg = s.config
    models = saved_color_models(s)
    videos = {cam: VideoArray(s.video_path(cam)) for cam in cfg.cameras}
    layout = session_layout(s, videos)
    stripes = []
    for cam in cfg.cameras:
        bg = cfg.capture.background.get(cam)
        stripes.append(StripeLabels(videos[cam], background=s.path(bg) if bg else None, options=cfg.detect,
                                    color_model=models.get(cam)))
    image = mosaic_levels([videos[c] for c in cfg.cameras], layout.offsets, layout.shape, fill=GAP_GREY)
    regions = mosaic_levels(stripes, layout.offsets, layout.shape, outline=STRIPE_CONTOUR)
    layers = [(image, {"name": "cameras", "rgb": True, "multiscale": True, "contrast_limits": (0, 255),
                       "metadata": meta(s.root, "video", layout)}, "image"),
              (regions, {"name": "stripes", "multiscale": True, "opacity": 0.9, "colormap": LABEL_COLORS,
                         "metadata": meta(s.root, "stripes", layout)}, "labels")]
    if st.tracks is not None:
        tdata, tfeats = tracks_to_tracks_layer(st.tracks, layout, st.points)
        layers.append((tdata, tracks_layer(s.root, layout, tfeats, colors), "tracks"))
    data, feats = labels_to_points(st.labels, layout)
    # once tracked, the points layer shows the names (as diamonds at their frame)
    layers.append((data, names_layer(s.root, layout, feats, colors) | {"visible": st.tracks is None}, "points"))
    if st.tracks is not None:
        data, feats = tracks_to_points(st.tracks, layout)
        layers.append((data, points_layer(s.root, layout, feats, colors), "points"))
    return layers
