"""Placing points that the user labelled in one camera only (first frame of tracking).

A label in one camera fixes a ray, not a point. Every detection of the stripe's dye
in another camera that lies near the ray's epipolar line proposes a depth on it; a
proposal is believed as far as other cameras see a detection of that dye where it
projects. Along each strand the proposals are then chosen together (Viterbi): stripe
j lies one spacing from stripe j - 1, so a proposal that fits its neighbours beats a
lone one with a little more support. Detections already explained by points
labelled in two cameras are not proposed again.

Private engine of :class:`hairlab.track.MultiviewTracker`.
"""

from __future__ import annotations

import numpy as np

#: a proposal needs a detection within this many pixels of its projection in another camera
EPIPOLAR_PX = 2.5
#: ... and counts a camera as seeing it with a detection this close
SUPPORT_PX = 3.0
#: proposals closer than this (metres) are one
MERGE_M = 0.01
#: a segment fits the chain when within this fraction of the spacing
CHAIN_TOLERANCE = 0.3
_FIT, _MISFIT = -1.5, 3.0  # chain terms of the Viterbi cost (support counts -1 per camera)
KNOWN = -100.0  # unary cost of a point whose position is known


def _rays(cam, uv: np.ndarray) -> np.ndarray:
    """(N, 3) unit world directions of the rays through pixels `uv` (N, 2)."""
    d = np.c_[cam.undistort_points(uv), np.ones(len(uv))] @ cam.rotation_matrix
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _closest_on_ray(c_a, r_a, c_b, r_b):
    """Parameters (t, s) of the closest points of ray a (one) and rays b (K): c_a + t r_a, c_b + s r_b."""
    w0 = c_a - c_b
    B = r_b @ r_a
    D = w0 @ r_a
    E = (r_b * w0).sum(axis=1)
    den = 1.0 - B**2
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (B * E - D) / den
        s = (E - B * D) / den
    return t, s


