"""Images of a synthetic capture: strands as ribbons in depth order, the head, the backdrop, the camera's
exposure, white balance and noise; geometrically exact stripe centres (see :mod:`hairlab.synth`)."""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import Camera
from .scene import HEAD_RADIUS, SynthCapture

_DYE_RGB = {"red": (196, 32, 38), "green": (36, 156, 64), "blue": (34, 62, 178)}
_UNDYED_RGB = (46, 36, 30)
_SKIN_RGB = (214, 168, 138)
_BACKDROP_RGB = (236, 236, 232)
# ---------------------------------------------------------------------------
# rendering
# ---------------------------------------------------------------------------
def _head_outline(cam: Camera, center: np.ndarray, n: int = 120) -> np.ndarray:
    """(n, 2) projected silhouette of the head sphere (the tangent circle seen from the camera)."""
    d = cam.center - center
    D = np.linalg.norm(d)
    u = d / D
    e1 = np.cross(u, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    c = center + u * HEAD_RADIUS**2 / D
    rho = HEAD_RADIUS * np.sqrt(1 - (HEAD_RADIUS / D) ** 2)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = c + rho * (np.cos(a)[:, None] * e1 + np.sin(a)[:, None] * e2)
    return cam.project(pts)


def _piece_geometry(cam: Camera, nodes: np.ndarray, width: float, band_nodes: np.ndarray):
    """Per-segment image quads, painter's distances and midpoints for one camera.

    The ribbon is built in 3D: at each node its width direction is perpendicular
    to the strand and to the viewing ray; within a dyed band the strand
    direction is the band's axis, so a band is a flat rectangle facing the
    camera whose end edges are shared exactly with the neighbouring pieces.

    Returns quads (S, P-1, 4, 2) in pixels, distance (S, P-1) and midpoints (S, P-1, 3).
    """
    S, P, _ = nodes.shape
    tangent = np.gradient(nodes, axis=1)
    for a, c in band_nodes:
        tangent[:, a:c + 1] = (nodes[:, c] - nodes[:, a])[:, None]
    view = nodes - cam.center
    side = np.cross(tangent, view)
    side /= np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-12)
    left = cam.project((nodes + 0.5 * width * side).reshape(-1, 3)).reshape(S, P, 2)
    right = cam.project((nodes - 0.5 * width * side).reshape(-1, 3)).reshape(S, P, 2)
    quads = np.stack([left[:, :-1], left[:, 1:], right[:, 1:], right[:, :-1]], axis=2)
    mid = 0.5 * (nodes[:, :-1] + nodes[:, 1:])
    dist = np.linalg.norm(mid - cam.center, axis=-1)
    return quads, dist, mid


def _behind_head(cam: Camera, points: np.ndarray, center: np.ndarray) -> np.ndarray:
    """True where the ray from the camera enters the head sphere before reaching the point."""
    d = points - cam.center
    dn = np.linalg.norm(d, axis=-1)
    u = d / dn[..., None]
    tc = np.einsum("...k,k->...", u, center - cam.center)
    closest2 = np.sum((center - cam.center) ** 2) - tc**2
    hit = closest2 < HEAD_RADIUS**2
    t_in = tc - np.sqrt(np.maximum(HEAD_RADIUS**2 - closest2, 0))
    return hit & (dn > t_in)


def _shoelace(poly: np.ndarray) -> np.ndarray:
    x, y = poly[..., 0], poly[..., 1]
    return 0.5 * np.abs(np.sum(x * np.roll(y, -1, -1) - np.roll(x, -1, -1) * y, axis=-1))


