"""Plots of a session's result that locate failures: per-strand time series and the identity timeline.

Every function returns a matplotlib :class:`~matplotlib.figure.Figure` (no pyplot
state is left behind, so notebooks and scripts call them alike); :func:`save_qa`
writes a set of them to a QA folder in one call.

>>> from hairlab.plots import strand_colors
>>> sorted(strand_colors(["a", "b"]))
['a', 'b']
"""

from __future__ import annotations

import colorsys
import os
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["strand_colors", "strand_rgb", "identity_timeline", "plot_identity_timeline", "plot_strand_series",
           "plot_agreement", "save_qa", "IDENTITY_CODES", "STATUS_COLORS"]

#: identity timeline codes: what a strand's tracked points are in a frame, against the truth
IDENTITY_CODES = {"right": 0, "swapped": 1, "lost": 2}
#: colours of the 3D point status (the same in the 3D view, the notebooks and the plots)
STATUS_COLORS = {"measured": "#4c78a8", "interpolated": "#f2c300", "pattern": "#ff8c1a", "held": "#d44ed4",
                 "missing": "#8c8c8c"}
_IDENTITY_COLORS = ("#3aa655", "#d62728", "#bdbdbd")


def strand_colors(names, *, saturation: float = 0.75, value: float = 0.9) -> dict[str, tuple[float, float, float]]:
    """A qualitative colour per strand that keeps neighbours apart.

    Parameters
    ----------
    names : sequence of str
        Strand names in their order round the head (``[hair] strands``).

    Returns
    -------
    dict
        name -> (r, g, b) in 0..1. Hues step by the golden ratio along `names`, so
        neighbours differ by more than a third of the colour wheel and no two strands
        of up to about 20 share a hue.
    """
    names = list(names)
    return {n: colorsys.hsv_to_rgb((0.07 + i * 0.618034) % 1.0, saturation, value) for i, n in enumerate(names)}


def strand_rgb(names, strands) -> np.ndarray:
    """(N, 3) colour of each strand of `names`: :func:`strand_colors` over the order round the head.

    The one palette of the 3D view (``--color-by strand``) and the napari plugin (C), so that a
    strand has the same colour in both.

    Parameters
    ----------
    names : sequence of str
        A strand name per row.
    strands : sequence of str
        ``[hair] strands`` (their order round the head); names not in it follow, sorted.
    """
    names = np.asarray(names, dtype=object).reshape(-1)
    order = list(strands)
    order += sorted(set(map(str, names)) - set(order))
    cols = strand_colors(order)
    if not len(names):
        return np.empty((0, 3))
    return np.array([cols[str(n)] for n in names], dtype=np.float64)


def identity_timeline(tracks2d: pd.DataFrame, truth2d: pd.DataFrame, *, tolerance: float = 5.0) -> pd.DataFrame:
    """What each strand's tracked points are in each frame, against the truth of a synthetic capture.

    A tracked point is *right* within `tolerance` px of its own true projection, or when
    its own true stripe is still the nearest (a partly hidden band's centroid moves off its
    centre); *swapped* when another true stripe is nearer than its own, or it lies more than
    ``4 * tolerance`` px from its own (it is on something else); *lost* when the tracker has
    no position for a visible true stripe. Per strand and frame the worst over its stripes
    and cameras counts: swapped over lost over right.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`.
    truth2d : pandas.DataFrame
        :data:`~hairlab.tables.TRUTH2D`.
    tolerance : float
        Pixels.

    Returns
    -------
    pandas.DataFrame
        frame, strand, state (right, swapped, lost), swapped and lost (counts of points),
        points (visible truth points of the strand in that frame).
    """
    from scipy.spatial import cKDTree

    key = ["camera", "frame", "strand", "stripe"]
    t = truth2d[truth2d.in_frame & (truth2d.visible > 0.5)][key + ["x", "y"]]
    if not len(t):
        return pd.DataFrame({"frame": pd.Series(dtype="int64"), "strand": pd.Series(dtype="str"),
                             "state": pd.Series(dtype="str"), "swapped": pd.Series(dtype="int64"),
                             "lost": pd.Series(dtype="int64"), "points": pd.Series(dtype="int64")})
    m = t.merge(tracks2d[key + ["x", "y"]], on=key, how="left", suffixes=("_t", "")).reset_index(drop=True)
    d = np.hypot(m.x - m.x_t, m.y - m.y_t).to_numpy()
    # the nearest true stripe (any, in the same camera and frame): one tree, camera x frame a far third axis
    every = truth2d[truth2d.in_frame]
    groups = pd.MultiIndex.from_frame(every[["camera", "frame"]])
    uniq = pd.Index(groups.unique())
    tree = cKDTree(np.c_[every[["x", "y"]].to_numpy(float), 1e7 * uniq.get_indexer(groups)])
    found = np.isfinite(d)
    g = uniq.get_indexer(pd.MultiIndex.from_frame(m[["camera", "frame"]]))
    nearest = np.full(len(m), np.inf)
    if found.any():
        nearest[found], _ = tree.query(np.c_[m[["x", "y"]].to_numpy(float)[found], 1e7 * g[found]])
    m["swapped"] = found & (d > tolerance) & ((nearest < d - 1e-9) | (d > 4 * tolerance))
    m["lost"] = ~found
    g = m.groupby(["frame", "strand"]).agg(swapped=("swapped", "sum"), lost=("lost", "sum"),
                                           points=("swapped", "size")).reset_index()
    g["state"] = np.where(g.swapped > 0, "swapped", np.where(g.lost > 0, "lost", "right"))
    return g[["frame", "strand", "state", "swapped", "lost", "points"]].astype(
        {"swapped": "int64", "lost": "int64", "points": "int64"})


