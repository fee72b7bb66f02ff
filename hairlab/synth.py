"""Synthetic multi-camera captures with ground truth.

A sphere head carries strands of hair (extensions) with dyed bands, blown by
gusty wind in a position-based dynamics simulation with head collision, and
filmed by cameras on a circle against a white backdrop. The result is a
complete hairlab session (H.264 videos, calibration, hairlab.toml, first-frame
labels as a user would click them) plus the ground truth kept outside the
session::

    OUT/session/...                  what a user would have
    OUT/truth/points3d.parquet       frame, strand, stripe, x, y, z (stripe centres, metres)
    OUT/truth/points2d.parquet       camera, frame, strand, stripe, x, y, visible, in_frame
    OUT/truth/head.parquet           frame, x, y, z, yaw (head centre and rotation)
    OUT/truth/roots.parquet          frame, strand, x, y, z (the scalp end of each strand)

Rendering is geometrically exact: each strand is a ribbon of constant width
whose projected centreline passes through the projected simulation nodes;
stripe bands start and end exactly on nodes. Pieces are rasterised without
anti-aliasing into a supersampled ID buffer in depth order and box-filtered
down, so no piece's edge overlaps its neighbour's and the region centroid of
an unoccluded band matches the projected stripe centre.

Example
-------
>>> from hairlab.synth import SynthOptions, synthesize
>>> paths = synthesize("out", SynthOptions(frames=10, size=(640, 360)))  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .camera import Camera, CameraGroup, look_at
from .config import CaptureConfig, Config, HairConfig, LabelsConfig, StrandsConfig, save_config
from .io import write_csv, write_parquet
from .tables import DYES, LABELS, TRUTH2D, TRUTH3D, conform
from .video import write_image_sequence, write_video

__all__ = ["SynthOptions", "SynthCapture", "simulate", "make_cameras", "render_frame", "synthesize"]

HEAD_CENTER = np.array([0.0, 0.0, 1.60])
HEAD_RADIUS = 0.09
NODE_SPACING = 0.01  # metres between simulation nodes; stripe centres fall on nodes
BEND_STIFFNESS = 0.01  # per iteration; PBD stiffness depends on the iteration count

_DYE_RGB = {"red": (196, 32, 38), "green": (36, 156, 64), "blue": (34, 62, 178)}
_UNDYED_RGB = (46, 36, 30)
_SKIN_RGB = (214, 168, 138)
_BACKDROP_RGB = (236, 236, 232)


@dataclass(frozen=True)
class SynthOptions:
    """What to synthesise.

    Parameters
    ----------
    frames : int
        Frames to render.
    size : (int, int)
        Image width and height.
    cameras : int
        Cameras on the circle.
    seed : int
        Seed for everything random (scene, wind, noise, clicks).
    strands, stripes : int
        Strand count and dyed stripes per strand.
    spacing : float
        Stripe centre spacing along a strand (metres).
    band_length : float
        Length of one dyed band (metres).
    width : float
        Strand (ribbon) width (metres).
    wind : float
        Wind strength multiplier (1 = gusty breeze, 2 = strong).
    head_motion : float
        Head motion multiplier (0 = still; 1 = a few cm and +-10 degrees of yaw).
    fps : float
    label_cameras : tuple of str or None
        Cameras that get first-frame labels (None = all).
    click_noise : float
        Standard deviation of the simulated user's clicks (pixels).
    noise : float
        Sensor noise standard deviation (8-bit levels).
    supersample : int
        Samples per pixel along each axis when rasterising.
    fisheye : bool
        The rig's lenses follow OpenCV's fisheye model (``cv2.fisheye``) instead of the pinhole one.
    format : {"mp4", "png", "png16"}
        Footage as H.264 videos, or as numbered image sequences (8- or 16-bit PNG:
        ``videos/<cam>/<cam>_%05d.png``, the 16-bit ones from the exposure before 8-bit rounding).
    """

    frames: int = 60
    size: tuple[int, int] = (1920, 1080)
    cameras: int = 8
    seed: int = 0
    strands: int = 13
    stripes: int = 6
    spacing: float = 0.04
    band_length: float = 0.02
    width: float = 0.012
    wind: float = 1.0
    head_motion: float = 0.0
    fps: float = 29.97
    label_cameras: tuple[str, ...] | None = None
    click_noise: float = 0.7
    noise: float = 2.0
    supersample: int = 4
    crf: int = 16
    fisheye: bool = False
    format: str = "mp4"

    def __post_init__(self):
        if self.format not in ("mp4", "png", "png16"):
            raise ValueError(f"format must be mp4, png or png16, got {self.format!r}")
        for name in ("frames", "cameras", "strands", "stripes", "supersample"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        w, h = self.size
        if w < 64 or h < 64 or w % 2 or h % 2:
            raise ValueError(f"size must be even and at least 64x64, got {w}x{h}")
        if self.band_length >= self.spacing:
            raise ValueError("band_length must be shorter than spacing")


@dataclass
class SynthCapture:
    """A simulated capture before it is written to disk."""

    options: SynthOptions
    strand_names: list[str]
    stripe_colors: dict[str, list[str]]
    nodes: np.ndarray  # (F, S, P, 3) simulation nodes
    stripe_nodes: np.ndarray  # (J,) node index of each stripe centre
    band_nodes: np.ndarray  # (J, 2) first and last node of each band
    head: np.ndarray  # (F, 4) head centre x, y, z and yaw (radians)
    cameras: CameraGroup
    appearance: dict = field(default_factory=dict)

    @property
    def stripe_points(self) -> np.ndarray:
        """(F, S, J, 3) true stripe centres."""
        return self.nodes[:, :, self.stripe_nodes]


# ---------------------------------------------------------------------------
# scene
# ---------------------------------------------------------------------------
def make_cameras(n: int, size: tuple[int, int], rng: np.random.Generator, *, fisheye: bool = False) -> CameraGroup:
    """`n` cameras on a circle around the head, with realistic intrinsics and distortion (`fisheye`: fisheye lenses)."""
    w, h = size
    cams = []
    target = HEAD_CENTER + np.array([0.0, 0.0, -0.13])  # the hair hangs below the head centre
    for i in range(n):
        az = 2 * np.pi * i / n + rng.uniform(-0.03, 0.03)
        radius = 1.1 + rng.uniform(-0.05, 0.05)
        eye = np.array([radius * np.cos(az), radius * np.sin(az), HEAD_CENTER[2] - 0.08 + rng.uniform(-0.04, 0.04)])
        rvec, tvec = look_at(eye, target + rng.uniform(-0.02, 0.02, 3))
        f = 2.0 * h * (1 + rng.uniform(-0.03, 0.03))
        K = np.array([[f, 0, (w - 1) / 2 + rng.uniform(-0.01, 0.01) * w],
                      [0, f * (1 + rng.uniform(-0.002, 0.002)), (h - 1) / 2 + rng.uniform(-0.01, 0.01) * h],
                      [0, 0, 1]])
        dist = np.array([rng.uniform(-0.14, -0.05), rng.uniform(0.0, 0.08), rng.uniform(-5e-4, 5e-4),
                         rng.uniform(-5e-4, 5e-4), 0.0])
        if fisheye:  # near-equidistant lenses from their own generator, so the rig and the scene stay the same
            lens = np.random.default_rng([i, 18])
            dist = np.array([lens.uniform(-0.05, 0.05), lens.uniform(-0.02, 0.02), lens.uniform(-0.005, 0.005), 0.0])
        cams.append(Camera(f"cam{i}", (w, h), K, dist, rvec, tvec, model="fisheye" if fisheye else "pinhole"))
    return CameraGroup(cams, {"source": "hairlab.synth (ground truth)"})


def _root_directions(n: int, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors (head frame) of the strand roots: around the back and sides of the scalp."""
    az = np.linspace(np.radians(40), np.radians(320), n) + rng.uniform(-0.05, 0.05, n)
    el = np.where(np.arange(n) % 2 == 0, np.radians(22), np.radians(42)) + rng.uniform(-0.05, 0.05, n)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def _head_pose(t: np.ndarray, amount: float) -> tuple[np.ndarray, np.ndarray]:
    """Head centre (T, 3) and yaw (T,) at times `t` (seconds)."""
    offset = amount * np.stack([0.025 * np.sin(2 * np.pi * 0.35 * t),
                                0.03 * np.sin(2 * np.pi * 0.23 * t + 1.0),
                                0.01 * np.sin(2 * np.pi * 0.5 * t)], axis=1)
    yaw = amount * np.radians(10) * np.sin(2 * np.pi * 0.3 * t)
    return HEAD_CENTER + offset, yaw


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _wind(t: float, phases: np.ndarray, strength: float) -> np.ndarray:
    """Gusty wind velocity (S, 3) at time t: a slowly turning mean flow plus per-strand turbulence."""
    gust = 1.1 + 0.7 * np.sin(2 * np.pi * 0.45 * t) + 0.45 * np.sin(2 * np.pi * 1.3 * t + 0.7) \
        + 0.25 * np.sin(2 * np.pi * 2.9 * t + 2.1)
    heading = np.radians(20) + 0.6 * np.sin(2 * np.pi * 0.17 * t)
    base = strength * 1.5 * max(gust, 0.05) * np.array([np.cos(heading), np.sin(heading), 0.05])
    turb = strength * 0.5 * np.stack([np.sin(2 * np.pi * 1.7 * t + phases),
                                      np.cos(2 * np.pi * 1.1 * t + 2 * phases),
                                      0.5 * np.sin(2 * np.pi * 2.3 * t + 3 * phases)], axis=1)
    return base[None] + turb


