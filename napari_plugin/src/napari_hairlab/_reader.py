"""Reader: a session folder (or its hairlab.toml) -> every camera's video, stripes, names and tracks.

Per camera, laid out side by side in a grid by each layer's ``translate`` so one
time slider drives all of them:

- ``cam0``: the video as an Image layer, decoded lazily frame by frame
  (:class:`~napari_hairlab._lazy.VideoArray`);
- ``cam0 stripes``: the detected stripe regions of the shown frame as a Labels layer,
  computed lazily (:class:`~napari_hairlab._lazy.StripeLabels`);
- ``cam0 labels``: the user's first-frame names (``labels/first_frame.csv``), big
  white-ringed points with text ``strand:stripe``;
- ``cam0 points``: the tracked points of ``output/tracks2d.parquet`` (when tracked) with
  features strand, stripe, status, confidence, text ``strand:stripe``, face colour = the
  dye; hollow where only predicted, a yellow ring where confidence is low, a white ring
  where the user put them;
- ``cam0 tracks``: the same trajectories as a Tracks layer (the last few frames' tails).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from hairlab.errors import HairlabError
from hairlab.session import Session
from hairlab.tables import LABELS, empty

from ._lazy import StripeLabels, VideoArray
from .convert import DYE_COLORS, dye_codes, labels_to_points, point_colors, tracks_to_points, \
    tracks_to_tracks_layer

#: Labels colours of the dye codes 1, 2, 3
LABEL_COLORS = {0: (0, 0, 0, 0), 1: (1.0, 0.2, 0.2, 1.0), 2: (0.2, 1.0, 0.3, 1.0), 3: (0.3, 0.5, 1.0, 1.0),
                None: (0, 0, 0, 0)}
POINT_SIZE = 9
LABEL_SIZE = 15


def layer_name(camera: str, kind: str = "") -> str:
    """The name of `camera`'s layer of `kind` ("" the video, "stripes", "labels", "points", "tracks")."""
    return f"{camera} {kind}" if kind else camera


def get_reader(path):
    if isinstance(path, list):
        path = path[0]
    p = Path(path)
    if not ((p.is_dir() and (p / "hairlab.toml").exists()) or p.name == "hairlab.toml"):
        return None
    return read_session


