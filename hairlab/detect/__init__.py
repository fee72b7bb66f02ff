"""Stripe detection: dyed regions per frame and their centroids (the ``detect`` stage, paper §4.2).

:func:`detect_video` and :func:`detect_frame` (:mod:`.frames`) run the ``[detect] method``
(:mod:`hairlab.registry`) on each frame and return a DETECTIONS table. Two detectors are
built in:

- ``"default"`` (:mod:`.default`): each camera's dye colours learnt from the user's
  first-frame names (:mod:`.color`), regions found among the pixels surely of a dye and
  measured by likelihood-weighted moments over their whole extent, stripes of one dye
  that overlap split apart and a stripe cut by a strand in front made one again
  (:mod:`.split`); in full-HD views regions are found at half resolution and measured at
  full (compiled kernels, :mod:`._engine`);
- ``"paper"`` (:mod:`.paper`): RGB ratios per dye, background subtraction, opening,
  median filter, connected regions over an area threshold, their centroids (eq. 1).

Both work only inside the box around the dyed pixels (:mod:`.pixels`). A detector returns
:class:`Regions` (:mod:`.regions`); dyes are labelled separately, so regions of different
dyes never merge.

Example
-------
>>> import numpy as np
>>> img = np.full((40, 40, 3), 235, np.uint8)
>>> img[10:20, 10:16] = (200, 30, 30)
>>> detect_frame(img)[["x", "y", "color"]].values.tolist()
[[12.5, 14.5, 'red']]
"""

from __future__ import annotations

from .color import ColorModel, learn_color_model
from .default import default_regions
from .frames import BACKGROUND_FRAMES, background_plate, detect_frame, detect_ranges, detect_video, dye_labels
from .paper import paper_regions
from .regions import Regions

__all__ = ["detect_frame", "detect_video", "detect_ranges", "background_plate", "dye_labels", "ColorModel",
           "learn_color_model", "Regions", "default_regions", "paper_regions", "BACKGROUND_FRAMES"]
