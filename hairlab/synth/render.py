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
# studio looks: clothing and props, some of them near a dye's colour
_CLOTHING_RGB = ((40, 42, 48), (96, 30, 36), (28, 40, 84), (120, 118, 112), (34, 70, 52), (150, 60, 40))
_OBJECT_RGB = ((168, 30, 40), (120, 24, 30), (30, 130, 60), (20, 96, 80), (30, 50, 150), (40, 90, 170),
              (200, 90, 40))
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
        is not in sync sees its frame `frame` at another instant. With ``options.shutter > 0`` the
        exposure is centred on it: the radiance is averaged over instants inside the shutter.
    depth : {8, 16}

    Returns
    -------
    image : (H, W, 3) uint8 (or uint16 with ``depth=16``)
        RGB image with exposure, white balance and sensor noise.
    visible : (S, J) float
        Visible share of each stripe's band area (0..1), occlusion and frame edges included
        (averaged over the shutter).
    """
    t = frame if time is None else time
    o = capture.options
    instants = _shutter_instants(capture, camera_index, t) if o.shutter > 0 else [float(t)]
    if len(instants) == 1:
        base, visible = draw_scene(capture, camera_index, capture.nodes_at(t), capture.head_at(t)[:3])
    else:
        # temporal averaging anti-aliases too: fewer samples per pixel per instant
        k = max(2, o.supersample // 2) if len(instants) >= 3 else o.supersample
        states = [(capture.nodes_at(u), capture.head_at(u)[:3]) for u in instants]
        box = _union_box(capture, camera_index, states)
        acc = alpha = visible = None
        for nodes, head_c in states:
            lay = _draw_layers(capture, camera_index, nodes, head_c, supersample=k, box=box)
            if acc is None:
                acc, alpha, visible = lay[1].copy(), lay[2].copy(), lay[3].copy()
            else:
                acc += lay[1]
                alpha += lay[2]
                visible += lay[3]
        n = np.float32(len(states))
        base = _compose(capture, camera_index, box, acc / n, alpha / n)
        visible /= len(states)
    return _expose(base, capture, camera_index, frame, depth=depth), visible


def _shutter_instants(capture: SynthCapture, camera_index: int, t: float) -> list[float]:
    """The instants averaged for one exposure: the middles of equal parts of the shutter, enough
    that the fastest node moves at most ~3 px between two of them (at most 6)."""
    o = capture.options
    cam = capture.cameras.cameras[camera_index]
    a, b = capture.nodes_at(t - o.shutter / 2), capture.nodes_at(t + o.shutter / 2)
    pa, pb = cam.project(a.reshape(-1, 3)), cam.project(b.reshape(-1, 3))
    move = np.nanmax(np.hypot(*(pb - pa).T)) if np.isfinite(pa).any() else 0.0
    n = int(np.clip(np.ceil(move / 3.0), 1, 6))
    return [float(t + o.shutter * ((i + 0.5) / n - 0.5)) for i in range(n)]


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
    box, roi, alpha, visible = _draw_layers(capture, camera_index, nodes, head_c)
    return _compose(capture, camera_index, box, roi, alpha), visible


def _compose(capture: SynthCapture, camera_index: int, box, roi, alpha) -> np.ndarray:
    """The full image: the backdrop (with the subject's shadow) and the drawn region over it.

    `alpha` None: `roi` is opaque (the clean captures' flat backdrop is drawn into it)."""
    o = capture.options
    cam = capture.cameras.cameras[camera_index]
    W, H = cam.size
    x0, y0, x1, y1 = box
    if alpha is None:
        base = np.empty((H, W, 3), np.float32)
        base[:] = _BACKDROP_RGB
        if roi is not None:
            base[y0:y1, x0:x1] = roi
        return base
    base = _backdrop(capture, camera_index).copy()
    if roi is None:
        return base
    if o.shadow > 0:
        base *= (1 - o.shadow * _shadow(capture, camera_index, box, alpha))[..., None]
    base[y0:y1, x0:x1] = base[y0:y1, x0:x1] * (1 - alpha[..., None]) + roi
    return base


def _ellipsoids(capture: SynthCapture, head_c: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, tuple]]:
    """The opaque bodies: (centre (3,), axes matrix A (3, 3), colour) -- points ``centre + A @ unit sphere``."""
    bodies = [(np.asarray(head_c, float), HEAD_RADIUS * np.eye(3), _SKIN_RGB)]
    if capture.options.body:
        st = _studio(capture)
        c = np.asarray(head_c, float)
        bodies.append((c + np.array([0.01, 0.0, -0.17]), np.diag([0.04, 0.044, 0.1]), _SKIN_RGB))
        bodies.append((c + np.array([0.0, 0.0, -0.45]), np.diag([0.12, 0.22, 0.2]), st["clothing"]))
    return bodies


def _behind(cam_center: np.ndarray, points: np.ndarray, centre: np.ndarray, A: np.ndarray) -> np.ndarray:
    """True where the ray from the camera enters the ellipsoid (centre, A) before reaching the point."""
    Ai = np.linalg.inv(A)
    o = Ai @ (cam_center - centre)
    q = (points - centre) @ Ai.T
    d = q - o  # the segment camera -> point in the unit sphere's space, parameter 0..1
    a = np.einsum("...k,...k->...", d, d)
    b = 2 * (d @ o)
    c = o @ o - 1
    disc = b * b - 4 * a * c
    s_in = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, 1e-18))
    return (disc > 0) & (s_in > 0) & (s_in < 1)