def grid_offsets(n: int, size: tuple[int, int], *, columns: int | None = None, gap: float = 0.04):
    """(row, column) pixel offsets of `n` camera views of `size` (width, height) in a grid."""
    cols = columns or int(np.ceil(np.sqrt(n * 16 / 9 * size[1] / size[0])))
    cols = max(1, min(cols, n))
    w, h = size
    return [((i // cols) * h * (1 + gap), (i % cols) * w * (1 + gap)) for i in range(n)]


def saved_labels(s: Session) -> pd.DataFrame:
    """The session's first-frame labels, or an empty table (with a warning) if the file is missing or bad."""
    if not s.labels_path.exists():
        return empty(LABELS)
    try:
        return s.labels()
    except HairlabError as exc:
        warnings.warn(str(exc), stacklevel=2)
        return empty(LABELS)


def saved_color_models(s: Session) -> dict:
    """camera -> ColorModel that detection learnt (``output/color_models.json``), if it did."""
    import json

    from hairlab.detect import ColorModel

    p = s.output_dir / "color_models.json"
    if not p.exists():
        return {}
    try:
        return {c: ColorModel.from_dict(d) for c, d in json.loads(p.read_text()).items()}
    except (ValueError, KeyError) as exc:
        warnings.warn(f"{p}: unreadable colour models, ignored ({exc})", stacklevel=2)
        return {}


def points_kwargs(features: pd.DataFrame, stripe_colors) -> dict:
    """Face/border colours and features of a ``points`` layer (also used to refresh one)."""
    if not len(features):
        return {"features": features}
    face, border = point_colors(features, stripe_colors)
    return {"features": features, "face_color": face, "border_color": border}


def labels_kwargs(features: pd.DataFrame, stripe_colors) -> dict:
    """The same for a ``labels`` layer: a ring of the dye round the stripe, which stays visible."""
    if not len(features):
        return {"features": features}
    face, _ = point_colors(features.assign(status="tracked", confidence=1.0), stripe_colors)
    border = face.copy()
    face[:, 3] = 0.0
    return {"features": features, "face_color": face, "border_color": border}


def tracks_kwargs(features: pd.DataFrame, stripe_colors) -> dict:
    return {"features": features.assign(dye=dye_codes(features, stripe_colors).astype(float))}


#: the names drawn over points: "strand:stripe" above each
TEXT = {"string": "{strand}:{stripe}", "size": 8, "color": "white", "translation": (0, -8, 0)}


def _meta(root, camera: str, kind: str) -> dict:
    return {"hairlab_session": str(root), "camera": camera, "kind": kind}


def labels_layer(camera: str, root, translate, features: pd.DataFrame, stripe_colors, *, visible=True) -> dict:
    """Keyword arguments of a camera's ``labels`` (first-frame names) Points layer."""
    return {"name": layer_name(camera, "labels"), **labels_kwargs(features, stripe_colors), "border_width": 0.22,
            "size": LABEL_SIZE, "translate": translate, "visible": visible, "text": {**TEXT, "visible": visible},
            "metadata": _meta(root, camera, "labels")}


def points_layer(camera: str, root, translate, features: pd.DataFrame, stripe_colors) -> dict:
    """Keyword arguments of a camera's ``points`` (tracked points) Points layer."""
    return {"name": layer_name(camera, "points"), **points_kwargs(features, stripe_colors), "border_width": 0.25,
            "text": dict(TEXT), "size": POINT_SIZE, "translate": translate, "metadata": _meta(root, camera, "points")}


def tracks_layer(camera: str, root, translate, features: pd.DataFrame, stripe_colors) -> dict:
    """Keyword arguments of a camera's ``tracks`` (trajectories) Tracks layer."""
    return {"name": layer_name(camera, "tracks"), **tracks_kwargs(features, stripe_colors), "color_by": "dye",
            "colormaps_dict": {"dye": dye_colormap()}, "tail_length": 8, "head_length": 0, "tail_width": 2,
            "translate": translate, "blending": "translucent", "metadata": _meta(root, camera, "tracks")}


def dye_colormap():
    from napari.utils.colormaps import Colormap

    return Colormap(np.array([DYE_COLORS[d] for d in ("red", "green", "blue")]), name="hairlab dyes",
                    interpolation="zero", controls=np.array([0.0, 1 / 3, 2 / 3, 1.0]))


def read_session(path):
    """Layer data tuples for a session: per camera an image, labels, names and (if tracked) points and tracks."""
    if isinstance(path, list):
        path = path[0]
    s = Session(path)
    cfg = s.config
    colors = cfg.hair.stripe_colors
    order = [(st, j) for st in colors for j in range(len(colors[st]))]
    tracks = pd.read_parquet(s.output("tracks2d")) if s.output("tracks2d").exists() else None
    labels = saved_labels(s)
    models = saved_color_models(s)
    videos = {cam: VideoArray(s.video_path(cam)) for cam in cfg.cameras}
    size = (videos[cfg.cameras[0]].shape[2], videos[cfg.cameras[0]].shape[1])
    layers = []
    for cam, (ty, tx) in zip(cfg.cameras, grid_offsets(len(cfg.cameras), size)):
        at = (0, ty, tx)
        video = videos[cam]
        layers.append((video, {"name": layer_name(cam), "rgb": True, "translate": at, "contrast_limits": (0, 255),
                               "metadata": _meta(s.root, cam, "video")}, "image"))
        bg = cfg.capture.background.get(cam)
        stripes = StripeLabels(video, background=s.path(bg) if bg else None, options=cfg.detect,
                               color_model=models.get(cam))
        layers.append((stripes, {"name": layer_name(cam, "stripes"), "translate": at, "opacity": 0.45,
                                 "colormap": LABEL_COLORS, "metadata": _meta(s.root, cam, "stripes")}, "labels"))
        data, feats = labels_to_points(labels, cam)
        # once tracked, the points layer shows the names (ringed white at their frame)
        layers.append((data, labels_layer(cam, s.root, at, feats, colors, visible=tracks is None), "points"))
        if tracks is not None:
            data, feats = tracks_to_points(tracks, cam)
            layers.append((data, points_layer(cam, s.root, at, feats, colors), "points"))
            tdata, tfeats = tracks_to_tracks_layer(tracks, cam, order)
            if len(tdata):
                layers.append((tdata, tracks_layer(cam, s.root, at, tfeats, colors), "tracks"))
    return layers
