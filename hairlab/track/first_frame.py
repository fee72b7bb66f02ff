"""Naming, in the first frame, the points the user did not label in two cameras.

Two private engines of :class:`hairlab.track.MultiviewTracker`:

- :func:`place_single_labels`. A label in one camera fixes a ray, not a point. Every
  detection of the stripe's dye in another camera that lies near the ray's epipolar line
  proposes a depth on it; a proposal is believed as far as other cameras see a detection
  of that dye where it projects. Along each strand the proposals are then chosen
  together (Viterbi, :func:`_viterbi`): stripe j lies one spacing from stripe j - 1, so a
  proposal that fits its neighbours beats a lone one with a little more support.
  Detections already explained by points labelled in two cameras are not proposed again.
- :func:`discover_strands`. A strand nobody labelled (hidden from the labelled cameras) is
  found among the detections no named point explains: stripes that three cameras see,
  chained one spacing apart, whose dyes follow the strand's sequence and which lie between
  its neighbours in ``hair.strands`` (the strands in their order round the head).

One click naming a whole strand while the user names points is :mod:`.proposals`.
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


def _closest_on_rays(c_a, r_a, c_b, r_b):
    """Parameters (t, s), each (Ka, Kb), of the closest points c_a + t r_a and c_b + s r_b of every
    ray of camera a (`r_a` (Ka, 3) unit directions from centre `c_a`) and every ray of camera b."""
    w0 = c_a - c_b
    B = r_a @ r_b.T
    D, E = r_a @ w0, r_b @ w0
    with np.errstate(divide="ignore", invalid="ignore"):
        den = 1.0 - B**2
        t = (B * E[None] - D[:, None]) / den
        s = (E[None] - B * D[:, None]) / den
    return t, s


def min_distance(P: np.ndarray, Q: np.ndarray | None) -> np.ndarray:
    """(len(P),) distance from each row of `P` (N, 2) to the nearest row of `Q` (inf if `Q` is empty)."""
    if Q is None or not len(Q) or not len(P):
        return np.full(len(P), np.inf)
    return np.hypot(*(P[:, None, :] - Q[None, :, :]).transpose(2, 0, 1)).min(axis=1)


def _nearest_px(cam, X: np.ndarray, dets: np.ndarray | None) -> np.ndarray:
    """(K,) pixel distance from the projections of X (K, 3) to the nearest of `dets` (inf if none)."""
    d = min_distance(cam.project(X), dets)
    front = cam.world_to_camera(X)[:, 2] > 0 if len(X) else np.zeros(0, bool)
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
    residual : (K,) array
        Mean pixel distance of those detections (the labelling camera's excluded).
    """
    cams = cameras.cameras
    ca = cams[ci]
    c_a, r_a = ca.center, _rays(ca, np.asarray(uv, float)[None])[0]
    found = []
    for cb, cam in enumerate(cams):
        D = dets[cb]
        if cb == ci or D is None or not len(D):
            continue
        t, s = (v[0] for v in _closest_on_rays(c_a, r_a[None], cam.center, _rays(cam, D)))
        X = c_a + t[:, None] * r_a
        ok = (t > depth_range[0]) & (t < depth_range[1]) & (s > 0)
        ok &= np.hypot(*(cam.project(X) - D).T) < EPIPOLAR_PX
        found.append(X[ok])
    X = np.concatenate(found) if found else np.empty((0, 3))
    if not len(X):
        return X, np.zeros(0, int), np.zeros(0)
    near = np.stack([_nearest_px(cam, X, dets[cb]) for cb, cam in enumerate(cams) if cb != ci])
    hit = near < SUPPORT_PX
    support = 1 + hit.sum(axis=0)
    residual = np.where(hit, near, 0.0).sum(axis=0) / np.maximum(hit.sum(axis=0), 1)
    order = np.lexsort((residual, -support))
    X, support, residual = X[order], support[order], residual[order]
    keep = []
    for k in range(len(X)):
        if all(np.linalg.norm(X[k] - X[q]) >= MERGE_M for q in keep):
            keep.append(k)
    return X[keep], support[keep], residual[keep]


