"""Pinhole cameras with lens distortion, and calibrated camera groups.

Mirrors aniposelib: a :class:`Camera` holds intrinsics (3x3 matrix, OpenCV
distortion k1, k2, p1, p2, k3) and extrinsics (Rodrigues rotation and
translation, world to camera, metres); a :class:`CameraGroup` projects and
triangulates with ``C x N x 2`` arrays in which NaN marks a missing view.
Calibration files are the anipose TOML format::

    [cam_0]
    name = "cam0"
    size = [1920, 1080]
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]
    rotation = [rx, ry, rz]
    translation = [tx, ty, tz]
    [metadata]
    error = 0.21
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from .errors import HairlabError

__all__ = ["Camera", "CameraGroup", "look_at"]


@dataclass
class Camera:
    """One calibrated camera.

    Parameters
    ----------
    name : str
    size : (2,) tuple of int
        Image width and height in pixels.
    matrix : (3, 3) array
        Intrinsic matrix.
    dist : (5,) array
        OpenCV distortion coefficients k1, k2, p1, p2, k3.
    rvec : (3,) array
        Rodrigues rotation, world to camera.
    tvec : (3,) array
        Translation, world to camera, metres.
    """

    name: str
    size: tuple[int, int]
    matrix: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    rvec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tvec: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        self.size = (int(self.size[0]), int(self.size[1]))
        self.matrix = np.asarray(self.matrix, dtype=np.float64).reshape(3, 3)
        dist = np.zeros(5)
        d = np.asarray(self.dist, dtype=np.float64).ravel()
        dist[: min(5, d.size)] = d[:5]
        self.dist = dist
        self.rvec = np.asarray(self.rvec, dtype=np.float64).reshape(3)
        self.tvec = np.asarray(self.tvec, dtype=np.float64).reshape(3)

    @property
    def rotation_matrix(self) -> np.ndarray:
        """(3, 3) rotation, world to camera."""
        return cv2.Rodrigues(self.rvec)[0]

    @property
    def extrinsics(self) -> np.ndarray:
        """(3, 4) matrix ``[R | t]``."""
        return np.hstack([self.rotation_matrix, self.tvec[:, None]])

    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return -self.rotation_matrix.T @ self.tvec

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points in camera coordinates (z = depth)."""
        return np.asarray(points, dtype=np.float64) @ self.rotation_matrix.T + self.tvec

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project world points to distorted pixel coordinates.

        Parameters
        ----------
        points : (N, 3) array
            World points in metres; NaN rows give NaN.

        Returns
        -------
        (N, 2) array
            Pixel x (column), y (row).
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        Xc = pts @ self.rotation_matrix.T + self.tvec
        with np.errstate(divide="ignore", invalid="ignore"):
            return distort(Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2], self.matrix, self.dist)

    def undistort_points(self, points: np.ndarray) -> np.ndarray:
        """Distorted pixels to normalised, undistorted image coordinates.

        Parameters
        ----------
        points : (N, 2) array
            Pixel coordinates; NaN rows give NaN.

        Returns
        -------
        (N, 2) array
            ``(x/z, y/z)`` in the camera frame.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        out = np.full_like(pts, np.nan)
        ok = np.isfinite(pts).all(axis=1)
        if ok.any():
            und = _undistort(pts[ok].reshape(-1, 1, 2), self.matrix, self.dist)
            out[ok] = und.reshape(-1, 2)
        return out

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "size": list(self.size),
            "matrix": self.matrix.tolist(),
            "distortions": self.dist.tolist(),
            "rotation": self.rvec.tolist(),
            "translation": self.tvec.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        return cls(
            name=str(d["name"]), size=tuple(d["size"]), matrix=d["matrix"],
            dist=d.get("distortions", np.zeros(5)), rvec=d.get("rotation", np.zeros(3)),
            tvec=d.get("translation", np.zeros(3)),
        )


def distort(x: np.ndarray, y: np.ndarray, matrix: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised undistorted coordinates -> distorted pixels (OpenCV's k1, k2, p1, p2, k3 model).

    Same result as ``cv2.projectPoints`` (tested), without its per-call overhead.
    """
    xd, yd = distort_normalized(x, y, *dist[:5])
    return np.stack([matrix[0, 0] * xd + matrix[0, 1] * yd + matrix[0, 2], matrix[1, 1] * yd + matrix[1, 2]], axis=1)


def distort_normalized(x, y, k1, k2, p1, p2, k3):
    """OpenCV's lens model on normalised coordinates; coefficients may be scalars or per-point arrays."""
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)


