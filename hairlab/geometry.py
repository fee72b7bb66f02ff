"""Geometry several stages share: rigid fits, rotations, metres per pixel.

Pure numpy functions, array in and array out; the camera model itself is
:mod:`hairlab.camera`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pixel_size"]


def pixel_size(cameras, points: np.ndarray) -> float:
    """Metres per pixel at the capture: median over cameras of distance / focal length.

    Parameters
    ----------
    cameras : CameraGroup
    points : (..., 3) array
        World points (metres) around the capture; NaN rows are ignored.

    Returns
    -------
    float
    """
    c = np.nanmean(points.reshape(-1, 3), axis=0)
    sizes = [np.linalg.norm(cam.rotation_matrix @ c + cam.tvec) / (0.5 * (cam.matrix[0, 0] + cam.matrix[1, 1]))
             for cam in cameras.cameras]
    return float(np.median(sizes))
