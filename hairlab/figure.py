"""The paper's figure: for one camera, (a) the captured image, (b) the estimated skeleton over it,
(c) the rendered hair cards from the same camera; several frames make rows of a grid.

Every panel has the camera's aspect ratio; the skeleton and cards are drawn
through the calibrated camera (:class:`hairlab.view.CameraRender`: its intrinsics,
pose and lens distortion), so where a stripe point misses its dyed band in (b),
the 3D result is off there.

::

    hairlab figure SESSION OUT.png --camera cam0 --frame 12 [--frame 30 ...]

>>> from hairlab.figure import write_figure
>>> write_figure("SESSION", "cam0", [12, 30], "figure.png")      # doctest: +SKIP
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["paper_figure", "write_figure", "GAP", "PANELS"]

#: pixels between panels and between rows, and their colour
GAP = 8
GAP_RGB = (255, 255, 255)
#: the panels, left to right
PANELS = ("captured", "estimated skeleton", "rendered hair cards")
#: the plain background of the rendered cards
CARDS_BACKGROUND = (236, 236, 232)


def _caption(img: np.ndarray, text: str) -> None:
    import cv2

    h = img.shape[0]
    scale = max(0.4, h / 900)
    th = max(1, int(round(scale * 1.6)))
    (w, hh), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, th)
    pad = int(6 * scale) + 2
    cv2.rectangle(img, (0, 0), (w + 2 * pad, hh + base + 2 * pad), (20, 20, 24), -1)
    cv2.putText(img, text, (pad, hh + pad), cv2.FONT_HERSHEY_SIMPLEX, scale, (245, 245, 245), th, cv2.LINE_AA)


def paper_figure(session, camera: str, frames, *, scale: float | None = None, color_by: str = "strand") -> np.ndarray:
    """The three panels for each of `frames`, side by side, one row per frame.

    Parameters
    ----------
    session : path-like, Session or hairlab.view.Scene
        A session with points3d (and, for panel c, ``hairlab strands``' cards).
    camera : str
    frames : int or sequence of int
    scale : float, optional
        Panel size as a share of the camera's image (default: at most 960 px wide).
    color_by : str
        Stripe point colours in panel b (:data:`hairlab.view.COLOR_BY`; by strand, so a
        swapped identity shows as a colour out of place).

    Returns
    -------
    (R * h + (R - 1) * GAP, 3 * w + 2 * GAP, 3) uint8 array
        R rows of three h x w panels.
    """
    from .view import CameraRender, Scene, load_scene

    frames = [int(frames)] if np.ndim(frames) == 0 else [int(f) for f in frames]
    if not frames:
        raise ValueError("frames: expected at least one frame")
    scene = session if isinstance(session, Scene) else load_scene(session)
    group = scene.session.calibration
    if camera not in group.names:
        raise ValueError(f"camera: {camera!r} is not in the calibration ({', '.join(group.names)})")
    for f in frames:
        scene.index(f)
    W = group[camera].size[0]
    scale = min(1.0, 960 / W) if scale is None else float(scale)
    skel = CameraRender(scene, camera, scale=scale, color_by=color_by)
    cards = CameraRender(scene, camera, scale=scale, skeleton=False, points=False, cards=True, densified=True,
                         head=True)
    try:
        w, h = skel.size
        rows = []
        for f in frames:
            video = skel.video_frame(f)
            a = video.copy()
            b = skel.render(f, background=video)
            c = cards.render(f, background=np.array(CARDS_BACKGROUND, np.uint8))
            for img, name in zip((a, b, c), PANELS):
                _caption(img, f"{'abc'[PANELS.index(name)]}) {name}   {camera}  frame {f}")
            gap = np.full((h, GAP, 3), GAP_RGB, np.uint8)
            rows.append(np.concatenate([a, gap, b, gap, c], axis=1))
    finally:
        skel.close()
        cards.close()
    sep = np.full((GAP, rows[0].shape[1], 3), GAP_RGB, np.uint8)
    out = [rows[0]]
    for r in rows[1:]:
        out += [sep, r]
    return np.concatenate(out, axis=0)


def write_figure(session, camera: str, frames, path: str | os.PathLike, **options) -> Path:
    """:func:`paper_figure` written to a PNG, atomically; the path."""
    from .view import _write_png

    return _write_png(path, paper_figure(session, camera, frames, **options))