def render_frame(capture: SynthCapture, camera_index: int, frame: int, *, time: float | None = None,
                 depth: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Render one camera's view of one frame.

    Parameters
    ----------
    capture : SynthCapture
    camera_index : int
    frame : int
        The frame's number (it keys the sensor noise).
    time : float, optional
        The instant the camera sees, in frames of the simulation (default `frame`); a camera that
        is not in sync sees its frame `frame` at another instant.
    depth : {8, 16}

    Returns
    -------
    image : (H, W, 3) uint8 (or uint16 with ``depth=16``)
        RGB image with exposure, white balance and sensor noise.
    visible : (S, J) float
        Visible share of each stripe's band area (0..1), occlusion and frame edges included.
    """
    t = frame if time is None else time
    base, visible = draw_scene(capture, camera_index, capture.nodes_at(t), capture.head_at(t)[:3])
    return _expose(base, capture, camera_index, frame, depth=depth), visible


def draw_scene(capture: SynthCapture, camera_index: int, nodes: np.ndarray, head_c: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise the strands `nodes` (S, P, 3) and the head centred at `head_c` (3,) into one camera's view.

    Returns
    -------
    base : (H, W, 3) float32
        Scene radiance in 8-bit levels, before the camera's response (:func:`_expose`).
    visible : (S, J) float
        Visible share of each stripe's band area (0..1).
    """
    o = capture.options
    cam = capture.cameras.cameras[camera_index]
    W, H = cam.size
    k = o.supersample
    S, P, _ = nodes.shape
    quads, dist, mid = _piece_geometry(cam, nodes, o.width, capture.band_nodes)
    behind = _behind_head(cam, mid, head_c)
    outline = _head_outline(cam, head_c)

    # region of interest: everything drawn, in whole pixels, clipped to the image
    allpts = np.concatenate([quads.reshape(-1, 2), outline])
    allpts = allpts[np.isfinite(allpts).all(axis=1)]
    x0 = int(np.clip(np.floor(allpts[:, 0].min()) - 2, 0, W))
    y0 = int(np.clip(np.floor(allpts[:, 1].min()) - 2, 0, H))
    x1 = int(np.clip(np.ceil(allpts[:, 0].max()) + 3, 0, W))
    y1 = int(np.clip(np.ceil(allpts[:, 1].max()) + 3, 0, H))

    n_seg = P - 1
    J = len(capture.stripe_nodes)
    visible = np.zeros((S, J))
    base = np.empty((H, W, 3), np.float32)
    base[:] = _BACKDROP_RGB
    if x1 > x0 and y1 > y0:
        ids = np.zeros(((y1 - y0) * k, (x1 - x0) * k), np.int32)
        shift = 4

        def to_fixed(p):  # pixel coords -> fixed-point sample coords inside the ROI
            u = (p[..., 0] - x0 + 0.5) * k - 0.5
            v = (p[..., 1] - y0 + 0.5) * k - 0.5
            return np.rint(np.stack([u, v], axis=-1) * (1 << shift)).astype(np.int32)

        seg_id = 2 + np.arange(S * n_seg).reshape(S, n_seg)
        order_keys = np.where(behind, dist + 100.0, dist)  # behind-head pieces go first
        flat_order = np.argsort(-order_keys, axis=None, kind="stable")
        n_behind = int(behind.sum())
        fq = to_fixed(quads).reshape(S * n_seg, 4, 2)
        ok = np.isfinite(quads).all(axis=(2, 3)).ravel()
        drawn_head = False
        for rank, idx in enumerate(flat_order):
            if rank == n_behind and not drawn_head:
                cv2.fillPoly(ids, [to_fixed(outline)], 1, lineType=cv2.LINE_8, shift=shift)
                drawn_head = True
            if ok[idx]:
                cv2.fillPoly(ids, [fq[idx]], int(seg_id.flat[idx]), lineType=cv2.LINE_8, shift=shift)
        if not drawn_head:
            cv2.fillPoly(ids, [to_fixed(outline)], 1, lineType=cv2.LINE_8, shift=shift)

        # colours per id
        lut = np.empty((2 + S * n_seg, 3), np.float32)
        lut[0] = _BACKDROP_RGB
        lut[1] = _SKIN_RGB
        app = capture.appearance
        undyed = np.asarray(_UNDYED_RGB, np.float32)[None] * app["undyed_gain"][:, None]
        lut[2:] = np.repeat(undyed, n_seg, axis=0)
        band_seg = np.zeros((J, n_seg), bool)
        for j, (a, b) in enumerate(capture.band_nodes):
            band_seg[j, a:b] = True
        for s, name in enumerate(capture.strand_names):
            for j, color in enumerate(capture.stripe_colors[name]):
                segs = seg_id[s, band_seg[j]]
                lut[segs] = np.asarray(_DYE_RGB[color], np.float32) * app["dye_gain"][s]
        lut = np.clip(lut, 0, 255).astype(np.uint8)
        hi = lut[ids]
        roi = cv2.resize(hi, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        base[y0:y1, x0:x1] = roi

        counts = np.bincount(ids.ravel(), minlength=2 + S * n_seg)
        area = _shoelace(quads.astype(np.float64)) * k * k  # (S, n_seg) in samples
        for j in range(J):
            sel = band_seg[j]
            full = area[:, sel].sum(axis=1)
            got = counts[seg_id[:, sel]].sum(axis=1)
            visible[:, j] = np.clip(got / np.maximum(full, 1e-9), 0, 1)

    return base, visible


def _expose(base: np.ndarray, capture: SynthCapture, camera_index: int, noise_key: int, *, depth: int = 8
            ) -> np.ndarray:
    """The camera's response: exposure, white balance, a soft vignette and sensor noise -> uint8 (or uint16)."""
    H, W = base.shape[:2]
    gain = capture.appearance["exposure"][camera_index] * capture.appearance["white_balance"][camera_index]
    rng = np.random.default_rng([capture.appearance["noise_seed"], camera_index, noise_key])
    img = base * (gain[None, None, :] * _vignette(W, H)[..., None]).astype(np.float32)
    img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(capture.options.noise)
    if depth == 16:
        return np.clip(img * np.float32(257) + 0.5, 0, 65535).astype(np.uint16)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


_VIGNETTE_CACHE: dict = {}


def _vignette(W: int, H: int) -> np.ndarray:
    if (W, H) not in _VIGNETTE_CACHE:
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - W / 2) / W) ** 2 + ((yy - H / 2) / H) ** 2
        _VIGNETTE_CACHE[(W, H)] = (1.0 - 0.18 * r2).astype(np.float32)
    return _VIGNETTE_CACHE[(W, H)]


def render_background(capture: SynthCapture, camera_index: int, frame: int = 0, *, depth: int = 8) -> np.ndarray:
    """The empty backdrop as camera `camera_index` sees it (a background plate frame)."""
    W, H = capture.cameras.cameras[camera_index].size
    base = np.empty((H, W, 3), np.float32)
    base[:] = _BACKDROP_RGB
    return _expose(base, capture, camera_index, 10**6 + frame, depth=depth)  # noise independent of the capture's
