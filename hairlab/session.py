"""A capture session on disk, and its validation.

::

    SESSION/hairlab.toml            configuration (see hairlab.config)
    SESSION/calibration.toml        the camera group, anipose format
    SESSION/videos/<camera>.mp4     one video per camera
    SESSION/labels/first_frame.csv  camera,frame,strand,stripe,x,y
    SESSION/output/                 everything hairlab writes

:meth:`Session.problems` lists every problem found (``hairlab check``);
:meth:`Session.validate` raises the first one as a one-line
:class:`~hairlab.errors.HairlabError`.
"""

from __future__ import annotations

import os
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from .camera import CameraGroup
from .config import Config, load_config
from .errors import HairlabError
from .io import read_csv
from .tables import LABELS
from .video import VideoReader

__all__ = ["Session"]

OUTPUTS = {
    "detections": "detections.parquet",
    "tracks2d": "tracks2d.parquet",
    "points3d": "points3d.parquet",
    "strands": "strands.parquet",
    "roots": "roots.parquet",
    "cards": "cards.parquet",
}


class Session:
    """A session folder.

    Parameters
    ----------
    path : path-like
        The session folder or its ``hairlab.toml``.
    """

    def __init__(self, path: str | os.PathLike):
        path = Path(path)
        if path.is_dir():
            path = path / "hairlab.toml"
        if not path.exists():
            raise HairlabError(path, "no hairlab.toml here (is this a session folder?)")
        self.config_path = path
        self.root = path.parent
        self.config: Config = load_config(path)

    def __repr__(self) -> str:
        return f"Session({str(self.root)!r}, cameras={self.config.cameras})"

    # -- paths ------------------------------------------------------------
    def path(self, relative: str) -> Path:
        """A path from the configuration, relative to the session folder."""
        return (self.root / relative) if not os.path.isabs(relative) else Path(relative)

    @property
    def output_dir(self) -> Path:
        return self.root / "output"

    def output(self, name: str) -> Path:
        """Path of an output table: ``detections``, ``tracks2d``, ``points3d``, ``strands``, ``roots``, ``cards``."""
        return self.output_dir / OUTPUTS[name]

    def video_path(self, camera: str) -> Path:
        return self.path(self.config.capture.videos[camera])

    @property
    def labels_path(self) -> Path:
        return self.path(self.config.labels.first_frame)

    # -- inputs -----------------------------------------------------------
    @cached_property
    def calibration(self) -> CameraGroup:
        """The cameras of ``[capture.videos]``, in that order, from the calibration file."""
        path = self.path(self.config.capture.calibration)
        group = CameraGroup.load(path)
        missing = [c for c in self.config.cameras if c not in group.names]
        if missing:
            raise HairlabError(path, f"lacks camera(s) {', '.join(missing)} named in {self.config_path.name}")
        return group.subset(self.config.cameras)

    @cached_property
    def n_frames(self) -> int:
        """Frames per video (all videos must agree)."""
        counts = {}
        for cam in self.config.cameras:
            with VideoReader(self.video_path(cam)) as v:
                counts[cam] = v.frame_count
        if len(set(counts.values())) > 1:
            desc = ", ".join(f"{c}={n}" for c, n in counts.items())
            raise HairlabError(self.video_path(self.config.cameras[0]).parent,
                               f"videos have different frame counts ({desc})")
        return next(iter(counts.values()))

    def labels(self) -> pd.DataFrame:
        """The first-frame labels, validated (:data:`~hairlab.tables.LABELS`)."""
        path = self.labels_path
        df = read_csv(path, list(LABELS))
        problems = _label_problems(df, self.config, path)
        if problems:
            raise HairlabError(path, problems[0])
        from .tables import conform

        return conform(df[list(LABELS)], LABELS)

    @property
    def corrections_path(self) -> Path:
        return self.path(self.config.labels.corrections)

    @property
    def not_visible_path(self) -> Path:
        """``labels/not_visible.csv``: the stripes the user says a camera cannot see (napari naming)."""
        return self.path(self.config.labels.not_visible)

    def corrections(self) -> pd.DataFrame:
        """The user's corrections, validated (:data:`~hairlab.tables.CORRECTIONS`); empty without the file.

        ``lost`` may be left out (false) or empty; a row that is not lost needs x and y.
        """
        from .tables import CORRECTIONS, conform, empty

        path = self.corrections_path
        if not path.exists():
            return empty(CORRECTIONS)
        df = read_csv(path, ["camera", "frame", "strand", "stripe", "x", "y"])
        if not len(df):
            return empty(CORRECTIONS)
        lost = df["lost"] if "lost" in df.columns else pd.Series(False, index=df.index)
        lost = lost.map(lambda v: str(v).strip().lower() in ("1", "true", "yes", "lost"))
        df = df.assign(lost=lost)
        checked = df.assign(x=df.x.where(~lost, 0.0), y=df.y.where(~lost, 0.0))
        problems = _label_problems(checked, self.config, path, self.n_frames)
        if problems:
            raise HairlabError(path, problems[0])
        return conform(df[list(CORRECTIONS)], CORRECTIONS)

    # -- validation -------------------------------------------------------
    def problems(self, *, labels: bool = True) -> list[str]:
        """Every problem found, each one line naming its file (`labels`: check the first-frame labels too)."""
        out: list[str] = []
        cfg = self.config
        try:
            group = self.calibration
        except HairlabError as exc:
            out.append(str(exc))
            group = None
        counts = {}
        for cam in cfg.cameras:
            try:
                with VideoReader(self.video_path(cam)) as v:
                    counts[cam] = v.frame_count
                    if group is not None and cam in group.names and tuple(v.size) != tuple(group[cam].size):
                        out.append(f"{self.video_path(cam)}: frame size {v.size[0]}x{v.size[1]} differs from "
                                   f"the calibrated size {group[cam].size[0]}x{group[cam].size[1]}")
                    if counts[cam] == 0:
                        out.append(f"{self.video_path(cam)}: video has no frames")
            except HairlabError as exc:
                out.append(str(exc))
        for cam, rel in cfg.capture.background.items():
            p = self.path(rel)
            try:
                VideoReader(p).close()
            except HairlabError as exc:
                out.append(str(exc))
        if len(set(counts.values())) > 1:
            desc = ", ".join(f"{c}={n}" for c, n in counts.items())
            out.append(f"{self.video_path(cfg.cameras[0]).parent}: videos have different frame counts ({desc})")
        if not labels:
            return out
        try:
            df = read_csv(self.labels_path, list(LABELS))
            n = next(iter(counts.values())) if counts and len(set(counts.values())) == 1 else None
            out += [f"{self.labels_path}: {p}" for p in _label_problems(df, cfg, self.labels_path, n)]
        except HairlabError as exc:
            out.append(str(exc))
        return out

    def validate(self, *, labels: bool = True) -> None:
        """Raise the first problem found, if any (`labels`: check the first-frame labels too)."""
        problems = self.problems(labels=labels)
        if problems:
            exc = HairlabError(None, problems[0])
            raise exc


