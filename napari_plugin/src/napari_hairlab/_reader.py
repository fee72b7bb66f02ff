"""Reader: a session folder (or its hairlab.toml) -> every camera's video, stripes and named points.

Per camera, laid out side by side in a grid by each layer's ``translate`` so one
time slider drives all of them:

- the video as an Image layer, decoded lazily frame by frame (:class:`~napari_hairlab._lazy.VideoArray`);
- the detected stripe regions of the shown frame as a Labels layer, computed lazily
  (:class:`~napari_hairlab._lazy.StripeLabels`);
- the named points of ``output/tracks2d.parquet`` (when tracked) as a Points layer with
  features strand, stripe, status, confidence, text ``strand:stripe``, face colour = the
  dye; points only predicted (no detection) are drawn hollow.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from hairlab.session import Session

from ._lazy import StripeLabels, VideoArray
from .convert import face_colors, tracks_to_points

#: Labels colours of the dye codes 1, 2, 3
LABEL_COLORS = {0: (0, 0, 0, 0), 1: (1.0, 0.2, 0.2, 1.0), 2: (0.2, 1.0, 0.3, 1.0), 3: (0.3, 0.5, 1.0, 1.0),
                None: (0, 0, 0, 0)}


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


def read_session(path):
    """Layer data tuples for a session: per camera an image, a labels and (if tracked) a points layer."""
    if isinstance(path, list):
        path = path[0]
    s = Session(path)
    cfg = s.config
    tracks = pd.read_parquet(s.output("tracks2d")) if s.output("tracks2d").exists() else None
    videos = {cam: VideoArray(s.video_path(cam)) for cam in cfg.cameras}
    size = (videos[cfg.cameras[0]].shape[2], videos[cfg.cameras[0]].shape[1])
    layers = []
    for cam, (ty, tx) in zip(cfg.cameras, grid_offsets(len(cfg.cameras), size)):
        meta = {"hairlab_session": str(s.root), "camera": cam}
        video = videos[cam]
        layers.append((video, {"name": cam, "rgb": True, "translate": (0, ty, tx), "metadata": meta,
                               "contrast_limits": (0, 255)}, "image"))
        bg = cfg.capture.background.get(cam)
        layers.append((StripeLabels(video, background=s.path(bg) if bg else None, options=cfg.detect),
                       {"name": f"{cam} stripes", "translate": (0, ty, tx), "opacity": 0.45,
                        "colormap": LABEL_COLORS, "metadata": meta}, "labels"))
        if tracks is not None:
            data, features = tracks_to_points(tracks, cam)
            face = face_colors(features, cfg.hair.stripe_colors)
            predicted = (features.status == "predicted").to_numpy()
            border = face.copy()
            face[predicted, 3] = 0.0  # hollow: no detection there, only where the 3D point projects
            layers.append((data, {
                "name": f"{cam} points", "features": features, "face_color": face, "border_color": border,
                "border_width": 0.25, "text": {"string": "{strand}:{stripe}", "size": 8, "color": "white",
                                                "translation": (0, -8, 0)},
                "size": 9, "translate": (0, ty, tx), "metadata": meta,
            }, "points"))
    return layers
