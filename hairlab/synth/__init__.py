"""Synthetic multi-camera captures with ground truth.

A sphere head carries strands of hair (extensions) with dyed bands, blown by
gusty wind in a position-based dynamics simulation with head collision, and
filmed by cameras on a circle against a white backdrop. The result is a
complete hairlab session (H.264 videos, calibration, hairlab.toml, first-frame
labels as a user would click them) plus the ground truth kept outside the
session. :func:`studio_options` (``hairlab synth --studio``) turns on what a real
studio records: motion blur over the shutter, highlights and fibres along the
strands, hand-dyed bands of uneven length and spacing (the truth follows each
band's real centre), neck and clothing, a shaded, wrinkled backdrop with the
subject's shadow and props of dye-like colours, stronger compression::

    OUT/session/...                  what a user would have
    OUT/truth/points3d.parquet       frame, strand, stripe, x, y, z (stripe centres, metres)
    OUT/truth/points2d.parquet       camera, frame, strand, stripe, x, y, visible, in_frame
    OUT/truth/head.parquet           frame, x, y, z, yaw (head centre and rotation)
    OUT/truth/roots.parquet          frame, strand, x, y, z (the scalp end of each strand)

Rendering is geometrically exact: each strand is a ribbon of constant width
whose projected centreline passes through the projected simulation nodes;
stripe bands start and end exactly on nodes. Pieces are rasterised without
anti-aliasing into a supersampled ID buffer in depth order and box-filtered
down, so no piece's edge overlaps its neighbour's and the region centroid of
an unoccluded band matches the projected stripe centre.

:mod:`.scene` (options, head, cameras, wind), :mod:`.simulate` (the strands' physics),
:mod:`.render` (images), :mod:`.capture` (:func:`synthesize`: session and truth on disk),
:mod:`.board` (calibration-board sequences for the same rig).

Example
-------
>>> from hairlab.synth import SynthOptions, synthesize
>>> paths = synthesize("out", SynthOptions(frames=10, size=(640, 360)))  # doctest: +SKIP
"""

from __future__ import annotations

from .board import board_poses, render_board_view, synthesize_board_sequence
from .capture import synthesize, truth_points3d
from .render import render_background, render_frame
from .scene import HEAD_CENTER, HEAD_RADIUS, SynthCapture, SynthOptions, make_cameras, studio_options
from .simulate import simulate

__all__ = ["SynthOptions", "SynthCapture", "simulate", "make_cameras", "render_frame", "render_background",
           "synthesize", "board_poses", "render_board_view", "synthesize_board_sequence", "HEAD_CENTER",
           "HEAD_RADIUS", "truth_points3d", "studio_options"]