def _label_problems(df: pd.DataFrame, cfg: Config, path, n_frames: int | None = None) -> list[str]:
    out = []
    if not len(df):
        return ["no labels: name the first-frame points of at least two cameras"]
    unknown_cam = sorted(set(df.camera.astype(str)) - set(cfg.cameras))
    if unknown_cam:
        out.append(f"unknown camera(s) {', '.join(unknown_cam)} (cameras: {', '.join(cfg.cameras)})")
    unknown = sorted(set(df.strand.astype(str)) - set(cfg.hair.strands))
    if unknown:
        out.append(f"unknown strand(s) {', '.join(unknown)}")
    for col in ("frame", "stripe", "x", "y"):
        vals = pd.to_numeric(df[col], errors="coerce")
        bad = vals.isna()
        if bad.any():
            out.append(f"row {int(np.flatnonzero(bad)[0]) + 2}: {col} is not a number ({df[col][bad].iloc[0]!r})")
    stripe = pd.to_numeric(df.stripe, errors="coerce")
    bad = (stripe < 0) | (stripe >= cfg.hair.stripes_per_strand) | (stripe != stripe.round())
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        out.append(f"row {i + 2}: stripe {df.stripe.iloc[i]} out of range 0..{cfg.hair.stripes_per_strand - 1}")
    frame = pd.to_numeric(df.frame, errors="coerce")
    hi = n_frames if n_frames is not None else np.inf
    bad = (frame < 0) | (frame >= hi)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        out.append(f"row {i + 2}: frame {df.frame.iloc[i]} out of range")
    return out
