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


class Take:
    """The STRANDS (and CARDS) table of a take, a block of frames at a time: what a writer that streams reads.

    Parameters
    ----------
    strands : callable
        ``strands()`` returns an iterator of STRANDS tables, each holding whole frames, in
        frame order (one call per pass over the take).
    cards : callable, optional
        The same for the CARDS table.

    :meth:`blocks` gives each block as :func:`exportable` gives the whole table (a strand
    never reconstructed dropped, a NaN position holding the nearest frame's); a first pass
    over the take finds what that needs (the strands with a position, each point's first
    position), so the blocks equal the whole table's rows. Only a block is held at a time,
    and a table per strand x node.
    """

    def __init__(self, strands, cards=None):
        self._raw = {"node": strands, "vertex": cards}
        self._fill = {}

    @classmethod
    def of(cls, strands: pd.DataFrame, cards: pd.DataFrame | None = None) -> "Take":
        """A take held whole: one block each."""
        return cls(lambda: iter([strands]), (lambda: iter([cards])) if cards is not None else None)

    def has(self, key: str = "node") -> bool:
        return self._raw[key] is not None

    def raw(self, key: str = "node"):
        """The blocks as stored (unfilled)."""
        return self._raw[key]()

    def _first_pass(self, key: str):
        if key not in self._fill:
            counts, first = {}, []
            for df in self._raw[key]():
                if not len(df):
                    continue
                c = df.groupby("strand")["x"].count()
                for s, n in c.items():
                    counts[s] = counts.get(s, 0) + int(n)
                # each point's first position (per column, as a bfill takes it), where not known yet
                g = df.sort_values(["strand", key, "frame"]).groupby(["strand", key])[["x", "y", "z"]].first()
                first.append(g)
            ok = {s for s, n in counts.items() if n > 0}
            if first:
                f = pd.concat(first)
                f = f.groupby(level=[0, 1], sort=False).first()  # the earliest block's first position
            else:
                f = pd.DataFrame(columns=["x", "y", "z"], dtype=float)
            self._fill[key] = (ok, f)
        return self._fill[key]

    def strands_present(self, key: str = "node") -> set:
        """The strands with a position in some frame."""
        return self._first_pass(key)[0]

    def blocks(self, key: str = "node"):
        """Yield each block as :func:`exportable` fills it (rows sorted by strand, `key`, frame within it)."""
        ok, carry = self._first_pass(key)
        carry = carry.copy()  # before a point's first position, its first; after, its last one before
        for df in self._raw[key]():
            df = df[df.strand.isin(ok)].sort_values(["strand", key, "frame"])
            if not len(df):
                yield df
                continue
            xyz = df.groupby(["strand", key])[["x", "y", "z"]].ffill()
            idx = pd.MultiIndex.from_arrays([df.strand.to_numpy(), df[key].to_numpy()])
            xyz = xyz.fillna(pd.DataFrame(carry.reindex(idx).to_numpy(), index=xyz.index, columns=["x", "y", "z"]))
            df = df.assign(**{c: xyz[c] for c in ("x", "y", "z")})
            last = df.groupby(["strand", key])[["x", "y", "z"]].last()
            carry = last.combine_first(carry)
            yield df