def _viterbi(options: list[list[tuple[np.ndarray, float]]], spacing: float) -> tuple[list[int], float]:
    """Best option per stripe of one chain (0 = none, k = options[j][k - 1]) and the path's cost.

    A stripe's option costs its unary cost; two chosen neighbours add a reward that falls
    from :data:`_FIT` at the exact spacing to 0 at :data:`CHAIN_TOLERANCE`, or a
    :data:`_MISFIT` penalty beyond it.
    """
    states = [[None] + [o[0] for o in opts] for opts in options]
    cost = np.array([0.0] + [o[1] for o in options[0]])
    back = []
    for j in range(1, len(options)):
        A, B = states[j - 1], states[j]
        pair = np.zeros((len(A), len(B)))
        if len(A) > 1 and len(B) > 1:
            PA, PB = np.array(A[1:]), np.array(B[1:])
            dev = np.abs(np.linalg.norm(PA[:, None] - PB[None], axis=2) - spacing) / (CHAIN_TOLERANCE * spacing)
            pair[1:, 1:] = np.where(dev <= 1.0, _FIT * (1.0 - dev**2), _MISFIT)
        tot = cost[:, None] + pair
        back.append(tot.argmin(axis=0))
        cost = tot.min(axis=0) + np.array([0.0] + [o[1] for o in options[j]])
    k = int(cost.argmin())
    total = float(cost[k])
    picks = [k]
    for bp in reversed(back):
        k = int(bp[k])
        picks.append(k)
    return picks[::-1], total


def choose_along_chains(options: list[list[tuple[np.ndarray, float]]], chains: list[np.ndarray],
                        spacing: float) -> dict[int, np.ndarray]:
    """Pick one option (or none) per point, jointly along each chain (Viterbi, :func:`_viterbi`).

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
        Point -> chosen position, for points with options that were chosen.
    """
    chosen: dict[int, np.ndarray] = {}
    for chain in chains:
        picks, _ = _viterbi([options[p] for p in chain], spacing)
        for p, k in zip(chain, picks):
            if k > 0:
                chosen[int(p)] = options[p][k - 1][0]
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
        taken = (min_distance(D, cams[ci].project(X[known & (dye == d)])) < SUPPORT_PX) \
            | (min_distance(D, seed_obs[ci, has[ci] & (dye == d) & ~known]) < 0.5)
        free[ci, d] = D[~taken]
    options: list[list] = [[] for _ in range(len(X))]
    for m in np.flatnonzero(known):
        options[m] = [(X[m], KNOWN)]
    for m in np.flatnonzero(single):
        ci = int(np.flatnonzero(has[:, m])[0])
        depth = np.linalg.norm(X[known] - cams[ci].center, axis=1)
        rng = (depth.min() - 0.3, depth.max() + 0.3) if len(depth) else (0.05, 20.0)
        P, support, residual = proposals(cameras, ci, seed_obs[ci, m],
                                         [free.get((c, dye[m])) for c in range(len(cams))], rng)
        # one camera's support outweighs any residual; among equals the closer fit wins
        options[m] = [(p, -float(s) + 0.2 * r / SUPPORT_PX) for p, s, r in zip(P, support, residual) if s >= 2]
    out = X.copy()
    for m, p in choose_along_chains(options, chains, spacing).items():
        if single[m]:
            out[m] = p
    return out