def _ellipsoid_facets(cam: Camera, centre: np.ndarray, A: np.ndarray, *, rings: int = 10, sectors: int = 40):
    """The side of an ellipsoid facing the camera as projected quads (n, 4, 2) with their world normals (n, 3);
    the outer ring ends on the exact silhouette."""
    Ai = np.linalg.inv(A)
    q = Ai @ (cam.center - centre)
    D = np.linalg.norm(q)
    u = q / D
    e1 = np.cross(u, [0.0, 0.0, 1.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(u, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    phi = np.arccos(1 / D) * np.sqrt(np.linspace(0, 1, rings + 1))  # finer towards the rim
    alpha = np.linspace(0, 2 * np.pi, sectors + 1)
    P, Al = np.meshgrid(phi, alpha, indexing="ij")
    unit = (np.cos(P)[..., None] * u + np.sin(P)[..., None] * (np.cos(Al)[..., None] * e1
                                                               + np.sin(Al)[..., None] * e2))
    world = centre + unit @ A.T
    px = cam.project(world.reshape(-1, 3)).reshape(rings + 1, sectors + 1, 2)
    quads = np.stack([px[:-1, :-1], px[:-1, 1:], px[1:, 1:], px[1:, :-1]], axis=2).reshape(-1, 4, 2)
    mid_unit = 0.25 * (unit[:-1, :-1] + unit[:-1, 1:] + unit[1:, 1:] + unit[1:, :-1]).reshape(-1, 3)
    normal = mid_unit @ Ai  # the normal of x = A n is A^-T n
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return quads, normal


def _pieces(capture: SynthCapture, nodes: np.ndarray):
    """The strands cut into pieces at every node and at every band end.

    Returns
    -------
    points : (S, Q, 3)
        Piece ends.
    tangent : (S, Q, 3)
        The strand's direction there (a band's axis inside its straight section).
    band : (S, Q-1) int
        The band each piece belongs to, -1 for undyed hair.
    """
    S, P, _ = nodes.shape
    tangent = np.gradient(nodes, axis=1)
    for a, c in capture.band_nodes:
        tangent[:, a:c + 1] = (nodes[:, c] - nodes[:, a])[:, None]
    spans = capture.bands  # (S, J, 2)
    J = spans.shape[1]
    if capture.band_span is None:
        u = np.broadcast_to(np.arange(P, dtype=float), (S, P))
    else:
        u = np.sort(np.concatenate([np.broadcast_to(np.arange(P, dtype=float), (S, P)),
                                    spans.reshape(S, 2 * J)], axis=1), axis=1)
    from .scene import along_strands

    points = along_strands(nodes, u)
    tang = along_strands(tangent, u)
    mid = 0.5 * (u[:, 1:] + u[:, :-1])
    inside = (mid[:, :, None] >= spans[:, None, :, 0]) & (mid[:, :, None] <= spans[:, None, :, 1])
    band = np.where(inside.any(axis=2), inside.argmax(axis=2), -1)
    band[np.diff(u, axis=1) <= 1e-9] = -2  # empty pieces: not drawn
    return points, tang, band


def _union_box(capture: SynthCapture, camera_index: int, states) -> tuple[int, int, int, int]:
    boxes = [_draw_layers(capture, camera_index, n, h, box_only=True) for n, h in states]
    b = np.array(boxes)
    return int(b[:, 0].min()), int(b[:, 1].min()), int(b[:, 2].max()), int(b[:, 3].max())


def _draw_layers(capture: SynthCapture, camera_index: int, nodes: np.ndarray, head_c: np.ndarray, *,
                 supersample: int | None = None, box=None, box_only: bool = False):
    """Rasterise the subject into a region of the image.

    Returns ``(box, roi, alpha, visible)``: the region (x0, y0, x1, y1), its radiance (h, w, 3)
    float32 premultiplied by `alpha` (h, w) (the subject's coverage; None for the clean
    captures, whose flat backdrop is drawn in), and the visible share (S, J) of each band.
    """
    o = capture.options
    cam = capture.cameras.cameras[camera_index]
    W, H = cam.size
    k = o.supersample if supersample is None else supersample
    studio = o.studio
    lanes = 8 if (o.specular > 0 or o.fibre > 0) else 1
    points, tangent, band = _pieces(capture, nodes)
    S, Q, _ = points.shape
    n_seg = Q - 1
    view = points - cam.center
    side = np.cross(tangent, view)
    side /= np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-12)
    offsets = 0.5 - np.arange(lanes + 1) / lanes  # lane edges across the ribbon, +0.5 = left edge
    edges = cam.project((points[None] + (offsets[:, None, None, None] * o.width) * side[None]).reshape(-1, 3)
                        ).reshape(lanes + 1, S, Q, 2)
    # quads (L, S, n_seg, 4, 2); lane 0..L-1 from the left edge
    quads = np.stack([edges[:-1, :, :-1], edges[:-1, :, 1:], edges[1:, :, 1:], edges[1:, :, :-1]], axis=3)
    mid = 0.5 * (points[:, :-1] + points[:, 1:])
    dist = np.linalg.norm(mid - cam.center, axis=-1)
    bodies = _ellipsoids(capture, head_c)
    if studio:
        facets = [_ellipsoid_facets(cam, c, A) for c, A, _ in bodies]
        outlines = [f[0].reshape(-1, 2) for f in facets]
    else:
        facets = None
        outlines = [_head_outline(cam, head_c)]

    if box is None:
        allpts = np.concatenate([quads[[0, -1]].reshape(-1, 2), *outlines])
        allpts = allpts[np.isfinite(allpts).all(axis=1)]
        x0 = int(np.clip(np.floor(allpts[:, 0].min()) - 2, 0, W))
        y0 = int(np.clip(np.floor(allpts[:, 1].min()) - 2, 0, H))
        x1 = int(np.clip(np.ceil(allpts[:, 0].max()) + 3, 0, W))
        y1 = int(np.clip(np.ceil(allpts[:, 1].max()) + 3, 0, H))
    else:
        x0, y0, x1, y1 = box
    if box_only:
        return x0, y0, x1, y1
    J = len(capture.stripe_nodes)
    visible = np.zeros((S, J))
    if not (x1 > x0 and y1 > y0):
        return (x0, y0, x1, y1), None, (None if not studio else np.zeros((0, 0), np.float32)), visible

    ids = np.zeros(((y1 - y0) * k, (x1 - x0) * k), np.int32)
    shift = 4

    def to_fixed(p):  # pixel coords -> fixed-point sample coords inside the ROI
        u = (p[..., 0] - x0 + 0.5) * k - 0.5
        v = (p[..., 1] - y0 + 0.5) * k - 0.5
        return np.rint(np.stack([u, v], axis=-1) * (1 << shift)).astype(np.int32)

    # ids: 0 backdrop, then the bodies' facets (or the head: 1), then the pieces' lanes
    n_body_ids = sum(len(f[0]) for f in facets) if studio else 1
    first_piece = 1 + n_body_ids
    piece_id = first_piece + lanes * np.arange(S * n_seg).reshape(S, n_seg)
    # painter's order: a piece behind a body is drawn before it; the bodies far to near
    body_dist = np.array([np.linalg.norm(c - cam.center) for c, _, _ in bodies])
    level = np.empty(len(bodies), int)
    level[np.argsort(-body_dist)] = np.arange(len(bodies))[::-1]
    keys = dist.copy()
    for bi, (c, A, _) in enumerate(bodies):
        hidden = _behind(cam.center, mid, c, A) if studio else _behind_head(cam, mid, c)
        keys = np.where(hidden, np.maximum(keys, dist + 100.0 * (level[bi] + 1)), keys)
    body_keys = 100.0 * (level + 1) - 0.5
    all_keys = np.concatenate([keys.ravel(), body_keys])
    order = np.argsort(-all_keys, kind="stable")
    fq = to_fixed(quads).reshape(lanes, S * n_seg, 4, 2)
    ok = (np.isfinite(quads).all(axis=(0, 3, 4)) & (band > -2)).ravel()
    n_pieces = S * n_seg
    body_first = np.cumsum([0] + [len(f[0]) for f in facets])[:-1] if studio else [0]
    for idx in order:
        if idx >= n_pieces:
            bi = idx - n_pieces
            if studio:
                fqb = to_fixed(facets[bi][0])
                good = np.isfinite(facets[bi][0]).all(axis=(1, 2))
                for fi in np.flatnonzero(good):
                    cv2.fillPoly(ids, [fqb[fi]], int(1 + body_first[bi] + fi), lineType=cv2.LINE_8, shift=shift)
            else:
                cv2.fillPoly(ids, [to_fixed(outlines[0])], 1, lineType=cv2.LINE_8, shift=shift)
        elif ok[idx]:
            pid = int(piece_id.flat[idx])
            for lane in range(lanes):
                cv2.fillPoly(ids, [fq[lane, idx]], pid + lane, lineType=cv2.LINE_8, shift=shift)

    lut = _lut(capture, cam, bodies, facets, points, tangent, band, lanes, studio)
    if studio:  # one 4-byte gather instead of three 1-byte ones
        packed = np.zeros((len(lut), 4), np.uint8)
        packed[:, :3] = lut
        hi = np.take(packed.view(np.uint32).ravel(), ids).view(np.uint8).reshape(*ids.shape, 4)
        roi = cv2.resize(hi, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)[..., :3].astype(np.float32)
    else:
        hi = lut[ids]
        roi = cv2.resize(hi, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA).astype(np.float32)
    alpha = None
    if studio:
        alpha = cv2.resize((ids > 0).astype(np.uint8) * np.uint8(255), (x1 - x0, y1 - y0),
                           interpolation=cv2.INTER_AREA).astype(np.float32) / np.float32(255)

    counts = np.bincount(ids.ravel(), minlength=first_piece + lanes * S * n_seg)
    counts = counts[first_piece:].reshape(S, n_seg, lanes).sum(axis=2)
    area = _shoelace(np.concatenate([quads[0, ..., :2, :], quads[-1, ..., 2:, :]], axis=-2).astype(np.float64)) \
        * k * k  # (S, n_seg) in samples
    for j in range(J):
        sel = band == j
        full = np.where(sel, area, 0).sum(axis=1)
        got = np.where(sel, counts, 0).sum(axis=1)
        visible[:, j] = np.clip(got / np.maximum(full, 1e-9), 0, 1)
    return (x0, y0, x1, y1), roi, alpha, visible


def _lut(capture, cam, bodies, facets, points, tangent, band, lanes, studio) -> np.ndarray:
    """Colour of every id (uint8 RGB): backdrop, bodies (their facets, lit), the strands' lanes."""
    S, Q, _ = points.shape
    n_seg = Q - 1
    app = capture.appearance
    n_body = sum(len(f[0]) for f in facets) if studio else 1
    lut = np.zeros((1 + n_body + lanes * S * n_seg, 3), np.float32)
    if studio:
        st = _studio(capture)
        light = st["light"]
        lut[0] = 0.0  # the backdrop is composed under the subject
        at = 1
        for (_c, _a, color), (q, normal) in zip(bodies, facets):
            lambert = np.clip(0.2 + 0.8 * (normal @ light), 0, None)  # a soft fill light
            lut[at:at + len(q)] = np.asarray(color, np.float32) * (0.45 + 0.6 * lambert)[:, None]
            at += len(q)
    else:
        lut[0] = _BACKDROP_RGB
        lut[1] = _SKIN_RGB
    undyed = np.asarray(_UNDYED_RGB, np.float32)[None] * app["undyed_gain"][:, None]  # (S, 3)
    color = np.repeat(undyed[:, None], n_seg, axis=1)  # (S, n_seg, 3)
    for s, name in enumerate(capture.strand_names):
        for j, c in enumerate(capture.stripe_colors[name]):
            color[s, band[s] == j] = np.asarray(_DYE_RGB[c], np.float32) * app["dye_gain"][s]
    col = np.repeat(color[:, :, None], lanes, axis=2)  # (S, n_seg, L, 3)
    if studio and lanes > 1:
        col = _shade_strands(capture, cam, points, tangent, col, lanes)
    lut[1 + n_body:] = col.reshape(-1, 3)
    return np.clip(lut, 0, 255).astype(np.uint8)


def _shade_strands(capture, cam, points, tangent, col, lanes) -> np.ndarray:
    """Round shading across each ribbon, highlights along it and fibre streaks: (S, n_seg, L, 3) colours."""
    o = capture.options
    st = _studio(capture)
    mid = 0.5 * (points[:, :-1] + points[:, 1:])
    T = 0.5 * (tangent[:, :-1] + tangent[:, 1:])
    T /= np.maximum(np.linalg.norm(T, axis=-1, keepdims=True), 1e-12)
    V = cam.center - mid
    V /= np.linalg.norm(V, axis=-1, keepdims=True)
    Vp = V - np.sum(V * T, axis=-1, keepdims=True) * T
    Vp /= np.maximum(np.linalg.norm(Vp, axis=-1, keepdims=True), 1e-12)
    side = np.cross(T, -V)
    side /= np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-12)
    centre = 0.5 - (np.arange(lanes) + 0.5) / lanes  # lane centres across the ribbon
    theta = np.arcsin(np.clip(2 * centre, -1, 1)) * 0.9
    N = np.cos(theta)[:, None] * Vp[:, :, None] + np.sin(theta)[:, None] * side[:, :, None]  # (S, n, L, 3)
    light = st["light"]
    Hv = light + V
    Hv /= np.linalg.norm(Hv, axis=-1, keepdims=True)
    lambert = np.clip(N @ light, 0, None)
    spec = np.clip(np.einsum("snlk,snk->snl", N, Hv), 0, None) ** st["shininess"]
    shade = 1 - 0.35 * min(o.specular, 1.0) * (1 - lambert)
    out = col * shade[..., None]
    if o.fibre > 0:  # streaks that move with the hair: fixed per strand and lane, smooth along it
        S, n = mid.shape[:2]
        r = np.random.default_rng([o.seed, 23, 2])
        lane_gain = r.uniform(-1, 1, (S, 1, lanes))
        ph = r.uniform(0, 2 * np.pi, (3, S, 1, lanes))
        uu = np.arange(n, dtype=float)[None, :, None]
        along = (np.sin(0.9 * uu + ph[0]) + 0.6 * np.sin(2.3 * uu + ph[1]) + 0.4 * np.sin(5.1 * uu + ph[2])) / 2.0
        out = out * np.clip(1 + o.fibre * (0.45 * lane_gain + 0.3 * along), 0.2, None)[..., None]
    out = out + (o.specular * 170.0 * spec)[..., None] * st["light_rgb"]
    return out


def _studio(capture: SynthCapture) -> dict:
    """The studio's fixed looks, drawn from the seed (their own generator: the scene stays the same)."""
    st = capture.appearance.get("_studio")
    if st is None:
        r = np.random.default_rng([capture.options.seed, 23, 3])
        az, el = r.uniform(-1.2, 1.2), r.uniform(0.5, 1.0)
        light = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        clothing = _CLOTHING_RGB[int(r.integers(len(_CLOTHING_RGB)))]
        st = {"light": light, "light_rgb": np.array([1.0, 0.97, 0.9], np.float32) * r.uniform(0.9, 1.1),
              "shininess": float(r.uniform(6, 20)),
              "clothing": tuple(float(v) for v in np.asarray(clothing) * r.uniform(0.85, 1.1)),
              "backdrop_rgb": np.asarray(_BACKDROP_RGB, np.float32) * r.uniform(0.9, 1.02)
              * r.uniform(0.97, 1.03, 3).astype(np.float32),
              "cache": {}}
        capture.appearance["_studio"] = st
    return st


def _backdrop(capture: SynthCapture, camera_index: int) -> np.ndarray:
    """(H, W, 3) float32 radiance of the studio's backdrop as one camera sees it: uneven light, cloth
    wrinkles and objects of dye-like colours (in some views). Static, so kept for the last camera asked."""
    st = _studio(capture)
    cache = st["cache"]
    if camera_index in cache:
        return cache[camera_index]
    o = capture.options
    cam = capture.cameras.cameras[camera_index]
    W, H = cam.size
    r = np.random.default_rng([o.seed, 23, 4, camera_index])
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    xn, yn = xx / W - 0.5, yy / H - 0.5
    hx, hy = r.uniform(-0.3, 0.3, 2)
    g = 1 + o.backdrop * (r.uniform(-0.18, 0.18) * xn + r.uniform(-0.1, 0.25) * yn
                          - 0.35 * ((xn - hx) ** 2 + (yn - hy) ** 2))
    for _ in range(int(r.integers(3, 8)) if o.backdrop > 0 else 0):  # folds of a hanging cloth
        th = np.pi / 2 + r.uniform(-0.45, 0.45)
        cx, cy = r.uniform(0, W), r.uniform(0, H)
        nx, ny = np.cos(th + np.pi / 2), np.sin(th + np.pi / 2)
        w = r.uniform(0.004, 0.02) * W
        length = r.uniform(0.15, 0.6) * H
        d = ((xx - cx) * nx + (yy - cy) * ny) / w
        t = ((xx - cx) * np.cos(th) + (yy - cy) * np.sin(th)) / length
        g += o.backdrop * r.uniform(0.04, 0.1) * 2.3 * d * np.exp(-d * d - t * t)
    img = np.clip(g, 0.3, 1.2)[..., None] * st["backdrop_rgb"][None, None]
    for _ in range(int(r.integers(0, o.objects + 1)) if o.objects > 0 else 0):
        color = np.asarray(_OBJECT_RGB[int(r.integers(len(_OBJECT_RGB)))], np.float32) * r.uniform(0.75, 1.1)
        size = r.uniform(0.03, 0.12) * W
        cx, cy = r.uniform(0.05, 0.95) * W, r.uniform(0.3, 1.0) * H
        layer = np.zeros((H, W), np.uint8)
        if r.uniform() < 0.5:
            cv2.ellipse(layer, (int(cx), int(cy)), (int(size / 2), int(size * r.uniform(0.3, 0.8))),
                        float(r.uniform(0, 180)), 0, 360, 255, -1, cv2.LINE_AA)
        else:
            box = cv2.boxPoints(((cx, cy), (size, size * r.uniform(0.4, 1.5)), float(r.uniform(-20, 20))))
            cv2.fillPoly(layer, [np.rint(box).astype(np.int32)], 255, cv2.LINE_AA)
        a = layer.astype(np.float32)[..., None] / 255
        shade = (1.1 - 0.4 * (yy - cy + size) / (2 * size)).clip(0.6, 1.15)[..., None]
        img = img * (1 - a) + a * color * shade
    cache.clear()
    cache[camera_index] = img.astype(np.float32)
    return cache[camera_index]


def _shadow(capture: SynthCapture, camera_index: int, box, alpha: np.ndarray) -> np.ndarray:
    """(H, W) float32 darkening (0..1) of the backdrop by the subject's shadow: its coverage moved
    away from the light and blurred, worked out at a quarter of the resolution."""
    cam = capture.cameras.cameras[camera_index]
    W, H = cam.size
    r = np.random.default_rng([capture.options.seed, 23, 5, camera_index])
    ang = r.uniform(0.25, 0.75) * np.pi  # downwards, to one side or the other
    off = r.uniform(0.03, 0.09) * W
    sigma = r.uniform(0.006, 0.016) * W
    q = 4
    w4, h4 = (W + q - 1) // q, (H + q - 1) // q
    x0, y0, x1, y1 = box
    small = np.zeros((h4, w4), np.float32)
    a4 = cv2.resize(alpha, (max(1, (x1 - x0) // q), max(1, (y1 - y0) // q)), interpolation=cv2.INTER_AREA)
    sy, sx = y0 // q, x0 // q
    hh, ww = min(a4.shape[0], h4 - sy), min(a4.shape[1], w4 - sx)
    small[sy:sy + hh, sx:sx + ww] = a4[:hh, :ww]
    M = np.float32([[1, 0, off * np.cos(ang) / q], [0, 1, off * np.sin(ang) / q]])
    small = cv2.warpAffine(small, M, (w4, h4))
    small = cv2.GaussianBlur(small, (0, 0), sigma / q)
    return cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)[:H, :W]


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
    """The empty backdrop as camera `camera_index` sees it (a background plate frame): the studio's
    backdrop and objects without the subject or its shadow."""
    W, H = capture.cameras.cameras[camera_index].size
    if capture.options.studio:
        base = _backdrop(capture, camera_index).copy()
    else:
        base = np.empty((H, W, 3), np.float32)
        base[:] = _BACKDROP_RGB
    return _expose(base, capture, camera_index, 10**6 + frame, depth=depth)  # noise independent of the capture's
