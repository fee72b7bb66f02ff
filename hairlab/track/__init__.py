"""2D identity: first-frame labels snapped to detections, then tracked through time (the ``track`` stage).

:func:`track` is the stage: the user's clicks are snapped to detections
(:mod:`.seeds`), then the ``[track] method`` follows every point: ``"multiview"``
(default, :mod:`.multiview`) predicts each point in 3D and matches detections by dye
in every camera, so that cameras without labels are named too; ``"nearest"``
(:mod:`.nearest`) is the paper's tracker (§4.2.3), the nearest detection in the next
frame. Then :mod:`.occlusion` predicts, from the reconstructed strands, what other
strands hide of each band in each camera, and shifts, down-weights or drops those
observations (columns ``dx``, ``dy``, ``weight``, ``flag``). :mod:`.first_frame` names, in
the first frame, points labelled in one camera or none; :mod:`.proposals` turns one click
into a whole strand for the napari plugin.

Example
-------
>>> import pandas as pd
>>> from hairlab.config import HairConfig, TrackConfig
>>> det = pd.DataFrame({"camera": "c", "frame": [0, 1], "x": [10.0, 12.0], "y": [5.0, 6.0],
...                     "area": 50, "color": "red"})
>>> lab = pd.DataFrame({"camera": ["c"], "frame": [0], "strand": ["s00"], "stripe": [0],
...                     "x": [11.0], "y": [5.5]})
>>> hair = HairConfig(strands=["s00"], stripe_colors={"s00": ["red"]}, stripes_per_strand=1)
>>> t = track(det, lab, hair=hair, n_frames=2, options=TrackConfig(method="nearest"))
>>> t[["frame", "x", "y", "status"]].values.tolist()
[[0, 10.0, 5.0, 'labelled'], [1, 12.0, 6.0, 'tracked']]
"""

from __future__ import annotations

import pandas as pd

from ..config import AgreementConfig, HairConfig, LabelsConfig, TrackConfig, TriangulateConfig
from ..io import BLOCK_FRAMES
from .multiview import MultiviewTracker, make_tracker, track_multiview
from .nearest import track_nearest
from .occlusion import observation_quality, observation_quality_blocks
from .seeds import seeds_from_labels, snap_labels

__all__ = ["snap_labels", "seeds_from_labels", "track", "track_nearest", "track_multiview", "MultiviewTracker",
           "make_tracker", "observation_quality", "observation_quality_blocks", "track_blocks"]


def track(detections: pd.DataFrame, labels: pd.DataFrame, *, hair: HairConfig, n_frames: int, cameras=None,
          options: TrackConfig = TrackConfig(), snap_tolerance: float = LabelsConfig.snap_tolerance,
          outlier_threshold: float = TriangulateConfig.outlier_threshold,
          corrections: pd.DataFrame | None = None, progress: bool = False,
          band_width: float = AgreementConfig.width, band_length: float = AgreementConfig.band_length) -> pd.DataFrame:
    """Name and track stripe points in every camera: the ``track`` stage.

    Parameters
    ----------
    detections : pandas.DataFrame
        :data:`~hairlab.tables.DETECTIONS`.
    labels : pandas.DataFrame
        The user's clicks, :data:`~hairlab.tables.LABELS`.
    hair : HairConfig
        ``[hair]``: the strands in their order round the head (the multi-view tracker finds a
        strand nobody labelled between its neighbours in this order), their dyes and spacing.
    n_frames : int
        Frames per video.
    cameras : CameraGroup, optional
        Calibration; needed by ``"multiview"``.
    options : TrackConfig
        ``[track]``: the method (``"multiview"``: 3D prediction, one-to-one matching by dye in
        every camera, :class:`MultiviewTracker`; ``"nearest"``: the paper's tracker,
        :func:`track_nearest`; or one registered in :mod:`hairlab.registry`) and its gates.
    snap_tolerance : float
        ``[labels] snap_tolerance``: pixels, see :func:`snap_labels`.
    outlier_threshold : float
        ``[triangulate] outlier_threshold``: pixels, the multi-view tracker's own triangulation.
    corrections : pandas.DataFrame, optional
        :data:`~hairlab.tables.CORRECTIONS`; each holds at its frame (status
        ``"corrected"``) and tracking continues from it.
    progress : bool
        Show a tqdm bar.
    band_width, band_length : float
        The dyed bands' width and length (metres; ``[agreement] width``, ``band_length``), for what
        other strands hide of each (:func:`~hairlab.track.occlusion.observation_quality`, with the
        cameras and ``options.occlusion_passes`` > 0).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D` with the columns of :data:`~hairlab.tables.TRACKS2D_QUALITY`
        (each observation's shift to its stripe's centre, weight and flag).
    """
    from .. import registry

    tracker = registry.method("tracker", options.method)
    if tracker.flag("needs_cameras") and cameras is None:
        raise ValueError(f"cameras: method {options.method!r} needs the calibrated cameras")
    seeds = seeds_from_labels(labels, detections, hair.stripe_colors, snap_tolerance)
    out = tracker.load()(detections, seeds, hair=hair, n_frames=n_frames, cameras=cameras, options=options,
                         outlier_threshold=outlier_threshold, corrections=corrections, progress=progress)
    return observation_quality(out, cameras, hair=hair, n_frames=n_frames, options=options, band_width=band_width,
                               band_length=band_length, outlier_threshold=outlier_threshold)


