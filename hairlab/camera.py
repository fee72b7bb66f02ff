"""Pinhole and fisheye cameras with lens distortion, and calibrated camera groups.

Mirrors aniposelib: a :class:`Camera` holds intrinsics (3x3 matrix and a lens
model: OpenCV's pinhole distortion k1, k2, p1, p2, k3, or OpenCV's fisheye model
``cv2.fisheye`` with k1, k2, k3, k4) and extrinsics (Rodrigues rotation and
translation, world to camera, metres); a :class:`CameraGroup` projects and
triangulates with ``C x N x 2`` arrays in which NaN marks a missing view.
Calibration files are the anipose TOML format::

    [cam_0]
    name = "cam0"
    size = [1920, 1080]
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2, k3]   # fisheye: [k1, k2, k3, k4]
    rotation = [rx, ry, rz]
    translation = [tx, ty, tz]
    fisheye = true                       # only for a fisheye lens, as anipose writes it
    [metadata]
    error = 0.21

A camera whose lens model hairlab does not know (a ``fisheye`` that is not true or
false, a ``model`` other than pinhole or fisheye, OpenCV's rational or thin-prism
coefficients, omnidirectional ``xi``) is refused, never read as another model.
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

__all__ = ["Camera", "CameraGroup", "look_at", "MODELS", "fisheye_distort", "fisheye_undistort", "project_points",
           "calibrate_camera"]

#: lens models and their number of distortion coefficients
MODELS = {"pinhole": 5, "fisheye": 4}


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
    dist : (5,) or (4,) array
        Pinhole: OpenCV distortion coefficients k1, k2, p1, p2, k3 (4 given: k3 = 0).
        Fisheye: ``cv2.fisheye``'s k1, k2, k3, k4.
    rvec : (3,) array
        Rodrigues rotation, world to camera.
    tvec : (3,) array
        Translation, world to camera, metres.
    model : {"pinhole", "fisheye"}
        The lens model.
    """

    name: str
    size: tuple[int, int]
    matrix: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    rvec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tvec: np.ndarray = field(default_factory=lambda: np.zeros(3))
    model: str = "pinhole"

    def __post_init__(self):
        self.size = (int(self.size[0]), int(self.size[1]))
        self.matrix = np.asarray(self.matrix, dtype=np.float64).reshape(3, 3)
        if self.model not in MODELS:
            raise ValueError(f"model: expected one of {', '.join(MODELS)}, got {self.model!r}")
        n = MODELS[self.model]
        d = np.asarray(self.dist, dtype=np.float64).ravel()
        if self.model == "fisheye" and d.size != 4:
            raise ValueError(f"distortions: a fisheye lens has 4 coefficients (k1, k2, k3, k4), got {d.size}")
        if self.model == "pinhole" and d.size > 5:
            raise ValueError(f"distortions: {d.size} coefficients is a lens model hairlab does not know "
                             "(pinhole: k1, k2, p1, p2[, k3]; fisheye: 4 with fisheye = true)")
        dist = np.zeros(n)
        dist[: d.size] = d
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
            return self.pixels(Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2])

    def pixels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Normalised undistorted coordinates ``(x/z, y/z)`` -> (N, 2) distorted pixels, with this lens model."""
        if self.model == "fisheye":
            return fisheye_distort(x, y, self.matrix, self.dist)
        return distort(x, y, self.matrix, self.dist)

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
            if self.model == "fisheye":
                out[ok] = fisheye_undistort(pts[ok], self.matrix, self.dist)
            else:
                und = _undistort(pts[ok].reshape(-1, 1, 2), self.matrix, self.dist)
                out[ok] = und.reshape(-1, 2)
        return out

    def to_dict(self) -> dict:
        """The camera as a ``[cam_N]`` table of anipose's calibration TOML (``fisheye = true`` for a fisheye)."""
        d = {
            "name": self.name,
            "size": list(self.size),
            "matrix": self.matrix.tolist(),
            "distortions": self.dist.tolist(),
            "rotation": self.rvec.tolist(),
            "translation": self.tvec.tolist(),
        }
        if self.model == "fisheye":
            d["fisheye"] = True  # anipose's (aniposelib.cameras.FisheyeCamera) marker
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Camera":
        """A camera from its anipose TOML table; ValueError for a lens model hairlab does not know."""
        fisheye = d.get("fisheye", False)
        if not isinstance(fisheye, bool):
            raise ValueError(f"fisheye: expected true or false, got {fisheye!r}")
        model = d.get("model", "fisheye" if fisheye else "pinhole")
        if model not in MODELS:
            raise ValueError(f"model: lens model {model!r} is not one hairlab knows ({', '.join(MODELS)})")
        if (model == "fisheye") != fisheye and "fisheye" in d:
            raise ValueError(f"model: {model!r} contradicts fisheye = {str(fisheye).lower()}")
        if "xi" in d:
            raise ValueError("xi: an omnidirectional (cv2.omnidir) lens, a model hairlab does not know")
        return cls(
            name=str(d["name"]), size=tuple(d["size"]), matrix=d["matrix"],
            dist=d.get("distortions", np.zeros(MODELS[model])), rvec=d.get("rotation", np.zeros(3)),
            tvec=d.get("translation", np.zeros(3)), model=model,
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


def fisheye_distort(x: np.ndarray, y: np.ndarray, matrix: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Normalised undistorted coordinates -> distorted pixels with OpenCV's fisheye model (``cv2.fisheye``).

    ``theta = atan(r)``, ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
    the point moves radially to ``theta_d / r`` times its distance; same result as
    ``cv2.fisheye.projectPoints`` (tested), vectorised.

    Parameters
    ----------
    x, y : (N,) arrays
        ``x/z``, ``y/z`` in the camera frame.
    matrix : (3, 3) array
    dist : (4,) array
        k1, k2, k3, k4.

    Returns
    -------
    (N, 2) array
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    r = np.hypot(x, y)
    th = np.arctan(r)
    t2 = th * th
    k1, k2, k3, k4 = dist[:4]
    thd = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(r > 1e-8, thd / r, 1.0)
    xd, yd = x * scale, y * scale
    return np.stack([matrix[0, 0] * xd + matrix[0, 1] * yd + matrix[0, 2], matrix[1, 1] * yd + matrix[1, 2]], axis=-1)


def fisheye_undistort(points: np.ndarray, matrix: np.ndarray, dist: np.ndarray, *, iterations: int = 20) -> np.ndarray:
    """Distorted pixels -> normalised undistorted coordinates with OpenCV's fisheye model.

    Inverts :func:`fisheye_distort` by Newton's method on ``theta_d(theta)``; agrees with
    ``cv2.fisheye.undistortPoints`` (tested) to far below a pixel.

    Parameters
    ----------
    points : (N, 2) array
        Pixels.
    matrix : (3, 3) array
    dist : (4,) array

    Returns
    -------
    (N, 2) array
        ``(x/z, y/z)``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    fx, s, cx, fy, cy = matrix[0, 0], matrix[0, 1], matrix[0, 2], matrix[1, 1], matrix[1, 2]
    yd = (p[:, 1] - cy) / fy
    xd = (p[:, 0] - cx - s * yd) / fx
    thd = np.hypot(xd, yd)
    k1, k2, k3, k4 = dist[:4]
    # theta_d is monotonic over a lens's field of view; start at theta = theta_d, clamp to [0, pi/2)
    th = np.minimum(thd, np.pi / 2 - 1e-6)
    for _ in range(iterations):
        t2 = th * th
        f = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - thd
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        th = np.clip(th - f / np.where(np.abs(df) > 1e-12, df, 1e-12), 0.0, np.pi / 2 - 1e-6)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(thd > 1e-8, np.tan(th) / thd, 1.0)
    return np.stack([xd * scale, yd * scale], axis=1)


def project_points(points: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, matrix: np.ndarray, dist: np.ndarray,
                   model: str = "pinhole") -> np.ndarray:
    """(N, 3) points -> (N, 2) distorted pixels for a pose (rvec, tvec) and a lens model (``cv2.projectPoints``'s,
    or ``cv2.fisheye.projectPoints``'s result)."""
    R = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))[0]
    Xc = np.asarray(points, dtype=np.float64).reshape(-1, 3) @ R.T + np.asarray(tvec, dtype=np.float64).reshape(3)
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
    if model == "fisheye":
        return fisheye_distort(x, y, matrix, dist)
    return distort(x, y, matrix, np.r_[np.asarray(dist, dtype=np.float64).ravel(), np.zeros(5)][:5])


def calibrate_camera(object_points: list[np.ndarray], image_points: list[np.ndarray], size: tuple[int, int], *,
                     model: str = "pinhole"):
    """Zhang calibration of one camera with a lens model: ``cv2.calibrateCamera`` or ``cv2.fisheye.calibrate``.

    Parameters
    ----------
    object_points : list of (M, 3) arrays
        Board points per view.
    image_points : list of (M, 2) arrays
        Their pixels.
    size : (2,) tuple of int
    model : {"pinhole", "fisheye"}

    Returns
    -------
    rms, matrix (3, 3), dist (5,) or (4,), rvecs, tvecs
    """
    if model == "fisheye":
        obj = [np.asarray(o, dtype=np.float64).reshape(-1, 1, 3) for o in object_points]
        img = [np.asarray(i, dtype=np.float64).reshape(-1, 1, 2) for i in image_points]
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
        rms, K, D, rvecs, tvecs = cv2.fisheye.calibrate(obj, img, tuple(size), None, None, flags=flags, criteria=crit)
        return float(rms), K, np.asarray(D, dtype=np.float64).reshape(-1)[:4], rvecs, tvecs
    if model != "pinhole":
        raise ValueError(f"model: expected one of {', '.join(MODELS)}, got {model!r}")
    obj = [np.asarray(o, dtype=np.float32) for o in object_points]
    img = [np.asarray(i, dtype=np.float32) for i in image_points]
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, tuple(size), None, None)
    return float(rms), K, np.asarray(dist, dtype=np.float64).reshape(-1)[:5], rvecs, tvecs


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
        """The camera names, in order."""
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
        """The group as anipose's calibration TOML document: ``cam_0``, ``cam_1``, ... and ``metadata``."""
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
        keys = sorted((k for k in data if k.startswith("cam_")), key=lambda k: int(k[4:]) if k[4:].isdigit() else 0)
        for key in keys:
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