def _figure(figsize):
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


def plot_identity_timeline(timeline: pd.DataFrame, *, strands=None, title: str | None = None):
    """The identity timeline as an image: strand (rows) x frame (columns).

    Each cell is coloured by the share of the strand's visible points (over all cameras and
    stripes) that sit on another stripe: green none, through yellow, to red for half or more;
    grey where points were lost and none swapped; white where the strand was not visible.

    Parameters
    ----------
    timeline : pandas.DataFrame
        :func:`identity_timeline`.
    strands : sequence of str, optional
        Row order (default: sorted).

    Returns
    -------
    matplotlib.figure.Figure
        Its first axes' image holds the shares (NaN: no visible point; -1: lost only).
    """
    from matplotlib.colors import LinearSegmentedColormap

    strands = list(strands) if strands is not None else sorted(timeline.strand.unique())
    frames = np.arange(int(timeline.frame.max()) + 1) if len(timeline) else np.arange(0)
    grid = np.full((len(strands), len(frames)), np.nan)
    if len(timeline):
        r = pd.Index(strands).get_indexer(timeline.strand)
        ok = r >= 0
        share = (timeline.swapped / timeline.points.clip(lower=1)).to_numpy(float)
        share = np.where((timeline.state == "lost").to_numpy(), -1.0, share)
        grid[r[ok], timeline.frame.to_numpy()[ok]] = share[ok]
    fig = _figure((max(7.5, 0.06 * len(frames) + 3.5), 0.28 * len(strands) + 1.6))
    ax = fig.add_subplot()
    cmap = LinearSegmentedColormap.from_list("identity", [_IDENTITY_COLORS[0], "#f2d43d", _IDENTITY_COLORS[1]])
    cmap.set_under(_IDENTITY_COLORS[2])
    cmap.set_bad("white")
    im = ax.imshow(np.ma.masked_invalid(grid), aspect="auto", interpolation="nearest", cmap=cmap, vmin=0.0, vmax=0.5,
                   extent=(-0.5, len(frames) - 0.5, len(strands) - 0.5, -0.5))
    ax.set_yticks(range(len(strands)), strands, fontsize=8)
    ax.set_xlabel("frame")
    ax.set_ylabel("strand")
    share = {k: float((timeline.state == k).mean()) if len(timeline) else 0.0 for k in IDENTITY_CODES}
    ax.set_title(title or "identity vs truth: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in share.items())
                 + " of strand-frames", fontsize=10)
    bar = fig.colorbar(im, ax=ax, extend="both", pad=0.01)
    bar.set_label("share of the strand's points swapped\n(all cameras; grey: lost only)", fontsize=8)
    bar.set_ticks([0, 0.25, 0.5], labels=["0 (right)", "0.25", ">= 0.5"])
    return fig


