"""A strand's chain of stripes in 3D: how a lost point moves with its neighbours, when a chain is
broken, and swaps of same-dye runs between touching strands (used by :mod:`.multiview`)."""

from __future__ import annotations

import numpy as np


def _chain_neighbours(V: np.ndarray, chain_prev: np.ndarray, chain_next: np.ndarray):
    """Rows of `V` (M, 3) at each point's chain neighbours: j-1, j+1, j-2, j+2 (NaN where none)."""
    def at(idx):
        return np.where((idx >= 0)[:, None], V[np.where(idx >= 0, idx, 0)], np.nan)

    def second(nb):
        return np.where(nb >= 0, nb[np.where(nb >= 0, nb, 0)], -1)

    return at(chain_prev), at(chain_next), at(second(chain_prev)), at(second(chain_next))


def _chain_motion(moved: np.ndarray, chain_prev: np.ndarray, chain_next: np.ndarray) -> np.ndarray:
    """(M, 3) motion of each point predicted from its chain neighbours' motion `moved` (NaN if unknown).

    Inside the chain the mean of the two neighbours'; at an end (or next to a gap) the
    nearer neighbour's, extrapolated linearly from the one beyond it when that is known
    (a tip swings further than the stripe above it).
    """
    prev1, next1, prev2, next2 = _chain_neighbours(moved, chain_prev, chain_next)
    both = np.isfinite(prev1).all(1) & np.isfinite(next1).all(1)
    out = np.where(both[:, None], 0.5 * (prev1 + next1), np.nan)
    for near, far in ((prev1, prev2), (next1, next2)):
        ext = np.where(np.isfinite(far).all(1)[:, None], 2 * near - far, near)
        out = np.where(np.isnan(out) & np.isfinite(near).all(1)[:, None], ext, out)
    return out


def _chain_guess(X: np.ndarray, chain_prev: np.ndarray, chain_next: np.ndarray, spacing: float,
                 passes: int = 6) -> np.ndarray:
    """Where the strand puts each point whose position is unknown (NaN rows of `X`).

    Between two known neighbours: their midpoint. After two known stripes: one spacing
    further along their direction. Next to a single known stripe: one spacing below it
    (root side known) or above it (tip side known): hair hangs. Repeated so that guesses
    extend along the chain.
    """
    X = X.copy()
    for _ in range(passes):
        unknown = ~np.isfinite(X).all(axis=1)
        if not unknown.any():
            break

        p1, n1, p2, n2 = _chain_neighbours(X, chain_prev, chain_next)

        def ahead(a, b):  # one spacing beyond a, away from b
            d = a - b
            return a + spacing * d / np.linalg.norm(d, axis=1, keepdims=True)

        fin = lambda v: np.isfinite(v).all(axis=1)  # noqa: E731
        g = np.where((fin(p1) & fin(n1))[:, None], 0.5 * (p1 + n1), np.nan)
        for cand, ok in ((ahead(p1, p2), fin(p1) & fin(p2)), (ahead(n1, n2), fin(n1) & fin(n2)),
                         (p1 - [0.0, 0.0, spacing], fin(p1)), (n1 + [0.0, 0.0, spacing], fin(n1))):
            g = np.where((~fin(g) & ok)[:, None], cand, g)
        new = unknown & fin(g)
        if not new.any():
            break
        X[new] = g[new]
    return X


def _onto_label_rays(X: np.ndarray, seed_obs: np.ndarray, cameras) -> np.ndarray:
    """Move each point labelled in exactly one camera to the nearest point of that label's ray."""
    X = X.copy()
    has = np.isfinite(seed_obs).all(axis=-1)  # (C, M)
    one = has.sum(axis=0) == 1
    for ci, cam in enumerate(cameras.cameras):
        sel = one & has[ci] & np.isfinite(X).all(axis=1)
        if not sel.any():
            continue
        ray = np.c_[cam.undistort_points(seed_obs[ci, sel]), np.ones(sel.sum())] @ cam.rotation_matrix  # world dirs
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        c = cam.center
        t = np.maximum(((X[sel] - c) * ray).sum(axis=1), 0.0)
        X[sel] = c + t[:, None] * ray
    return X


def _broken_chain(X, chain_prev, chain_next, spacing, tolerance):
    """True where every known segment from a point to its chain neighbours is off the spacing by more
    than `tolerance` (a fraction of it)."""
    bad = np.ones(len(X), bool)
    seen = np.zeros(len(X), bool)
    for nb in (chain_prev, chain_next):
        ok = nb >= 0
        L = np.linalg.norm(X - X[np.where(ok, nb, 0)], axis=1)
        known = ok & np.isfinite(L)
        bad &= ~known | (np.abs(L - spacing) > tolerance * spacing)
        seen |= known
    return bad & seen


