"""The STRANDS table as CSV."""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from ..io import atomic_path, write_csv
from ._common import Take

__all__ = ["write_strands_csv"]


def write_strands_csv(path: str | os.PathLike, strands: "pd.DataFrame | Take") -> Path:
    """The STRANDS table as CSV (frame, strand, node, x, y, z, kind), atomically.

    `strands` may be a :class:`~hairlab.export._common.Take`: its blocks are written one
    after another, in frame order (the order ``hairlab strands`` writes the table in).
    """
    if not isinstance(strands, Take):
        write_csv(strands, path)
        return Path(path)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as out:
        header = True
        for block in strands.raw("node"):
            if header or len(block):
                block.to_csv(out, index=False, header=header)
                header = False
    return Path(path)


def _csv_exporter(path, strands, *, roots, cards, fps, card_width, card_taper, options):
    """The ``"csv"`` exporter (registered in :mod:`hairlab.registry`): :func:`write_strands_csv`."""
    return write_strands_csv(path, strands)
