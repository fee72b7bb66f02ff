"""Strands of hair on a moving head in gusty wind: position-based dynamics with head collision."""

from __future__ import annotations

import numpy as np

from ..tables import DYES
from .scene import (
    BEND_STIFFNESS,
    HEAD_RADIUS,
    NODE_SPACING,
    SynthCapture,
    SynthOptions,
    _head_pose,
    _root_directions,
    _wind,
    _yaw_matrix,
    make_cameras,
)


def simulate(options: SynthOptions, *, pad: tuple[int, int] = (0, 0)) -> SynthCapture:
    """Simulate the hair and place the cameras; no rendering.

    Parameters
    ----------
    options : SynthOptions
    pad : (int, int)
        Extra frames recorded before frame 0 and after the last (cameras out of sync see those
        instants); the motion of frames 0 .. frames-1 is the same whatever the padding, and
        the capture's frame k is frame ``k - pad[0]`` of the unpadded one.

    Returns
    -------
    SynthCapture
    """
    o = options
    before, after = int(pad[0]), int(pad[1])
    if before < 0 or after < 0:
        raise ValueError(f"pad: expected two counts >= 0, got {pad}")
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
    if before > warmup:
        raise ValueError(f"pad: at most {warmup} frames before frame 0, got {before}")
    total = warmup + o.frames + after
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
    out = np.empty((before + o.frames + after, S, P, 3))
    head = np.empty((before + o.frames + after, 4))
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
        if sub == 0 and frame > warmup - before:
            f = frame - warmup - 1 + before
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
    return SynthCapture(o, names, colors, out, stripe_nodes, band_nodes, head, cameras, appearance,
                        band_span=_hand_dyed(band_nodes, S, o) if o.band_jitter > 0 else None)


def _hand_dyed(band_nodes: np.ndarray, strands: int, o: SynthOptions) -> np.ndarray:
    """(S, J, 2) dyed ends of bands dyed by hand: each up to `band_jitter` shorter than its straight
    section and shifted within it, in node units (from their own generator: the scene stays the same)."""
    r = np.random.default_rng([o.seed, 23, 1])
    a = band_nodes[:, 0].astype(float)
    section = (band_nodes[:, 1] - band_nodes[:, 0]).astype(float)
    J = len(band_nodes)
    length = section - r.uniform(0, o.band_jitter / NODE_SPACING, (strands, J))
    slack = section - length
    start = a + slack / 2 + r.uniform(-0.5, 0.5, (strands, J)) * slack
    return np.stack([start, start + length], axis=-1)
