"""Hair cards (the end of the strands stage): a strip of quads per strand facing away from the head, with UVs.

Its joints are the strand's nodes, so a DCC tool or game engine can skin the card to the
strand's joint chain (:mod:`hairlab.export`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .config import StrandsConfig
from .tables import CARDS, conform, empty

__all__ = ["build_cards", "card_frames", "card_faces"]


def card_frames(strands: pd.DataFrame, centers: np.ndarray):
    """Per node a right-handed frame (side, tangent, normal) facing away from the head.

    Parameters
    ----------
    strands : pandas.DataFrame
        :data:`~hairlab.tables.STRANDS`.
    centers : (F, 3) array
        Head centre per frame (:func:`head_center`).

    Returns
    -------
    frames, names, xyz (F, S, N, 3), axes (F, S, N, 3, 3)
        ``axes[..., :, 0]`` is the side, ``[..., :, 1]`` the tangent (root to tip),
        ``[..., :, 2]`` the normal.
    """
    from .strands import _strand_array  # (strands re-exports this module's functions)

    frames, names, xyz = _strand_array(strands)
    T = np.gradient(xyz, axis=2)
    T /= np.maximum(np.linalg.norm(T, axis=-1, keepdims=True), 1e-12)
    out = xyz - centers[:, None, None]
    n = out - (out * T).sum(-1, keepdims=True) * T
    nn = np.linalg.norm(n, axis=-1, keepdims=True)
    # a node pointing straight at the head centre has no outward direction: use any perpendicular
    alt = np.cross(T, [0.0, 0.0, 1.0])
    alt = np.where(np.linalg.norm(alt, axis=-1, keepdims=True) > 1e-6, alt, np.cross(T, [1.0, 0.0, 0.0]))
    n = np.where(nn > 1e-9, n / np.maximum(nn, 1e-12), alt / np.linalg.norm(alt, axis=-1, keepdims=True))
    side = np.cross(T, n)
    return frames, names, xyz, np.stack([side, T, n], axis=-1)


def build_cards(strands: pd.DataFrame, centers: np.ndarray, *,
                options: StrandsConfig = StrandsConfig()) -> pd.DataFrame:
    """Hair cards: a strip of quads per strand, two vertices per node.

    Parameters
    ----------
    strands : pandas.DataFrame
        :data:`~hairlab.tables.STRANDS`.
    centers : (F, 3) array
        Head centre per frame (:func:`head_center`); cards face away from it.
    options : StrandsConfig
        ``[strands]``: ``card_width`` at the root (metres) and ``card_taper``, the width at
        the tip as a fraction of the root width.

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.CARDS`: vertex ``2 k`` / ``2 k + 1`` is node k's left / right
        edge, driven by joint k; u is 0 / 1 across, v is 0 at the root and 1 at the tip.
    """
    width, taper = options.card_width, options.card_taper
    if width <= 0 or not 0 < taper <= 1:
        raise ValueError(f"width, taper: expected width > 0 and taper in (0, 1], got {width}, {taper}")
    if not len(strands):
        return empty(CARDS)
    frames, names, xyz, axes = card_frames(strands, centers)
    F, S, N, _ = xyz.shape
    v = np.linspace(0, 1, N)
    half = 0.5 * width * (1 - (1 - taper) * v)[None, None, :, None]
    side = axes[..., 0]
    verts = np.stack([xyz - half * side, xyz + half * side], axis=3).reshape(F, S, 2 * N, 3)
    kind = strands.drop_duplicates("strand").set_index("strand").kind.reindex(names).to_numpy()
    df = pd.DataFrame({
        "frame": np.repeat(frames, S * 2 * N),
        "strand": np.tile(np.repeat(np.asarray(names, dtype=object), 2 * N), F),
        "vertex": np.tile(np.arange(2 * N), F * S),
        "joint": np.tile(np.repeat(np.arange(N), 2), F * S),
        "x": verts[..., 0].ravel(), "y": verts[..., 1].ravel(), "z": verts[..., 2].ravel(),
        "u": np.tile(np.tile([0.0, 1.0], N), F * S),
        "v": np.tile(np.repeat(v, 2), F * S),
        "kind": np.tile(np.repeat(kind, 2 * N), F),
    })
    return conform(df, CARDS)


def card_faces(nodes: int) -> np.ndarray:
    """(nodes - 1, 4) quad vertex indices of one card, counter-clockwise seen from the normal side."""
    k = np.arange(nodes - 1)
    return np.stack([2 * k, 2 * k + 1, 2 * k + 3, 2 * k + 2], axis=1)