def _pair_candidates(cameras, free: dict, every: dict, dye: str, centre: np.ndarray, radius: float):
    """3D points of dye `dye` found by two cameras' `free` detections and seen by a third.

    Every pair of cameras proposes the closest points of the rays through its free
    detections that lie on each other's epipolar line; a proposal stands when at least
    three cameras have a detection of the dye where it projects (`every`: a stripe may
    hide behind another of its dye in one view, so that camera's detection is already
    explained). Proposals are taken strongest first, each claiming the free detections it
    uses, so one stripe is not found twice, nor a ghost made of two stripes.

    Returns
    -------
    X : (K, 3) array
    support : (K,) int array
        Cameras seeing each.
    """
    cams = cameras.cameras
    C = len(cams)
    dets = [free.get((c, dye)) for c in range(C)]
    alld = [every.get((c, dye)) for c in range(C)]
    rays = [(_rays(cams[c], d) if d is not None and len(d) else None) for c, d in enumerate(dets)]
    found = []
    for a in range(C):
        for b in range(a + 1, C):
            if rays[a] is None or rays[b] is None:
                continue
            ca, cb = cams[a].center, cams[b].center
            ra, rb = rays[a], rays[b]
            t, s = _closest_on_rays(ca, ra, cb, rb)
            X = 0.5 * ((ca + t[..., None] * ra[:, None]) + (cb + s[..., None] * rb[None]))
            ok = (t > 0) & (s > 0) & (np.linalg.norm(X - centre, axis=2) < radius)
            ia, ib = np.nonzero(ok)
            if not len(ia):
                continue
            X = X[ia, ib]
            err = np.maximum(np.hypot(*(cams[a].project(X) - dets[a][ia]).T),
                             np.hypot(*(cams[b].project(X) - dets[b][ib]).T))
            found.append(X[err < EPIPOLAR_PX])
    X = np.concatenate(found) if found else np.empty((0, 3))
    if not len(X):
        return X, np.zeros(0, int)
    support = (np.stack([_nearest_px(cams[c], X, alld[c]) for c in range(C)]) < SUPPORT_PX).sum(axis=0)
    keep = support >= 3
    X, support = X[keep], support[keep]
    order = np.argsort(-support, kind="stable")
    taken = [np.zeros(len(d) if d is not None else 0, bool) for d in dets]
    out, sup = [], []
    for k in order:
        claims = []
        for c in range(C):
            if dets[c] is None or not len(dets[c]) or cams[c].world_to_camera(X[k:k + 1])[0, 2] <= 0:
                continue
            d = np.hypot(*(dets[c] - cams[c].project(X[k:k + 1])[0]).T)
            d[taken[c]] = np.inf
            j = int(np.argmin(d))
            if d[j] < SUPPORT_PX:
                claims.append((c, j))
        if len(claims) >= 2:  # still two free views: not a ghost of stripes already found
            for c, j in claims:
                taken[c][j] = True
            out.append(X[k])
            sup.append(int(support[k]))
    return np.array(out).reshape(-1, 3), np.array(sup, int)


def _best_run(picks: list[int], opts, spacing: float) -> tuple[list[int], float]:
    """The best contiguous run of `picks` whose neighbours all fit the spacing; the rest set to none.

    Stripes of one dye recur along a strand, so a path can use one stripe twice (once as
    j, once as j + 3) in two runs that do not join; a strand is one run.
    """
    runs, cur = [], []
    for j, k in enumerate(picks):
        if k > 0 and cur and abs(np.linalg.norm(opts[j][k - 1][0] - opts[j - 1][picks[j - 1] - 1][0]) - spacing) \
                <= CHAIN_TOLERANCE * spacing:
            cur.append(j)
        else:
            if cur:
                runs.append(cur)
            cur = [j] if k > 0 else []
    if cur:
        runs.append(cur)
    best, best_cost = [], 0.0
    for run in runs:
        c = sum(opts[j][picks[j] - 1][1] for j in run)
        for j in run[1:]:
            dev = abs(np.linalg.norm(opts[j][picks[j] - 1][0] - opts[j - 1][picks[j - 1] - 1][0]) - spacing) \
                / (CHAIN_TOLERANCE * spacing)
            c += _FIT * (1.0 - dev**2)
        if c < best_cost:
            best, best_cost = run, c
    return [k if j in best else 0 for j, k in enumerate(picks)], best_cost


