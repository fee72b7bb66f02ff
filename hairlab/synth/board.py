"""Calibration-board sequences for a synthetic rig: board poses, rendered views, a folder of images per camera."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
from tqdm.auto import tqdm

from ..camera import Camera
from .scene import HEAD_CENTER, SynthOptions, make_cameras


# ---------------------------------------------------------------------------
# calibration-board sequences
# ---------------------------------------------------------------------------
def _board_texture(cols: int, rows: int, px: int) -> np.ndarray:
    """A chessboard of (cols+1) x (rows+1) squares with a one-square white margin, `px` texels a square."""
    nx, ny = cols + 1, rows + 1
    tex = np.full(((ny + 2) * px, (nx + 2) * px), 235, np.uint8)
    for j in range(ny):
        for i in range(nx):
            if (i + j) % 2 == 0:
                tex[(j + 1) * px:(j + 2) * px, (i + 1) * px:(i + 2) * px] = 25
    return tex


def board_poses(n: int, rng: np.random.Generator, *, cols: int = 9, rows: int = 6,
                square: float = 0.04) -> list[tuple[np.ndarray, np.ndarray]]:
    """`n` board poses (R, t: board to world) around the capture volume, facing all round the rig."""
    target = HEAD_CENTER + np.array([0.0, 0.0, -0.13])
    center_on_board = np.array([(cols - 1) * square / 2, (rows - 1) * square / 2, 0.0])
    poses = []
    for v in range(n):
        az = 2 * np.pi * (v + rng.uniform(-0.3, 0.3)) / n
        el = rng.uniform(-0.35, 0.35)
        normal = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        # as a viewer in front sees it: X to the right, Y down, Z = X x Y into the board (front faces -Z)
        right = np.cross([0.0, 0.0, 1.0], normal)
        right /= np.linalg.norm(right)
        down = np.cross(-normal, right)
        roll = rng.uniform(-0.5, 0.5)
        X = np.cos(roll) * right + np.sin(roll) * down
        Y = np.cross(-normal, X)
        R = np.column_stack([X, Y, -normal])
        c = target + rng.uniform([-0.08, -0.08, -0.06], [0.08, 0.08, 0.06])
        poses.append((R, c - R @ center_on_board))
    return poses


def render_board_view(cam: Camera, R: np.ndarray, t: np.ndarray, *, cols: int = 9, rows: int = 6,
                      square: float = 0.04, noise: float = 1.5, rng: np.random.Generator | None = None,
                      max_angle: float = 65.0) -> np.ndarray | None:
    """Greyscale image of a chessboard (pose R, t: board to world) seen by `cam`, lens distortion included.

    Returns None when the camera sees the board's back or too obliquely. The
    board is drawn through an ideal pinhole camera with a homography, then
    distorted with the camera's own model by an inverse-rectification remap.
    """
    W, H = cam.size
    center = t + R @ np.array([(cols - 1) * square / 2, (rows - 1) * square / 2, 0.0])
    to_cam = cam.center - center
    cos = float(np.dot(-R[:, 2], to_cam) / np.linalg.norm(to_cam))  # the front faces -z
    if cos < np.cos(np.radians(max_angle)):
        return None
    px = 48
    tex = _board_texture(cols, rows, px)
    # texture pixel (u, v) -> board (X, Y): the first inner corner sits two squares in; texel centres at integers
    A = np.array([[square / px, 0, -(2 * px - 0.5) * square / px],
                  [0, square / px, -(2 * px - 0.5) * square / px],
                  [0, 0, 1]])
    Rc, tc = cam.rotation_matrix, cam.tvec
    M = Rc @ np.column_stack([R[:, 0], R[:, 1], t]) + np.column_stack([np.zeros((3, 2)), tc])
    Hom = cam.matrix @ M @ A
    ideal = cv2.warpPerspective(tex, Hom, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=110)
    key = (W, H, cam.model, cam.matrix.tobytes(), cam.dist.tobytes())
    if key not in _INVERSE_MAPS:
        _INVERSE_MAPS.clear()
        if cam.model == "fisheye":  # each image pixel's ray, seen by the ideal pinhole camera
            grid = np.stack(np.meshgrid(np.arange(W), np.arange(H)), axis=-1).reshape(-1, 2).astype(float)
            n = cam.undistort_points(grid)
            K = cam.matrix
            mx = (K[0, 0] * n[:, 0] + K[0, 1] * n[:, 1] + K[0, 2]).reshape(H, W).astype(np.float32)
            my = (K[1, 1] * n[:, 1] + K[1, 2]).reshape(H, W).astype(np.float32)
            _INVERSE_MAPS[key] = (mx, my)
        else:
            _INVERSE_MAPS[key] = cv2.initInverseRectificationMap(cam.matrix, cam.dist, np.eye(3), cam.matrix,
                                                                  (W, H), cv2.CV_32FC1)
    mx, my = _INVERSE_MAPS[key]
    img = cv2.remap(ideal, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=110)
    rng = rng or np.random.default_rng(0)
    img = img.astype(np.float32) + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


_INVERSE_MAPS: dict = {}


def synthesize_board_sequence(out: str | os.PathLike, options: SynthOptions = SynthOptions(), *, views: int = 40,
                              cols: int = 9, rows: int = 6, square: float = 0.04,
                              progress: bool = True) -> dict[str, Path]:
    """Render a chessboard waved through the rig of :func:`simulate` (same seed, size, cameras).

    Writes ``OUT/board/<camera>/view_NNN.png`` (only views a camera sees the front of)
    and the true rig to ``OUT/board/truth_calibration.toml``; the board poses go to
    ``OUT/board/truth_board_poses.npz``.
    """
    o = options
    cams = make_cameras(o.cameras, o.size, np.random.default_rng(o.seed), fisheye=o.fisheye)  # the capture's rig
    rng = np.random.default_rng([o.seed, 7])
    poses = board_poses(views, rng, cols=cols, rows=rows, square=square)
    root = Path(out) / "board"
    written = 0
    bar = tqdm(total=views * len(cams), desc="synth: board views", unit="image", disable=not progress)
    for cam in cams.cameras:
        (root / cam.name).mkdir(parents=True, exist_ok=True)
        for v, (R, t) in enumerate(poses):
            img = render_board_view(cam, R, t, cols=cols, rows=rows, square=square, noise=o.noise,
                                    rng=np.random.default_rng([o.seed, v, len(cam.name)]))
            bar.update(1)
            if img is not None:
                cv2.imwrite(str(root / cam.name / f"view_{v:03d}.png"), img)
                written += 1
    bar.close()
    cams.dump(root / "truth_calibration.toml")
    np.savez(root / "truth_board_poses.npz", R=np.stack([p[0] for p in poses]), t=np.stack([p[1] for p in poses]))
    return {"board": root, "truth": root / "truth_calibration.toml", "images": written}
