"""Naming, in the first frame, the points the user did not label in two cameras.

Two jobs are private engines of :class:`hairlab.track.MultiviewTracker`:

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

The third, :func:`propose_chain`, is the engine of :func:`hairlab.labels.propose_strand`
(one click names a whole strand in every camera, while the user names points): depths
on the clicked ray where other cameras' detections meet it (:func:`_ray_options`); the
strand's other stripes outwards from there, where two cameras' detections of their dye
meet within reach of the neighbouring stripe (:func:`chain_candidates`); one point or
none per stripe, chosen along the strand by spacing and smoothness (:func:`chain_path`);
and per camera the detection within :data:`NAME_PX` of where the other cameras put each
point. It works on all cameras at once (:class:`_Rig`, :class:`_Dets`), to answer a click
within a few tens of milliseconds.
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


# ---------------------------------------------------------------------------
# one click names a whole strand (the engine of hairlab.labels.propose_strand)

#: a chain neighbour lies within [NEAR, REACH] spacings (across a skipped stripe: [2 NEAR, 1 + REACH])
NEAR, REACH = 0.6, 1.4
#: a stripe seen by fewer than two cameras may be skipped, and the chain go on past it
MAX_GAP = 2
#: a camera names a stripe with the detection within this many pixels of where the other cameras put it
NAME_PX = 1.5
#: ... and only when at least this many cameras name it (the given names included)
MIN_NAMES = 2
#: a detection that failed NAME_PX against all others passes against the ones that passed within this
RECHECK_PX = 1.0
#: names of one stripe in two cameras fix its point when they agree within this many pixels
KNOWN_PX = 5.0
#: options kept per stripe, best first (the chain search is cubic in them)
MAX_OPTIONS = 16
#: ... and depths kept on the ray of a stripe named in one camera
MAX_RAY_OPTIONS = 8
#: extra cost of a depth on a name's ray behind a stripe of the same dye that three cameras see
HIDDEN_COST = 3.0
#: cost of a chain segment that misses the spacing by dev: FIT + SPACING_W (dev / (0.15 spacing))^2
SPACING_W = 2.0
#: cost of a turn between two segments: TURN_W (1 - cos angle); strands bend, they do not zigzag
TURN_W = 4.0
#: reward of a point seen by 0, 1, 2, 3, 4+ cameras: two cameras meet by chance, three rarely
SUPPORT_REWARD = np.array([0.0, 0.0, 1.0, 2.5, 3.0])


class _Rig:
    """The cameras' geometry as stacked arrays: one numpy call projects into all of them."""

    def __init__(self, cameras):
        from .camera import dlt_blocks

        cams = cameras.cameras
        self.cameras = cameras
        self.R = np.stack([c.rotation_matrix for c in cams])
        self.t = np.stack([c.tvec for c in cams])
        self.K = np.stack([c.matrix for c in cams])
        self.centre = -np.einsum("cji,cj->ci", self.R, self.t)
        self.size = np.array([c.size for c in cams], float)
        self.blocks = dlt_blocks(np.concatenate([self.R, self.t[..., None]], axis=2))

    def __len__(self):
        return len(self.R)

    def project(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C, N, 2) distorted pixels of X (N, 3) in every camera, and (C, N) depths."""
        Xc = np.einsum("cij,nj->cni", self.R, X) + self.t[:, None]
        z = Xc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = [c.pixels(Xc[i, :, 0] / z[i], Xc[i, :, 1] / z[i]) for i, c in enumerate(self.cameras.cameras)]
        return (np.stack(uv) if uv else np.empty((0, len(X), 2))), z

    def inside(self, p: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(C, N) bool: projections `p` (C, N, 2) in front of the camera and inside its image."""
        W, H = self.size[:, 0, None], self.size[:, 1, None]
        with np.errstate(invalid="ignore"):
            return (z > 0) & (p[..., 0] >= -0.5) & (p[..., 0] <= W - 0.5) & (p[..., 1] >= -0.5) & (p[..., 1] <= H - 0.5)


