"""The STRANDS table as CSV."""

from __future__ import annotations

import os
from pathlib import Path

import pandas as pd

from ..io import write_csv

__all__ = ["write_strands_csv"]


def write_strands_csv(path: str | os.PathLike, strands: pd.DataFrame) -> Path:
    """The STRANDS table as CSV (frame, strand, node, x, y, z, kind), atomically."""
    write_csv(strands, path)
    return Path(path)


def _csv_exporter(path, strands, *, roots, cards, fps, card_width, card_taper, options):
    """The ``"csv"`` exporter (registered in :mod:`hairlab.registry`): :func:`write_strands_csv`."""
    return write_strands_csv(path, strands)