def _nearest_px(cam, X: np.ndarray, dets: np.ndarray | None) -> np.ndarray:
    """(K,) pixel distance from the projections of X (K, 3) to the nearest of `dets` (inf if none)."""
    out = np.full(len(X), np.inf)
    if dets is None or not len(dets) or not len(X):
        return out
    uv = cam.project(X)
    front = cam.world_to_camera(X)[:, 2] > 0
    d = np.hypot(*(uv[:, None, :] - dets[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    return np.where(front & np.isfinite(d), d, np.inf)


def proposals(cameras, ci: int, uv: np.ndarray, dets: list[np.ndarray | None], depth_range: tuple[float, float]):
    """Candidate 3D positions of a point labelled at `uv` in camera `ci` only.

    Parameters
    ----------
    cameras : CameraGroup
    ci : int
        The labelling camera.
    uv : (2,) array
        The label (pixels).
    dets : list of (K_c, 2) arrays or None
        Per camera, the free detections of the point's dye.
    depth_range : (float, float)
        Plausible distances from camera `ci` (metres).

    Returns
    -------
    X : (K, 3) array
        Proposals, strongest first, none closer than :data:`MERGE_M`.
    support : (K,) int array
        Cameras with a detection within :data:`SUPPORT_PX` of each (the labelling one included).
    """
    cams = cameras.cameras
    ca = cams[ci]
    c_a, r_a = ca.center, _rays(ca, np.asarray(uv, float)[None])[0]
    found = []
    for cb, cam in enumerate(cams):
        D = dets[cb]
        if cb == ci or D is None or not len(D):
            continue
        t, s = _closest_on_ray(c_a, r_a, cam.center, _rays(cam, D))
        X = c_a + t[:, None] * r_a
        ok = (t > depth_range[0]) & (t < depth_range[1]) & (s > 0)
        ok &= np.hypot(*(cam.project(X) - D).T) < EPIPOLAR_PX
        found.append(X[ok])
    X = np.concatenate(found) if found else np.empty((0, 3))
    if not len(X):
        return X, np.zeros(0, int)
    support = 1 + sum((_nearest_px(cam, X, dets[cb]) < SUPPORT_PX).astype(int)
                      for cb, cam in enumerate(cams) if cb != ci)
    order = np.argsort(-support, kind="stable")
    X, support = X[order], support[order]
    keep = []
    for k in range(len(X)):
        if all(np.linalg.norm(X[k] - X[q]) >= MERGE_M for q in keep):
            keep.append(k)
    return X[keep], support[keep]


def choose_along_chains(options: list[list[tuple[np.ndarray, float]]], chains: list[np.ndarray],
                        spacing: float) -> dict[int, np.ndarray]:
    """Pick one option (or none) per point, jointly along each chain (Viterbi).

    Parameters
    ----------
    options : list
        Per point, its candidate (X (3,), unary cost) pairs; an empty list means the point
        stays unknown. A point already known has one option of cost :data:`KNOWN`, so it is
        always taken.
    chains : list of (J,) int arrays
        Point indices of each strand, root to tip.
    spacing : float

    Returns
    -------
    dict
        Point -> chosen position, for points with proposals that were chosen.
    """
    chosen: dict[int, np.ndarray] = {}
    for chain in chains:
        # states per stripe: index 0 = none, 1.. = options
        states = [[None] + [o[0] for o in options[p]] for p in chain]
        unary = [np.array([0.0] + [o[1] for o in options[p]]) for p in chain]
        cost = unary[0].copy()
        back = []
        for j in range(1, len(chain)):
            A, B = states[j - 1], states[j]
            pair = np.zeros((len(A), len(B)))
            for a in range(1, len(A)):
                for b in range(1, len(B)):
                    L = np.linalg.norm(A[a] - B[b])
                    pair[a, b] = _FIT if abs(L - spacing) <= CHAIN_TOLERANCE * spacing else _MISFIT
            tot = cost[:, None] + pair
            back.append(tot.argmin(axis=0))
            cost = tot.min(axis=0) + unary[j]
        k = int(cost.argmin())
        picks = [k]
        for bp in reversed(back):
            k = int(bp[k])
            picks.append(k)
        for j, k in enumerate(reversed(picks)):
            if k > 0:
                chosen[int(chain[j])] = states[j][k]
    return chosen


def place_single_labels(X: np.ndarray, seed_obs: np.ndarray, cameras, dets: dict, dye: np.ndarray,
                        chains: list[np.ndarray], spacing: float) -> np.ndarray:
    """Positions for the unknown points of `X` that have exactly one label.

    Parameters
    ----------
    X : (M, 3) array
        Positions known so far (NaN rows unknown).
    seed_obs : (C, M, 2) array
        The labels (NaN where none).
    cameras : CameraGroup
    dets : dict
        (camera index, dye) -> (K, 2) detections of that frame.
    dye : (M,) array of str
    chains : list of int arrays
        Each strand's points, root to tip.
    spacing : float

    Returns
    -------
    (M, 3) array
        `X` with the chosen proposals filled in.
    """
    has = np.isfinite(seed_obs).all(axis=-1)
    known = np.isfinite(X).all(axis=1)
    single = (has.sum(axis=0) == 1) & ~known
    if not single.any():
        return X
    cams = cameras.cameras
    # detections explained by a known point, or labelled by the user, are not proposed again
    free = {}
    for (ci, d), D in dets.items():
        taken = np.zeros(len(D), bool)
        kd = known & (dye == d)
        if kd.any():
            taken |= np.hypot(*(D[:, None, :] - cams[ci].project(X[kd])[None]).transpose(2, 0, 1)).min(axis=1) \
                < SUPPORT_PX
        ld = has[ci] & (dye == d) & ~known
        if ld.any():
            taken |= np.hypot(*(D[:, None, :] - seed_obs[ci, ld][None]).transpose(2, 0, 1)).min(axis=1) < 0.5
        free[ci, d] = D[~taken]
    options: list[list] = [[] for _ in range(len(X))]
    for m in np.flatnonzero(known):
        options[m] = [(X[m], KNOWN)]
    for m in np.flatnonzero(single):
        ci = int(np.flatnonzero(has[:, m])[0])
        depth = np.linalg.norm(X[known] - cams[ci].center, axis=1)
        rng = (depth.min() - 0.3, depth.max() + 0.3) if len(depth) else (0.05, 20.0)
        P, support = proposals(cameras, ci, seed_obs[ci, m], [free.get((c, dye[m])) for c in range(len(cams))], rng)
        options[m] = [(p, -float(s)) for p, s in zip(P, support) if s >= 2]
    out = X.copy()
    for m, p in choose_along_chains(options, chains, spacing).items():
        if single[m]:
            out[m] = p
    return out
