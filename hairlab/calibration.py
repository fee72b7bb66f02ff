"""Camera calibration: Zhang intrinsics, extrinsics, multi-camera bundle adjustment.

The paper (§4.1, §4.3) calibrates intrinsics with Zhang's method, takes
extrinsics from known world/image correspondences, and triangulates with
parallel stereo (eq. 2, :mod:`hairlab.stereo`). hairlab does all of that and also
calibrates a whole rig from board views the cameras share:

1. corners per camera and view (:func:`detect_board`), from an image glob or a video
   (:func:`views_from_images`, :func:`views_from_video`);
2. intrinsics per camera with ``cv2.calibrateCamera``, rejecting outlier views
   and recalibrating (:func:`calibrate_intrinsics`);
3. initial extrinsics from pairwise board poses over a spanning tree of the
   cameras that co-observe the board;
4. bundle adjustment of every camera (intrinsics too, unless fixed) and every
   board pose with ``scipy.optimize.least_squares`` and a sparse Jacobian
   (:func:`calibrate_rig`);
5. a world frame: the first camera, a board view on the floor, or named 3D points
   (:func:`align_to_board`, :func:`align_to_points`).

Views are keyed by an integer shared across cameras: the same key means the
same instant (images sorted by name, or video frame index).

Example
-------
>>> board = Board.parse("chessboard:9x6", square=1.0)
>>> board.object_points.shape
(54, 3)
"""

from __future__ import annotations

import glob as globlib
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from .camera import (
    Camera,
    CameraGroup,
    calibrate_camera,
    distort_normalized,
    fisheye_distort,
    fisheye_undistort,
    project_points,
)
from .errors import HairlabError
from .geometry import rigid_fit, rotation_matrices
from .stereo import StereoRectification, rectify_stereo, triangulate_parallel

__all__ = [
    "Board", "CameraViews", "detect_board", "views_from_images", "views_from_video",
    "calibrate_intrinsics", "calibrate_rig", "RigCalibration", "extrinsics_from_points",
    "align_to_board", "align_to_points", "write_report",
    # moved to hairlab.stereo, importable from here as before
    "StereoRectification", "rectify_stereo", "triangulate_parallel",
]

MIN_VIEWS = 3
#: cornerSubPix half-window as a share of the smallest corner spacing in the image
SUBPIX_WINDOW = 0.45  # a window just under one square wide


# ---------------------------------------------------------------------------
# boards
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Board:
    """A calibration target.

    Parameters
    ----------
    kind : {"chessboard", "charuco"}
    cols, rows : int
        Chessboard: inner corners per row and per column. ChArUco: squares.
    square : float
        Square side (metres, or any unit: lengths come out in it).
    marker : float
        ChArUco marker side.
    dictionary : str
        ChArUco dictionary name, e.g. ``"DICT_4X4_50"``.
    """

    kind: str
    cols: int
    rows: int
    square: float = 1.0
    marker: float = 0.0
    dictionary: str = "DICT_4X4_50"

    @classmethod
    def parse(cls, spec: str, *, square: float, marker: float = 0.0, dictionary: str = "DICT_4X4_50") -> "Board":
        """``"chessboard:9x6"`` or ``"charuco:7x5"``."""
        try:
            kind, dims = spec.split(":")
            cols, rows = (int(v) for v in dims.lower().split("x"))
        except ValueError:
            raise ValueError(f"board: expected 'chessboard:COLSxROWS' or 'charuco:COLSxROWS', got {spec!r}") from None
        if kind not in ("chessboard", "charuco"):
            raise ValueError(f"board: unknown kind {kind!r} (chessboard or charuco)")
        if square <= 0:
            raise ValueError("square: must be positive")
        if kind == "charuco" and not 0 < marker < square:
            raise ValueError("marker: a ChArUco marker must be smaller than the square")
        return cls(kind, cols, rows, float(square), float(marker), dictionary)

    @property
    def object_points(self) -> np.ndarray:
        """(N, 3) corner positions on the board plane (z = 0), in corner-id order."""
        if self.kind == "chessboard":
            nx, ny = self.cols, self.rows
        else:
            nx, ny = self.cols - 1, self.rows - 1
        g = np.mgrid[0:nx, 0:ny].T.reshape(-1, 2).astype(np.float64)
        return np.hstack([g * self.square, np.zeros((len(g), 1))])

    def _charuco(self):
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, d)


