"""3D views of a session's results with pyvista: a free 3D view, and renders through a calibrated camera.

:func:`load_scene` reads a session's results once into arrays (:class:`Scene`).
:class:`HairView` builds a 3D scene of it: the triangulated skeletons
(polylines through root and stripes, stripe points as spheres coloured by dye,
strand, status or reprojection error), the densified and interior strands, the
hair cards, the head, and the camera frusta with their names. :meth:`HairView.set_frame`
then only rewrites point arrays, so scrubbing and movies do not re-add actors.
:class:`CameraRender` draws the same scene through one calibrated camera (its
intrinsics, pose and lens distortion, at its image size), over that camera's video
frame or a plain background: the paper's way of judging the result.

Interactive (a time slider, a play/pause button; keys 1-9 look through a camera, 0 back)::

    hairlab view SESSION
    hairlab view SESSION --camera cam3          # starts looking through cam3

Off-screen, no display needed::

    hairlab view SESSION --frame 12 --screenshot out.png
    hairlab view SESSION --camera cam3 --frame 12 --screenshot over_video.png [--no-video]
    hairlab view SESSION --movie out.mp4 --fps 10 --frames 0:30 [--camera cam3]

From Python or a notebook::

    from hairlab.view import HairView, CameraRender
    v = HairView("SESSION", off_screen=True)
    v.set_frame(12)
    v.screenshot("out.png")          # or v.plotter.show(jupyter_backend="static") in Jupyter
    img = CameraRender("SESSION", "cam3").render(12)    # (H, W, 3) uint8 over the video frame
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import HairlabError
from .io import read_parquet
from .session import Session
from .tables import CARDS, POINTS3D, ROOTS, STRANDS

__all__ = ["HairView", "CameraRender", "Scene", "load_scene", "COLOR_BY", "frustum_lines", "error_range"]

#: what the stripe points can be coloured by
COLOR_BY = ("dye", "strand", "status", "error")

DYE_RGB = {"red": (0.92, 0.15, 0.12), "green": (0.1, 0.75, 0.2), "blue": (0.15, 0.35, 0.95)}
STATUS_RGB = {"measured": (0.97, 0.97, 0.97), "interpolated": (1.0, 0.85, 0.1), "pattern": (1.0, 0.5, 0.0),
              "held": (0.9, 0.2, 0.9), "missing": (0.4, 0.4, 0.4)}
KIND_RGB = {"captured": (0.85, 0.6, 0.3), "densified": (0.65, 0.45, 0.25), "interior": (0.45, 0.3, 0.18)}
#: the skeleton over a camera's image: a yellow that no dye, skin or backdrop has
OVERLAY_RGB = (1.0, 0.9, 0.1)
_BACKGROUND = ("#aeb4bd", "#e9ecef")  # bottom, top: light, so that dark and blue points show
_SKELETON = "#2a2d33"


def _ensure_offscreen_backend(off_screen: bool) -> None:
    # without an X display, VTK's default window fails; EGL renders headless on Mesa
    if off_screen and not os.environ.get("DISPLAY"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def frustum_lines(camera, depth: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """A camera's frustum as line segments: its centre and the image corners at `depth` metres.

    Returns
    -------
    points : (5, 3) array
        Centre, then the corners (top-left, top-right, bottom-right, bottom-left).
    lines : (8, 2) int array
        Index pairs.
    """
    w, h = camera.size
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64) - 0.5
    rays = camera.undistort_points(corners)  # normalised (x/z, y/z)
    R = camera.rotation_matrix
    centre = -R.T @ camera.tvec
    pts_cam = np.c_[rays, np.ones(4)] * depth
    pts = pts_cam @ R + centre  # R^T applied to rows
    lines = np.array([[0, 1], [0, 2], [0, 3], [0, 4], [1, 2], [2, 3], [3, 4], [4, 1]])
    return np.vstack([centre, pts]), lines


def error_range(errors) -> float:
    """The top of the reprojection-error colour map (px): the 95th percentile of the finite errors,
    rounded up to a readable number (at least 0.1 px); 1 px when there are none."""
    e = np.asarray(errors, dtype=np.float64).ravel()
    e = e[np.isfinite(e)]
    if not len(e):
        return 1.0
    top = max(float(np.percentile(e, 95)), 0.1)
    mag = 10 ** np.floor(np.log10(top))
    for step in (1, 2, 2.5, 5, 10):
        if top <= step * mag + 1e-12:
            return float(step * mag)
    return float(10 * mag)


_data_range = error_range  # HairView's parameter of the same name hides the function


def _lines_cells(n_lines: int, n_points: int) -> np.ndarray:
    """VTK polyline cells for `n_lines` consecutive runs of `n_points` points."""
    idx = np.arange(n_lines * n_points).reshape(n_lines, n_points)
    return np.c_[np.full(n_lines, n_points), idx].ravel()


def _fill_chain(xyz: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """(F, S, K, 3) with NaN -> the nearest finite point along the chain (zero-length segments),
    a chain with none -> `fallback` (F, 3), hidden inside the head."""
    out = xyz.copy()
    K = xyz.shape[2]
    for k in range(1, K):  # forward along the chain
        bad = ~np.isfinite(out[:, :, k]).all(-1)
        out[:, :, k][bad] = out[:, :, k - 1][bad]
    for k in range(K - 2, -1, -1):  # and back, for chains starting with NaN
        bad = ~np.isfinite(out[:, :, k]).all(-1)
        out[:, :, k][bad] = out[:, :, k + 1][bad]
    bad = ~np.isfinite(out).all(-1)
    out[bad] = np.broadcast_to(fallback[:, None, None], out.shape)[bad]
    return out


# -- loading ------------------------------------------------------------------------------------
@dataclass
class Scene:
    """A session's results as arrays, read once (:func:`load_scene`); F frames, S strands, J stripes.

    Attributes
    ----------
    session : Session
    frames : (F,) int array
    strand_names : list of str
    stripes : (F, S, J, 3) array
        Stripe centres (metres), NaN where missing.
    status : (F, S, J) object array
    errors : (F, S, J) array
        Reprojection error (px).
    dyes : (S, J) object array
    roots : (F, S, 3) array or None
    head : (F, 3) array
    head_radius : float
    strands : (F, n, N, 3) array or None
        Densified and interior strands.
    strand_kinds : (n,) array or None
    cards : (F, n * V, 3) array or None
        Hair-card vertices; `card_faces` VTK face cells, `card_kinds` (n * V,) kinds.
    """

    session: Session
    frames: np.ndarray
    strand_names: list
    stripes: np.ndarray
    status: np.ndarray
    errors: np.ndarray
    dyes: np.ndarray
    roots: np.ndarray | None
    head: np.ndarray
    head_radius: float
    strands: np.ndarray | None = None
    strand_kinds: np.ndarray | None = None
    cards: np.ndarray | None = None
    card_faces: np.ndarray | None = None
    card_kinds: np.ndarray | None = None

    def index(self, frame: int) -> int:
        """Position of `frame` in :attr:`frames`; ValueError naming the range if absent."""
        i = int(np.searchsorted(self.frames, int(frame)))
        if i >= len(self.frames) or self.frames[i] != int(frame):
            raise ValueError(f"frame: {frame} is not in the session ({self.frames[0]} ... {self.frames[-1]})")
        return i

    def chain_all(self) -> np.ndarray:
        """(F, S, J + 1, 3) root and stripes of every frame, NaN where missing."""
        root = self.roots if self.roots is not None else self.stripes[:, :, 0]
        return np.concatenate([root[:, :, None], self.stripes], axis=2)

    def chain(self, i: int) -> np.ndarray:
        """(S, J + 1, 3) root and stripes of frame index `i`, gaps filled along the chain (drawable)."""
        stripes = _fill_chain(self.stripes[i:i + 1], self.head[i][None])[0]
        root = stripes[:, 0]
        if self.roots is not None:
            root = np.where(np.isfinite(self.roots[i]), self.roots[i], root)
        return np.concatenate([root[:, None], stripes], axis=1)


def load_scene(session, *, densified: bool = True, cards: bool = True) -> Scene:
    """Read a session's points3d and (when present) roots, strands and cards into a :class:`Scene`.

    Raises
    ------
    HairlabError
        Naming ``output/points3d.parquet`` if it is missing, empty or not one row per
        frame x strand x stripe.
    """
    s = session if isinstance(session, Session) else Session(session)
    cfg = s.config
    path = s.output("points3d")
    if not path.is_file():
        raise HairlabError(path, "not found: run `hairlab triangulate` (or `hairlab run`) first")
    pts = read_parquet(path, list(POINTS3D)).sort_values(["frame", "strand", "stripe"])
    frames = np.unique(pts.frame.to_numpy())
    if not len(frames):
        raise HairlabError(path, "holds no points")
    names = list(dict.fromkeys(pts.sort_values("strand").strand))
    F, S = len(frames), len(names)
    J = int(pts.stripe.max()) + 1
    if F * S * J != len(pts):
        raise HairlabError(path, "expected one row per frame x strand x stripe")
    stripes = pts[["x", "y", "z"]].to_numpy().reshape(F, S, J, 3)
    status = pts.status.to_numpy(dtype=object).reshape(F, S, J)
    errors = pts.reprojection_error.to_numpy(dtype=np.float64).reshape(F, S, J)
    dyes = np.array([[cfg.hair.stripe_colors[n][j] for j in range(J)] for n in names], dtype=object)
    out = s.output_dir
    roots = None
    if (out / "roots.parquet").is_file():
        r = read_parquet(out / "roots.parquet", list(ROOTS))
        from .strands import head_center

        head = head_center(r)
        r = r.set_index(["frame", "strand"]).reindex(pd.MultiIndex.from_product([frames, names]))
        roots = r[["x", "y", "z"]].to_numpy().reshape(F, S, 3)
        d = np.linalg.norm(roots - head[:, None], axis=-1)
        # the roots are estimates a little off the scalp: a slightly smaller head hides none of them
        radius = float(np.nanmedian(d)) * 0.9 if np.isfinite(d).any() else 0.09
    else:
        head = np.nanmean(stripes[:, :, 0], axis=1) + [0.0, 0.0, 0.06]
        radius = 0.09
    scene = Scene(s, frames, names, stripes, status, errors, dyes, roots, head, radius)
    if densified and (out / "strands.parquet").is_file():
        st = read_parquet(out / "strands.parquet", list(STRANDS))
        st = st[st.kind != "captured"].sort_values(["frame", "strand", "node"])
        if len(st):
            n, N = st.strand.nunique(), int(st.node.max()) + 1
            scene.strands = st[["x", "y", "z"]].to_numpy().reshape(F, n, N, 3)
            scene.strand_kinds = st[st.frame == st.frame.min()].drop_duplicates("strand").kind.to_numpy()
    if cards and (out / "cards.parquet").is_file():
        c = read_parquet(out / "cards.parquet", list(CARDS)).sort_values(["frame", "strand", "vertex"])
        if len(c):
            from .strands import card_faces

            n, V = c.strand.nunique(), int(c.vertex.max()) + 1
            scene.cards = c[["x", "y", "z"]].to_numpy().reshape(F, n * V, 3)
            faces = (card_faces(V // 2)[None] + V * np.arange(n)[:, None, None]).reshape(-1, 4)
            scene.card_faces = np.c_[np.full(len(faces), 4), faces].ravel()
            kinds = c[c.frame == c.frame.min()].drop_duplicates("strand").kind.to_numpy()
            scene.card_kinds = np.repeat(kinds, V)
    return scene


def point_rgb(scene: Scene, color_by: str, *, top: float | None = None) -> np.ndarray:
    """(F, S, J, 3) colour of every stripe point: by dye, strand (neighbours apart), status or
    reprojection error (viridis, 0 to `top` px, default :func:`error_range` of the data; grey: filled)."""
    F, S, J = scene.status.shape
    if color_by == "dye":
        return np.broadcast_to(np.array([[DYE_RGB[d] for d in row] for row in scene.dyes]), (F, S, J, 3))
    if color_by == "strand":
        from .plots import strand_rgb

        cols = strand_rgb(scene.strand_names, scene.session.config.hair.strands)
        return np.broadcast_to(cols[:, None], (F, S, J, 3))
    if color_by == "status":
        return np.array([STATUS_RGB.get(v, (0.5, 0.5, 0.5)) for v in scene.status.ravel()]).reshape(F, S, J, 3)
    if color_by == "error":
        from matplotlib import colormaps

        top = error_range(scene.errors) if top is None else top
        v = np.clip(np.nan_to_num(scene.errors, nan=0.0) / top, 0, 1)
        rgb = colormaps["viridis"](v.ravel())[:, :3].reshape(F, S, J, 3)
        rgb[~np.isfinite(scene.errors)] = (0.55, 0.55, 0.55)  # filled points have no error
        return rgb
    raise ValueError(f"color_by: expected one of {', '.join(COLOR_BY)}, got {color_by!r}")


class _Meshes:
    """The scene's meshes (skeleton, stripe points, extra strands, cards, head) and their update per frame."""

    def __init__(self, scene: Scene, *, extra: bool, cards: bool, head: bool):
        import pyvista as pv

        self.scene = scene
        F, S, J, _ = scene.stripes.shape
        self.chain = pv.PolyData(np.zeros((S * (J + 1), 3)), lines=_lines_cells(S, J + 1))
        self.points = pv.PolyData(np.zeros((S * J, 3)))
        self.points["rgb"] = np.zeros((S * J, 3))
        self.extra = self.cards = self.head = None
        if extra and scene.strands is not None:
            n, N = scene.strands.shape[1:3]
            self.extra = pv.PolyData(np.zeros((n * N, 3)), lines=_lines_cells(n, N))
            self.extra["rgb"] = np.repeat(np.array([KIND_RGB[k] for k in scene.strand_kinds]), N, axis=0)
        if cards and scene.cards is not None:
            self.cards = pv.PolyData(np.zeros((scene.cards.shape[1], 3)), faces=scene.card_faces)
            self.cards["rgb"] = np.array([KIND_RGB[k] for k in scene.card_kinds])
        if head:
            self._sphere0 = pv.Sphere(radius=scene.head_radius, theta_resolution=48, phi_resolution=32)
            self.head = self._sphere0.copy()

    def update(self, i: int, rgb: np.ndarray) -> None:
        sc = self.scene
        chain = sc.chain(i)
        head = sc.head[i]
        self.chain.points[:] = chain.reshape(-1, 3)
        self.points.points[:] = chain[:, 1:].reshape(-1, 3)
        self.points["rgb"][:] = rgb[i].reshape(-1, 3)
        meshes = [self.chain, self.points]
        if self.extra is not None:
            self.extra.points[:] = _fill_chain(sc.strands[i:i + 1], head[None])[0].reshape(-1, 3)
            meshes.append(self.extra)
        if self.cards is not None:
            c = sc.cards[i]
            self.cards.points[:] = np.where(np.isfinite(c), c, head)
            meshes.append(self.cards)
        if self.head is not None and np.isfinite(head).all():
            self.head.points[:] = self._sphere0.points + head
            meshes.append(self.head)
        for m in meshes:
            m.Modified()


