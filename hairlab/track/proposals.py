"""One click names a whole strand in every camera: the engine of :func:`hairlab.labels.propose_strand`.

:func:`propose_chain`: depths on the clicked ray where other cameras' detections meet it
(:func:`_ray_options`); the strand's other stripes outwards from there, where two
cameras' detections of their dye meet within reach of the neighbouring stripe
(:func:`chain_candidates`); one point or none per stripe, chosen along the strand by
spacing and smoothness (:func:`chain_path`); and per camera the detection within
:data:`NAME_PX` of where the other cameras put each point. It works on all cameras at
once (:class:`_Rig`, :class:`_Dets`), to answer a click within a few tens of
milliseconds. :func:`fill_names` names what the strict check left unnamed.
"""

from __future__ import annotations

import numpy as np

from .first_frame import _FIT, EPIPOLAR_PX, KNOWN, MERGE_M, SUPPORT_PX, min_distance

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
        from ..camera import dlt_blocks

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
    from ..camera import dlt_solve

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
    R, origins = D.rays[cam, k], rig.centre[cam]
    # distance of each ray to each centre, by |v|^2 - (v.r)^2 (v from the camera centre to the centre)
    t = R @ centres.T - (R * origins).sum(axis=1)[:, None]  # (Q, M)
    vv = _sqdist(origins, centres)
    near = ((vv - t**2 <= radius**2) & (t > 0)).any(axis=1)
    cam, k, R, origins = cam[near], k[near], R[near], origins[near]
    # closest points of every two rays of different cameras, all pairs at once
    ia, ib = np.triu_indices(len(cam), 1)
    keep = cam[ia] != cam[ib]
    ia, ib = ia[keep], ib[keep]
    if not len(ia):
        return nothing
    w0 = origins[ia] - origins[ib]
    Bm = (R[ia] * R[ib]).sum(axis=1)
    Dm, Em = (R[ia] * w0).sum(axis=1), (R[ib] * w0).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        den = 1.0 - Bm**2
        ta = (Bm * Em - Dm) / den
        tb = (Em - Bm * Dm) / den
    X = 0.5 * (origins[ia] + ta[:, None] * R[ia] + origins[ib] + tb[:, None] * R[ib])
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
    R, origins = D.rays[cam, k], rig.centre[cam]
    w0 = c_a - origins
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