def detect_board(image: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray] | None:
    """Find the board's corners in one image.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 array
    board : Board

    Returns
    -------
    (ids, corners) or None
        ids (K,) int indices into :attr:`Board.object_points`; corners (K, 2) pixels, sub-pixel.
    """
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if board.kind == "chessboard":
        pattern = (board.cols, board.rows)
        ok, c = cv2.findChessboardCorners(gray, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            return None
        # the refinement window should hold one corner's edges and no neighbour's:
        # scale it with the board's apparent square size
        grid = np.asarray(c, dtype=np.float64).reshape(board.rows, board.cols, 2)
        spacing = min(np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(),
                      np.linalg.norm(np.diff(grid, axis=0), axis=-1).min())
        half = int(np.clip(round(SUBPIX_WINDOW * spacing), 3, 11))
        c = cv2.cornerSubPix(gray, c, (half, half), (-1, -1),
                             (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
        c = np.asarray(c, dtype=np.float64).reshape(-1, 2)
        return np.arange(len(c)), c
    detector = cv2.aruco.CharucoDetector(board._charuco())
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < 6:
        return None
    # OpenCV 4 and 5 differ in output shapes: reshape explicitly
    return np.asarray(ids).reshape(-1).astype(int), np.asarray(corners, dtype=np.float64).reshape(-1, 2)


@dataclass
class CameraViews:
    """One camera's board detections: view key -> (ids, corners)."""

    name: str
    size: tuple[int, int]
    views: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    sources: dict[int, str] = field(default_factory=dict)
    images: dict[int, np.ndarray] = field(default_factory=dict, repr=False)  # one kept for the report


def _view_keys(files: list[str]) -> list[int]:
    """The number in each file name (``left07.jpg`` -> 7) if every name has a distinct one, else 0, 1, ..."""
    nums = []
    for f in files:
        found = re.findall(r"\d+", Path(f).stem)
        nums.append(int(found[-1]) if found else None)
    if None not in nums and len(set(nums)) == len(nums):
        return nums
    return list(range(len(files)))


def views_from_images(name: str, pattern: str | list[str], board: Board) -> CameraViews:
    """Detect the board in every image matching `pattern`.

    The view key of an image is the last number in its file name (so ``left07.jpg``
    and ``right07.jpg`` are one instant even if a camera lacks some views); without
    distinct numbers it is the position in name order.
    """
    files = sorted(globlib.glob(pattern)) if isinstance(pattern, str) else list(pattern)
    if not files:
        raise HairlabError(pattern if isinstance(pattern, str) else None, f"camera {name}: no image matches")
    out = None
    for key, f in zip(_view_keys(files), files):
        img = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise HairlabError(f, f"camera {name}: not a readable image")
        size = (img.shape[1], img.shape[0])
        if out is None:
            out = CameraViews(name, size)
        elif size != out.size:
            raise HairlabError(f, f"camera {name}: image size {size[0]}x{size[1]} differs from "
                                  f"{out.size[0]}x{out.size[1]} of its other images")
        found = detect_board(img, board)
        if found is not None:
            out.views[key] = found
            out.sources[key] = f
            if not out.images:
                out.images[key] = img
    return out


def views_from_video(name: str, path: str | os.PathLike, board: Board, *, every: int = 5,
                     blur_ratio: float = 0.5, min_motion: float = 0.01) -> CameraViews:
    """Detect the board in sampled frames of a video (view key = frame index).

    Every `every`-th frame is examined; a frame sharper than `blur_ratio` times the
    median sharpness (variance of the Laplacian) is kept unless its corners moved
    less than `min_motion` x the image diagonal since the last kept view.
    """
    from .video import VideoReader

    grays = {}
    with VideoReader(path) as v:
        size = v.size
        for i, img in v.frames():
            if i % every == 0:
                grays[i] = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    out = CameraViews(name, size)
    if not grays:
        return out
    sharp = {i: cv2.Laplacian(g, cv2.CV_64F).var() for i, g in grays.items()}
    med = float(np.median(list(sharp.values())))
    diag = float(np.hypot(*size))
    last = None
    for i, g in grays.items():
        if sharp[i] < blur_ratio * med:
            continue
        found = detect_board(g, board)
        if found is None:
            continue
        if last is not None and len(last[0]) == len(found[0]) and np.array_equal(last[0], found[0]):
            if np.mean(np.linalg.norm(found[1] - last[1], axis=1)) < min_motion * diag:
                continue  # a near-duplicate of the last kept view
        out.views[i] = found
        out.sources[i] = f"{path}#frame={i}"
        if not out.images:
            out.images[i] = g
        last = found
    return out


# ---------------------------------------------------------------------------
# intrinsics
# ---------------------------------------------------------------------------
def _view_errors(obj, img, K, dist, rvecs, tvecs, model="pinhole") -> np.ndarray:
    out = []
    for o, p, r, t in zip(obj, img, rvecs, tvecs):
        proj = project_points(o, r, t, K, dist, model)
        out.append(np.sqrt(np.mean(np.sum((proj - p) ** 2, axis=1))))
    return np.array(out)


def calibrate_intrinsics(cv: CameraViews, board: Board, *, reject: float = 3.0, fisheye: bool = False) -> dict:
    """Zhang calibration of one camera, rejecting outlier views and recalibrating.

    A view whose RMS error exceeds ``median + reject * 1.4826 * MAD`` (and twice the
    median) is dropped, and the camera recalibrated, until none is.

    Returns
    -------
    dict
        ``matrix``, ``dist``, ``rms``, ``poses`` (key -> (rvec, tvec), board to camera),
        ``view_errors`` (key -> RMS px), ``rejected`` (keys).
    """
    keys = [k for k, (ids, _) in sorted(cv.views.items()) if len(ids) >= 6]
    if len(keys) < MIN_VIEWS:
        what = "no board found in any image" if not cv.views else f"only {len(keys)} usable board view(s)"
        raise HairlabError(None, f"camera {cv.name}: {what}; at least {MIN_VIEWS} are needed")
    objp = board.object_points
    rejected: list[int] = []
    while True:
        obj = [objp[cv.views[k][0]].astype(np.float32) for k in keys]
        img = [cv.views[k][1].astype(np.float32) for k in keys]
        rms, K, dist, rvecs, tvecs = calibrate_camera(obj, img, cv.size, model="fisheye" if fisheye else "pinhole")
        errs = _view_errors(obj, img, K, dist, rvecs, tvecs, "fisheye" if fisheye else "pinhole")
        med = float(np.median(errs))
        mad = float(np.median(np.abs(errs - med)))
        bad = (errs > med + reject * 1.4826 * mad) & (errs > 2 * med)
        if not bad.any() or len(keys) - bad.sum() < MIN_VIEWS:
            break
        rejected += [k for k, b in zip(keys, bad) if b]
        keys = [k for k, b in zip(keys, bad) if not b]
    return {
        "matrix": K, "dist": dist, "rms": float(rms), "model": "fisheye" if fisheye else "pinhole",
        "poses": {k: (np.asarray(r, dtype=np.float64).reshape(3), np.asarray(t, dtype=np.float64).reshape(3))
                  for k, r, t in zip(keys, rvecs, tvecs)},
        "view_errors": dict(zip(keys, errs.tolist())), "rejected": rejected,
    }


# ---------------------------------------------------------------------------
# geometry helpers (vectorised)
# ---------------------------------------------------------------------------
def _project(Xc: np.ndarray, intr: np.ndarray, fisheye: bool = False) -> np.ndarray:
    """Camera-frame points (N, 3) with per-point intrinsics (N, 9) -> pixels (N, 2).

    intr = fx, fy, cx, cy, k1, k2, p1, p2, k3 (OpenCV's model), or with `fisheye`
    fx, fy, cx, cy, k1, k2, k3, k4, 0 (OpenCV's fisheye model).
    """
    fx, fy, cx, cy, *coeffs = intr.T
    if fisheye:
        K = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]])
        xd, yd = fisheye_distort(Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2], K, coeffs[:4]).T
    else:
        xd, yd = distort_normalized(Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2], *coeffs)
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1)