# -- through a calibrated camera ------------------------------------------------------------------
class CameraRender:
    """The scene drawn through one calibrated camera: its intrinsics, pose and lens distortion.

    VTK draws a pinhole image only; the scene is rendered through an ideal pinhole camera
    with the calibrated camera's pose and focal length, large enough to cover every ray
    of the real image, then resampled once per pixel through the camera's own lens model
    (:meth:`hairlab.camera.Camera.undistort_points`), so a stripe lands where
    :meth:`~hairlab.camera.Camera.project` puts it.

    Parameters
    ----------
    session : path-like, Session or Scene
    camera : str
        A camera of the calibration.
    color_by : {"dye", "strand", "status", "error"}
        Stripe point colours.
    skeleton, points, cards, densified, head : bool
        What to draw: the skeleton polylines (yellow), the stripe points, the hair cards,
        the densified strands, the head.
    scale : float
        Output size as a share of the camera's image size.
    point_size, line_width : float, optional
        Screen pixels (default: scaled with the image height).
    card_opacity : float
    """

    def __init__(self, session, camera: str, *, color_by: str = "dye", skeleton: bool = True, points: bool = True,
                 cards: bool = False, densified: bool = False, head: bool = False, scale: float = 1.0,
                 point_size: float | None = None, line_width: float | None = None, card_opacity: float = 0.85):
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by: expected one of {', '.join(COLOR_BY)}, got {color_by!r}")
        if not scale > 0:
            raise ValueError(f"scale: expected a positive number, got {scale}")
        _ensure_offscreen_backend(True)
        import pyvista as pv

        self.scene = scene = session if isinstance(session, Scene) else load_scene(session)
        group = scene.session.calibration
        if camera not in group.names:
            raise ValueError(f"camera: {camera!r} is not in the calibration ({', '.join(group.names)})")
        self.camera = cam = group[camera]
        W, H = cam.size
        self.size = (max(1, int(round(W * scale))), max(1, int(round(H * scale))))
        self._scale = scale
        self._map_x, self._map_y, (Wr, Hr), f = self._lens_maps()
        self._rgb = point_rgb(scene, color_by)
        self.meshes = m = _Meshes(scene, extra=densified, cards=cards, head=head)
        p = pv.Plotter(off_screen=True, window_size=[Wr, Hr], border=False)
        self.plotter = p
        p.set_background("black")
        hgt = self.size[1]
        lw = line_width if line_width is not None else max(1.5, hgt / 300)
        ps = point_size if point_size is not None else max(4.0, hgt / 90)
        if cards and m.cards is not None:
            p.add_mesh(m.cards, scalars="rgb", rgb=True, opacity=card_opacity, show_edges=False)
        if densified and m.extra is not None:
            p.add_mesh(m.extra, scalars="rgb", rgb=True, line_width=max(1.0, lw * 0.6))
        if head and m.head is not None:
            p.add_mesh(m.head, color="#d9b99b", smooth_shading=True, specular=0.2)
        if skeleton:
            p.add_mesh(m.chain, color=OVERLAY_RGB, line_width=lw, lighting=False)
        if points:
            p.add_mesh(m.points, scalars="rgb", rgb=True, render_points_as_spheres=True, point_size=ps)
        # the calibrated pose; the principal point and lens are in the resampling maps
        R = cam.rotation_matrix
        c = p.camera
        c.position = tuple(cam.center)
        c.focal_point = tuple(cam.center + R[2])
        c.up = tuple(-R[1])  # image rows go down the camera's y axis
        c.view_angle = float(np.degrees(2 * np.arctan(Hr / 2 / f)))
        self._frame = None

    def _lens_maps(self):
        """cv2.remap maps from output pixels to the pinhole render, its size, its focal length."""
        cam, (w, h), s = self.camera, self.size, self._scale
        u, v = np.meshgrid((np.arange(w) + 0.5) / s - 0.5, (np.arange(h) + 0.5) / s - 0.5)
        n = cam.undistort_points(np.c_[u.ravel(), v.ravel()]).reshape(h, w, 2)
        f = float(cam.matrix[1, 1]) * s
        ok = np.isfinite(n).all(-1)
        ext = np.abs(n[ok]).max(axis=0) if ok.any() else np.array([1.0, 1.0])
        # square render pixels of focal f; a wide lens is capped at 4x the output
        Wr = int(min(2 * np.ceil(ext[0] * f + 2), 4 * w + 2))
        Hr = int(min(2 * np.ceil(ext[1] * f + 2), 4 * h + 2))
        # VTK puts the optical axis half a pixel left of and below the window's centre (measured:
        # stripes otherwise land 0.4 px off, the same in every camera and at every point size)
        mx = np.where(ok, n[..., 0] * f + Wr / 2 - 1.0, -10).astype(np.float32)
        my = np.where(ok, n[..., 1] * f + Hr / 2, -10).astype(np.float32)
        return mx, my, (Wr, Hr), f

    def set_frame(self, frame: int) -> None:
        """Put the scene at `frame` (its point arrays rewritten in place)."""
        i = self.scene.index(frame)
        self.meshes.update(i, self._rgb)
        self.plotter.renderer.ResetCameraClippingRange()
        self._frame = int(frame)

    def render_rgba(self, frame: int) -> np.ndarray:
        """(h, w, 4) float image of `frame` in 0..1 (alpha 0 where nothing is drawn), at :attr:`size`."""
        import cv2

        self.set_frame(frame)
        self.plotter.render()
        img = np.asarray(self.plotter.screenshot(transparent_background=True, return_img=True), dtype=np.float32)
        if img.shape[2] == 3:
            img = np.dstack([img, np.full(img.shape[:2], 255.0, np.float32)])
        img /= 255.0
        return cv2.remap(img, self._map_x, self._map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(0, 0, 0, 0))

    def video_frame(self, frame: int) -> np.ndarray:
        """(h, w, 3) uint8: the camera's video frame `frame`, at :attr:`size`."""
        import cv2

        from .video import VideoReader

        with VideoReader(self.scene.session.video_path(self.camera.name)) as r:
            img = r.read(int(frame))
        if img.shape[1::-1] != self.size:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        return img

    def render(self, frame: int, *, background="video") -> np.ndarray:
        """(h, w, 3) uint8: `frame` drawn over `background`.

        Parameters
        ----------
        background : "video", (h, w, 3) uint8 array or (3,) colour
            The camera's own video frame, an image, or a plain colour (0..255).
        """
        rgba = self.render_rgba(frame)
        if isinstance(background, str) and background == "video":
            bg = self.video_frame(frame)
        else:
            bg = np.asarray(background)
            if bg.ndim == 1:
                bg = np.broadcast_to(bg.astype(np.uint8), (self.size[1], self.size[0], 3))
            elif bg.shape[:2] != (self.size[1], self.size[0]):
                raise ValueError(f"background: shape {bg.shape} differs from the render's {self.size[::-1]}")
        a = rgba[..., 3:]
        out = rgba[..., :3] * 255.0 * a + bg.astype(np.float32) * (1 - a)
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)

    def screenshot(self, path, frame: int, *, background="video") -> Path:
        """Write :meth:`render` of `frame` to a PNG, atomically."""
        return _write_png(path, self.render(frame, background=background))

    def close(self) -> None:
        """Free the off-screen plotter."""
        self.plotter.close()