def simulate(options: SynthOptions) -> SynthCapture:
    """Simulate the hair and place the cameras; no rendering.

    Returns
    -------
    SynthCapture
    """
    o = options
    rng = np.random.default_rng(o.seed)
    cameras = make_cameras(o.cameras, o.size, rng, fisheye=o.fisheye)
    S = o.strands
    stripe_s = o.spacing * (np.arange(o.stripes) + 1)  # arclength of stripe centres
    length = stripe_s[-1] + o.spacing * 0.75
    P = int(round(length / NODE_SPACING)) + 1
    stripe_nodes = np.rint(stripe_s / NODE_SPACING).astype(int)
    half_band = int(round(o.band_length / 2 / NODE_SPACING))
    band_nodes = np.stack([stripe_nodes - half_band, stripe_nodes + half_band], axis=1)
    names = [f"s{i:02d}" for i in range(S)]
    colors = {n: [DYES[(i + j) % 3] for j in range(o.stripes)] for i, n in enumerate(names)}

    dirs = _root_directions(S, rng)  # (S, 3) head frame
    phases = rng.uniform(0, 2 * np.pi, S)
    substeps, iterations = 8, 10
    dt = 1.0 / (o.fps * substeps)
    warmup = int(round(1.5 * o.fps))
    total = warmup + o.frames
    radius = HEAD_RADIUS + o.width / 2

    def roots(time):
        c, yaw = _head_pose(np.array([time]), o.head_motion)
        R = _yaw_matrix(yaw[0])
        d = dirs @ R.T
        return c[0], c[0] + HEAD_RADIUS * d, d

    c0, r0, d0 = roots(-warmup / o.fps)
    # start hanging: out along the scalp normal for two nodes, then straight down
    x = np.empty((S, P, 3))
    x[:, 0] = r0
    x[:, 1] = r0 + NODE_SPACING * d0
    for k in range(2, P):
        x[:, k] = x[:, k - 1] + np.array([0.0, 0.0, -NODE_SPACING])
    v = np.zeros_like(x)
    rest1 = NODE_SPACING
    rest2 = 2 * NODE_SPACING
    # bending stiffness per node triple (i, i+1, i+2); a dyed band is kept straight so its
    # centre node is the midpoint of its ends and the band's image centroid is unbiased
    bend = np.full((1, P - 2, 1), BEND_STIFFNESS)
    band_first = np.full(P, -1)  # for nodes past a band's second node: the band's first node
    for a, b in band_nodes:
        band_first[a + 2:b + 1] = a
    def follow_the_leader(x, hc):
        """Exact segment lengths from the root out, with head collision (in place).

        The velocity correction of Mueller et al. 2012 (DFTL) applied by the caller
        keeps this from adding energy.
        """
        for k in range(2, P):
            # inside a dyed band the strand continues straight along the band's first segment
            d = x[:, band_first[k] + 1] - x[:, band_first[k]] if band_first[k] >= 0 else x[:, k] - x[:, k - 1]
            x[:, k] = x[:, k - 1] + d * (rest1 / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12))
            rel = x[:, k] - hc
            dist = np.linalg.norm(rel, axis=-1, keepdims=True)
            pushed = hc + rel / np.maximum(dist, 1e-12) * radius
            # out of the head, then back to the exact length from the previous node
            d = np.where(dist < radius, pushed, x[:, k]) - x[:, k - 1]
            x[:, k] = x[:, k - 1] + d * (rest1 / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12))

    for _ in range(3):  # a valid drape to start from
        follow_the_leader(x, c0)
    out = np.empty((o.frames, S, P, 3))
    head = np.empty((o.frames, 4))
    gravity = np.array([0.0, 0.0, -9.81])
    drag = 2.5
    def stretch(x):
        # stiff distance constraints between neighbours, Gauss-Seidel in two colour passes
        for first in (0, 1):
            a = slice(first, P - 1, 2)
            b = slice(first + 1, P, 2)
            d = x[:, b] - x[:, a]
            ln = np.linalg.norm(d, axis=-1, keepdims=True)
            corr = (ln - rest1) / np.maximum(ln, 1e-9) * d
            x[:, a] += wa[first] * corr
            x[:, b] -= wb[first] * corr

    # inverse-mass weights: the two root nodes are pinned
    wa, wb = {}, {}
    for first in (0, 1):
        ia = np.arange(first, P - 1, 2)
        pa, pb = ia < 2, ia + 1 < 2  # pinned ends of each pair
        wa[first] = np.where(pa, 0.0, np.where(pb, 1.0, 0.5))[None, :, None]
        wb[first] = np.where(pb, 0.0, np.where(pa, 1.0, 0.5))[None, :, None]

    for step in range(total * substeps):
        time = (step / substeps - warmup) / o.fps
        hc, rt, dr = roots(time)
        wind = _wind(time, phases, o.wind)
        v += dt * (gravity + drag * (wind[:, None] - v))
        prev = x.copy()
        x += dt * v
        for _ in range(iterations):
            x[:, 0] = rt
            x[:, 1] = rt + NODE_SPACING * dr
            d = x[:, 2:] - x[:, :-2]  # bending: soft distance between i and i+2
            ln = np.linalg.norm(d, axis=-1, keepdims=True)
            corr = bend * (ln - rest2) / np.maximum(ln, 1e-9) * d
            x[:, 3:] -= 0.5 * corr[:, 1:]
            x[:, 2:-1] += 0.5 * corr[:, 1:]
            stretch(x)
            rel = x[:, 2:] - hc  # head collision
            dist = np.linalg.norm(rel, axis=-1, keepdims=True)
            x[:, 2:] = np.where(dist < radius, hc + rel / np.maximum(dist, 1e-9) * radius, x[:, 2:])
        x[:, 0] = rt
        x[:, 1] = rt + NODE_SPACING * dr
        v = (x - prev) / dt * 0.998
        frame, sub = divmod(step + 1, substeps)
        if sub == 0 and frame > warmup:
            f = frame - warmup - 1
            # exact lengths and straight bands for the record (geometry only, not fed back)
            rec = x.copy()
            follow_the_leader(rec, hc)
            out[f] = rec
            c, yaw = _head_pose(np.array([time]), o.head_motion)
            head[f] = [*c[0], yaw[0]]

    # dyed bands are rigid and straight: their centre node is the midpoint of their ends
    a, c = band_nodes[:, 0], band_nodes[:, 1]
    out[:, :, stripe_nodes] = 0.5 * (out[:, :, a] + out[:, :, c])
    appearance = {
        "dye_gain": rng.uniform(0.88, 1.08, (S, 3)),
        "undyed_gain": rng.uniform(0.8, 1.2, S),
        "exposure": rng.uniform(0.86, 1.12, o.cameras),
        "white_balance": rng.uniform(0.96, 1.04, (o.cameras, 3)),
        "noise_seed": int(rng.integers(2**31)),
        "click_seed": int(rng.integers(2**31)),
    }
    return SynthCapture(o, names, colors, out, stripe_nodes, band_nodes, head, cameras, appearance)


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