def _compose(Ra, ta, Rb, tb):
    """(Ra, ta) o (Rb, tb): x -> Ra (Rb x + tb) + ta."""
    return Ra @ Rb, Ra @ tb + ta


def _invert(R, t):
    return R.T, -R.T @ t


# ---------------------------------------------------------------------------
# rig calibration
# ---------------------------------------------------------------------------
@dataclass
class RigCalibration:
    """The result of :func:`calibrate_rig`."""

    group: CameraGroup
    rms: float
    camera_rms: dict[str, float]
    views_used: dict[str, int]
    view_errors: pd.DataFrame  # camera, view, source, rms_px, used
    board_poses: dict[int, tuple[np.ndarray, np.ndarray]]  # view -> (R, t), board to world
    observations: dict = field(default_factory=dict, repr=False)  # camera -> view -> (ids, corners)


def _spanning_tree(names: list[str], shared: dict[tuple[int, int], int]) -> list[tuple[int, int]]:
    """Edges (parent, child) of a maximum spanning tree from camera 0 (Prim's algorithm)."""
    inside = {0}
    edges = []
    while len(inside) < len(names):
        best = None
        for (a, b), n in shared.items():
            for p, c in ((a, b), (b, a)):
                if p in inside and c not in inside and n > 0 and (best is None or n > best[2]):
                    best = (p, c, n)
        if best is None:
            lonely = [names[i] for i in range(len(names)) if i not in inside]
            raise HairlabError(None, f"camera {lonely[0]}: shares no board view with the other cameras "
                                     f"({', '.join(names[i] for i in sorted(inside))})")
        inside.add(best[1])
        edges.append((best[0], best[1]))
    return edges