def _undistort(pts: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    # the iterative solver with a tight criterion; OpenCV 4 names it undistortPointsIter,
    # OpenCV 5 folds the criteria into undistortPoints
    if hasattr(cv2, "undistortPointsIter"):
        return cv2.undistortPointsIter(pts, K, dist, None, None, _CRITERIA)
    return cv2.undistortPoints(pts, K, dist, criteria=_CRITERIA)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Rodrigues rotation and translation of a camera at `eye` looking at `target`.

    The camera's y axis (image rows) points as close to ``-up`` as possible.

    Returns
    -------
    rvec, tvec : (3,) arrays
    """
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    return cv2.Rodrigues(R)[0].ravel(), -R @ eye


class CameraGroup:
    """Cameras calibrated in one world frame.

    Parameters
    ----------
    cameras : list of Camera
    metadata : dict, optional
        Written to ``[metadata]`` (for example ``error``, the RMS reprojection error).
    """

    def __init__(self, cameras: list[Camera], metadata: dict | None = None):
        self.cameras = list(cameras)
        self.metadata = dict(metadata or {})
        names = self.names
        if len(set(names)) != len(names):
            raise ValueError(f"cameras: duplicate names in {names}")

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def __len__(self) -> int:
        return len(self.cameras)

    def __getitem__(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(name)

    def subset(self, names: list[str]) -> "CameraGroup":
        """The cameras `names`, in that order."""
        return CameraGroup([self[n] for n in names], self.metadata)

    # -- geometry ---------------------------------------------------------
    def project(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (C, N, 2) pixels."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.stack([cam.project(pts) for cam in self.cameras]) if self.cameras else np.empty((0, len(pts), 2))

    def undistort_points(self, points2d: np.ndarray) -> np.ndarray:
        """(C, N, 2) pixels -> (C, N, 2) normalised undistorted coordinates."""
        p = np.asarray(points2d, dtype=np.float64)
        return np.stack([cam.undistort_points(p[i]) for i, cam in enumerate(self.cameras)])

    def triangulate(self, points2d: np.ndarray, *, min_cameras: int = 2) -> np.ndarray:
        """Linear N-view triangulation (DLT) of distorted pixel observations.

        Parameters
        ----------
        points2d : (C, N, 2) array
            Pixel coordinates per camera; NaN where a camera lacks the point.
        min_cameras : int
            Points seen by fewer cameras come out NaN.

        Returns
        -------
        (N, 3) array
            World points in metres.
        """
        p = np.asarray(points2d, dtype=np.float64)
        if p.ndim != 3 or p.shape[0] != len(self) or p.shape[2] != 2:
            raise ValueError(f"points2d: expected shape ({len(self)}, N, 2), got {p.shape}")
        und = self.undistort_points(p)
        return _dlt(und, np.stack([c.extrinsics for c in self.cameras]), min_cameras=min_cameras)

    def reprojection_errors(self, points3d: np.ndarray, points2d: np.ndarray) -> np.ndarray:
        """(C, N) pixel distances between observations and projections (NaN if missing)."""
        proj = self.project(points3d)
        return np.linalg.norm(proj - np.asarray(points2d, dtype=np.float64), axis=-1)

    # -- files ------------------------------------------------------------
    def to_dict(self) -> dict:
        out = {f"cam_{i}": cam.to_dict() for i, cam in enumerate(self.cameras)}
        out["metadata"] = self.metadata
        return out

    def dump(self, path: str | os.PathLike) -> None:
        """Write the anipose-format calibration TOML atomically."""
        from .io import write_text

        write_text(tomli_w.dumps(self.to_dict()), path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "CameraGroup":
        """Read an anipose-format calibration TOML."""
        path = Path(path)
        if not path.is_file():
            raise HairlabError(path, "calibration file not found")
        try:
            data = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise HairlabError(path, f"not valid TOML ({exc})") from None
        cams = []
        for key in sorted((k for k in data if k.startswith("cam_")), key=lambda k: int(k[4:]) if k[4:].isdigit() else 0):
            try:
                cams.append(Camera.from_dict(data[key]))
            except (KeyError, TypeError, ValueError) as exc:
                raise HairlabError(path, f"[{key}] is not a valid camera ({type(exc).__name__}: {exc})") from None
        if not cams:
            raise HairlabError(path, "no [cam_N] sections")
        try:
            return cls(cams, data.get("metadata", {}))
        except ValueError as exc:
            raise HairlabError(path, str(exc)) from None


def dlt_blocks(extrinsics: np.ndarray) -> np.ndarray:
    """(4C, 16) constant blocks Q such that the DLT normal matrix of every point is ``W @ Q``.

    For one view with projection rows P1, P2, P3 and normalised point (u, v), the two
    DLT rows a = u P3 - P1 and b = v P3 - P2 give
    a a^T + b b^T = (u^2 + v^2) P3 P3^T - u (P3 P1^T + P1 P3^T) - v (P3 P2^T + P2 P3^T) + P1 P1^T + P2 P2^T,
    so the sum over views is one matrix product with weights W = (u^2 + v^2, u, v, 1) per view.
    """
    blocks = []
    for P in extrinsics:
        P1, P2, P3 = P
        blocks += [np.outer(P3, P3), -(np.outer(P3, P1) + np.outer(P1, P3)),
                   -(np.outer(P3, P2) + np.outer(P2, P3)), np.outer(P1, P1) + np.outer(P2, P2)]
    return np.stack(blocks).reshape(4 * len(extrinsics), 16)


def dlt_solve(normalized: np.ndarray, blocks: np.ndarray, use: np.ndarray, *, min_cameras: int = 2) -> np.ndarray:
    """Inhomogeneous DLT from the used views: (C, N, 2) normalised points -> (N, 3), NaN if too few views."""
    C, N, _ = normalized.shape
    u = np.where(use, normalized[..., 0], 0.0)
    v = np.where(use, normalized[..., 1], 0.0)
    W = np.stack([u * u + v * v, u, v, use.astype(np.float64)], axis=-1).transpose(1, 0, 2).reshape(N, 4 * C)
    M = (W @ blocks).reshape(N, 4, 4)
    ok = use.sum(axis=0) >= max(min_cameras, 2)
    X = np.full((N, 3), np.nan)
    if ok.any():
        X[ok] = np.linalg.solve(M[ok, :3, :3], -M[ok, :3, 3][..., None])[..., 0]
    return X


def _dlt(normalized: np.ndarray, extrinsics: np.ndarray, *, min_cameras: int = 2) -> np.ndarray:
    """Vectorised DLT: (C, N, 2) normalised coords and (C, 3, 4) ``[R|t]`` -> (N, 3)."""
    use = np.isfinite(normalized).all(axis=-1)
    return dlt_solve(normalized, dlt_blocks(extrinsics), use, min_cameras=min_cameras)