def render_frame(capture: SynthCapture, camera_index: int, frame: int, *, depth: int = 8
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Render one camera's view of one frame.

    Returns
    -------
    image : (H, W, 3) uint8 (or uint16 with ``depth=16``)
        RGB image with exposure, white balance and sensor noise.
    visible : (S, J) float
        Visible share of each stripe's band area (0..1), occlusion and frame edges included.
    """
    o = capture.options
    cam = capture.cameras.cameras[camera_index]
    W, H = cam.size
    k = o.supersample
    nodes = capture.nodes[frame]
    S, P, _ = nodes.shape
    head_c = capture.head[frame, :3]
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

    return _expose(base, capture, camera_index, frame, depth=depth), visible


def _expose(base: np.ndarray, capture: SynthCapture, camera_index: int, noise_key: int, *, depth: int = 8) -> np.ndarray:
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


# ---------------------------------------------------------------------------
# writing a session
# ---------------------------------------------------------------------------
def _truth3d(capture: SynthCapture) -> pd.DataFrame:
    pts = capture.stripe_points  # (F, S, J, 3)
    F, S, J, _ = pts.shape
    f, s, j = np.meshgrid(np.arange(F), np.arange(S), np.arange(J), indexing="ij")
    df = pd.DataFrame({
        "frame": f.ravel(), "strand": np.asarray(capture.strand_names)[s.ravel()], "stripe": j.ravel(),
        "x": pts[..., 0].ravel(), "y": pts[..., 1].ravel(), "z": pts[..., 2].ravel(),
    })
    return conform(df, TRUTH3D)


def _footage(name: str, format: str) -> str:
    """A camera's footage, relative to the session: a video, or a numbered image sequence."""
    return f"videos/{name}.mp4" if format == "mp4" else f"videos/{name}/{name}_%05d.png"


def synthesize(out: str | os.PathLike, options: SynthOptions = SynthOptions(), *, progress: bool = True,
               overwrite: bool = False) -> dict[str, Path]:
    """Simulate, render and write a session and its ground truth.

    Parameters
    ----------
    out : path-like
        Output folder; receives ``session/`` and ``truth/``.
    options : SynthOptions
    progress : bool
        Show a progress bar.
    overwrite : bool
        Replace an existing ``out/session``.

    Returns
    -------
    dict
        Paths: ``session``, ``truth``, ``config``.
    """
    out = Path(out)
    session, truth = out / "session", out / "truth"
    if (session / "hairlab.toml").exists() and not overwrite:
        raise FileExistsError(f"{session} already holds a session (use overwrite=True / --force)")
    capture = simulate(options)
    cams = capture.cameras
    o = options
    (session / "videos").mkdir(parents=True, exist_ok=True)
    (session / "labels").mkdir(parents=True, exist_ok=True)
    (session / "output").mkdir(parents=True, exist_ok=True)
    truth.mkdir(parents=True, exist_ok=True)

    P3 = capture.stripe_points
    F, S, J, _ = P3.shape
    rows2d = []
    bar = tqdm(total=F * len(cams), desc="synth: rendering", unit="frame", disable=not progress)
    for ci, cam in enumerate(cams.cameras):
        proj = cam.project(P3.reshape(-1, 3)).reshape(F, S, J, 2)
        depth = cam.world_to_camera(P3.reshape(-1, 3))[:, 2].reshape(F, S, J)
        vis = np.zeros((F, S, J))

        depth = 16 if o.format == "png16" else 8

        def frames():
            for f in range(F):
                img, vis[f] = render_frame(capture, ci, f, depth=depth)
                bar.update(1)
                yield img

        plates = (render_background(capture, ci, f, depth=depth) for f in range(3))
        if o.format == "mp4":
            write_video(session / "videos" / f"{cam.name}.mp4", frames(), o.fps, crf=o.crf)
            write_video(session / "videos" / f"{cam.name}_empty.mp4", plates, o.fps, crf=o.crf)
        else:
            write_image_sequence(session / _footage(cam.name, o.format), frames())
            write_image_sequence(session / _footage(f"{cam.name}_empty", o.format), plates)
        W, H = cam.size
        inside = (depth > 0) & (proj[..., 0] >= -0.5) & (proj[..., 0] <= W - 0.5) \
            & (proj[..., 1] >= -0.5) & (proj[..., 1] <= H - 0.5)
        f, s, j = np.meshgrid(np.arange(F), np.arange(S), np.arange(J), indexing="ij")
        rows2d.append(pd.DataFrame({
            "camera": cam.name, "frame": f.ravel(), "strand": np.asarray(capture.strand_names)[s.ravel()],
            "stripe": j.ravel(), "x": proj[..., 0].ravel(), "y": proj[..., 1].ravel(),
            "visible": vis.ravel(), "in_frame": inside.ravel(),
        }))
    bar.close()
    truth2d = conform(pd.concat(rows2d, ignore_index=True), TRUTH2D)

    cams.dump(session / "calibration.toml")
    cams.dump(truth / "calibration.toml")
    write_parquet(_truth3d(capture), truth / "points3d.parquet")
    write_parquet(truth2d, truth / "points2d.parquet")
    write_parquet(pd.DataFrame(capture.head, columns=["x", "y", "z", "yaw"]).rename_axis("frame").reset_index(),
                  truth / "head.parquet")
    F, S = capture.nodes.shape[:2]
    r = capture.nodes[:, :, 0]
    write_parquet(pd.DataFrame({"frame": np.repeat(np.arange(F), S), "strand": np.tile(capture.strand_names, F),
                                "x": r[..., 0].ravel(), "y": r[..., 1].ravel(), "z": r[..., 2].ravel()}),
                  truth / "roots.parquet")

    # the user's first-frame clicks: every stripe at least half visible, a pixel or so off
    label_cams = list(o.label_cameras) if o.label_cameras is not None else cams.names
    unknown = [c for c in label_cams if c not in cams.names]
    if unknown:
        raise ValueError(f"label_cameras: unknown camera(s) {unknown}")
    t0 = truth2d[(truth2d.frame == 0) & truth2d.in_frame & (truth2d.visible >= 0.5)
                 & truth2d.camera.isin(label_cams)]
    rng = np.random.default_rng(capture.appearance["click_seed"])
    labels = t0[["camera", "frame", "strand", "stripe", "x", "y"]].copy()
    labels[["x", "y"]] += rng.normal(0, o.click_noise, (len(labels), 2))
    labels[["x", "y"]] = labels[["x", "y"]].round(1)
    write_csv(conform(labels, LABELS), session / "labels" / "first_frame.csv")

    cfg = Config(
        capture=CaptureConfig(
            fps=o.fps, calibration="calibration.toml",
            videos={c: _footage(c, o.format) for c in cams.names},
            background={c: _footage(f"{c}_empty", o.format) for c in cams.names},
        ),
        hair=HairConfig(strands=capture.strand_names, stripe_colors=capture.stripe_colors,
                        stripes_per_strand=o.stripes, stripe_spacing=o.spacing),
        labels=LabelsConfig(),
        # what the user would measure with a ruler: scalp to the first stripe centre
        strands=StrandsConfig(root_offset=round(float(np.mean(np.linalg.norm(
            capture.stripe_points[:, :, 0] - capture.nodes[:, :, 0], axis=-1))), 4)),
    )
    save_config(cfg, session / "hairlab.toml")
    meta = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(o).items()}
    import json

    (truth / "synth.json").write_text(json.dumps(meta, indent=1))
    return {"session": session, "truth": truth, "config": session / "hairlab.toml"}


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
    key = (W, H, cam.matrix.tobytes(), cam.dist.tobytes())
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
    cams = make_cameras(o.cameras, o.size, np.random.default_rng(o.seed), fisheye=o.fisheye)  # the capture's own rig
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