def discover_strands(X: np.ndarray, free: dict, every: dict, cameras, dye: np.ndarray, chains: list[np.ndarray],
                     missing: list[int], spacing: float, *, min_stripes: int = 3) -> dict[int, np.ndarray]:
    """Find strands nobody labelled: chains of unexplained stripes with their dye sequence.

    Stripes seen by at least three cameras are triangulated from the detections no named
    point explains (:func:`_pair_candidates`). A strand the user did not label is the chain
    of such stripes (stripe j one spacing from j - 1) whose dyes follow its sequence, and
    which lies where its place in ``hair.strands`` (the strands in order round the head)
    puts it: between the labelled strands before and after it in that list. Strands are
    taken best chain first; each stripe goes to one strand.

    Parameters
    ----------
    X : (M, 3) array
        Positions of the named points (NaN unknown).
    free : dict
        (camera index, dye) -> (K, 2) detections no named point explains.
    every : dict
        The same for all detections of the frame.
    cameras : CameraGroup
    dye : (M,) array of str
    chains : list of int arrays
        Every strand's points, root to tip, in the order of ``hair.strands``.
    missing : list of int
        Indices into `chains` of the strands to look for.
    spacing : float
    min_stripes : int
        A chain needs this many stripes.

    Returns
    -------
    dict
        Point -> position, for the points of strands found.
    """
    good = np.isfinite(X).all(axis=1)
    if not missing or good.sum() < 2:
        return {}
    centre = np.median(X[good], axis=0)
    radius = float(np.linalg.norm(X[good] - centre, axis=1).max()) + 4 * spacing
    cand = {d: _pair_candidates(cameras, free, every, d, centre, radius) for d in np.unique(dye[np.concatenate(
        [chains[i] for i in missing])])}
    used = {d: np.zeros(len(cand[d][0]), bool) for d in cand}
    known_strand = [good[ch].any() for ch in chains]

    def prior(i):
        """Where the neighbours in hair.strands put strand i's stripes: (J, 3), NaN where unknown."""
        before = [k for k in range(i - 1, -1, -1) if known_strand[k]]
        after = [k for k in range(i + 1, len(chains)) if known_strand[k]]
        J = len(chains[i])
        if not before or not after or any(len(chains[k]) != J for k in (before[0], after[0])):
            return np.full((J, 3), np.nan)
        a, b = before[0], after[0]
        w = (i - a) / (b - a)
        return (1 - w) * X[chains[a]] + w * X[chains[b]]

    out: dict[int, np.ndarray] = {}
    todo = list(missing)
    while todo:
        best = None
        for i in todo:
            pred = prior(i)
            opts = []
            for j, p in enumerate(chains[i]):
                P, sup = cand[dye[p]]
                free_k = np.flatnonzero(~used[dye[p]])
                off = np.linalg.norm(P[free_k] - pred[j], axis=1) / spacing if len(free_k) else np.zeros(0)
                prior_cost = np.where(np.isfinite(off), 0.5 * np.minimum(off, 4.0), 0.0)
                opts.append([(P[k], -float(sup[k]) + c) for k, c in zip(free_k, prior_cost)])
            picks, _ = _viterbi(opts, spacing)
            picks, cost = _best_run(picks, opts, spacing)
            if sum(k > 0 for k in picks) >= min_stripes and (best is None or cost < best[1]):
                best = (i, cost, picks, opts)
        if best is None:
            break
        i, _, picks, opts = best
        for j, (p, k) in enumerate(zip(chains[i], picks)):
            if k > 0:
                Pk = opts[j][k - 1][0]
                out[int(p)] = Pk
                P, _ = cand[dye[p]]
                used[dye[p]] |= np.linalg.norm(P - Pk, axis=1) < MERGE_M
        todo.remove(i)
    return out