class _Dets:
    """Every camera's detections of one dye, padded to (C, K): pixels, normalised points, rays, free."""

    def __init__(self, rig: _Rig, px: list, free: list):
        C = len(rig)
        K = max([len(p) for p in px] + [1])
        self.px = np.full((C, K, 2), np.nan)
        self.norm = np.zeros((C, K, 2))
        self.valid = np.zeros((C, K), bool)
        self.free = np.zeros((C, K), bool)
        for c in range(C):
            n = len(px[c])
            if n:
                self.px[c, :n] = px[c]
                self.norm[c, :n] = rig.cameras.cameras[c].undistort_points(px[c])
                self.valid[c, :n] = True
                self.free[c, :n] = free[c]
        self.px_far = np.where(self.valid[..., None], self.px, 1e9)
        self.px_free = np.where(self.free[..., None], self.px, 1e9)
        d = np.concatenate([self.norm, np.ones((C, K, 1))], axis=2) @ rig.R  # (C, K, 3) world directions
        self.rays = d / np.linalg.norm(d, axis=2, keepdims=True)


def _sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(N, M) squared distances between the rows of A (N, 3) and B (M, 3), by one matrix product."""
    return np.maximum((A * A).sum(axis=1)[:, None] - 2.0 * A @ B.T + (B * B).sum(axis=1)[None], 0.0)


def _nearest(rig: _Rig, X: np.ndarray, D: _Dets, *, free_only: bool = False):
    """Per camera, the detection nearest each projection of X within SUPPORT_PX.

    Returns
    -------
    index : (C, N) int array
        -1 where none (or X behind the camera).
    dist : (C, N) array
        Its pixel distance (inf where none).
    """
    p, z = rig.project(X)
    Q = D.px_free if free_only else D.px_far  # detections left out sit far away
    d2 = (p[:, :, None, 0] - Q[:, None, :, 0]) ** 2 + (p[:, :, None, 1] - Q[:, None, :, 1]) ** 2  # (C, N, K)
    k = d2.argmin(axis=2)
    dk = np.sqrt(np.take_along_axis(d2, k[..., None], axis=2)[..., 0])
    ok = (dk < SUPPORT_PX) & (z > 0)
    return np.where(ok, k, -1), np.where(ok, dk, np.inf)


def _triangulate(rig: _Rig, norm: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(N, 3) DLT of the used views of `norm` (C, N, 2) normalised points; NaN with fewer than two."""
    from .camera import dlt_solve

    return dlt_solve(np.where(use[..., None], norm, 0.0), rig.blocks, use)


def _gather(a: np.ndarray, index: np.ndarray) -> np.ndarray:
    """(C, N, ...) rows `index` (C, N) of `a` (C, K, ...) (row 0 where index is -1)."""
    return np.take_along_axis(a, np.maximum(index, 0).reshape(index.shape + (1,) * (a.ndim - 2)), axis=1)


def _refine(rig: _Rig, X: np.ndarray, index: np.ndarray, D: _Dets) -> np.ndarray:
    """`X` triangulated again from its detections `index` (C, N), a view that disagrees (> SUPPORT_PX) dropped."""
    return _refine_with(rig, X, index, D, np.zeros((*index.shape, 2)), np.zeros(index.shape, bool))


def _unary(support: np.ndarray, residual: np.ndarray) -> np.ndarray:
    # a camera more than three adds little: many strands hang where every camera sees them
    s = np.minimum(np.asarray(support, int), len(SUPPORT_REWARD) - 1)
    return -SUPPORT_REWARD[s] + 0.2 * np.asarray(residual, float) / SUPPORT_PX


def _scored(rig: _Rig, X: np.ndarray, D: _Dets):
    """Detections (C, N), support (cameras with one within SUPPORT_PX) and mean residual of each of X."""
    index, dist = _nearest(rig, X, D)
    hit = index >= 0
    support = hit.sum(axis=0)
    residual = np.where(hit, dist, 0.0).sum(axis=0) / np.maximum(support, 1)
    return index, support, residual