def track_blocks(detections, labels: pd.DataFrame, *, hair: HairConfig, n_frames: int, cameras=None,
                 options: TrackConfig = TrackConfig(), snap_tolerance: float = LabelsConfig.snap_tolerance,
                 outlier_threshold: float = TriangulateConfig.outlier_threshold,
                 corrections: pd.DataFrame | None = None, progress: bool = False,
                 band_width: float = AgreementConfig.width, band_length: float = AgreementConfig.band_length,
                 block_frames: int = BLOCK_FRAMES, spill=None):
    """:func:`track` of a take read and tracked in blocks of frames: memory that does not grow with its length.

    The multi-view tracker (:meth:`MultiviewTracker.run_blocks`) carries its 3D state from one
    block to the next and holds one block's detections and history; its tracks are put aside
    (:class:`hairlab.io.Spill`) and judged block by block for what other strands hide
    (:func:`~hairlab.track.occlusion.observation_quality_blocks`). Another ``[track] method``
    is given the whole take's detections (its memory grows with the take).

    Parameters
    ----------
    detections : callable
        ``detections(start, stop)``: the :data:`~hairlab.tables.DETECTIONS` of frames [start, stop)
        (for a table on disk, :func:`hairlab.io.read_frames`).
    labels, hair, n_frames, cameras, options, snap_tolerance, outlier_threshold, corrections, progress, \
band_width, band_length
        As :func:`track`.
    block_frames : int
        Frames per block.
    spill : path-like, optional
        A folder for the tracks between the passes over the take (a temporary file, removed at the
        end); None holds them in memory.

    Yields
    ------
    pandas.DataFrame
        The rows of :func:`track` (with the quality columns), one block of frames at a time in frame
        order, each block sorted by camera, frame and point; at least one (empty) table.
    """
    from .. import registry
    from ..io import Spill, frame_blocks
    from .multiview import _multiview

    if block_frames < 1:
        raise ValueError(f"block_frames: expected >= 1, got {block_frames}")
    tracker = registry.method("tracker", options.method)
    if tracker.flag("needs_cameras") and cameras is None:
        raise ValueError(f"cameras: method {options.method!r} needs the calibrated cameras")
    first = [int(f) for f in pd.unique(labels.frame)] if len(labels) else []
    at_labels = [detections(f, f + 1) for f in first if 0 <= f < n_frames]
    seeds = seeds_from_labels(labels, pd.concat(at_labels, ignore_index=True) if at_labels
                              else detections(0, 0), hair.stripe_colors, snap_tolerance)
    del at_labels
    spans = list(frame_blocks(0, max(n_frames, 0), block_frames))
    with Spill(spill) as raw:
        if tracker.flag("incremental"):  # the trackers make_tracker builds (MultiviewTracker) run in blocks
            trk = _multiview(detections(0, 0), seeds, hair=hair, n_frames=n_frames, cameras=cameras,
                             options=options, outlier_threshold=outlier_threshold, corrections=corrections)
            for (a, b), part in zip(spans, trk.run_blocks(((a, b, detections(a, b)) for a, b in spans),
                                                          progress=progress)):
                raw.add(a, b, part)
            del trk
        else:
            det = pd.concat([detections(a, b) for a, b in spans] or [detections(0, 0)], ignore_index=True)
            out = tracker.load()(det, seeds, hair=hair, n_frames=n_frames, cameras=cameras, options=options,
                                 outlier_threshold=outlier_threshold, corrections=corrections, progress=progress)
            del det
            for a, b in spans:
                raw.add(a, b, out[(out.frame >= a) & (out.frame < b)])
            del out
        n = 0
        for part in observation_quality_blocks(raw.blocks, cameras, hair=hair, n_frames=n_frames, options=options,
                                               band_width=band_width, band_length=band_length,
                                               outlier_threshold=outlier_threshold):
            n += 1
            yield part
        if not n:  # a take of no frames: its typed empty table
            yield observation_quality(seeds.iloc[:0], cameras, hair=hair, n_frames=n_frames, options=options)
