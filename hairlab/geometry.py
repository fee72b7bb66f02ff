"""Geometry several stages share: rigid fits, rotations, metres per pixel.

Pure numpy functions, array in and array out; the camera model itself is
:mod:`hairlab.camera`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pixel_size", "rigid_fit", "rotation_matrices"]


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


def rigid_fit(A: np.ndarray, B: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares rigid motions (Kabsch), one per batch: ``R[f] @ A[f, n] + t[f] ~ B[f, n]``.

    Parameters
    ----------
    A, B : (F, N, 3) arrays
        Corresponding points.
    w : (F, N) array
        Weight of each pair (0: ignored).

    Returns
    -------
    R : (F, 3, 3) array
        Proper rotations (no reflections).
    t : (F, 3) array
    """
    ws = np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    ca = (w[..., None] * A).sum(1) / ws
    cb = (w[..., None] * B).sum(1) / ws
    H = np.einsum("fn,fni,fnj->fij", w, A - ca[:, None], B - cb[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("fij,fjk->fik", U, Vt).transpose(0, 2, 1)))
    D = np.zeros_like(H)
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("fji,fjk,flk->fil", Vt, D, U)
    t = cb - np.einsum("fij,fj->fi", R, ca)
    return R, t


def rotation_matrices(r: np.ndarray) -> np.ndarray:
    """Rotation vectors to matrices (Rodrigues' formula, vectorised; ``cv2.Rodrigues`` does one).

    Parameters
    ----------
    r : (N, 3) array
        Axis times angle (radians).

    Returns
    -------
    (N, 3, 3) array
    """
    r = np.asarray(r, dtype=np.float64).reshape(-1, 3)
    theta = np.linalg.norm(r, axis=1)
    k = r / np.where(theta > 1e-12, theta, 1.0)[:, None]
    K = np.zeros((len(r), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    R = np.eye(3)[None] + s * K + (1 - c) * (K @ K)
    small = theta < 1e-12
    R[small] = np.eye(3)
    return R