_BEND_SCALE = 1.0 - np.cos(np.radians(20.0))  # hair bends gently between stripes


def _config_cost(X, pts, Xp, chain_prev, chain_next, spacing):
    """How badly the points `pts` sit in their strands: segment lengths off the spacing, bends at
    them and their chain neighbours (zigzags between two strands), and distance from `Xp`."""
    pts = np.asarray(pts)
    nb = np.concatenate([chain_prev[pts], chain_next[pts]])
    around = np.unique(np.concatenate([pts, nb[nb >= 0]]))
    cost = 0.0
    # segments touching pts, each once
    segs = {(int(min(p, q)), int(max(p, q))) for p in pts for q in (chain_prev[p], chain_next[p]) if q >= 0}
    if segs:
        a, b = np.array(sorted(segs)).T
        L = np.linalg.norm(X[a] - X[b], axis=1)
        cost += np.nansum(((L - spacing) / spacing) ** 2)
    # bends at pts and their neighbours
    a, b = chain_prev[around], chain_next[around]
    ok = (a >= 0) & (b >= 0)
    if ok.any():
        u = X[around[ok]] - X[a[ok]]
        v = X[b[ok]] - X[around[ok]]
        cos = (u * v).sum(1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        cost += np.nansum((1.0 - cos) / _BEND_SCALE)
    motion = (np.linalg.norm(X[pts] - Xp[pts], axis=1) / spacing) ** 2
    return cost + np.nansum(motion)


def _chain_swaps(X, Xp, good, dye, chain_prev, chain_next, spacing, radius_factor=0.75, far_factor=2.0,
                 gain=0.6):
    """Runs of same-dye point pairs to swap between two strands: close together, and better swapped.

    Candidate pairs are measured points of one dye within `radius_factor` spacings of
    each other, or within `far_factor` spacings if either's chain is broken. Pairs whose chain
    successors also form a pair make a run (two strands lying against each other over several
    stripes). For every contiguous part of a
    run, the cost of swapping all its pairs at once (chain segment lengths off the
    spacing, bends, distance from the chain's prediction `Xp`) is compared with keeping them;
    the best part is swapped if it cuts the cost to below `gain` of it.

    Returns
    -------
    list of (i, k)
        Point pairs to swap, each point at most once.
    """
    from scipy.spatial import cKDTree

    idx = np.flatnonzero(good & np.isfinite(X).all(axis=1))
    if len(idx) < 2:
        return []
    # close pairs; and, where a chain is already broken, pairs further apart (a swap made while
    # two strands touched shows only once they part)
    broken = _broken_chain(X, chain_prev, chain_next, spacing, 0.25)
    raw = np.array(sorted(cKDTree(X[idx]).query_pairs(far_factor * spacing)), dtype=int).reshape(-1, 2)
    a, b = idx[raw[:, 0]], idx[raw[:, 1]]
    d = np.linalg.norm(X[a] - X[b], axis=1)
    keep = (dye[a] == dye[b]) & ((d <= radius_factor * spacing) | broken[a] | broken[b])
    pairs = {(int(min(i, k)), int(max(i, k))) for i, k in zip(a[keep], b[keep])}
    if not pairs:
        return []

    def succ(p):
        a, b = chain_next[p[0]], chain_next[p[1]]
        q = (int(min(a, b)), int(max(a, b)))
        return q if a >= 0 and b >= 0 and q in pairs else None

    has_pred = {q for p in pairs if (q := succ(p)) is not None}
    runs = []
    for p in sorted(pairs - has_pred):
        run = [p]
        while (q := succ(run[-1])) is not None and len(run) < len(pairs):
            run.append(q)
        runs.append(run)
    out, used = [], set()
    for run in runs:
        pts = np.array(sorted({i for p in run for i in p}))
        now = _config_cost(X, pts, Xp, chain_prev, chain_next, spacing)
        best, best_cost = None, gain * now
        for a in range(len(run)):
            for b in range(a + 1, len(run) + 1):
                Y = X.copy()
                for i, k in run[a:b]:
                    Y[[i, k]] = X[[k, i]]
                c = _config_cost(Y, pts, Xp, chain_prev, chain_next, spacing)
                if c < best_cost:
                    best, best_cost = run[a:b], c
        if best and not any(i in used or k in used for i, k in best):
            out += best
            used.update(i for p in best for i in p)
    return out
