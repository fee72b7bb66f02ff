"""The user's input to tracking: first-frame names and corrections, edited one click at a time.

Pure functions on the two tables the user owns, :data:`~hairlab.tables.LABELS`
(``labels/first_frame.csv``) and :data:`~hairlab.tables.CORRECTIONS`
(``labels/corrections.csv``); each returns a new table. The napari plugin's
naming and correction widgets call them, and so can a notebook.

:func:`propose_strand` turns one click into names for a whole strand: from the
clicked stripe's ray and the detections of every camera it finds the strand's
stripes in 3D (one spacing apart, dyes in order) and proposes, per camera and
stripe, the detection that shows it, or NaN where the stripe is not seen there.
The user accepts the proposals with :func:`name_point`.

Examples
--------
>>> from hairlab.tables import LABELS, empty
>>> colors = {"s00": ["red", "green"], "s01": ["blue", "red"]}
>>> lab = name_point(empty(LABELS), camera="cam0", frame=0, strand="s00", stripe=0, x=10.0, y=20.0)
>>> unnamed(lab, colors, "cam0")
[('s00', 1), ('s01', 0), ('s01', 1)]
>>> next_unnamed(lab, colors, "cam0", after=("s00", 0))
('s00', 1)
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .tables import CORRECTIONS, LABELS, conform, empty

__all__ = ["snap_click", "propose_strand", "stripe_at_click", "name_point", "unname_point", "unnamed", "next_unnamed",
           "add_correction"]


def snap_click(x: float, y: float, detections: pd.DataFrame, *, color: str,
               tolerance: float = 12.0) -> tuple[float, float, bool]:
    """Move a click onto the nearest detected stripe of dye `color`.

    Parameters
    ----------
    x, y : float
        The click, pixels (x = column, y = row).
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` of the clicked camera and frame.
    color : str
        The dye of the stripe being named.
    tolerance : float
        Largest click-to-centroid distance in pixels (``[labels] snap_tolerance``).

    Returns
    -------
    x, y : float
        The centroid snapped to, or the click itself if none lies within `tolerance`.
    snapped : bool
    """
    if tolerance < 0:
        raise ValueError(f"tolerance: expected >= 0, got {tolerance}")
    d = detections[detections.color == color] if len(detections) else detections
    if not len(d):
        return float(x), float(y), False
    dist = np.hypot(d.x.to_numpy(float) - x, d.y.to_numpy(float) - y)
    i = int(np.argmin(dist))
    if dist[i] > tolerance:
        return float(x), float(y), False
    return float(d.x.iloc[i]), float(d.y.iloc[i]), True


def name_point(labels: pd.DataFrame, *, camera: str, frame: int, strand: str, stripe: int, x: float,
               y: float) -> pd.DataFrame:
    """`labels` with (`strand`, `stripe`) named at (`x`, `y`) in `camera`; an earlier name of it there is replaced.

    A point is named once per camera (tracking starts from its earliest label),
    so naming it again moves the name.
    """
    keep = conform(labels, LABELS) if len(labels) else empty(LABELS)
    keep = keep[~((keep.camera == camera) & (keep.strand == strand) & (keep.stripe == int(stripe)))]
    row = pd.DataFrame([{"camera": camera, "frame": int(frame), "strand": strand, "stripe": int(stripe),
                         "x": float(x), "y": float(y)}])
    out = pd.concat([keep, conform(row, LABELS)], ignore_index=True) if len(keep) else conform(row, LABELS)
    return conform(out.sort_values(["camera", "strand", "stripe"], kind="stable"), LABELS)


def unname_point(labels: pd.DataFrame, *, camera: str, strand: str, stripe: int) -> pd.DataFrame:
    """`labels` without the name of (`strand`, `stripe`) in `camera`."""
    if not len(labels):
        return empty(LABELS)
    lab = conform(labels, LABELS)
    return conform(lab[~((lab.camera == camera) & (lab.strand == strand) & (lab.stripe == int(stripe)))], LABELS)


def unnamed(labels: pd.DataFrame, stripe_colors: dict[str, list[str]], camera: str) -> list[tuple[str, int]]:
    """The (strand, stripe) points not yet named in `camera`, in strand order, root to tip."""
    named = set()
    if len(labels):
        mine = labels[labels.camera == camera]
        named = set(zip(mine.strand.astype(str), mine.stripe.astype(int)))
    return [(s, j) for s, dyes in stripe_colors.items() for j in range(len(dyes)) if (s, j) not in named]


def next_unnamed(labels: pd.DataFrame, stripe_colors: dict[str, list[str]], camera: str, *,
                 after: tuple[str, int] | None = None) -> tuple[str, int] | None:
    """The first point unnamed in `camera` that comes after `after` (wrapping round); None if all are named."""
    todo = unnamed(labels, stripe_colors, camera)
    if not todo:
        return None
    if after is None:
        return todo[0]
    order = [(s, j) for s, dyes in stripe_colors.items() for j in range(len(dyes))]
    rank = {p: i for i, p in enumerate(order)}
    start = rank.get((after[0], int(after[1])), -1)
    later = [p for p in todo if rank[p] > start]
    return later[0] if later else todo[0]


def add_correction(corrections: pd.DataFrame, *, camera: str, frame: int, strand: str, stripe: int,
                   x: float = np.nan, y: float = np.nan, lost: bool = False) -> pd.DataFrame:
    """`corrections` with one more: the point at (`x`, `y`), or `lost`, in `camera` at `frame`.

    A later correction of the same camera, frame and point replaces the earlier one
    (the user changed their mind); every other row is kept as it was.
    """
    if not lost and not (np.isfinite(x) and np.isfinite(y)):
        raise ValueError("x, y: a correction that is not lost needs a position")
    keep = conform(corrections, CORRECTIONS) if len(corrections) else empty(CORRECTIONS)
    same = (keep.camera == camera) & (keep.frame == int(frame)) & (keep.strand == strand) & (keep.stripe == int(stripe))
    row = conform(pd.DataFrame([{"camera": camera, "frame": int(frame), "strand": strand, "stripe": int(stripe),
                                 "x": np.nan if lost else float(x), "y": np.nan if lost else float(y),
                                 "lost": bool(lost)}]), CORRECTIONS)
    keep = keep[~same]
    return conform(pd.concat([keep, row], ignore_index=True) if len(keep) else row, CORRECTIONS)


#: a detection this close (pixels) to another point's name is that point's, not proposed again
EXPLAINED_PX = 3.0


def propose_strand(detections: pd.DataFrame, cameras, *, stripe_colors: dict[str, list[str]], strand: str,
                   stripe: int, camera: str, x: float, y: float, spacing: float,
                   labels: pd.DataFrame | None = None, frame: int = 0, tolerance: float = 12.0) -> pd.DataFrame:
    """Names for every stripe of `strand` in every camera, proposed from one click.

    The click snaps to the nearest detection of the stripe's dye (:func:`snap_click`).
    Its ray meets detections of that dye in other cameras at a few depths; the other
    stripes are looked for outwards from there, as 3D points where two cameras'
    detections of their dyes meet, within reach of the neighbouring stripe's
    candidates. One point (or none) per stripe is then chosen jointly along the strand:
    cameras that see it (beyond three, a camera adds little), stripe k one `spacing` from
    stripe k - 1, no sharp turns (a stripe nobody sees is skipped and the chain goes on
    past it). Each point, triangulated again, names in every camera whose image it
    projects into the detection of its dye that lies within 1.5 px of where the other
    cameras put it; elsewhere the stripe is "not visible" (NaN). A name is only as good
    as its detection: a detection pulled off its stripe by an occluding strand is left
    out rather than proposed.

    Parameters
    ----------
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` of frame `frame`, all cameras (other frames are ignored).
    cameras : CameraGroup
        The session's calibration.
    stripe_colors : dict
        Strand -> dyes, root to tip (``[hair.stripe_colors]``).
    strand : str
    stripe : int
        The stripe clicked (any of the strand's).
    camera : str
        The camera clicked in.
    x, y : float
        The click, pixels.
    spacing : float
        Stripe spacing, metres (``[hair] stripe_spacing``).
    labels : pandas.DataFrame, optional
        :data:`~hairlab.tables.LABELS` given so far, any cameras. A detection within 3 px of
        another point's name in its camera is not proposed; names of `strand` (at `frame`)
        are kept as given, and fix the chain: a stripe named in two cameras (that agree)
        where they triangulate, one named in one camera on its ray. The click replaces a
        name of the same stripe in `camera`.
    frame : int
    tolerance : float
        Snap distance of the click, pixels (``[labels] snap_tolerance``).

    Returns
    -------
    pandas.DataFrame, C x J rows
        :data:`~hairlab.tables.LABELS` columns plus ``support`` (int64: how many cameras name
        the stripe), one row per camera of `cameras` (C) and stripe of `strand` (J), sorted by
        camera and stripe. x, y: the detection proposed (or the name given), NaN where the
        stripe is not found in that camera (hidden, outside the image, or not detected). All
        NaN if the click snaps to no detection: there is nothing to start from.

    Raises
    ------
    ValueError
        Unknown `strand`, `camera` or `stripe`; `spacing` or `tolerance` out of range.

    Examples
    --------
    >>> from hairlab.synth import make_cameras
    >>> group = make_cameras(4, (640, 360), np.random.default_rng(0))
    >>> X = np.array([[0.0, 0.01 * k, 1.5 - 0.04 * k] for k in range(3)])   # a strand, 4 cm stripes
    >>> dyes = ["red", "green", "blue"]
    >>> uv = group.project(X)                                             # (C, 3, 2)
    >>> det = pd.DataFrame([{"camera": n, "frame": 0, "x": u, "y": v, "area": 30, "color": dyes[k]}
    ...                     for c, n in enumerate(group.names) for k, (u, v) in enumerate(uv[c])])
    >>> out = propose_strand(det, group, stripe_colors={"s00": dyes}, strand="s00", stripe=0,
    ...                      camera="cam0", x=uv[0, 0, 0] + 2, y=uv[0, 0, 1], spacing=0.04)
    >>> len(out), bool(np.allclose(out[["x", "y"]].to_numpy(), uv.reshape(-1, 2))), out.support.tolist()[:3]
    (12, True, [4, 4, 4])

    The napari plugin names what was found:

    >>> lab = empty(LABELS)
    >>> for r in out.dropna(subset=["x"]).itertuples():
    ...     lab = name_point(lab, camera=r.camera, frame=r.frame, strand=r.strand, stripe=r.stripe, x=r.x, y=r.y)
    >>> len(lab)
    12
    """
    from .track.proposals import fill_names, propose_chain

    if strand not in stripe_colors:
        raise ValueError(f"strand: {strand!r} is not one of {list(stripe_colors)}")
    dyes = list(stripe_colors[strand])
    names = list(cameras.names)
    if camera not in names:
        raise ValueError(f"camera: {camera!r} is not one of {names}")
    if not (0 <= int(stripe) < len(dyes)):
        raise ValueError(f"stripe: expected 0 to {len(dyes) - 1} for {strand!r}, got {stripe}")
    if not (np.isfinite(spacing) and spacing > 0):
        raise ValueError(f"spacing: expected a positive number of metres, got {spacing}")
    if tolerance < 0:
        raise ValueError(f"tolerance: expected >= 0, got {tolerance}")
    stripe, frame = int(stripe), int(frame)
    C, J = len(names), len(dyes)
    cam_of = {n: i for i, n in enumerate(names)}

    det = detections if detections is not None and len(detections) else None
    if det is not None and "frame" in det.columns:
        det = det[det.frame == frame]
    every: dict[tuple[int, str], np.ndarray] = {}
    if det is not None and len(det):
        ci_all = det.camera.astype(str).map(cam_of)
        xy_all = det[["x", "y"]].to_numpy(float)
        col_all = det.color.astype(str).to_numpy()
        good = ci_all.notna().to_numpy() & np.isfinite(xy_all).all(axis=1)
        ci_all = ci_all.to_numpy()
        for d in set(dyes):
            m = good & (col_all == d)
            for c in np.unique(ci_all[m]).astype(int):
                every[c, d] = xy_all[m & (ci_all == c)]

    obs = np.full((C, J, 2), np.nan)
    others: dict[int, np.ndarray] = {}
    if labels is not None and len(labels):
        lab = conform(labels, LABELS)
        lab = lab[(lab.frame == frame) & lab.camera.isin(names)]
        mine = lab.strand == strand
        for r in lab[mine & lab.stripe.between(0, J - 1)].itertuples():
            obs[cam_of[r.camera], int(r.stripe)] = (r.x, r.y)
        for c, g in lab[~mine].groupby("camera"):
            others[cam_of[c]] = g[["x", "y"]].to_numpy(float)

    ci = cam_of[camera]
    D = every.get((ci, dyes[stripe]))
    sx, sy, snapped = snap_click(x, y, pd.DataFrame({"x": D[:, 0], "y": D[:, 1], "color": dyes[stripe]})
                                 if D is not None else pd.DataFrame({"x": [], "y": [], "color": []}),
                                 color=dyes[stripe], tolerance=tolerance)
    names_xy = np.full((C, J, 2), np.nan)
    if snapped:
        from .track.first_frame import min_distance

        obs[ci, stripe] = (sx, sy)
        # a detection already named (by another point, or by this strand's names) is not proposed again
        taken = {}
        for (c, d), Dc in every.items():
            given = obs[c][np.isfinite(obs[c]).all(axis=1)]
            taken[c, d] = (min_distance(Dc, others.get(c)) < EXPLAINED_PX) | (min_distance(Dc, given) < EXPLAINED_PX)
        X, names_xy, _ = propose_chain(cameras, dyes, obs, every, taken, float(spacing), stripe)
        names_xy = fill_names(cameras, dyes, names_xy, X, every, taken)

    found = np.isfinite(names_xy).all(axis=-1)  # (C, J)
    support = np.broadcast_to(found.sum(axis=0), (C, J))
    order = np.argsort(np.array(names, dtype=object), kind="stable")  # rows by camera name, then stripe
    out = pd.DataFrame({"camera": np.repeat(np.array(names, dtype=object)[order], J), "frame": frame,
                        "strand": strand, "stripe": np.tile(np.arange(J), C),
                        "x": names_xy[order, :, 0].ravel(), "y": names_xy[order, :, 1].ravel(),
                        "support": support[order].ravel().astype(np.int64)})
    return conform(out, {**LABELS, "support": "int64"})


def stripe_at_click(x: float, y: float, proposed: pd.DataFrame, detections: pd.DataFrame, *, dyes: list[str],
                    tolerance: float = 12.0, reach: float = 0.8) -> tuple[int, float, float] | None:
    """Which unnamed stripe of a proposed strand a click in one camera names, if any.

    While a strand's names are proposed, a click on a stripe the proposal left unnamed
    adds it: the click snaps to the nearest detection (of any dye, within `tolerance`
    px), and names the unnamed stripe of that dye whose named neighbours in this camera
    put it nearest the click, within `reach` of their spacing. A click anywhere else is
    not about this strand (None): a stripe with no named neighbour on either side in
    this camera is not guessed at.

    Parameters
    ----------
    x, y : float
        The click (pixels).
    proposed : pandas.DataFrame
        The strand's proposed names in the clicked camera (LABELS columns, one row per
        stripe; x, y NaN where unnamed).
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS` of that camera and frame.
    dyes : list of str
        The strand's dyes, root to tip.

    Returns
    -------
    (stripe, x, y) or None
        The stripe and the detection it is named at.

    Examples
    --------
    >>> from hairlab.tables import DETECTIONS
    >>> det = conform(pd.DataFrame({"camera": "c", "frame": 0, "x": [10.0, 10.0, 10.0], "y": [0.0, 20.0, 40.0],
    ...                             "area": 30, "color": ["red", "green", "blue"]}), DETECTIONS)
    >>> rows = pd.DataFrame({"camera": "c", "frame": 0, "strand": "s", "stripe": [0, 1, 2],
    ...                      "x": [10.0, np.nan, 10.0], "y": [0.0, np.nan, 40.0]})
    >>> stripe_at_click(11.0, 19.0, rows, det, dyes=["red", "green", "blue"])
    (1, 10.0, 20.0)
    >>> stripe_at_click(60.0, 19.0, rows, det, dyes=["red", "green", "blue"]) is None
    True
    """
    from .track.proposals import _between

    if not len(detections):
        return None
    d = np.hypot(detections.x.to_numpy(float) - x, detections.y.to_numpy(float) - y)
    k = int(np.argmin(d))
    if d[k] > tolerance:
        return None
    sx, sy, dye = float(detections.x.iloc[k]), float(detections.y.iloc[k]), str(detections.color.iloc[k])
    rows = proposed.sort_values("stripe")
    named = rows[["x", "y"]].to_numpy(float)
    best = None
    for j in np.flatnonzero(~np.isfinite(named).all(axis=1)):
        if dyes[int(rows.stripe.iloc[j])] != dye:
            continue
        where, step = _between(named, int(j))  # only where named neighbours say where it must be
        off = np.hypot(sx - where[0], sy - where[1]) if step > 0 else np.inf
        if off <= reach * step and (best is None or off < best[0]):
            best = (off, int(rows.stripe.iloc[j]), sx, sy)
    return (best[1], best[2], best[3]) if best else None
