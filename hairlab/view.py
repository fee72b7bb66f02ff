"""A 3D view of a session's results with pyvista.

:class:`HairView` builds the scene once: the triangulated skeletons (polylines
through root and stripes, stripe points as spheres coloured by dye, status or
reprojection error), the densified and interior strands, the hair cards, the
head, and the camera frusta with their names. :meth:`HairView.set_frame` then
only rewrites point arrays, so scrubbing and movies do not re-add actors.

Interactive (a time slider and a play/pause button)::

    hairlab view SESSION

Off-screen, no display needed::

    hairlab view SESSION --frame 12 --screenshot out.png
    hairlab view SESSION --movie out.mp4

From Python or a notebook::

    from hairlab.view import HairView
    v = HairView("SESSION", off_screen=True)
    v.set_frame(12)
    v.screenshot("out.png")          # or v.plotter.show(jupyter_backend="static") in Jupyter
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import HairlabError
from .io import read_parquet
from .session import Session
from .tables import CARDS, POINTS3D, ROOTS, STRANDS

__all__ = ["HairView", "COLOR_BY", "frustum_lines"]

#: what the stripe points can be coloured by
COLOR_BY = ("dye", "status", "error")

DYE_RGB = {"red": (0.92, 0.15, 0.12), "green": (0.1, 0.75, 0.2), "blue": (0.15, 0.35, 0.95)}
STATUS_RGB = {"measured": (0.95, 0.95, 0.95), "interpolated": (1.0, 0.85, 0.1), "pattern": (1.0, 0.5, 0.0),
              "held": (0.9, 0.2, 0.9), "missing": (0.4, 0.4, 0.4)}
KIND_RGB = {"captured": (0.85, 0.6, 0.3), "densified": (0.65, 0.45, 0.25), "interior": (0.45, 0.3, 0.18)}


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


class HairView:
    """The 3D scene of one session, built once and updated per frame.

    Parameters
    ----------
    session : path-like or Session
        A session with at least ``output/points3d.parquet``; strands, cards and roots
        (``hairlab strands``) are drawn when present.
    off_screen : bool
        Render without a window (screenshots, movies, tests).
    color_by : {"dye", "status", "error"}
        Stripe point colours: the stripe's dye; how the point was obtained (measured
        white, interpolated yellow, pattern orange, held magenta); or reprojection error
        (viridis, 0 to `error_range` px).
    window_size : (int, int)
    cards, densified, cameras : bool
        Draw the hair cards, the densified and interior strands, the camera frusta.
    error_range : float
        Pixels at the top of the error colour map.
    """

    def __init__(self, session, *, off_screen: bool = False, color_by: str = "dye",
                 window_size: tuple[int, int] = (1280, 900), cards: bool = True, densified: bool = True,
                 cameras: bool = True, error_range: float = 3.0):
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by: expected one of {', '.join(COLOR_BY)}, got {color_by!r}")
        _ensure_offscreen_backend(off_screen)
        import pyvista as pv

        self.session = session if isinstance(session, Session) else Session(session)
        s = self.session
        cfg = s.config
        path = s.output("points3d")
        if not path.is_file():
            raise HairlabError(path, "not found: run `hairlab triangulate` (or `hairlab run`) first")
        pts = read_parquet(path, list(POINTS3D)).sort_values(["frame", "strand", "stripe"])
        self.frames = np.unique(pts.frame.to_numpy())
        if not len(self.frames):
            raise HairlabError(path, "holds no points")
        self.strand_names = list(dict.fromkeys(pts.sort_values("strand").strand))
        F, S = len(self.frames), len(self.strand_names)
        J = int(pts.stripe.max()) + 1
        if F * S * J != len(pts):
            raise HairlabError(path, "expected one row per frame x strand x stripe")
        self.color_by = color_by
        self.error_range = error_range
        self._stripes = pts[["x", "y", "z"]].to_numpy().reshape(F, S, J, 3)
        status = pts.status.to_numpy(dtype=object).reshape(F, S, J)
        err = pts.reprojection_error.to_numpy(dtype=np.float64).reshape(F, S, J)
        dyes = np.array([[DYE_RGB[cfg.hair.stripe_colors[n][j]] for j in range(J)] for n in self.strand_names])
        self._rgb = {
            "dye": np.broadcast_to(dyes, (F, S, J, 3)),
            "status": np.array([STATUS_RGB.get(v, (0.5, 0.5, 0.5)) for v in status.ravel()]).reshape(F, S, J, 3),
            "error": self._error_rgb(err),
        }
        self._status = status
        # optional later stages
        self._roots = self._strands = self._cards = None
        out = s.output_dir
        if (out / "roots.parquet").is_file():
            roots = read_parquet(out / "roots.parquet", list(ROOTS))
            r = roots.set_index(["frame", "strand"]).reindex(pd.MultiIndex.from_product([self.frames, self.strand_names]))
            self._roots = r[["x", "y", "z"]].to_numpy().reshape(F, S, 3)
            from .strands import head_center

            self._head = head_center(roots)
            d = np.linalg.norm(self._roots - self._head[:, None], axis=-1)
            # the roots are estimates a little off the scalp: a slightly smaller head hides none of them
            self._head_radius = float(np.nanmedian(d)) * 0.9 if np.isfinite(d).any() else 0.09
        else:
            self._head = np.nanmean(self._stripes[:, :, 0], axis=1) + [0.0, 0.0, 0.06]
            self._head_radius = 0.09
        if densified and (out / "strands.parquet").is_file():
            st = read_parquet(out / "strands.parquet", list(STRANDS))
            st = st[st.kind != "captured"].sort_values(["frame", "strand", "node"])
            if len(st):
                n = st.strand.nunique()
                N = int(st.node.max()) + 1
                self._strands = st[["x", "y", "z"]].to_numpy().reshape(F, n, N, 3)
                kinds = st[st.frame == st.frame.min()].drop_duplicates("strand").kind.to_numpy()
                self._strand_rgb = np.repeat(np.array([KIND_RGB[k] for k in kinds]), N, axis=0)
        if cards and (out / "cards.parquet").is_file():
            c = read_parquet(out / "cards.parquet", list(CARDS)).sort_values(["frame", "strand", "vertex"])
            if len(c):
                from .strands import card_faces

                n = c.strand.nunique()
                V = int(c.vertex.max()) + 1
                self._cards = c[["x", "y", "z"]].to_numpy().reshape(F, n * V, 3)
                faces = (card_faces(V // 2)[None] + V * np.arange(n)[:, None, None]).reshape(-1, 4)
                self._card_faces = np.c_[np.full(len(faces), 4), faces].ravel()
                kinds = c[c.frame == c.frame.min()].drop_duplicates("strand").kind.to_numpy()
                self._card_rgb = np.repeat(np.array([KIND_RGB[k] for k in kinds]), V, axis=0)

        # -- the scene, built once: a close-up of the hair, and the whole rig beside it ---------
        p = pv.Plotter(off_screen=off_screen, window_size=list(window_size), shape=(1, 2) if cameras else (1, 1),
                       col_weights=[2.3, 1] if cameras else None, border=False)
        self.plotter = p
        self._chain = pv.PolyData(np.zeros((S * (J + 1), 3)), lines=_lines_cells(S, J + 1))
        self._points = pv.PolyData(np.zeros((S * J, 3)))
        self._points["rgb"] = np.zeros((S * J, 3))
        if self._strands is not None:
            n, N = self._strands.shape[1:3]
            self._extra = pv.PolyData(np.zeros((n * N, 3)), lines=_lines_cells(n, N))
            self._extra["rgb"] = self._strand_rgb
        if self._cards is not None:
            self._card_mesh = pv.PolyData(np.zeros((self._cards.shape[1], 3)), faces=self._card_faces)
            self._card_mesh["rgb"] = self._card_rgb
        self._sphere0 = pv.Sphere(radius=self._head_radius, theta_resolution=48, phi_resolution=32)
        self._head_mesh = self._sphere0.copy()
        for col in range(2 if cameras else 1):
            p.subplot(0, col)
            p.set_background("#1b1d22", top="#3a3f4a")
            close = col == 0
            p.add_mesh(self._chain, color="#f2efe6", line_width=3 if close else 1.5)
            p.add_mesh(self._points, scalars="rgb", rgb=True, render_points_as_spheres=True,
                       point_size=14 if close else 5)
            if self._strands is not None:
                p.add_mesh(self._extra, scalars="rgb", rgb=True, line_width=1.5 if close else 1)
            if self._cards is not None:
                p.add_mesh(self._card_mesh, scalars="rgb", rgb=True, opacity=0.55, show_edges=False)
            p.add_mesh(self._head_mesh, color="#d9b99b", smooth_shading=True, specular=0.2)
            if cameras and not close:
                for cam in self.session.calibration.cameras:
                    P, L = frustum_lines(cam, depth=0.3)
                    p.add_mesh(pv.PolyData(P, lines=np.c_[np.full(len(L), 2), L].ravel()), color="#8fb8ff",
                               line_width=2)
                centres = np.array([-c.rotation_matrix.T @ c.tvec for c in self.session.calibration.cameras])
                p.add_point_labels(centres, self.session.calibration.names, font_size=11,
                                   text_color="#dfe8ff", shape_color="#2b3550", shape_opacity=0.8, point_size=1,
                                   always_visible=True)
        p.subplot(0, 0)
        self._text = p.add_text(" ", position=(12, window_size[1] - 34), font_size=11, color="#e8e8e8")
        p.add_text(self._legend(), position="lower_left", font_size=9, color="#c8c8c8")
        self._frame_index = None
        self.set_frame(int(self.frames[0]))  # real coordinates before the cameras are aimed
        for col in range(2 if cameras else 1):
            p.subplot(0, col)
            self._set_camera(col == 0)
        p.subplot(0, 0)

    # -- data ------------------------------------------------------------------------------
    def _error_rgb(self, err: np.ndarray) -> np.ndarray:
        from matplotlib import colormaps

        v = np.clip(np.nan_to_num(err, nan=0.0) / self.error_range, 0, 1)
        rgb = colormaps["viridis"](v.ravel())[:, :3].reshape(*err.shape, 3)
        rgb[~np.isfinite(err)] = (0.4, 0.4, 0.4)  # filled points have no error
        return rgb

    def _legend(self) -> str:
        if self.color_by == "dye":
            return "stripes: dye"
        if self.color_by == "status":
            return "stripes: measured (white)  interpolated (yellow)  pattern (orange)  held (magenta)"
        return f"stripes: reprojection error, viridis 0 - {self.error_range:g} px (grey: filled)"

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
        if close:  # the hair fills the view
            cam.focal_point = centre
            cam.position = centre + 0.8 * d + 0.35 * side + [0.0, 0.0, 0.25]
        else:  # the whole rig, from outside and above
            cam.focal_point = centre
            cam.position = centre + 2.0 * d + 1.0 * side + [0.0, 0.0, 2.6]
            self.plotter.reset_camera()
            cam.zoom(1.15)

    @property
    def frame(self) -> int:
        return int(self.frames[self._frame_index])

    def set_frame(self, frame: int) -> None:
        """Show `frame`: rewrites the point arrays in place (no actor is added)."""
        i = int(np.searchsorted(self.frames, int(frame)))
        if i >= len(self.frames) or self.frames[i] != int(frame):
            raise ValueError(f"frame: {frame} is not in the session (0 ... {self.frames[-1]})")
        self._frame_index = i
        F, S, J, _ = self._stripes.shape
        head = self._head[i]
        stripes = _fill_chain(self._stripes[i:i + 1], head[None])[0]
        if self._roots is not None:
            root = self._roots[i]
            root = np.where(np.isfinite(root), root, stripes[:, 0])
        else:
            root = stripes[:, 0]
        chain = np.concatenate([root[:, None], stripes], axis=1)
        self._chain.points[:] = chain.reshape(-1, 3)
        self._points.points[:] = stripes.reshape(-1, 3)
        self._points["rgb"][:] = self._rgb[self.color_by][i].reshape(-1, 3)
        if self._strands is not None:
            x = _fill_chain(self._strands[i:i + 1], head[None])[0]
            self._extra.points[:] = x.reshape(-1, 3)
        if self._cards is not None:
            c = self._cards[i]
            self._card_mesh.points[:] = np.where(np.isfinite(c), c, head)
        if np.isfinite(head).all():
            self._head_mesh.points[:] = self._sphere0.points + head
        st = self._status[i]
        counts = {k: int((st == k).sum()) for k in ("measured", "interpolated", "pattern", "held", "missing")}
        self._text.SetInput(f"{self.session.root.name}   frame {self.frame} / {self.frames[-1]}   "
                            + "  ".join(f"{k} {v}" for k, v in counts.items() if v))
        for mesh in (self._chain, self._points):
            mesh.Modified()
        if self._strands is not None:
            self._extra.Modified()
        if self._cards is not None:
            self._card_mesh.Modified()
        self._head_mesh.Modified()
        for r in self.plotter.renderers:  # the hair moves: keep it inside the near and far planes
            r.ResetCameraClippingRange()

    def set_color_by(self, color_by: str) -> None:
        if color_by not in COLOR_BY:
            raise ValueError(f"color_by: expected one of {', '.join(COLOR_BY)}, got {color_by!r}")
        self.color_by = color_by
        self.set_frame(self.frame)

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

    def movie(self, path: str | os.PathLike, *, frames=None, fps: float | None = None, progress: bool = False) -> Path:
        """Render `frames` (default: all) to an H.264 MP4, streamed and atomic."""
        from tqdm.auto import tqdm

        from .video import write_video

        frames = self.frames if frames is None else np.asarray(list(frames))
        fps = fps or self.session.config.capture.fps

        def images():
            for f in tqdm(frames, desc="movie", unit="frame", disable=not progress):
                img = self.render(int(f))
                h, w = img.shape[:2]
                yield np.ascontiguousarray(img[: h - h % 2, : w - w % 2])  # yuv420p needs even sizes

        write_video(path, images(), fps)
        return Path(path)

    def show(self, frame: int | None = None, **kwargs):
        """Open the interactive window: a frame slider and a play/pause button."""
        if frame is not None:
            self.set_frame(frame)
        self.add_controls()
        return self.plotter.show(**kwargs)

    def add_controls(self) -> None:
        """A time slider and a play/pause check box (a repeating timer advances the frame)."""
        p = self.plotter
        lo, hi = int(self.frames[0]), int(self.frames[-1])
        self._slider = p.add_slider_widget(lambda v: self._on_slider(v), [lo, hi], value=self.frame, title="frame",
                                           pointa=(0.25, 0.06), pointb=(0.85, 0.06), style="modern", fmt="%.0f")
        self.playing = False
        p.add_checkbox_button_widget(self._on_play, value=False, position=(20, 20), size=36,
                                     color_on="#5cd65c", color_off="#888888")
        p.add_text("play", position=(62, 28), font_size=10, color="#e8e8e8")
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
        if getattr(self, "_slider", None) is not None:
            self._slider.GetRepresentation().SetValue(self.frame)
        self.plotter.render()

    def close(self) -> None:
        self.plotter.close()