def _write_png(path, img: np.ndarray) -> Path:
    import imageio.v3 as iio

    from .io import atomic_path

    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        iio.imwrite(tmp, np.ascontiguousarray(img), extension=".png")
    return path


# -- the free 3D view ----------------------------------------------------------------------------
class HairView:
    """The 3D scene of one session, built once and updated per frame.

    Parameters
    ----------
    session : path-like, Session or Scene
        A session with at least ``output/points3d.parquet``; strands, cards and roots
        (``hairlab strands``) are drawn when present.
    off_screen : bool
        Render without a window (screenshots, movies, tests).
    color_by : {"dye", "strand", "status", "error"}
        Stripe point colours: the stripe's dye; its strand (a qualitative map that keeps
        neighbours round the head apart); how the point was obtained (measured white,
        interpolated yellow, pattern orange, held magenta); or reprojection error
        (viridis, 0 to `error_range` px, with a colour bar).
    window_size : (int, int)
    cards, densified, cameras : bool
        Draw the hair cards, the densified and interior strands, the camera frusta.
    error_range : float, optional
        Pixels at the top of the error colour map (default: :func:`error_range` of the data).
    """

    def __init__(self, session, *, off_screen: bool = False, color_by: str = "dye",
                 window_size: tuple[int, int] = (1280, 900), cards: bool = True, densified: bool = True,
                 cameras: bool = True, error_range: float | None = None):
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by: expected one of {', '.join(COLOR_BY)}, got {color_by!r}")
        _ensure_offscreen_backend(off_screen)
        import pyvista as pv

        self.scene = sc = session if isinstance(session, Scene) else load_scene(session, densified=densified,
                                                                                  cards=cards)
        self.session = sc.session
        self.frames = sc.frames
        self.strand_names = sc.strand_names
        self._stripes, self._status, self._head = sc.stripes, sc.status, sc.head
        self.color_by = color_by
        self.error_range = float(error_range) if error_range is not None else _data_range(sc.errors)
        self._rgb = {}
        self._frame_index = None
        self._slider = None
        self._view_camera = None
        self.window_size = tuple(window_size)

        # -- the scene, built once: a close-up of the hair, and the whole rig beside it ---------
        p = pv.Plotter(off_screen=off_screen, window_size=list(window_size), shape=(1, 2) if cameras else (1, 1),
                       col_weights=[2.3, 1] if cameras else None, border=False)
        self.plotter = p
        p.theme.font.color = "#16181c"  # dark text (ruler, bar) on the light background
        self.meshes = m = _Meshes(sc, extra=densified, cards=cards, head=True)
        # kept under their old names for callers of the scene's meshes
        self._chain, self._points = m.chain, m.points
        # the error colour bar needs a mapper with the error's lookup table: one invisible point carries it
        self._bar_mesh = pv.PolyData(np.full((2, 3), np.nanmean(sc.head, axis=0)))
        self._bar_mesh["reprojection error (px)"] = np.array([0.0, self.error_range])
        for col in range(2 if cameras else 1):
            p.subplot(0, col)
            p.set_background(_BACKGROUND[0], top=_BACKGROUND[1])
            close = col == 0
            p.add_mesh(m.chain, color=_SKELETON, line_width=3 if close else 1.5)
            p.add_mesh(m.points, scalars="rgb", rgb=True, render_points_as_spheres=True,
                       point_size=14 if close else 5)
            if m.extra is not None:
                p.add_mesh(m.extra, scalars="rgb", rgb=True, line_width=1.5 if close else 1)
            if m.cards is not None:
                p.add_mesh(m.cards, scalars="rgb", rgb=True, opacity=0.55, show_edges=False)
            p.add_mesh(m.head, color="#d9b99b", smooth_shading=True, specular=0.2)
            if cameras and not close:
                for cam in self.session.calibration.cameras:
                    P, L = frustum_lines(cam, depth=0.3)
                    p.add_mesh(pv.PolyData(P, lines=np.c_[np.full(len(L), 2), L].ravel()), color="#2f5fb3",
                               line_width=2)
                centres = np.array([c.center for c in self.session.calibration.cameras])
                p.add_point_labels(centres, self.session.calibration.names, font_size=11,
                                   text_color="#ffffff", shape_color="#2b3550", shape_opacity=0.8, point_size=1,
                                   always_visible=True)
        p.subplot(0, 0)
        self._bar_actor = p.add_mesh(self._bar_mesh, scalars="reprojection error (px)", cmap="viridis",
                                     clim=[0.0, self.error_range], opacity=0.0, point_size=1,
                                     show_scalar_bar=False)
        self._bar = None
        self._text = p.add_text(" ", position=(12, window_size[1] - 34), font_size=11, color="#16181c")
        self._legend_actor = None
        # strand names at the tips, shown when colouring by strand
        self._tips = pv.PolyData(np.zeros((len(self.strand_names), 3)))
        self._tips["name"] = np.array(self.strand_names)
        self._tip_actor = p.add_point_labels(self._tips, "name", font_size=11, text_color="#16181c",
                                             shape_opacity=0.0, show_points=False, always_visible=True)
        self._add_scale_bar()
        p.add_axes(color="#16181c", line_width=2)
        self.set_frame(int(self.frames[0]))  # real coordinates before the cameras are aimed
        self._show_legend()
        for col in range(2 if cameras else 1):
            p.subplot(0, col)
            self._set_camera(col == 0)
        p.subplot(0, 0)

    # -- explanations ----------------------------------------------------------------------------
    def _legend_entries(self) -> list:
        if self.color_by == "dye":
            entries = [[f"stripe dye: {d}", DYE_RGB[d]] for d in DYE_RGB]
        elif self.color_by == "status":
            entries = [[f"3D point: {k}", STATUS_RGB[k]] for k in ("measured", "interpolated", "pattern", "held")]
        elif self.color_by == "strand":
            entries = [["colour: strand", (0.3, 0.3, 0.3)]]
        else:
            entries = [["filled (no error)", (0.55, 0.55, 0.55)]]
        if self.meshes.extra is not None or self.meshes.cards is not None:
            kinds = set(self.scene.strand_kinds if self.scene.strand_kinds is not None else []) | \
                set(self.scene.card_kinds if self.scene.card_kinds is not None else [])
            entries += [[f"{k} strand", KIND_RGB[k]] for k in ("captured", "densified", "interior") if k in kinds]
        return entries

    def _show_legend(self) -> None:
        p = self.plotter
        p.subplot(0, 0)
        if self._legend_actor is not None:
            p.remove_legend()
        entries = self._legend_entries()
        self._legend_actor = p.add_legend(entries, bcolor=None, border=False, size=(0.26, 0.045 * len(entries)),
                                          loc="lower right", face="circle")
        if self.color_by == "error" and self._bar is None:
            self._bar = p.add_scalar_bar("reprojection error (px)", mapper=self._bar_actor.mapper, vertical=True,
                                         position_x=0.88, position_y=0.45, height=0.45, width=0.06, n_labels=5,
                                         fmt="%.2g", color="#16181c", title_font_size=14, label_font_size=12)
        elif self.color_by != "error" and self._bar is not None:
            p.remove_scalar_bar("reprojection error (px)")
            self._bar = None

    def _add_scale_bar(self) -> None:
        # a 10 cm ruler just below the lowest stripe, along the world x axis
        z = np.nanmin(self._stripes[..., 2]) - 0.03
        c = np.nanmean(self._stripes.reshape(-1, 3), axis=0)
        ruler = self.plotter.add_ruler([c[0] - 0.05, c[1], z], [c[0] + 0.05, c[1], z], title="10 cm",
                                       number_labels=2, show_labels=False, font_size_factor=0.8)
        ruler.GetTitleTextProperty().SetColor(0.09, 0.09, 0.11)
        ruler.GetTitleTextProperty().ShadowOff()
        ruler.GetProperty().SetColor(0.09, 0.09, 0.11)
        ruler.GetProperty().SetLineWidth(2)

    def scene_rgb(self, color_by: str) -> np.ndarray:
        """The stripe points' colours by `color_by` (computed once per kind)."""
        if color_by not in self._rgb:
            self._rgb[color_by] = point_rgb(self.scene, color_by, top=self.error_range)
        return self._rgb[color_by]

    def _set_camera(self, close: bool) -> None:
        centre = np.nanmean(self._stripes.reshape(-1, 3), axis=0)
        head = np.nanmean(self._head, axis=0)
        # look from the side of the head the hair hangs on (the roots' mean direction from the head)
        d = centre - head
        d[2] = 0.0
        d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else np.array([-1.0, 0.0, 0.0])
        side = np.cross([0.0, 0.0, 1.0], d)
        cam = self.plotter.camera
        cam.up = (0.0, 0.0, 1.0)
        cam.view_angle = 30.0
        if close:  # frame the hair and head: the view fits their extent
            pts = np.concatenate([self._stripes.reshape(-1, 3), self._head])
            pts = pts[np.isfinite(pts).all(axis=1)]
            centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
            radius = 0.5 * np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)) + self.scene.head_radius * 0.5
            direction = 0.8 * d + 0.35 * side + [0.0, 0.0, 0.25]
            direction /= np.linalg.norm(direction)
            cam.focal_point = centre
            cam.position = centre + direction * radius / np.tan(np.radians(15.0)) * 1.05
        else:  # the whole rig, from outside and above
            cam.focal_point = centre
            cam.position = centre + 2.0 * d + 1.0 * side + [0.0, 0.0, 2.6]
            self.plotter.reset_camera()
            cam.zoom(1.15)

    def view_from(self, camera: str | None) -> None:
        """Look at the close-up through calibrated `camera` (its pose and field of view; None: the free view)."""
        p = self.plotter
        p.subplot(0, 0)
        if camera is None:
            self._view_camera = None
            self._set_camera(True)
            self._update_text()
            return
        group = self.session.calibration
        if camera not in group.names:
            raise ValueError(f"camera: {camera!r} is not in the calibration ({', '.join(group.names)})")
        cam = group[camera]
        R = cam.rotation_matrix
        c = p.camera
        c.position = tuple(cam.center)
        c.focal_point = tuple(cam.center + R[2])
        c.up = tuple(-R[1])
        c.view_angle = float(np.degrees(2 * np.arctan(cam.size[1] / 2 / cam.matrix[1, 1])))
        p.renderer.ResetCameraClippingRange()
        self._view_camera = camera
        self._update_text()

    @property
    def frame(self) -> int:
        """The frame shown."""
        return int(self.frames[self._frame_index])

    def set_frame(self, frame: int) -> None:
        """Show `frame`: rewrites the point arrays in place (no actor is added); the slider follows."""
        i = self.scene.index(frame)
        self._frame_index = i
        self.meshes.update(i, self.scene_rgb(self.color_by))
        if hasattr(self, "_tips"):
            tips = self.meshes.points.points.reshape(len(self.strand_names), -1, 3)[:, -1]
            self._tips.points[:] = tips + [0.0, 0.0, -0.012]
            self._tips.Modified()
            self._tip_actor.SetVisibility(self.color_by == "strand")
        self._update_text()
        if self._slider is not None:
            self._slider.GetRepresentation().SetValue(self.frame)
        for r in self.plotter.renderers:  # the hair moves: keep it inside the near and far planes
            r.ResetCameraClippingRange()

    def _update_text(self) -> None:
        st = self._status[self._frame_index]
        counts = {k: int((st == k).sum()) for k in ("measured", "interpolated", "pattern", "held", "missing")}
        through = f"   through {self._view_camera}" if self._view_camera else ""
        self._text.SetInput(f"{self.session.root.name}   frame {self.frame} / {self.frames[-1]}{through}   "
                            + "  ".join(f"{k} {v}" for k, v in counts.items() if v))

    def set_color_by(self, color_by: str) -> None:
        """Colour the stripe points by `color_by` (one of :data:`COLOR_BY`) and redraw."""
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by: expected one of {', '.join(COLOR_BY)}, got {color_by!r}")
        self.color_by = color_by
        self.set_frame(self.frame)
        self._show_legend()

    # -- output ----------------------------------------------------------------------------
    def screenshot(self, path: str | os.PathLike, frame: int | None = None) -> Path:
        """Render `frame` (default: the current one) to a PNG, atomically."""
        if frame is not None:
            self.set_frame(frame)
        from .io import atomic_path

        path = Path(path)
        with atomic_path(path, suffix=".tmp.png") as tmp:
            self.plotter.screenshot(str(tmp))
        return path

    def render(self, frame: int | None = None) -> np.ndarray:
        """(H, W, 3) uint8 image of `frame`."""
        if frame is not None:
            self.set_frame(frame)
        self.plotter.render()
        return np.asarray(self.plotter.screenshot(return_img=True))[..., :3]

    def movie(self, path: str | os.PathLike, *, frames=None, fps: float | None = None, camera: str | None = None,
              progress: bool = False) -> Path:
        """Render `frames` (default: all) to an H.264 MP4 at `fps` (default: the capture's), streamed and atomic.

        With `camera`, each frame shows that camera's footage with the skeleton drawn
        through it (:class:`CameraRender`) beside the 3D view.
        """
        from tqdm.auto import tqdm

        from .video import write_video

        frames = self.frames if frames is None else np.asarray(list(frames))
        for f in frames:
            self.scene.index(int(f))  # every frame exists before anything is written
        fps = fps or self.session.config.capture.fps
        if not fps > 0:
            raise ValueError(f"fps: expected a positive number, got {fps}")
        side = None
        if camera is not None:
            cam = self.session.calibration[camera] if camera in self.session.calibration.names else None
            if cam is None:
                raise ValueError(f"camera: {camera!r} is not in the calibration")
            side = CameraRender(self.scene, camera, scale=self.window_size[1] / cam.size[1])

        def images():
            import cv2

            for f in tqdm(frames, desc="movie", unit="frame", disable=not progress):
                img = self.render(int(f))
                if side is not None:
                    foot = side.render(int(f))
                    if foot.shape[0] != img.shape[0]:
                        foot = cv2.resize(foot, (int(foot.shape[1] * img.shape[0] / foot.shape[0]), img.shape[0]))
                    img = np.concatenate([foot, img], axis=1)
                h, w = img.shape[:2]
                yield np.ascontiguousarray(img[: h - h % 2, : w - w % 2])  # yuv420p needs even sizes

        try:
            write_video(path, images(), fps)
        finally:
            if side is not None:
                side.close()
        return Path(path)

    def show(self, frame: int | None = None, **kwargs):
        """Open the interactive window: a frame slider, a play/pause button, keys 1-9 (a camera) and 0 (free)."""
        if frame is not None:
            self.set_frame(frame)
        self.add_controls()
        return self.plotter.show(**kwargs)

    def add_controls(self) -> None:
        """A time slider, a play/pause check box (a repeating timer advances the frame), camera keys."""
        p = self.plotter
        p.subplot(0, 0)
        lo, hi = int(self.frames[0]), int(self.frames[-1])
        self._slider = p.add_slider_widget(lambda v: self._on_slider(v), [lo, hi], value=self.frame, title="frame",
                                           pointa=(0.25, 0.06), pointb=(0.7, 0.06), style="modern", fmt="%.0f",
                                           color="#16181c")
        self.playing = False
        p.add_checkbox_button_widget(self._on_play, value=False, position=(20, 20), size=36,
                                     color_on="#5cd65c", color_off="#888888")
        p.add_text("play", position=(62, 28), font_size=10, color="#16181c")
        names = self.session.calibration.names
        p.add_text("keys 1-9: look through " + ", ".join(names[:9]) + "; 0: free view",
                   position=(12, self.window_size[1] - 58), font_size=8, color="#30343a")
        for k, name in enumerate(names[:9]):
            p.add_key_event(str(k + 1), lambda name=name: (self.view_from(name), p.render()))
        p.add_key_event("0", lambda: (self.view_from(None), p.render()))
        if p.iren is not None:
            p.iren.add_observer("TimerEvent", lambda *_: self.step())
            p.iren.create_timer(int(1000 / max(self.session.config.capture.fps, 1)), repeating=True)

    def _on_slider(self, value) -> None:
        f = int(round(value))
        if f != self.frame and f in set(self.frames.tolist()):
            self.set_frame(f)

    def _on_play(self, on: bool) -> None:
        self.playing = bool(on)

    def step(self) -> None:
        """Advance one frame while playing (the timer's callback), wrapping at the end."""
        if not getattr(self, "playing", False):
            return
        nxt = self.frames[(self._frame_index + 1) % len(self.frames)]
        self.set_frame(int(nxt))
        self.plotter.render()

    def close(self) -> None:
        """Close the window."""
        self.plotter.close()