def chain_candidates(rig: _Rig, D: _Dets, centres: np.ndarray, radius):
    """3D stripes of one dye within `radius` of `centres`: two cameras' free detections that meet.

    Every two cameras intersect the rays of their free detections that pass within
    `radius` of a centre; an intersection stands when both detections lie within
    :data:`EPIPOLAR_PX` of its projections. Intersections that every camera sees as the
    same detections (within :data:`SUPPORT_PX`) are one point, triangulated again from all
    of them; points closer than :data:`MERGE_M` are one (the best supported kept).

    Parameters
    ----------
    rig : _Rig
    D : _Dets
        The dye's detections.
    centres : (M, 3) array
    radius : float or (M,) array

    Returns
    -------
    X : (K, 3) array
        Best supported first.
    support : (K,) int array
        Cameras with a detection (free or not: a stripe may hide behind a named one) within
        SUPPORT_PX of each.
    residual : (K,) array
        Mean pixel distance of those detections.
    """
    nothing = np.empty((0, 3)), np.zeros(0, int), np.zeros(0)
    radius = np.broadcast_to(np.asarray(radius, float), (len(centres),))
    cam, k = np.nonzero(D.free)
    R, O = D.rays[cam, k], rig.centre[cam]
    # distance of each ray to each centre, by |v|^2 - (v.r)^2 (v from the camera centre to the centre)
    t = R @ centres.T - (R * O).sum(axis=1)[:, None]  # (Q, M)
    vv = _sqdist(O, centres)
    near = ((vv - t**2 <= radius**2) & (t > 0)).any(axis=1)
    cam, k, R, O = cam[near], k[near], R[near], O[near]
    # closest points of every two rays of different cameras, all pairs at once
    ia, ib = np.triu_indices(len(cam), 1)
    keep = cam[ia] != cam[ib]
    ia, ib = ia[keep], ib[keep]
    if not len(ia):
        return nothing
    w0 = O[ia] - O[ib]
    Bm = (R[ia] * R[ib]).sum(axis=1)
    Dm, Em = (R[ia] * w0).sum(axis=1), (R[ib] * w0).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = 1.0 - Bm**2
        ta = (Bm * Em - Dm) / den
        tb = (Em - Bm * Dm) / den
    X = 0.5 * (O[ia] + ta[:, None] * R[ia] + O[ib] + tb[:, None] * R[ib])
    ok = (ta > 0) & (tb > 0) & (_sqdist(X, centres) <= radius**2).any(axis=1)
    X, ia, ib = X[ok], ia[ok], ib[ok]
    if not len(X):
        return nothing
    p, _ = rig.project(X)
    n = np.arange(len(X))
    ok = (np.hypot(*(p[cam[ia], n] - D.px[cam[ia], k[ia]]).T) < EPIPOLAR_PX) \
        & (np.hypot(*(p[cam[ib], n] - D.px[cam[ib], k[ib]]).T) < EPIPOLAR_PX)
    X = X[ok]
    if not len(X):
        return nothing
    # the pairs of cameras that see one stripe all find it: one of each few millimetres is enough
    _, first = np.unique(np.floor(X / (0.4 * MERGE_M)).astype(np.int64), axis=0, return_index=True)
    X = X[first]
    index, _, _ = _scored(rig, X, D)
    _, first = np.unique(index.T, axis=0, return_index=True)  # the same detections everywhere: one point
    X = _refine(rig, X[first], index[:, first], D)
    _, support, residual = _scored(rig, X, D)
    keep = support >= 2
    X, support, residual = X[keep], support[keep], residual[keep]
    return _strongest_apart(X, support, residual)


def _strongest_apart(X: np.ndarray, support: np.ndarray, residual: np.ndarray):
    """Candidates strongest first (support, then residual), none within :data:`MERGE_M` of a stronger one."""
    order = np.lexsort((residual, -support))
    X, support, residual = X[order], support[order], residual[order]
    close = np.linalg.norm(X[:, None] - X[None], axis=2) < MERGE_M
    gone = np.zeros(len(X), bool)
    keep = []
    for q in range(len(X)):
        if not gone[q]:
            keep.append(q)
            gone |= close[q]
    return X[keep], support[keep], residual[keep]


