"""What every writer of :mod:`hairlab.export` shares: the strands it can write, their widths."""

from __future__ import annotations

import numpy as np
import pandas as pd

#: display colours of the strand kinds (linear RGB)
KIND_COLORS = {"captured": (0.85, 0.55, 0.25), "densified": (0.55, 0.35, 0.2), "interior": (0.3, 0.2, 0.12)}


def exportable(df: pd.DataFrame, key: str) -> pd.DataFrame:
    """Drop strands never reconstructed; elsewhere a NaN position holds the nearest frame's."""
    ok = df.groupby("strand")["x"].transform("count") > 0
    df = df[ok].sort_values(["strand", key, "frame"])
    g = df.groupby(["strand", key])[["x", "y", "z"]]
    xyz = g.ffill().groupby([df.strand, df[key]]).bfill()
    return df.assign(**{c: xyz[c] for c in ("x", "y", "z")})


def tapered_widths(nodes: int, width: float, taper: float) -> np.ndarray:
    """(nodes,) widths root to tip, narrowing linearly to ``taper * width`` as the cards do."""
    if width <= 0 or not 0 < taper <= 1:
        raise ValueError(f"width, taper: expected width > 0 and taper in (0, 1], got {width}, {taper}")
    return width * (1 - (1 - taper) * np.linspace(0, 1, nodes))


def curves(strands: pd.DataFrame, kind: str | tuple[str, ...]):
    """Strands of some kinds as arrays: frames (F,), names (S,), xyz (F, S * N, 3) float32, N; None if none."""
    kinds = (kind,) if isinstance(kind, str) else tuple(kind)
    s = strands[strands.kind.isin(kinds)]
    if not len(s):
        return None
    # strands of the first kind first, each kind's in name order
    order = {k: i for i, k in enumerate(kinds)}
    s = s.assign(_k=s.kind.map(order)).sort_values(["frame", "_k", "strand", "node"])
    frames = np.unique(s.frame.to_numpy())
    names = list(dict.fromkeys(s[s.frame == frames[0]].strand))
    N = int(s.node.max()) + 1
    return frames, names, s[["x", "y", "z"]].to_numpy(dtype=np.float32).reshape(len(frames), len(names) * N, 3), N