def plot_strand_series(points3d: pd.DataFrame, strand: str, *, stripes=None, fps: float | None = None,
                       errors: pd.DataFrame | None = None):
    """Time series of one strand's stripes: position, speed, reprojection error, cameras used, status shading.

    Parameters
    ----------
    points3d : pandas.DataFrame
        :data:`~hairlab.tables.POINTS3D`.
    strand : str
    stripes : sequence of int, optional
        Stripes to draw (default all).
    fps : float, optional
        Frame rate: speed in m/s (else mm per frame).
    errors : pandas.DataFrame, optional
        :func:`hairlab.evaluate.point_errors` (synthetic captures): adds the 3D error against the truth.

    Returns
    -------
    matplotlib.figure.Figure
        One row per quantity, one line per stripe (lighter towards the tip); the
        background of each row is shaded where the strand's points were filled
        rather than measured (yellow interpolated, orange pattern, magenta held).
    """
    p = points3d[points3d.strand == strand].sort_values(["stripe", "frame"])
    if not len(p):
        raise ValueError(f"strand: {strand!r} is not in points3d")
    stripes = sorted(p.stripe.unique()) if stripes is None else list(stripes)
    rows = 5 if errors is not None else 4
    fig = _figure((9.0, 1.7 * rows + 0.6))
    axes = fig.subplots(rows, 1, sharex=True)
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    e = None
    if errors is not None:
        e = errors[errors.strand == strand].set_index(["stripe", "frame"]).error_mm
    for k, j in enumerate(stripes):
        q = p[p.stripe == j]
        f = q.frame.to_numpy()
        xyz = q[["x", "y", "z"]].to_numpy(float)
        c = cmap(0.85 * k / max(len(stripes) - 1, 1))
        axes[0].plot(f, 1000 * (xyz[:, 2] - np.nanmean(xyz[:, 2])), color=c, lw=1.2, label=f"stripe {j}")
        step = np.linalg.norm(np.diff(xyz, axis=0), axis=1) * 1000  # mm per frame
        speed = step * fps / 1000 if fps else step
        axes[1].plot(f[1:], speed, color=c, lw=1.2)
        axes[2].plot(f, q.reprojection_error.to_numpy(float), color=c, lw=1.2)
        axes[3].step(f, q.n_cameras.to_numpy(), where="mid", color=c, lw=1.2)
        if e is not None:
            axes[4].plot(f, e.reindex(pd.MultiIndex.from_arrays([np.full(len(f), j), f])).to_numpy(), color=c, lw=1.2)
    # status shading: a frame is shaded by the most common filled status of the strand there
    st = p.groupby("frame").status.agg(lambda s: s[s != "measured"].mode().iat[0] if (s != "measured").any() else "")
    for ax in axes:
        for fr, s in st.items():
            if s:
                ax.axvspan(fr - 0.5, fr + 0.5, color=STATUS_COLORS.get(s, "#cccccc"), alpha=0.25, lw=0)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("height z\n(mm from mean)")
    axes[1].set_ylabel("speed (m/s)" if fps else "speed\n(mm / frame)")
    axes[2].set_ylabel("reprojection\nerror (px)")
    axes[3].set_ylabel("cameras used")
    if e is not None:
        axes[4].set_ylabel("3D error vs\ntruth (mm)")
    axes[-1].set_xlabel("frame")
    axes[0].legend(fontsize=7, ncol=min(len(stripes), 6), loc="upper left", bbox_to_anchor=(0, 1.35), frameon=False)
    fig.suptitle(f"strand {strand}  (shaded: filled frames, yellow interpolated, orange pattern, magenta held)",
                 fontsize=10)
    return fig


def plot_agreement(agreement: pd.DataFrame, *, column: str = "inside", errors: pd.Series | None = None):
    """Agreement of the reprojection with the dye regions over time, one line per camera.

    Parameters
    ----------
    agreement : pandas.DataFrame
        :func:`hairlab.agreement.agreement_table`.
    column : {"inside", "overlap"}
    errors : pandas.Series, optional
        Median 3D error (mm) per frame against the truth, drawn on a second axis.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = _figure((9.0, 3.4))
    ax = fig.add_subplot()
    for cam, g in agreement.groupby("camera"):
        ax.plot(g.frame, g[column], lw=1, alpha=0.7, label=cam)
    mean = agreement.groupby("frame")[column].mean()
    ax.plot(mean.index, mean.to_numpy(), color="k", lw=2.2, label="mean")
    ax.set_xlabel("frame")
    ax.set_ylabel({"inside": "stripe centres inside\ntheir dye region (share)",
                   "overlap": "rendered bands ∩ dye regions\n(IoU)"}.get(column, column))
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.09 if errors is not None else 1.0, 1.0), frameon=False)
    if errors is not None:
        ax2 = ax.twinx()
        ax2.plot(errors.index, errors.to_numpy(), color="#d62728", lw=1.8, ls="--")
        ax2.set_ylabel("median 3D error (mm)", color="#d62728")
    ax.set_title(f"reprojection vs detected dye regions ({column})", fontsize=10)
    return fig


def save_qa(figures: dict, folder: str | os.PathLike, *, dpi: int = 110) -> list[Path]:
    """Write `figures` (name -> Figure) to ``folder/<name>.png``, each atomically; the paths."""
    from .io import atomic_path

    folder = Path(folder)
    out = []
    for name, fig in figures.items():
        path = folder / f"{name}.png"
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=dpi)
        out.append(path)
    return out