def calibrate_rig(cameras: list[CameraViews], board: Board, *, refine_intrinsics: bool = True,
                  loss: str = "linear", fisheye: bool = False) -> RigCalibration:
    """Calibrate every camera of a rig from the board views they share.

    Parameters
    ----------
    cameras : list of CameraViews
        The first camera defines the world frame (use :func:`align_to_board` or
        :func:`align_to_points` for another).
    board : Board
    refine_intrinsics : bool
        Refine focal lengths, principal points and distortion in the bundle
        adjustment too (else they stay at their single-camera values).
    loss : str
        ``scipy.optimize.least_squares`` loss (``"linear"``, ``"huber"``, ...).
    fisheye : bool
        Every camera has a fisheye lens (OpenCV's ``cv2.fisheye`` model, 4 coefficients).

    Returns
    -------
    RigCalibration
    """
    if not cameras:
        raise ValueError("cameras: at least one camera is needed")
    names = [c.name for c in cameras]
    intr = [calibrate_intrinsics(c, board, fisheye=fisheye) for c in cameras]
    objp = board.object_points

    # pairwise relative poses over a spanning tree of co-observing cameras
    shared = {}
    for i in range(len(cameras)):
        for j in range(i + 1, len(cameras)):
            shared[(i, j)] = len(set(intr[i]["poses"]) & set(intr[j]["poses"]))
    R_cam = [np.eye(3) for _ in cameras]
    t_cam = [np.zeros(3) for _ in cameras]
    for parent, child in _spanning_tree(names, shared) if len(cameras) > 1 else []:
        common = sorted(set(intr[parent]["poses"]) & set(intr[child]["poses"]))
        best, best_err = None, np.inf
        for k in common:  # each shared view proposes a relative pose; keep the one all views agree with best
            Rp, tp = cv2.Rodrigues(intr[parent]["poses"][k][0])[0], intr[parent]["poses"][k][1]
            Rc, tc = cv2.Rodrigues(intr[child]["poses"][k][0])[0], intr[child]["poses"][k][1]
            Rrel, trel = _compose(Rc, tc, *_invert(Rp, tp))  # parent camera -> child camera
            err = 0.0
            for k2 in common:
                Rb, tb = cv2.Rodrigues(intr[parent]["poses"][k2][0])[0], intr[parent]["poses"][k2][1]
                Rx, tx = _compose(Rrel, trel, Rb, tb)
                ids, pts = cameras[child].views[k2]
                proj = project_points(objp[ids], cv2.Rodrigues(Rx)[0], tx, intr[child]["matrix"],
                                      intr[child]["dist"], intr[child]["model"])
                err += float(np.sum((proj - pts) ** 2))
            if err < best_err:
                best, best_err = (Rrel, trel), err
        R_cam[child], t_cam[child] = _compose(best[0], best[1], R_cam[parent], t_cam[parent])

    # initial board poses (board -> world) from the first camera that saw each view
    board_R, board_t = {}, {}
    for ci, it in enumerate(intr):
        for k, (r, t) in it["poses"].items():
            if k not in board_R:
                Rb, tb = cv2.Rodrigues(r)[0], t
                board_R[k], board_t[k] = _compose(*_invert(R_cam[ci], t_cam[ci]), Rb, tb)
    view_keys = sorted(board_R)
    vindex = {k: i for i, k in enumerate(view_keys)}

    # observations used: the views each camera kept after outlier rejection
    obs_cam, obs_view, obs_pt, obs_xy = [], [], [], []
    for ci, (c, it) in enumerate(zip(cameras, intr)):
        for k in it["poses"]:
            ids, pts = c.views[k]
            obs_cam.append(np.full(len(ids), ci))
            obs_view.append(np.full(len(ids), vindex[k]))
            obs_pt.append(ids)
            obs_xy.append(pts)
    oc, ov, op = (np.concatenate(a) for a in (obs_cam, obs_view, obs_pt))
    oxy = np.concatenate(obs_xy)
    C, V = len(cameras), len(view_keys)
    n_intr = 9 if refine_intrinsics else 0
    ncam = 6 + n_intr

    def intr_vec(it):
        K, d = it["matrix"], it["dist"]
        return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d[:5], *np.zeros(5 - len(d[:5]))])

    x0 = []
    for ci in range(C):
        x0 += [cv2.Rodrigues(R_cam[ci])[0].ravel(), t_cam[ci]]
        if refine_intrinsics:
            x0.append(intr_vec(intr[ci]))
    for k in view_keys:
        x0 += [cv2.Rodrigues(board_R[k])[0].ravel(), board_t[k]]
    x0 = np.concatenate(x0)
    fixed_intr = np.stack([intr_vec(it) for it in intr])

    def unpack(x):
        cams = x[: C * ncam].reshape(C, ncam)
        views = x[C * ncam:].reshape(V, 6)
        return cams, views

    def residuals(x):
        cams, views = unpack(x)
        # camera 0 stays where the world frame puts it
        rc = cams[:, 0:3].copy()
        tc = cams[:, 3:6].copy()
        rc[0], tc[0] = x0[0:3], x0[3:6]
        Rc = rotation_matrices(rc)
        Rv = rotation_matrices(views[:, 0:3])
        Xw = np.einsum("nij,nj->ni", Rv[ov], objp[op]) + views[ov, 3:6]
        Xc = np.einsum("nij,nj->ni", Rc[oc], Xw) + tc[oc]
        ip = cams[oc, 6:15] if refine_intrinsics else fixed_intr[oc]
        return (_project(Xc, ip, fisheye) - oxy).ravel()

    # sparsity: each residual pair depends on its camera's and its view's parameters
    n_res = 2 * len(oc)
    sp = lil_matrix((n_res, len(x0)), dtype=np.uint8)
    rows = np.arange(len(oc))
    for r2 in (2 * rows, 2 * rows + 1):
        for j in range(ncam):
            sp[r2, oc * ncam + j] = 1
        for j in range(6):
            sp[r2, C * ncam + ov * 6 + j] = 1
    sol = least_squares(residuals, x0, jac_sparsity=sp.tocsr(), method="trf", loss=loss, x_scale="jac",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200)
    x = sol.x
    cams, views = unpack(x)
    cams[0, 0:6] = x0[0:6]
    res = residuals(x).reshape(-1, 2)
    sq = np.sum(res**2, axis=1)

    group_cams = []
    camera_rms = {}
    for ci, c in enumerate(cameras):
        p = cams[ci, 6:15] if refine_intrinsics else fixed_intr[ci]
        K = np.array([[p[0], 0, p[2]], [0, p[1], p[3]], [0, 0, 1]])
        group_cams.append(Camera(c.name, c.size, K, p[4:8] if fisheye else p[4:9], cams[ci, 0:3], cams[ci, 3:6],
                                 model="fisheye" if fisheye else "pinhole"))
        camera_rms[c.name] = float(np.sqrt(np.mean(sq[oc == ci])))
    rms = float(np.sqrt(np.mean(sq)))
    rows = []
    for ci, c in enumerate(cameras):
        for k in sorted(c.views):
            used = k in intr[ci]["poses"]
            if used:
                e = float(np.sqrt(np.mean(sq[(oc == ci) & (ov == vindex[k])])))
            else:
                e = float(intr[ci]["view_errors"].get(k, np.nan))
            rows.append((c.name, k, c.sources.get(k, ""), e, used))
    view_errors = pd.DataFrame(rows, columns=["camera", "view", "source", "rms_px", "used"])
    views_used = {c.name: len(intr[ci]["poses"]) for ci, c in enumerate(cameras)}
    meta = {"error": rms, "camera_errors": camera_rms, "views_used": views_used, "adjusted": True,
            "board": f"{board.kind}:{board.cols}x{board.rows}", "square": board.square}
    poses = {k: (rotation_matrices(views[vindex[k], 0:3])[0], views[vindex[k], 3:6].copy()) for k in view_keys}
    return RigCalibration(CameraGroup(group_cams, meta), rms, camera_rms, views_used, view_errors, poses,
                          {c.name: c.views for c in cameras})


