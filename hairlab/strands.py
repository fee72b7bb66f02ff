"""3D stripe points to animated strands and hair cards (§5 of the paper, and beyond).

The stage takes the filled :data:`~hairlab.tables.POINTS3D` table and makes

1. **cleaned points** (:func:`clean_points`, §5.1): where the angle between
   successive segments of a strand (eq. 4) exceeds a threshold, the outer point
   is rejected: ``method="paper"`` puts back its previous frame's position,
   the default refills it from time and its neighbours
   (:func:`hairlab.triangulate.fill_gaps`); optional temporal smoothing that never
   moves a measured point further than its measurement error;
2. **roots** (:func:`strand_roots`): the scalp end of each strand, a fixed point of
   the head frame. The default follows the head's rigid motion, fitted per frame
   to the innermost stripes of all strands; the paper keeps the root still;
3. **strands** (:func:`resample_strands`): segment lengths set to the stripe
   spacing from the root out, then a cubic spline (eq. 5) through root and stripes,
   resampled into `nodes` points evenly spaced in arc length;
4. **densified strands and interior layers** (:func:`densify`, §5.2): `d` new
   strands between each pair of neighbouring strands (eq. 6; neighbours are
   consecutive around the scalp by their root positions, not by name), and `m`
   interior layers whose motion decays linearly toward the scalp (eq. 7);
5. **hair cards** (:func:`build_cards`, in :mod:`hairlab.cards`): per strand a polygon strip of a given
   width that follows the skeleton and faces away from the head, with UVs; its
   joints are the strand's nodes.

:func:`build_strands` runs 1-4 with the options of ``[strands]``.

Example
-------
>>> import numpy as np, pandas as pd
>>> F, J = 3, 4
>>> pts = pd.DataFrame({"frame": np.repeat(np.arange(F), J), "strand": "s00",
...                     "stripe": np.tile(np.arange(J), F), "x": 0.0, "y": 0.0,
...                     "z": np.tile(1.5 - 0.04 * (np.arange(J) + 1), F),
...                     "reprojection_error": 0.2, "n_cameras": 3, "status": "measured",
...                     "cameras": "cam0,cam1,cam2"})
>>> from hairlab.config import HairConfig, StrandsConfig
>>> hair = HairConfig(strands=["s00"], stripe_colors={"s00": ["red"] * J}, stripes_per_strand=J)
>>> strands = build_strands(pts, hair=hair, options=StrandsConfig(nodes=9, densify=0))
>>> strands.groupby("frame").size().tolist(), round(float(strands.z.max()), 3)
([9, 9, 9], 1.5)
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
from scipy.interpolate import CubicSpline

from .cards import build_cards, card_faces, card_frames  # the end of the stage, importable from here
from .config import HairConfig, StrandsConfig, TriangulateConfig
from .geometry import rigid_fit
from .tables import POINTS3D, ROOTS, STRANDS, conform, empty
from .triangulate import fill_spline

__all__ = ["clean_points", "strand_roots", "resample_strands", "neighbour_order", "densify",
           "build_strands", "build_strands_blocks", "build_cards", "card_frames", "card_faces", "head_center",
           "segment_angles"]


# ---------------------------------------------------------------------------
# tables <-> arrays
# ---------------------------------------------------------------------------
def _to_array(points3d: pd.DataFrame):
    """POINTS3D -> frames (F,), strands (S,), xyz (F, S, J, 3), status (F, S, J), table sorted."""
    df = points3d.sort_values(["frame", "strand", "stripe"]).reset_index(drop=True)
    frames = np.unique(df.frame.to_numpy())
    strands = list(dict.fromkeys(df.sort_values(["strand"]).strand))
    F, S = len(frames), len(strands)
    J = int(df.stripe.max()) + 1
    if F * S * J != len(df):
        raise ValueError("points3d: expected one row per frame x strand x stripe")
    xyz = df[["x", "y", "z"]].to_numpy(dtype=np.float64).reshape(F, S, J, 3)
    status = df.status.to_numpy(dtype=object).reshape(F, S, J)
    return frames, strands, xyz, status, df


def segment_angles(xyz: np.ndarray) -> np.ndarray:
    """Angles (degrees) between successive segment vectors of each strand (eq. 4).

    Parameters
    ----------
    xyz : (..., J, 3) array
        Stripe points, root side first.

    Returns
    -------
    (..., J - 2) array
        Angle at stripe j + 1 between segments j -> j+1 and j+1 -> j+2; NaN where a point is missing.
    """
    a = np.diff(xyz, axis=-2)
    n = np.linalg.norm(a, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = (a[..., 1:, :] * a[..., :-1, :]).sum(-1) / (n[..., 1:] * n[..., :-1])
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _turn(a, b, c):
    """Angle (degrees) at b between a -> b and b -> c; NaN where a point is missing."""
    u, v = b - a, c - b
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


# ---------------------------------------------------------------------------
# 1. cleanup
# ---------------------------------------------------------------------------
def clean_points(points3d: pd.DataFrame, *, method: str = StrandsConfig.method,
                 angle_threshold: float = StrandsConfig.angle_threshold, spacing: float | None = None,
                 max_interpolated_gap: int = TriangulateConfig.max_interpolated_gap,
                 smoothing: float = StrandsConfig.smoothing, pixel_size: float | None = None) -> pd.DataFrame:
    """Reject stripe points that bend their strand implausibly (§5.1, eq. 4).

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D` after gap filling, one row per frame x strand x stripe.
    method : str
        The strand cleanup (:mod:`hairlab.registry`): where the angle at stripe j between
        segments (j-1, j) and (j, j+1) exceeds `angle_threshold`, one point is rejected.
        ``"paper"`` (:func:`reject_paper`): stripe j + 1 (the root side is the more reliable
        one), which takes its previous frame's cleaned position (status ``"held"``).
        ``"default"`` (:func:`reject_default`): stripe j if the strand is straight without
        it (a spike), else stripe j + 1, working from the root out; it is refilled by
        :func:`~hairlab.triangulate.fill_spline` from its own track and its neighbours
        (``"interpolated"`` or ``"pattern"``).
    angle_threshold : float
        Degrees.
    spacing : float, optional
        Stripe spacing (metres), used by the default refill.
    max_interpolated_gap : int
        Passed to the refill.
    smoothing : float
        Standard deviation (frames) of an optional temporal Gaussian smoothing; 0 = off.
        A measured point is never moved further than its measurement error
        (``reprojection_error`` x `pixel_size`, at least half a pixel).
    pixel_size : float, optional
        Metres per pixel at the capture distance; needed when `smoothing` > 0.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`, same rows, cleaned; a ``rejected`` column
        (bool) marks the points the angle test replaced.
    """
    from . import registry

    reject = registry.method("strand_cleanup", method).load()
    if not 0 < angle_threshold <= 180:
        raise ValueError(f"angle_threshold: expected degrees in (0, 180], got {angle_threshold}")
    if smoothing < 0:
        raise ValueError(f"smoothing: expected >= 0 frames, got {smoothing}")
    if smoothing > 0 and not (pixel_size and pixel_size > 0):
        raise ValueError("pixel_size: needed (metres per pixel) when smoothing > 0")
    if not len(points3d):
        return conform(empty(POINTS3D).assign(rejected=pd.Series(dtype=bool)), POINTS3D)
    frames, strands, xyz, status, df = _to_array(points3d)
    F, S, J, _ = xyz.shape
    xyz = xyz.copy()
    status = status.copy()
    rejected = reject(xyz, status, df, angle_threshold=angle_threshold, spacing=spacing,
                      max_interpolated_gap=max_interpolated_gap)
    if smoothing > 0 and F > 1:
        from scipy.ndimage import gaussian_filter1d

        ok = np.isfinite(xyz).all(axis=-1)
        smooth = gaussian_filter1d(np.where(ok[..., None], xyz, 0.0), smoothing, axis=0, mode="nearest")
        weight = gaussian_filter1d(ok.astype(np.float64), smoothing, axis=0, mode="nearest")
        with np.errstate(invalid="ignore", divide="ignore"):
            smooth = smooth / weight[..., None]
        err = df.reprojection_error.to_numpy(dtype=np.float64).reshape(F, S, J)
        bound = np.maximum(np.nan_to_num(err, nan=0.5), 0.5) * pixel_size
        shift = smooth - xyz
        n = np.linalg.norm(shift, axis=-1)
        measured = (status == "measured") & ~rejected
        scale = np.where(measured & (n > bound), bound / np.maximum(n, 1e-15), 1.0)
        moved = xyz + shift * scale[..., None]
        xyz = np.where((ok & np.isfinite(moved).all(axis=-1))[..., None], moved, xyz)
    out = df.copy()
    out[["x", "y", "z"]] = xyz.reshape(-1, 3)
    out["status"] = status.reshape(-1)
    out["rejected"] = rejected.reshape(-1)
    return conform(out, POINTS3D)


def reject_paper(xyz: np.ndarray, status: np.ndarray, df: pd.DataFrame, *, angle_threshold: float,
                 spacing: float | None, max_interpolated_gap: int) -> np.ndarray:
    """``[strands] method = "paper"`` (§5.1): stripe j + 1 of a bend over `angle_threshold` takes its
    previous frame's cleaned position (``"held"``).

    `xyz` (F, S, J, 3) and `status` (F, S, J) are changed in place; returns the (F, S, J) bool
    array of the points replaced. The signature of every strand cleanup (:mod:`hairlab.registry`).
    """
    F, S, J, _ = xyz.shape
    rejected = np.zeros((F, S, J), bool)
    if J < 3:
        return rejected
    # sequential in time: a rejected point takes the previous frame's cleaned value
    for f in range(F):
        for j in range(2, J):
            bad = segment_angles(xyz[f, :, j - 2:j + 1])[:, 0] > angle_threshold
            if f > 0 and bad.any():
                xyz[f, bad, j] = xyz[f - 1, bad, j]
                status[f, bad, j] = "held"
                rejected[f, bad, j] = True
    return rejected


def reject_default(xyz: np.ndarray, status: np.ndarray, df: pd.DataFrame, *, angle_threshold: float,
                   spacing: float | None, max_interpolated_gap: int) -> np.ndarray:
    """``[strands] method = "default"``: of a bend over `angle_threshold`, the spike (stripe j, if
    the strand is straight without it) or else stripe j + 1 is rejected, root side first, and
    refilled from its own track and its neighbours (:func:`~hairlab.triangulate.fill_spline`).

    In place like :func:`reject_paper`; `df` is the points' table (frame, strand, stripe order).
    """
    F, S, J, _ = xyz.shape
    rejected = np.zeros((F, S, J), bool)
    if J < 3:
        return rejected
    X = xyz.copy()
    for k in range(1, J - 1):  # the angle at stripe k, root side first
        bad = _turn(X[:, :, k - 1], X[:, :, k], X[:, :, k + 1]) > angle_threshold
        # blame k if the strand is straight again without it, else k + 1 (a spike at k
        # bends both angles next to it; a wrong k + 1 leaves the chain bent without k)
        before = _turn(X[:, :, k - 2], X[:, :, k - 1], X[:, :, k + 1]) if k >= 2 else np.zeros(bad.shape)
        after = (_turn(X[:, :, k - 1], X[:, :, k + 1], X[:, :, k + 2]) if k + 2 < J
                 else np.zeros(bad.shape))
        k_is_wrong = (np.nan_to_num(before) <= angle_threshold) & (np.nan_to_num(after) <= angle_threshold)
        for idx, sel in ((k, bad & k_is_wrong), (k + 1, bad & ~k_is_wrong)):
            rejected[:, :, idx] |= sel
            X[:, :, idx][sel] = np.nan  # a rejected point judges nothing further out
    if rejected.any():
        holed = df.copy()
        flat = rejected.reshape(-1)
        holed.loc[flat, ["x", "y", "z"]] = np.nan
        # the refill treats every non-measured point as a hole; keep earlier fills as data
        holed.loc[~flat & holed.status.isin(["interpolated", "pattern", "held"]), "status"] = "measured"
        holed.loc[flat, "status"] = "missing"
        refilled = fill_spline(holed, max_interpolated_gap=max_interpolated_gap,
                               spacing=spacing).sort_values(["frame", "strand", "stripe"])
        new = refilled[["x", "y", "z"]].to_numpy().reshape(F, S, J, 3)
        xyz[rejected] = new[rejected]
        status[rejected] = refilled.status.to_numpy(dtype=object).reshape(F, S, J)[rejected]
    return rejected


# ---------------------------------------------------------------------------
# 2. roots and the head
# ---------------------------------------------------------------------------
def strand_roots(points3d: pd.DataFrame, *, root_offset: float, follow_head: bool = True) -> pd.DataFrame:
    """The scalp end of every strand in every frame.

    The root sits `root_offset` before stripe 0, along the strand's first segment
    extended backwards, as a fixed point of the head frame (averaged over frames).
    With `follow_head`, the head frame of each frame is the rigid motion that best
    carries the mean stripe 0 of all strands to that frame's (weighted
    least squares, Kabsch); without, the head is taken as still (the paper).

    Parameters
    ----------
    points3d : pandas.DataFrame
        Filled (and cleaned) :data:`~hairlab.tables.POINTS3D`.
    root_offset : float
        Distance from the root to stripe 0 (metres).
    follow_head : bool

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.ROOTS`: frame, strand, x, y, z plus the head motion
        (``r00`` ... ``r22``, ``tx``, ``ty``, ``tz``: head frame -> world) of that frame.
    """
    if root_offset <= 0:
        raise ValueError(f"root_offset: expected a positive distance, got {root_offset}")
    if not len(points3d):
        return empty(ROOTS)
    frames, strands, xyz, _, _ = _to_array(points3d)
    F, S, J, _ = xyz.shape
    K = 1  # stripe 0 only: the further out, the more the wind sways it and biases the fit
    ring = xyz[:, :, :K].reshape(F, S * K, 3)
    ok = np.isfinite(ring).all(axis=-1)
    if follow_head and S * K >= 3:
        ref = np.nanmean(np.where(ok[..., None], ring, np.nan), axis=0)
        good = ok & np.isfinite(ref).all(axis=-1)[None]
        R, t = rigid_fit(np.nan_to_num(np.broadcast_to(ref, ring.shape)), np.nan_to_num(ring), good.astype(np.float64))
        few = good.sum(axis=1) < 3  # a frame with too few points: no better guess than no motion
        R[few], t[few] = np.eye(3), 0.0
        # the reference is the mean pose, so the mean head motion is about the identity
    else:
        R = np.broadcast_to(np.eye(3), (F, 3, 3)).copy()
        t = np.zeros((F, 3))
    if J >= 2:
        d = xyz[:, :, 0] - xyz[:, :, 1]
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        cand = xyz[:, :, 0] + root_offset * d
    else:
        cand = xyz[:, :, 0] + [0.0, 0.0, root_offset]
    local = np.einsum("fji,fsj->fsi", R, cand - t[:, None])  # world -> head frame: R^T (p - t)
    if not follow_head:
        # the paper: the root stays where the first frame puts it
        first = np.argmax(np.isfinite(local).all(axis=-1), axis=0)
        root_local = local[first, np.arange(S)]
    else:
        root_local = np.nanmedian(local, axis=0)
    roots = np.einsum("fij,sj->fsi", R, root_local) + t[:, None]
    out = pd.DataFrame({
        "frame": np.repeat(frames, S), "strand": np.tile(strands, F),
        "x": roots[..., 0].ravel(), "y": roots[..., 1].ravel(), "z": roots[..., 2].ravel(),
    })
    Rf = np.repeat(R.reshape(F, 9), S, axis=0)
    for k in range(9):
        out[f"r{k // 3}{k % 3}"] = Rf[:, k]
    for k, c in enumerate("xyz"):
        out[f"t{c}"] = np.repeat(t[:, k], S)
    return conform(out, ROOTS)


def head_center(roots: pd.DataFrame) -> np.ndarray:
    """(F, 3) head centre per frame: a sphere fitted to the mean roots, carried by the head motion.

    Falls back to the roots' centroid with fewer than four strands (a sphere needs four
    points) or when the fit is not head-sized.
    """
    if not len(roots):
        return np.empty((0, 3))
    F = roots.frame.nunique()
    r = roots.sort_values(["frame", "strand"])
    S = len(r) // F
    P = r[["x", "y", "z"]].to_numpy().reshape(F, S, 3)
    R = r[[f"r{i}{j}" for i in range(3) for j in range(3)]].to_numpy().reshape(F, S, 3, 3)[:, 0]
    t = r[["tx", "ty", "tz"]].to_numpy().reshape(F, S, 3)[:, 0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a strand never measured: all-NaN mean
        local = np.nanmean(np.einsum("fji,fsj->fsi", R, P - t[:, None]), axis=0)
    local = local[np.isfinite(local).all(axis=1)]
    S = len(local)
    if not S:
        return np.full((F, 3), np.nan)
    c = local.mean(axis=0)
    if S >= 4:
        # |p|^2 = 2 c.p + k, linear least squares
        A = np.c_[2 * local, np.ones(S)]
        sol, *_ = np.linalg.lstsq(A, (local ** 2).sum(1), rcond=None)
        radius2 = sol[3] + sol[:3] @ sol[:3]
        if radius2 > 0 and np.sqrt(radius2) < 1.0:  # a head, not a plane
            c = sol[:3]
    return np.einsum("fij,j->fi", R, c) + t


# ---------------------------------------------------------------------------
# 3. strands
# ---------------------------------------------------------------------------
def _arclength_resample(knots: np.ndarray, Y: np.ndarray, nodes: int, dense: int = 8) -> np.ndarray:
    """Cubic spline through Y (K, B, 3) at parameter `knots`, resampled at `nodes` equal arc lengths."""
    K, B, _ = Y.shape
    ok = np.isfinite(Y).all(axis=(0, 2))
    out = np.full((nodes, B, 3), np.nan)
    if not ok.any():
        return out
    spline = CubicSpline(knots, Y[:, ok], axis=0)  # eq. 5, one spline per curve, shared knots
    s = np.linspace(knots[0], knots[-1], dense * nodes)
    pts = spline(s)  # (D, B', 3)
    cum = np.concatenate([np.zeros((1, pts.shape[1])),
                          np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=-1), axis=0)])
    target = cum[-1][None] * np.linspace(0, 1, nodes)[:, None]  # (nodes, B')
    res = np.empty((nodes, pts.shape[1], 3))
    for a in range(0, pts.shape[1], 4096):  # bounded memory: (nodes, chunk, D)
        c = cum[:, a:a + 4096]
        tg = target[:, a:a + 4096]
        i = np.clip((c.T[None] <= tg[..., None]).sum(-1) - 1, 0, len(s) - 2)  # (nodes, chunk)
        cols = np.arange(c.shape[1])[None]
        c0, c1 = c[i, cols], c[i + 1, cols]
        w = np.clip((tg - c0) / np.maximum(c1 - c0, 1e-15), 0, 1)
        res[:, a:a + 4096] = _eval_pairs(spline, s, i, w, a)
    out[:, ok] = res
    return out


def _eval_pairs(spline, s, i, w, offset):
    """Evaluate curve b's spline at its own parameter for each (node, b) pair."""
    u = s[i] + w * (s[i + 1] - s[i])  # (nodes, chunk)
    # evaluate the piecewise cubic directly: its coefficients are (4, K-1, B, 3)
    x = spline.x
    seg = np.clip(np.searchsorted(x, u, side="right") - 1, 0, len(x) - 2)
    d = u - x[seg]
    cols = np.arange(u.shape[1])[None] + offset
    c = spline.c  # (4, K-1, B, 3)
    return (((c[0][seg, cols] * d[..., None] + c[1][seg, cols]) * d[..., None] + c[2][seg, cols]) * d[..., None]
            + c[3][seg, cols])


def resample_strands(points3d: pd.DataFrame, roots: pd.DataFrame, *, spacing: float, root_offset: float,
                     nodes: int = StrandsConfig.nodes, fix_spacing: bool = True) -> pd.DataFrame:
    """Captured strands: root + stripes, spacing fixed, spline-resampled into `nodes` points.

    Parameters
    ----------
    points3d : pandas.DataFrame
        Cleaned :data:`~hairlab.tables.POINTS3D`.
    roots : pandas.DataFrame
        :data:`~hairlab.tables.ROOTS` of the same frames and strands.
    spacing, root_offset : float
        Metres: stripe to stripe, and root to stripe 0.
    nodes : int
        Nodes per strand, evenly spaced along it, node 0 at the root.
    fix_spacing : bool
        Set segment lengths to `root_offset`, `spacing`, ... from the root out (§5.1).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.STRANDS` with kind ``"captured"``.
    """
    if nodes < 2:
        raise ValueError(f"nodes: expected at least 2, got {nodes}")
    if not len(points3d):
        return empty(STRANDS)
    frames, strands, xyz, _, _ = _to_array(points3d)
    F, S, J, _ = xyz.shape
    r = roots.set_index(["frame", "strand"]).reindex(pd.MultiIndex.from_product([frames, strands]))
    root = r[["x", "y", "z"]].to_numpy().reshape(F, S, 3)
    chain = np.concatenate([root[:, :, None], xyz], axis=2)  # (F, S, J+1, 3)
    lengths = np.r_[root_offset, np.full(J - 1, spacing)]
    if fix_spacing:
        for k in range(1, J + 1):  # from the root out, each point at its length from the previous
            v = chain[:, :, k] - chain[:, :, k - 1]
            n = np.linalg.norm(v, axis=-1, keepdims=True)
            chain[:, :, k] = chain[:, :, k - 1] + lengths[k - 1] * v / np.where(n > 1e-12, n, np.nan)
    # one parameter for every curve, the nominal lengths (exact once the spacing is fixed): vectorised
    knots = np.r_[0.0, np.cumsum(lengths)]
    Y = chain.reshape(F * S, J + 1, 3).transpose(1, 0, 2)
    out = _arclength_resample(knots, Y, nodes) if J >= 1 else np.full((nodes, F * S, 3), np.nan)
    out = out.transpose(1, 0, 2).reshape(F, S, nodes, 3)
    return _strands_table(frames, strands, out, "captured")


def _strands_table(frames, names, xyz, kind) -> pd.DataFrame:
    F, S, N, _ = xyz.shape
    df = pd.DataFrame({
        "frame": np.repeat(frames, S * N),
        "strand": np.tile(np.repeat(np.asarray(names, dtype=object), N), F),
        "node": np.tile(np.arange(N), F * S),
        "x": xyz[..., 0].ravel(), "y": xyz[..., 1].ravel(), "z": xyz[..., 2].ravel(),
        "kind": kind,
    })
    return conform(df, STRANDS)


def _strand_array(strands: pd.DataFrame):
    df = strands.sort_values(["frame", "strand", "node"])
    frames = np.unique(df.frame.to_numpy())
    names = list(dict.fromkeys(df.sort_values("strand").strand))
    N = int(df.node.max()) + 1
    F, S = len(frames), len(names)
    if F * S * N != len(df):
        raise ValueError("strands: expected one row per frame x strand x node")
    return frames, names, df[["x", "y", "z"]].to_numpy().reshape(F, S, N, 3)


# ---------------------------------------------------------------------------
# 4. densification
# ---------------------------------------------------------------------------
def neighbour_order(roots: pd.DataFrame) -> tuple[list[str], list[tuple[str, str]]]:
    """Strands in order around the scalp, and the pairs of neighbours.

    The order is the azimuth of each strand's mean root about the vertical (z) axis
    through the roots' centroid (for a ring of roots any interior point gives the
    ring's order). Consecutive strands are neighbours; the widest azimuth gap closes
    the ring only if it is no wider than twice the median gap (else it is the face,
    or the parting, and no strand is made across it).

    Returns
    -------
    order : list of str
    pairs : list of (str, str)
    """
    if not len(roots):
        return [], []
    mean = roots.groupby("strand")[["x", "y", "z"]].mean()
    names = list(mean.index)
    if len(names) < 2:
        return names, []
    xy = mean[["x", "y"]].to_numpy() - mean[["x", "y"]].to_numpy().mean(axis=0)
    az = np.arctan2(xy[:, 1], xy[:, 0])
    idx = np.argsort(az)
    order = [names[i] for i in idx]
    gaps = np.diff(np.r_[az[idx], az[idx[0]] + 2 * np.pi])  # gap after each strand, the last wraps
    widest = int(np.argmax(gaps))
    closes = gaps[widest] <= 2 * np.median(gaps)
    start = 0 if closes else widest + 1
    order = order[start:] + order[:start]
    pairs = [(order[i], order[i + 1]) for i in range(len(order) - 1)]
    if closes and len(order) > 2:
        pairs.append((order[-1], order[0]))
    return order, pairs


def densify(strands: pd.DataFrame, roots: pd.DataFrame, *, count: int = StrandsConfig.densify,
            layers: int = StrandsConfig.layers, layer_depth: float = StrandsConfig.layer_depth) -> pd.DataFrame:
    """Add densified strands between neighbours (eq. 6) and interior layers (eq. 7).

    Parameters
    ----------
    strands : pandas.DataFrame
        :data:`~hairlab.tables.STRANDS` of the captured strands.
    roots : pandas.DataFrame
        :data:`~hairlab.tables.ROOTS` (neighbour order and the head motion).
    count : int
        `d`: new strands between each neighbouring pair, at
        ``T_n = ((d + 1 - n) a + n b) / (d + 1)``, n = 1 ... d, node by node;
        named ``"a~b.n"``, kind ``"densified"``.
    layers : int
        `m`: interior layers under every surface strand (captured and densified).
        Layer r = 1 ... m moves ``r / (m + 1)`` as much as the surface (eq. 7 with the
        surface as layer m + 1), about the strand's mean pose in the head frame, and lies
        ``(1 - r / (m + 1)) * layer_depth`` under it, each node toward the head centre
        (growing from zero at the root over the first three node spacings); named
        ``"strand/Lr"``, kind ``"interior"``.
    layer_depth : float
        Metres between the surface and the scalp.

    Returns
    -------
    pandas.DataFrame
        Frame by frame: the captured strands followed by the new ones.
    """
    if count < 0 or layers < 0:
        raise ValueError(f"count, layers: expected >= 0, got {count}, {layers}")
    if not len(strands):
        return empty(STRANDS)
    frames, names, xyz = _strand_array(strands)
    F, S, N, _ = xyz.shape
    pieces = [conform(strands, STRANDS)]
    _, pairs = neighbour_order(roots)
    pos = {n: i for i, n in enumerate(names)}
    pairs = [(a, b) for a, b in pairs if a in pos and b in pos]
    surf_names, surf = list(names), [xyz]
    if count and pairs:
        ia = np.array([pos[a] for a, _ in pairs])
        ib = np.array([pos[b] for _, b in pairs])
        n = np.arange(1, count + 1)[:, None, None, None, None] / (count + 1)
        new = (1 - n) * xyz[None, :, ia] + n * xyz[None, :, ib]  # (d, F, P, N, 3)
        new = new.transpose(1, 2, 0, 3, 4).reshape(F, len(pairs) * count, N, 3)
        new_names = [f"{a}~{b}.{k}" for a, b in pairs for k in range(1, count + 1)]
        pieces.append(_strands_table(frames, new_names, new, "densified"))
        surf_names += new_names
        surf.append(new)
    if layers:
        allx = np.concatenate(surf, axis=1)  # (F, S', N, 3)
        R, t = _head_motion(roots, frames)
        local = np.einsum("fji,fsnj->fsni", R, allx - t[:, None, None])
        mean = np.nanmean(local, axis=0)  # rest pose in the head frame
        center = head_center(roots)
        c_local = np.einsum("fji,fj->fi", R, center - t).mean(axis=0)
        outward = mean - c_local  # per node, away from the head centre
        outward /= np.linalg.norm(outward, axis=-1, keepdims=True)
        seg = np.linalg.norm(np.diff(mean, axis=1), axis=-1)
        arc = np.concatenate([np.zeros((len(mean), 1)), np.cumsum(seg, axis=1)], axis=1)
        grow = np.clip(arc / np.maximum(arc[:, -1:] / max(N - 1, 1) * 3, 1e-9), 0, 1)[..., None]
        for r in range(1, layers + 1):
            a = r / (layers + 1)
            lay = mean + a * (local - mean) - (1 - a) * layer_depth * grow * outward
            world = np.einsum("fij,fsnj->fsni", R, lay) + t[:, None, None]
            pieces.append(_strands_table(frames, [f"{s}/L{r}" for s in surf_names], world, "interior"))
    # frame by frame (each frame's captured strands, then the new ones): a long take's table is read
    # a block of frames at a time (hairlab.io.read_frames)
    out = pd.concat(pieces, ignore_index=True).sort_values("frame", kind="stable", ignore_index=True)
    return conform(out, STRANDS)


def _head_motion(roots: pd.DataFrame, frames: np.ndarray):
    r = roots.drop_duplicates("frame").set_index("frame").reindex(frames)
    R = r[[f"r{i}{j}" for i in range(3) for j in range(3)]].to_numpy().reshape(-1, 3, 3)
    t = r[["tx", "ty", "tz"]].to_numpy()
    bad = ~np.isfinite(R).all(axis=(1, 2)) | ~np.isfinite(t).all(axis=1)
    R[bad], t[bad] = np.eye(3), 0.0
    return R, t


# ---------------------------------------------------------------------------
# all of it
# ---------------------------------------------------------------------------
def _cleaned(points3d, hair, options, max_interpolated_gap, pixel_size):
    """What building strands starts from: the spacing, the root offset, the cleaned points and the roots."""
    from . import registry

    spacing = hair.stripe_spacing
    root_offset = options.root_offset or spacing
    cleaned = clean_points(points3d, method=options.method, angle_threshold=options.angle_threshold, spacing=spacing,
                           max_interpolated_gap=max_interpolated_gap, smoothing=options.smoothing,
                           pixel_size=pixel_size)
    follow_head = registry.method("strand_cleanup", options.method).flag("follow_head")
    return spacing, root_offset, cleaned, strand_roots(cleaned, root_offset=root_offset, follow_head=follow_head)


def build_strands(points3d: pd.DataFrame, *, hair: HairConfig, options: StrandsConfig = StrandsConfig(),
                  max_interpolated_gap: int = TriangulateConfig.max_interpolated_gap,
                  pixel_size: float | None = None, return_parts: bool = False):
    """Filled 3D points -> captured, densified and interior strands: the ``strands`` stage (with :func:`build_cards`).

    Parameters
    ----------
    points3d : pandas.DataFrame
        Filled :data:`~hairlab.tables.POINTS3D`.
    hair : HairConfig
        ``[hair]``: its ``stripe_spacing`` (metres).
    options : StrandsConfig
        ``[strands]``: the cleanup ``method`` (``"default"``: rejected points are refilled,
        the root follows the head; ``"paper"``: the angle test puts back the previous frame,
        the root stays still), ``nodes``, ``angle_threshold``, ``smoothing`` (see
        :func:`clean_points`, :func:`resample_strands`), ``root_offset`` (0: one stripe
        spacing), ``densify``, ``layers``, ``layer_depth`` (see :func:`densify`).
    max_interpolated_gap : int
        ``[triangulate] max_interpolated_gap``, for the refill of rejected points.
    pixel_size : float, optional
        Metres per pixel at the capture (:func:`hairlab.geometry.pixel_size`); needed when
        ``options.smoothing`` > 0.
    return_parts : bool
        Also return the cleaned points and the roots.

    Returns
    -------
    strands : pandas.DataFrame
        :data:`~hairlab.tables.STRANDS`.
    cleaned, roots : pandas.DataFrame
        Only with `return_parts`.
    """
    spacing, root_offset, cleaned, roots = _cleaned(points3d, hair, options, max_interpolated_gap, pixel_size)
    captured = resample_strands(cleaned, roots, spacing=spacing, root_offset=root_offset, nodes=options.nodes)
    out = densify(captured, roots, count=options.densify, layers=options.layers, layer_depth=options.layer_depth)
    return (out, cleaned, roots) if return_parts else out


def build_strands_blocks(points3d: pd.DataFrame, *, hair: HairConfig, options: StrandsConfig = StrandsConfig(),
                         max_interpolated_gap: int = TriangulateConfig.max_interpolated_gap,
                         pixel_size: float | None = None, block_frames: int = 600):
    """:func:`build_strands` and :func:`build_cards` of a long take, the strands and cards a block of frames at a time.

    Parameters
    ----------
    points3d, hair, options, max_interpolated_gap, pixel_size
        As :func:`build_strands`.
    block_frames : int
        Frames per block.

    Returns
    -------
    roots : pandas.DataFrame
        :data:`~hairlab.tables.ROOTS` of the whole take.
    blocks : iterator of (strands, cards)
        :data:`~hairlab.tables.STRANDS` and :data:`~hairlab.tables.CARDS` of consecutive blocks
        of frames; concatenated, they are the tables of :func:`build_strands` and
        :func:`build_cards` (rows in the same order).

    The cleanup and the roots work on the whole take (its points: a row per stripe, what the
    head and the refill need from every frame); the resampled, densified strands and the cards,
    several rows per node, are made a block at a time. With interior layers (``options.layers``
    > 0), whose rest pose is the mean over the take, the whole take is one block.
    """
    if block_frames < 1:
        raise ValueError(f"block_frames: expected >= 1, got {block_frames}")
    spacing, root_offset, cleaned, roots = _cleaned(points3d, hair, options, max_interpolated_gap, pixel_size)

    def blocks():
        if not len(cleaned):
            captured = resample_strands(cleaned, roots, spacing=spacing, root_offset=root_offset, nodes=options.nodes)
            strands = densify(captured, roots, count=options.densify, layers=options.layers,
                              layer_depth=options.layer_depth)
            yield strands, build_cards(strands, head_center(roots), options=options)
            return
        frames = np.unique(cleaned.frame.to_numpy())
        centers = head_center(roots)  # (F, 3), in the order of `frames`
        step = len(frames) if options.layers else block_frames
        c = cleaned.sort_values(["frame", "strand", "stripe"], kind="stable")
        r = roots.sort_values(["frame", "strand"], kind="stable")
        cf, rf = c.frame.to_numpy(), r.frame.to_numpy()
        for a in range(0, len(frames), step):
            lo, hi = frames[a], frames[min(a + step, len(frames)) - 1]
            cb = c.iloc[np.searchsorted(cf, lo):np.searchsorted(cf, hi, side="right")]
            rb = r.iloc[np.searchsorted(rf, lo):np.searchsorted(rf, hi, side="right")]
            captured = resample_strands(cb, rb, spacing=spacing, root_offset=root_offset, nodes=options.nodes)
            # the neighbours of each strand come from the whole take's roots (their mean position)
            strands = densify(captured, roots, count=options.densify, layers=options.layers,
                              layer_depth=options.layer_depth)
            yield strands, build_cards(strands, centers[a:a + step], options=options)

    return roots, blocks()
