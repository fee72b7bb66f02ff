"""The stages run on a session: each reads its inputs, writes one table atomically.

``video -> detections -> tracks2d -> points3d``. The CLI, the napari plugin
and notebooks call these; each stage is a thin wrapper over the pure
functions of its module (:mod:`hairlab.detect`, :mod:`hairlab.track`,
:mod:`hairlab.triangulate`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .detect import background_plate, detect_video
from .io import read_parquet, write_parquet
from .session import Session
from .tables import DETECTIONS, POINTS3D, TRACKS2D, conform
from .track import track
from .triangulate import fill_gaps, triangulate_tracks

__all__ = ["run_detect", "run_track", "run_triangulate", "run", "RunReport"]


def _session(session) -> Session:
    return session if isinstance(session, Session) else Session(session)


def run_detect(session, *, progress: bool = False) -> Path:
    """Detect stripes in every camera's video; writes ``output/detections.parquet``."""
    s = _session(session)
    s.validate()
    cfg = s.config
    parts = []
    for cam in tqdm(cfg.cameras, desc="detect", unit="camera", disable=not progress):
        bg = cfg.capture.background.get(cam)
        plate = background_plate(s.path(bg)) if bg else None
        parts.append(detect_video(s.video_path(cam), camera=cam, background=plate, options=cfg.detect,
                                  progress=progress))
    det = conform(pd.concat(parts, ignore_index=True), DETECTIONS)
    return write_parquet(det, s.output("detections"))


def run_track(session, *, progress: bool = False) -> Path:
    """Snap labels and track; writes ``output/tracks2d.parquet``."""
    s = _session(session)
    cfg = s.config
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    tracks = track(det, s.labels(), stripe_colors=cfg.hair.stripe_colors, n_frames=s.n_frames,
                   method=cfg.track.method, snap_tolerance=cfg.labels.snap_tolerance,
                   max_distance=cfg.track.max_distance, cameras=s.calibration, gate=cfg.track.gate,
                   refine_gate=cfg.track.refine_gate, progress=progress)
    return write_parquet(tracks, s.output("tracks2d"))


def run_triangulate(session, *, progress: bool = False) -> Path:
    """Triangulate and fill gaps; writes ``output/points3d.parquet``."""
    s = _session(session)
    cfg = s.config
    tracks = read_parquet(s.output("tracks2d"), list(TRACKS2D))
    pts = triangulate_tracks(tracks, s.calibration, strands=cfg.hair.strands,
                             stripes_per_strand=cfg.hair.stripes_per_strand, n_frames=s.n_frames,
                             method=cfg.triangulate.method, stereo_pair=cfg.triangulate.stereo_pair or None,
                             threshold=cfg.triangulate.outlier_threshold)
    pts = fill_gaps(pts, method=cfg.triangulate.fill, max_interpolated_gap=cfg.triangulate.max_interpolated_gap)
    return write_parquet(pts, s.output("points3d"))


@dataclass
class RunReport:
    """What a full run produced."""

    session: Path
    cameras: int
    frames: int
    points: int
    measured: int
    median_reprojection_error: float
    seconds: float
    outputs: dict[str, Path] = field(default_factory=dict)

    def lines(self) -> list[str]:
        return [
            f"session           {self.session}",
            f"cameras           {self.cameras}",
            f"frames            {self.frames}",
            f"points            {self.points} frame x strand x stripe rows, {self.measured} triangulated "
            f"({100 * self.measured / max(self.points, 1):.1f} %)",
            f"reprojection      median {self.median_reprojection_error:.3f} px",
            f"run time          {self.seconds:.1f} s",
        ] + [f"output            {p}" for p in self.outputs.values()]


def run(session, *, progress: bool = False) -> RunReport:
    """Run every stage in order: detect, track, triangulate."""
    t0 = time.perf_counter()
    s = _session(session)
    s.validate()
    outputs = {
        "detections": run_detect(s, progress=progress),
        "tracks2d": run_track(s, progress=progress),
        "points3d": run_triangulate(s, progress=progress),
    }
    pts = read_parquet(outputs["points3d"], list(POINTS3D))
    measured = pts.status == "measured"
    med = float(np.nanmedian(pts.reprojection_error[measured])) if measured.any() else float("nan")
    return RunReport(s.root, len(s.config.cameras), s.n_frames, len(pts), int(measured.sum()), med,
                     time.perf_counter() - t0, outputs)