# ---------------------------------------------------------------------------
# world frames and known correspondences
# ---------------------------------------------------------------------------
def extrinsics_from_points(matrix: np.ndarray, dist: np.ndarray, world: np.ndarray,
                           image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose from known world-to-image correspondences (solvePnP), as the paper does.

    Parameters
    ----------
    matrix : (3, 3) array
    dist : (5,) or (4,) array
        Pinhole coefficients, or 4 for a fisheye lens.
    world : (N, 3) array
        World points (N >= 4).
    image : (N, 2) array
        Their pixels.

    Returns
    -------
    rvec, tvec : (3,) arrays, world to camera
    """
    world = np.asarray(world, dtype=np.float64).reshape(-1, 3)
    image = np.asarray(image, dtype=np.float64).reshape(-1, 2)
    if len(world) < 4 or len(world) != len(image):
        raise ValueError("world, image: need at least 4 matching correspondences")
    if len(np.ravel(dist)) == 4:  # a fisheye lens: solve on its undistorted normalised coordinates
        image, matrix, dist = fisheye_undistort(image, matrix, dist), np.eye(3), np.zeros(5)
    ok, r, t = cv2.solvePnP(world, image, matrix, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise ValueError("solvePnP found no pose")
    r, t = cv2.solvePnPRefineLM(world, image, matrix, dist, r, t)
    return r.reshape(3), t.reshape(3)


def _transform_group(group: CameraGroup, R: np.ndarray, t: np.ndarray) -> CameraGroup:
    """New world frame: x_new = R x_old + t. Every camera's extrinsics follow."""
    cams = []
    for c in group.cameras:
        Rc, tc = c.rotation_matrix, c.tvec
        # x_cam = Rc x_old + tc = Rc R^T (x_new - t) + tc
        Rn = Rc @ R.T
        tn = tc - Rn @ t
        cams.append(Camera(c.name, c.size, c.matrix, c.dist, cv2.Rodrigues(Rn)[0].ravel(), tn, model=c.model))
    return CameraGroup(cams, group.metadata)


def align_to_board(calib: RigCalibration, view: int) -> CameraGroup:
    """World frame = the board in `view` (for example a board lying on the floor).

    The origin is the board's first corner, x and y its rows and columns, z its normal.
    """
    if view not in calib.board_poses:
        raise ValueError(f"view: no board pose for view {view} (known: {sorted(calib.board_poses)[:10]}...)")
    Rb, tb = calib.board_poses[view]  # board -> world
    Rn, tn = _invert(Rb, tb)  # world -> board
    return _transform_group(calib.group, Rn, tn)


def align_to_points(group: CameraGroup, measured: np.ndarray, world: np.ndarray, *,
                    scale: bool = False) -> CameraGroup:
    """World frame from named 3D points: the similarity taking `measured` onto `world`.

    Parameters
    ----------
    measured : (N, 3) array
        The points in the group's current frame (for example triangulated).
    world : (N, 3) array
        The same points in the wanted world frame (N >= 3, not collinear).
    scale : bool
        Also fit a scale (Umeyama); otherwise rigid.
    """
    A = np.asarray(measured, dtype=np.float64).reshape(-1, 3)
    B = np.asarray(world, dtype=np.float64).reshape(-1, 3)
    if len(A) < 3 or len(A) != len(B):
        raise ValueError("measured, world: need at least 3 matching points")
    ma, mb = A.mean(0), B.mean(0)
    R, _ = (v[0] for v in rigid_fit(A[None], B[None], np.ones((1, len(A)))))
    # Umeyama's scale: trace(D S) of the SVD of the cross-covariance, = trace(R H)
    s = float(np.trace(R @ ((A - ma).T @ (B - mb))) / np.sum((A - ma) ** 2)) if scale else 1.0
    if scale and abs(s - 1) > 1e-12:
        cams = []
        for c in group.cameras:  # scaling the world scales camera translations
            cams.append(Camera(c.name, c.size, c.matrix, c.dist, c.rvec, c.tvec * s, model=c.model))
        group = CameraGroup(cams, group.metadata)
        ma = ma * s
    return _transform_group(group, R, mb - R @ ma)


# ---------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------
def write_report(calib: RigCalibration, board: Board, out: str | os.PathLike) -> list[Path]:
    """Write ``errors.csv`` (per camera and view) and per camera a PNG of detected vs reprojected corners."""
    from .io import write_csv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = [write_csv(calib.view_errors, out / "errors.csv")]
    summary = pd.DataFrame({"camera": list(calib.camera_rms), "rms_px": list(calib.camera_rms.values()),
                            "views_used": [calib.views_used[c] for c in calib.camera_rms]})
    written.append(write_csv(summary, out / "cameras.csv"))
    for cam in calib.group.cameras:
        ve = calib.view_errors[(calib.view_errors.camera == cam.name) & calib.view_errors.used]
        if not len(ve):
            continue
        worst = int(ve.sort_values("rms_px").view.iloc[-1])
        src = ve.set_index("view").source.get(worst, "")
        img = _load_view_image(src, cam.size)
        ids, pts = calib.observations[cam.name][worst]
        Rb, tb = calib.board_poses[worst]
        proj = cam.project((board.object_points[ids] @ Rb.T) + tb)
        vis = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()
        scale = max(1, int(round(1000 / max(cam.size))))
        if scale > 1:
            vis = cv2.resize(vis, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        for p, q in zip(pts, proj):
            cv2.circle(vis, tuple(np.rint(p * scale).astype(int)), 3 * scale, (0, 200, 0), 1, cv2.LINE_AA)
            cv2.drawMarker(vis, tuple(np.rint(q * scale).astype(int)), (0, 0, 255), cv2.MARKER_CROSS, 5 * scale, 1)
        cv2.putText(vis, f"{cam.name} view {worst}: rms {ve.rms_px.max():.3f} px  (green: detected, red: reprojected)",
                    (10, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 255), 2, cv2.LINE_AA)
        path = out / f"{cam.name}_corners.png"
        cv2.imwrite(str(path), vis)
        written.append(path)
    return written


def _load_view_image(source: str, size) -> np.ndarray:
    if "#frame=" in source:
        from .video import VideoReader

        path, frame = source.split("#frame=")
        with VideoReader(path) as v:
            return cv2.cvtColor(v.read(int(frame)), cv2.COLOR_RGB2GRAY)
    img = cv2.imread(source, cv2.IMREAD_GRAYSCALE) if source else None
    return img if img is not None else np.full((size[1], size[0]), 128, np.uint8)