def _pair_cost(PA: np.ndarray, PB: np.ndarray, gap: int, spacing: float) -> np.ndarray:
    """(A, B) cost of the segment from each option of stripe i to each of stripe i + `gap`; inf off the gate."""
    d = np.linalg.norm(PA[:, None] - PB[None], axis=2)
    lo, hi = (NEAR * spacing, REACH * spacing) if gap == 1 else (2 * NEAR * spacing, (gap - 1 + REACH) * spacing)
    # across a skipped stripe the chord is a little shorter than the strand, and the stripe's reward is lost
    dev = np.abs(d - gap * spacing) / (0.15 * gap * spacing)
    return np.where((d >= lo) & (d <= hi), _FIT + SPACING_W * dev**2, np.inf)


def _turn_cost(PH: np.ndarray, PI: np.ndarray, PJ: np.ndarray) -> np.ndarray:
    """(H, I, J) cost of the turn at each option of stripe i between segments from h and to j."""
    u = PI[None, :, None] - PH[:, None, None]
    v = PJ[None, None, :] - PI[None, :, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return TURN_W * (1.0 - np.nan_to_num(cos, nan=1.0))


def chain_path(options: list[tuple[np.ndarray, np.ndarray]], forced: set[int], spacing: float,
               max_gap: int = MAX_GAP) -> list[int]:
    """The best chain through the stripes' options: one option (or none) per stripe.

    Dynamic programming over segments (second order, so that a turn costs): a chain is
    a run of chosen options, each at its unary cost, neighbours joined by
    :func:`_pair_cost` (at most `max_gap` stripes apart, the ones between left out) and
    every bend by :func:`_turn_cost`. It must take an option at every stripe of `forced`
    that has options (the user's names): it neither starts after one, ends before one,
    nor jumps over one.

    Parameters
    ----------
    options : list of (X (K_j, 3), cost (K_j,)) per stripe
    forced : set of int
    spacing : float
    max_gap : int

    Returns
    -------
    list of int
        Per stripe, the option chosen, -1 for none (all -1 when no chain takes every forced stripe).
    """
    J = len(options)
    forced = {j for j in forced if len(options[j][1])}
    first = min(forced) if forced else J
    last = max(forced) if forced else -1
    # S[j][g]: (K_{j-g}, K_j) best cost of a chain ending with the segment from option a of stripe j - g
    # to option b of stripe j (g = 0: the chain starts at b, shape (1, K_j)); B[j][g]: where it came from
    S: list[dict] = [{} for _ in range(J)]
    B: list[dict] = [{} for _ in range(J)]
    for j in range(J):
        P, u = options[j]
        if not len(u):
            continue
        if j <= first:
            S[j][0] = u[None].copy()
        for g in range(1, max_gap + 1):
            i = j - g
            if i < 0 or any(m in forced for m in range(i + 1, j)):
                break
            if not S[i]:
                continue
            Pi = options[i][0]
            pair = _pair_cost(Pi, P, g, spacing) + u[None]
            best = np.full((len(Pi), len(P)), np.inf)
            src_g = np.zeros(best.shape, int)
            src_c = np.zeros(best.shape, int)
            for gp, Sp in S[i].items():
                if gp == 0:
                    tot = Sp[0][:, None] + np.zeros((1, len(P)))
                    c = np.zeros(best.shape, int)
                else:
                    tot3 = Sp[:, :, None] + _turn_cost(options[i - gp][0], Pi, P)
                    c = tot3.argmin(axis=0)
                    tot = np.take_along_axis(tot3, c[None], axis=0)[0]
                better = tot < best
                best = np.where(better, tot, best)
                src_g = np.where(better, gp, src_g)
                src_c = np.where(better, c, src_c)
            S[j][g] = best + pair
            B[j][g] = (src_g, src_c)
    end = None
    for j in range(max(last, 0), J):
        for g, Sg in S[j].items():
            a, b = np.unravel_index(int(Sg.argmin()), Sg.shape)
            if np.isfinite(Sg[a, b]) and (end is None or Sg[a, b] < end[0]):
                end = (Sg[a, b], j, g, int(a), int(b))
    picks = [-1] * J
    if end is None:
        return picks
    _, j, g, a, b = end
    while True:
        picks[j] = b
        if g == 0:
            break
        gp, c = int(B[j][g][0][a, b]), int(B[j][g][1][a, b])
        j, g, a, b = j - g, gp, c, a
    if any(picks[m] < 0 for m in forced):
        return [-1] * J
    return picks


def propose_chain(cameras, dyes: list[str], obs: np.ndarray, every: dict, taken: dict, spacing: float,
                  clicked: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every stripe of one strand in 3D and in every camera, from the names given so far.

    Stripes named in two cameras are triangulated; a stripe named in one sits on its ray
    where other cameras' free detections of its dye meet it (:func:`proposals`); the
    other stripes are found near those (:func:`chain_candidates`), and one candidate or
    none per stripe chosen along the strand (:func:`chain_path`). Each chosen point,
    triangulated again from the detections that see it, names in every camera the free
    detection of its dye within :data:`SUPPORT_PX` of its projection (in the image, in
    front of the camera).

    Parameters
    ----------
    cameras : CameraGroup
    dyes : list of str
        The strand's dyes, root to tip (J stripes).
    obs : (C, J, 2) array
        The names given (NaN where none).
    every : dict
        (camera index, dye) -> (K, 2) detections of the frame.
    taken : dict
        (camera index, dye) -> (K,) bool: explained by another point's name (not proposed).
    spacing : float
    clicked : int
        The stripe just named.

    Returns
    -------
    X : (J, 3) array
        NaN where the chain has no point.
    names : (C, J, 2) array
        The given names, and the proposed detections (NaN where none).
    residual : (C, J) array
        Pixels from each proposed detection to the point as the other cameras place it (NaN where
        none proposed).
    """
    rig = _Rig(cameras)
    C, J = len(rig), len(dyes)
    empty2 = np.empty((0, 2))
    dets = {d: _Dets(rig, [every.get((c, d), empty2) for c in range(C)],
                     [~taken[c, d] if (c, d) in taken else np.zeros(0, bool) for c in range(C)]) for d in set(dyes)}
    has = np.isfinite(obs).all(axis=-1)  # (C, J)
    names = np.where(has[..., None], obs, np.nan)
    norm_obs = np.zeros((C, J, 2))
    for c in range(C):
        if has[c].any():
            norm_obs[c, has[c]] = cameras.cameras[c].undistort_points(obs[c, has[c]])
    none = (np.empty((0, 3)), np.empty(0))
    options: list[tuple[np.ndarray, np.ndarray]] = [none] * J
    two = np.flatnonzero(has.sum(axis=0) >= 2)
    if len(two):
        Y = _triangulate(rig, norm_obs[:, two], has[:, two])
        p, z = rig.project(np.nan_to_num(Y))
        err = np.where(has[:, two], np.hypot(*(p - obs[:, two]).transpose(2, 0, 1)), 0.0)
        for q, (j, y) in enumerate(zip(two, Y)):
            # names that disagree (a slip of the mouse) fix nothing; they are kept as given all the same
            if np.isfinite(y).all() and err[:, q].max() < KNOWN_PX and (z[has[:, j], q] > 0).all():
                options[j] = (y[None], np.array([KNOWN]))
    for j in np.flatnonzero(has.sum(axis=0) == 1):
        ci = int(np.flatnonzero(has[:, j])[0])
        P, sup, res = _ray_options(rig, dets[dyes[j]], ci, norm_obs[ci, j])
        u = _unary(sup, res)
        # the name is of what the camera sees: a stripe of the dye behind a well-seen one on the ray is hidden
        depth = np.linalg.norm(P - rig.centre[ci], axis=1)
        front = depth[sup >= 3].min() if (sup >= 3).any() else np.inf
        u = u + np.where(depth > front + MERGE_M, HIDDEN_COST, 0.0)
        order = np.argsort(u, kind="stable")[:MAX_RAY_OPTIONS]
        order = order[sup[order] >= 2]
        options[j] = (P[order], u[order])
    anchors = [j for j in range(J) if len(options[j][1])]
    if not anchors:
        return np.full((J, 3), np.nan), names, np.full((C, J), np.nan)
    # outwards from the names: a stripe's candidates lie within reach of its neighbours' options
    for j in sorted((j for j in range(J) if not has[:, j].any()), key=lambda j: min(abs(j - a) for a in anchors)):
        centres, lo, hi = [], [], []
        # the nearest neighbours with options (one stripe away; two if none has)
        around = [i for i in (j - 1, j + 1) if 0 <= i < J and len(options[i][1])] \
            or [i for i in (j - 2, j + 2) if 0 <= i < J and len(options[i][1])]
        for i in around:
            g = abs(i - j)
            centres.append(options[i][0])
            lo.append(np.full(len(options[i][1]), (NEAR if g == 1 else 2 * NEAR) * spacing))
            hi.append(np.full(len(options[i][1]), (REACH if g == 1 else g - 1 + REACH) * spacing))
        if not centres:
            continue
        centres, lo, hi = np.concatenate(centres), np.concatenate(lo), np.concatenate(hi)
        P, sup, res = chain_candidates(rig, dets[dyes[j]], centres, hi)
        d = np.linalg.norm(P[:, None] - centres[None], axis=2)
        near = ((d >= lo) & (d <= hi)).any(axis=1)
        u = _unary(sup[near], res[near])
        order = np.argsort(u, kind="stable")[:MAX_OPTIONS]
        options[j] = (P[near][order], u[order])
    forced = {j for j in range(J) if has[:, j].any() and len(options[j][1])}
    picks = chain_path(options, forced, spacing)
    if all(k < 0 for k in picks):  # the names disagree with each other: follow the click alone
        picks = chain_path(options, {clicked}, spacing)
    X = np.full((J, 3), np.nan)
    for j, k in enumerate(picks):
        if k >= 0:
            X[j] = options[j][0][k]
    resid = np.full((C, J), np.nan)
    used: dict = {}  # (camera, dye, detection) -> (stripe, residual): one detection names one stripe
    for d in sorted({dyes[j] for j in range(J) if np.isfinite(X[j]).all()}):
        js = np.array([j for j in range(J) if dyes[j] == d and np.isfinite(X[j]).all()])
        D = dets[d]
        index, _ = _nearest(rig, X[js], D, free_only=True)  # (C, n)
        index = np.where(has[:, js], -1, index)
        # triangulated again from the free detections that see it and the names given
        X[js] = _refine_with(rig, X[js], index, D, norm_obs[:, js], has[:, js])
        index, _ = _nearest(rig, X[js], D, free_only=True)
        index = np.where(has[:, js], -1, index)
        # each camera's detection against the point as the other cameras see it: a detection biased by
        # an occluding strand, or another stripe where this one hides, does not pull the point to itself;
        # then again against the detections that passed, so that a biased one does not fail the rest
        r1, _ = _left_out(rig, X[js], index, D, norm_obs[:, js], has[:, js])
        r, inside = _left_out(rig, X[js], np.where(r1 < NAME_PX, index, -1), D, norm_obs[:, js], has[:, js],
                              test=index)
        r = np.where((r1 < NAME_PX) | (r < RECHECK_PX), r, np.inf)  # a second chance needs a close fit
        for q, j in enumerate(js):
            for c in np.flatnonzero(index[:, q] >= 0):
                k = int(index[c, q])
                if not inside[c, q] or r[c, q] >= NAME_PX:
                    continue
                prev = used.get((c, d, k))
                if prev is not None:
                    if prev[1] <= r[c, q]:
                        continue
                    names[c, prev[0]] = np.nan
                    resid[c, prev[0]] = np.nan
                used[c, d, k] = (j, r[c, q])
                names[c, j] = D.px[c, k]
                resid[c, j] = r[c, q]
    # two cameras' rays always meet somewhere: a point named by fewer than MIN_NAMES is not believed
    weak = np.isfinite(names).all(axis=-1).sum(axis=0) < MIN_NAMES
    names[:, weak] = np.where(has[:, weak, None], obs[:, weak], np.nan)
    resid[:, weak] = np.nan
    return X, names, resid


def _left_out(rig: _Rig, X, index, D: _Dets, norm_obs, has_obs, test=None):
    """Pixel distance (C, N) of each camera's detection `test` (default `index`, (C, N)) from X as
    triangulated without that camera (from `index` and the given names), and whether X is in its image."""
    C, n = index.shape
    test = index if test is None else test
    loo = np.repeat(index, C, axis=1)  # (C, n * C): point q * C + c leaves camera c out
    eye = np.tile(np.eye(C, dtype=bool), (1, n))
    loo[eye] = -1
    Y = _refine_with(rig, np.repeat(X, C, axis=0), loo, D, np.repeat(norm_obs, C, axis=1),
                     np.repeat(has_obs, C, axis=1) & ~eye)
    p, z = rig.project(Y)  # (C, n * C, 2)
    own = np.arange(n)[None] * C + np.arange(C)[:, None]  # (C, n): the column leaving camera c out
    p = np.take_along_axis(p, own[..., None], axis=1)
    z = np.take_along_axis(z, own, axis=1)
    r = np.where(test >= 0, np.hypot(*(_gather(D.px, test) - p).transpose(2, 0, 1)), np.inf)
    return np.nan_to_num(r, nan=np.inf), rig.inside(p, z)


def _refine_with(rig: _Rig, X, index, D: _Dets, norm_obs, has_obs):
    """:func:`_refine` with the given names `norm_obs` (C, N, 2), where `has_obs`, as views too."""
    use = (index >= 0) | has_obs
    norm = np.where(has_obs[..., None], norm_obs, _gather(D.norm, index))
    px_ok = index >= 0
    Y = _triangulate(rig, norm, use)
    good = np.isfinite(Y).all(axis=1)
    # a view that disagrees with the others is dropped (not a given name: the user is right)
    p, _ = rig.project(np.where(good[:, None], Y, 0.0))
    err = np.where(px_ok, np.hypot(*(p - _gather(D.px, index)).transpose(2, 0, 1)), 0.0)
    use2 = use & (err < SUPPORT_PX) & good[None]
    redo = good & (use2 != use).any(axis=0) & (use2.sum(axis=0) >= 2)
    if redo.any():
        Y[redo] = _triangulate(rig, norm[:, redo], use2[:, redo])
    bad = ~np.isfinite(Y).all(axis=1)
    Y[bad] = X[bad]
    return Y


def _ray_options(rig: _Rig, D: _Dets, ci: int, norm: np.ndarray):
    """Depths on the ray of camera `ci` through `norm` (normalised) where other cameras' free detections meet it.

    Like :func:`proposals`, all cameras at once: a detection whose ray passes the ray
    proposes the closest point, kept when it projects within :data:`EPIPOLAR_PX` of the
    detection; then support and residual as in :func:`chain_candidates`.
    """
    nothing = np.empty((0, 3)), np.zeros(0, int), np.zeros(0)
    d = np.r_[norm, 1.0] @ rig.R[ci]
    r_a, c_a = d / np.linalg.norm(d), rig.centre[ci]
    cam, k = np.nonzero(D.free)
    keep = cam != ci
    cam, k = cam[keep], k[keep]
    if not len(cam):
        return nothing
    R, O = D.rays[cam, k], rig.centre[cam]
    w0 = c_a - O
    B = R @ r_a
    Dm, Em = w0 @ r_a, (R * w0).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = 1.0 - B**2
        t = (B * Em - Dm) / den
        s = (Em - B * Dm) / den
    X = c_a + t[:, None] * r_a
    ok = (t > 0.05) & (t < 20.0) & (s > 0)
    X, cam, k = X[ok], cam[ok], k[ok]
    if not len(X):
        return nothing
    p, _ = rig.project(X)
    X = X[np.hypot(*(p[cam, np.arange(len(X))] - D.px[cam, k]).T) < EPIPOLAR_PX]
    if not len(X):
        return nothing
    # where the other cameras' detections put the point, it must project onto the name: a depth where
    # the ray merely passes another stripe of the dye (a centimetre off) is not one
    index, _ = _nearest(rig, X, D)
    index[ci] = -1
    others = (index >= 0).sum(axis=0) >= 2
    if others.any():
        Y = _refine(rig, X[others], index[:, others], D)
        q, _ = rig.project(Y)
        name = rig.project(c_a[None] + r_a[None])[0][ci, 0]
        fits = np.ones(len(X), bool)
        fits[others] = np.hypot(*(q[ci] - name).T) < SUPPORT_PX
        X = X[fits]
        if not len(X):
            return nothing
    _, support, residual = _scored(rig, X, D)
    support = support + (_nearest(rig, X, D)[0][ci] < 0)  # the naming camera sees it (maybe off its detections)
    return _strongest_apart(X, support, residual)


#: a stripe left unnamed in a camera is named by the free detection of its dye this close (px) to where
#: the chain's 3D point projects ...
FILL_PX = 3.5
#: ... or, without a 3D point, this share of the stripe spacing seen in that camera from where its named
#: neighbours put it
FILL_SHARE = 0.35
#: and only when the next detection of that dye is this many times farther (no doubt which one)
FILL_CLEAR = 1.6


def fill_names(cameras, dyes, names: np.ndarray, X: np.ndarray, every: dict, taken: dict) -> np.ndarray:
    """Name the stripes :func:`propose_chain` left unnamed where one detection clearly sits where they must be.

    The strict check of :func:`propose_chain` (every camera against the others) leaves a
    stripe unnamed whose centroid an occluding strand pulled off by a pixel or two. In
    the camera itself the stripe still has an obvious detection: where the chain's 3D
    point projects (within :data:`FILL_PX`), or, where the chain has no point, between or
    beyond its named neighbours in that camera (within :data:`FILL_SHARE` of their spacing);
    it is taken when no other free detection of the dye comes close (:data:`FILL_CLEAR`).

    Parameters
    ----------
    cameras : CameraGroup
    dyes : list of str
        The strand's dyes, root to tip (J).
    names : (C, J, 2) array
        Names so far (NaN where none).
    X : (J, 3) array
        The chain in 3D (NaN where it has no point).
    every, taken : dict
        (camera index, dye) -> detections (K, 2), and which of them other points explain (K,).

    Returns
    -------
    (C, J, 2) array
        `names` with the gaps that could be filled filled.
    """
    rig = _Rig(cameras)
    out = names.copy()
    C, J = out.shape[:2]
    ok = np.isfinite(X).all(axis=1)
    proj = np.full((C, J, 2), np.nan)
    if ok.any():
        p, z = rig.project(X[ok])
        proj[:, ok] = np.where(rig.inside(p, z)[..., None], p, np.nan)
    for _ in range(2):  # a stripe filled lets its neighbour be placed from it
        for c in range(C):
            for j in np.flatnonzero(~np.isfinite(out[c]).all(axis=1)):
                D = every.get((c, dyes[j]))
                if D is None or not len(D):
                    continue
                where, gate = proj[c, j], FILL_PX
                if not np.isfinite(where).all():
                    where, step = _between(out[c], j)
                    gate = FILL_SHARE * step
                if not (np.isfinite(where).all() and gate > 0):
                    continue
                used = out[c][np.isfinite(out[c]).all(axis=1)]
                free = ~taken.get((c, dyes[j]), np.zeros(len(D), bool)) & (min_distance(D, used) > 0.5)
                d = np.where(free, np.hypot(*(D - where).T), np.inf)
                k = np.argsort(d)[:2]
                second = d[k[1]] if len(k) > 1 else np.inf
                if d[k[0]] <= gate and second >= FILL_CLEAR * d[k[0]]:
                    out[c, j] = D[k[0]]
    return out


def _between(named: np.ndarray, j: int) -> tuple[np.ndarray, float]:
    """Where stripe `j` should be from its named neighbours in one camera ((J, 2), NaN unnamed), and their
    spacing there; NaN and 0 if they do not say."""
    J = len(named)
    have = np.isfinite(named).all(axis=1)

    def at(i):
        return named[i] if 0 <= i < J and have[i] else None

    for a, b, w in ((j - 1, j + 1, 0.5), (j - 1, j - 2, -1.0), (j + 1, j + 2, -1.0)):
        pa, pb = at(a), at(b)
        if pa is not None and pb is not None:
            step = np.hypot(*(pb - pa)) / abs(b - a)
            return pa + w * (pb - pa) if w > 0 else pa + (pa - pb), float(step)
    return np.full(2, np.nan), 0.0
