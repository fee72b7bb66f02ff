"""What a detector returns: the stripe regions of one frame (:class:`Regions`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Regions:
    """The stripe regions a detector found in one frame: arrays of one entry per region.

    What every detector returns (:mod:`hairlab.registry`, kind ``"detector"``); pixels, x the
    column and y the row.
    """

    x: np.ndarray
    y: np.ndarray
    #: pixels (int64)
    area: np.ndarray
    #: index into :data:`~hairlab.tables.DYES` (int64)
    dye: np.ndarray
    #: mean colour likelihood of the region's pixels, in (0, 1]; NaN if not measured
    confidence: np.ndarray
    #: radians, of the long axis from the x axis; NaN if not measured
    orientation: np.ndarray
    #: long axis / short axis; NaN if not measured
    elongation: np.ndarray

    @classmethod
    def empty(cls) -> "Regions":
        """No regions (typed arrays of length 0)."""
        e = np.empty(0)
        return cls(e, e, np.empty(0, np.int64), np.empty(0, np.int64), e, e, e)

    @classmethod
    def centroids(cls, x, y, area, dye) -> "Regions":
        """Regions of position, area and dye only (confidence and shape NaN)."""
        nan = np.full(len(x), np.nan)
        return cls(np.asarray(x, np.float64), np.asarray(y, np.float64), np.asarray(area, np.int64),
                   np.asarray(dye, np.int64), nan, nan, nan)

    def __len__(self) -> int:
        return len(self.x)


def _shape(cxx, cyy, cxy):
    """Orientation (radians, of the long axis from the x axis) and elongation (long / short axis)."""
    half = np.sqrt(np.maximum(((cxx - cyy) / 2) ** 2 + cxy ** 2, 0))
    l1, l2 = (cxx + cyy) / 2 + half, np.maximum((cxx + cyy) / 2 - half, 1e-6)
    return 0.5 * np.arctan2(2 * cxy, cxx - cyy), np.sqrt(np.maximum(l1, 1e-6) / l2)
