"""The paper's parallel stereo (eq. 2): a calibrated camera pair rectified, points triangulated from disparity.

``[triangulate] method = "parallel"`` (:func:`hairlab.triangulate.triangulate_stereo`)
uses it on the ``stereo_pair``; the default N-view triangulation is
:func:`hairlab.triangulate.triangulate_points`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera

__all__ = ["StereoRectification", "rectify_stereo", "triangulate_parallel"]


@dataclass
class StereoRectification:
    """A rectified camera pair: both image planes parallel, rows (or columns) aligned."""

    left: Camera
    right: Camera
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    baseline: float
    vertical: bool

    def rectify(self, points: np.ndarray, which: str) -> np.ndarray:
        """(N, 2) distorted pixels of the left or right camera -> rectified pixels."""
        cam, R, P = (self.left, self.R1, self.P1) if which == "left" else (self.right, self.R2, self.P2)
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = np.full_like(pts, np.nan)
        ok = np.isfinite(pts).all(axis=1)
        if ok.any():
            out[ok] = cv2.undistortPoints(pts[ok].reshape(-1, 1, 2), cam.matrix, cam.dist, R=R, P=P).reshape(-1, 2)
        return out


def rectify_stereo(left: Camera, right: Camera) -> StereoRectification:
    """Rectify a calibrated pair for parallel stereo (``cv2.stereoRectify``)."""
    if left.size != right.size:
        raise ValueError("left, right: parallel stereo needs cameras of the same image size")
    if "fisheye" in (left.model, right.model):
        raise ValueError("left, right: parallel stereo is for pinhole cameras; "
                         "use triangulate method 'robust' or 'dlt'")
    R = right.rotation_matrix @ left.rotation_matrix.T
    T = right.tvec - R @ left.tvec
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(left.matrix, left.dist, right.matrix, right.dist, left.size, R,
                                                T.reshape(3, 1),
                                                flags=cv2.CALIB_ZERO_DISPARITY, alpha=-1)
    vertical = abs(P2[1, 3]) > abs(P2[0, 3])
    b = -(P2[1, 3] if vertical else P2[0, 3]) / P2[0, 0]
    return StereoRectification(left, right, R1, R2, P1, P2, Q, float(b), bool(vertical))


def triangulate_parallel(left_px: np.ndarray, right_px: np.ndarray, rect: StereoRectification) -> np.ndarray:
    """Parallel-stereo triangulation, eq. 2: ``X = b u / d, Y = b v / d, Z = b f / d``.

    Parameters
    ----------
    left_px, right_px : (N, 2) arrays
        Distorted pixels of the same points in the left and right cameras; NaN rows give NaN.
    rect : StereoRectification

    Returns
    -------
    (N, 3) array
        World points.
    """
    a = rect.rectify(left_px, "left")
    b = rect.rectify(right_px, "right")
    f, cx, cy = rect.P1[0, 0], rect.P1[0, 2], rect.P1[1, 2]
    u, v = a[:, 0] - cx, a[:, 1] - cy
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (a[:, 1] - b[:, 1]) if rect.vertical else (a[:, 0] - b[:, 0])
        X = np.stack([rect.baseline * u / d, rect.baseline * v / d, rect.baseline * f / d], axis=1)
    X[~np.isfinite(d) | (d == 0)] = np.nan
    # rectified left frame -> left camera frame -> world
    Xc = X @ rect.R1  # R1^T x, row-wise
    Rl, tl = rect.left.rotation_matrix, rect.left.tvec
    return (Xc - tl) @ Rl
