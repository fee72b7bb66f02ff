"""A capture session on disk, and its validation.

::

    SESSION/hairlab.toml            configuration (see hairlab.config)
    SESSION/calibration.toml        the camera group, anipose format
    SESSION/videos/<camera>.mp4     one video per camera
    SESSION/labels/first_frame.csv  camera,frame,strand,stripe,x,y
    SESSION/labels/corrections.csv  camera,frame,strand,stripe,x,y,lost (optional)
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

from . import registry
from .camera import CameraGroup
from .checks import (
    MAX_LINES,
    camera_problems,
    correction_problems,
    first_labelled_frame,
    label_problems,
    parse_lost,
    read_rows,
    video_problems,
)
from .config import Config, load_config
from .errors import HairlabError, HairlabErrors
from .io import read_csv
from .tables import CORRECTIONS, LABELS, conform, empty
from .video import VideoReader

__all__ = ["Session"]

OUTPUTS = registry.OUTPUTS  # every file a stage writes, by name


class Session:
    """A session folder.

    Parameters
    ----------
    path : path-like
        The session folder or its ``hairlab.toml``.
    config : Config, optional
        The configuration to use instead of the file's (``hairlab sync`` opens a session whose
        offsets it is about to replace this way: :func:`hairlab.sync.open_for_sync`).
    """

    def __init__(self, path: str | os.PathLike, *, config: Config | None = None):
        path = Path(path)
        if path.is_dir():
            path = path / "hairlab.toml"
        if not path.exists():
            folder = path.parent if path.name == "hairlab.toml" else path
            if not folder.is_dir():
                raise HairlabError(folder, "folder not found")
            raise HairlabError(folder, "no hairlab.toml (not a hairlab session)")
        self.config_path = path
        self.root = path.parent
        self.config: Config = load_config(path) if config is None else config
        self._videos: tuple[list[str], dict, dict] | None = None  # the videos' problems, sizes, frame counts
        self._decoded = False  # whether that check decoded the last frames
        self._indices: dict = {}  # camera -> its frames' indices, by timestamps

    def __repr__(self) -> str:
        return f"Session({str(self.root)!r}, cameras={self.config.cameras})"

    # -- paths ------------------------------------------------------------
    def path(self, relative: str) -> Path:
        """A path from the configuration, relative to the session folder."""
        return (self.root / relative) if not os.path.isabs(relative) else Path(relative)

    @property
    def output_dir(self) -> Path:
        """``SESSION/output/``: everything hairlab writes."""
        return self.root / "output"

    def output(self, name: str) -> Path:
        """Path of an output, by its name in :data:`hairlab.registry.OUTPUTS`: ``detections``,
        ``color_models``, ``tracks2d``, ``points3d``, ``review``, ``strands``, ``roots``, ``cards``,
        and the exports ``usd`` (``hair.usda`` or ``.usdc``), ``gltf``, ``abc``, ``csv`` (or the
        ``file`` of an exporter registered at run time)."""
        file = OUTPUTS.get(name)
        if file is None and name in registry.names("exporter"):
            file = registry.method("exporter", name).flags.get("file")
        if file is None:
            raise ValueError(f"name: unknown output {name!r} (known: {', '.join(OUTPUTS)})")
        return self.output_dir / file.format(usd_format=self.config.export.usd_format)

    def video_path(self, camera: str) -> Path:
        """The video of `camera` (``[capture.videos]``)."""
        return self.path(self.config.capture.videos[camera])

    @property
    def labels_path(self) -> Path:
        """The first-frame labels (``[labels] first_frame``)."""
        return self.path(self.config.labels.first_frame)

    # -- inputs -----------------------------------------------------------
    @property
    def calibration_path(self) -> Path:
        """The calibration file (``[capture] calibration``)."""
        return self.path(self.config.capture.calibration)

    @cached_property
    def calibration(self) -> CameraGroup:
        """The cameras of ``[capture.videos]``, in that order, from the calibration file, checked.

        Raises
        ------
        HairlabErrors
            A camera missing, or values not finite or not physically sensible
            (:func:`hairlab.checks.camera_problems`).
        """
        path = self.calibration_path
        group = CameraGroup.load(path)
        missing = [c for c in self.config.cameras if c not in group.names]
        if missing:
            raise HairlabError(path, f"lacks camera(s) {', '.join(missing)} named in {self.config_path.name}")
        group = group.subset(self.config.cameras)
        problems = [f"camera {cam.name}: {p}" for cam in group.cameras for p in camera_problems(cam)]
        if problems:
            raise HairlabErrors(path, problems)
        return group

    @property
    def reference(self) -> str:
        """The reference camera: the first of ``[capture.videos]``; outputs are indexed by its frames."""
        return self.config.cameras[0]

    @property
    def offsets(self) -> dict[str, float]:
        """Every camera's offset in frames against the reference (``[capture.offsets]``; 0 if not listed)."""
        return {cam: float(self.config.capture.offsets.get(cam, 0.0)) for cam in self.config.cameras}

    def frame_indices(self, camera: str):
        """(N,) int: the frames `camera`'s video holds, by their timestamps (a dropped frame is missing)."""
        if camera not in self._indices:
            with VideoReader(self.video_path(camera)) as v:
                self._indices[camera] = v.frame_indices()
        return self._indices[camera]

    def frame_span(self, camera: str) -> int:
        """Frames `camera`'s video spans, by its timestamps: its last frame's index + 1."""
        idx = self.frame_indices(camera)
        return int(idx[-1]) + 1 if len(idx) else 0

    @cached_property
    def n_frames(self) -> int:
        """Frames of the common timeline: the reference camera's (its video's span, by timestamps).

        Without ``[capture.offsets]`` every video must span as many frames (dropped frames are gaps,
        not a shorter video); with them, each camera covers the reference frames its offset places it on.
        """
        spans = {cam: self.frame_span(cam) for cam in self.config.cameras}
        if not self.config.capture.offsets and len(set(spans.values())) > 1:
            raise HairlabError(self.video_path(self.config.cameras[0]).parent, _lengths_problem(spans))
        return spans[self.reference]

    def timeline(self) -> list[str]:
        """What each camera covers on the common timeline, and where they all overlap (``hairlab check``)."""
        from .timeline import coverage

        table = coverage({c: self.frame_indices(c) for c in self.config.cameras}, self.offsets)
        lines = []
        for r in table.itertuples(index=False):
            drops = f", {r.dropped} dropped ({r.dropped_frames})" if r.dropped else ""
            lines.append(f"{r.camera}: offset {_fixed(r.offset, 3, '+')}, frames 0-{r.span - 1} at reference "
                         f"{_fixed(r.first, 2)}..{_fixed(r.last, 2)}{drops}")
        lo, hi = float(table["first"].max()), float(table["last"].min())
        lines.append(f"overlap: reference frames {int(np.ceil(lo))}-{int(np.floor(hi))} are seen by every camera"
                     if hi >= lo else "overlap: no instant is seen by every camera")
        return lines

    def labels(self) -> pd.DataFrame:
        """The first-frame labels, validated (:data:`~hairlab.tables.LABELS`)."""
        path = self.labels_path
        if not path.is_file():
            raise HairlabError(path, "file not found: name the first frame's points in two cameras first (the "
                                     "napari plugin's Name tab, or a CSV of camera, frame, strand, stripe, x, y); "
                                     "hairlab detect runs without them")
        _raise(path, self._label_problems())
        return conform(_stripped(read_csv(path, list(LABELS)))[list(LABELS)], LABELS)

    @property
    def corrections_path(self) -> Path:
        """The user's corrections (``[labels] corrections``; optional)."""
        return self.path(self.config.labels.corrections)

    @property
    def not_visible_path(self) -> Path:
        """``labels/not_visible.csv``: the stripes the user says a camera cannot see (napari naming)."""
        return self.path(self.config.labels.not_visible)

    def corrections(self) -> pd.DataFrame:
        """The user's corrections, validated (:data:`~hairlab.tables.CORRECTIONS`); empty without the file.

        ``lost`` is true or false (also 1 / 0, yes / no; empty is false); a row that is not
        lost needs x and y, a lost one has none.
        """
        path = self.corrections_path
        if not path.exists():
            return empty(CORRECTIONS)
        _raise(path, self._correction_problems())
        df = read_csv(path, list(CORRECTIONS))
        if not len(df):
            return empty(CORRECTIONS)
        text, _ = read_rows(path, list(CORRECTIONS))  # lost as written ("1" and "" make pandas floats)
        df = _stripped(df).assign(lost=[parse_lost(t) for t in text.lost])
        return conform(df[list(CORRECTIONS)], CORRECTIONS)

    # -- validation -------------------------------------------------------
    def problems(self, *, labels: bool = True, deep: bool = False, decode: bool = True) -> list[str]:
        """Every problem found, each one line naming its file.

        Parameters
        ----------
        labels : bool
            Check the first-frame labels and corrections too (else only labels that exist,
            which detection learns its colours from).
        deep : bool
            Decode every frame of every video (else only the last).
        decode : bool
            False: decode no frame, only count each video's packets (for a stage that decodes
            every frame anyway and says where a video ends early: detection).
        """
        out: list[str] = []
        try:
            group = self.calibration
        except HairlabError as exc:
            out += exc.lines
            group = None
        out += self._video_problems(group, deep, decode)
        if labels or self.labels_path.exists():
            out += _prefixed(self.labels_path, self._label_problems(required=labels))
        if labels and self.corrections_path.exists():
            out += _prefixed(self.corrections_path, self._correction_problems())
        return out

    def validate(self, *, labels: bool = True, decode: bool = True) -> None:
        """Raise the first problem found, if any (`labels`: check the labels and corrections too; `decode`: see
        :meth:`problems`)."""
        problems = self.problems(labels=labels, decode=decode)
        if problems:
            raise HairlabErrors(None, problems)

    def _video_problems(self, group, deep: bool, decode: bool = True) -> list[str]:
        """Problems of the videos and background plates (the cheap check is made once per Session)."""
        if deep or self._videos is None or (decode and not self._decoded):
            self._videos = self._check_videos(group, deep, decode)
            self._decoded = decode or deep
        return self._videos[0]

    def _check_videos(self, group, deep: bool, decode: bool = True) -> tuple[list[str], dict, dict]:
        out, counts, sizes = [], {}, {}
        cfg = self.config
        for cam in cfg.cameras:
            path = self.video_path(cam)
            try:
                with VideoReader(path) as v:
                    counts[cam], sizes[cam] = v.frame_span, tuple(v.size)
                    self._indices.setdefault(cam, v.frame_indices())  # read with the span: not again by detect
                    out += _prefixed(path, video_problems(v, deep=deep, decode=decode))
            except HairlabError as exc:
                out.append(str(exc))
                continue
            if group is not None and sizes[cam] != tuple(group[cam].size):
                out.append(f"{path}: frame size {_wxh(sizes[cam])} differs from the calibrated size "
                           f"{_wxh(group[cam].size)}")
        for cam, rel in cfg.capture.background.items():
            out += self._background_problems(self.path(rel), sizes.get(cam), cam, deep, decode)
        if len(set(counts.values())) > 1 and not cfg.capture.offsets:
            out.append(f"{self.video_path(cfg.cameras[0]).parent}: {_lengths_problem(counts)}")
        elif cfg.capture.offsets and counts:
            from .timeline import coverage

            ref = cfg.cameras[0]
            if ref in counts:
                cov = coverage({c: range(n) for c, n in counts.items()}, self.offsets)
                out += [f"{self.config_path}: capture.offsets.{r.camera} = {r.offset:g} places all its frames "
                        f"outside the reference's 0-{counts[ref] - 1}" for r in cov.itertuples(index=False)
                        if r.last < 0 or r.first > counts[ref] - 1]
        if group is not None:
            sizes = {c.name: tuple(c.size) for c in group.cameras} | sizes
        return out, sizes, counts

    def _background_problems(self, path: Path, size, cam: str, deep: bool, decode: bool = True) -> list[str]:
        from .detect import BACKGROUND_FRAMES  # (detect loads compiled kernels: only when needed)

        try:
            with VideoReader(path) as v:
                if size is not None and tuple(v.size) != size:
                    return [f"{path}: frame size {_wxh(v.size)} differs from camera {cam}'s video ({_wxh(size)})"]
                return _prefixed(path, video_problems(v, deep=deep, reads=BACKGROUND_FRAMES, decode=decode))
        except HairlabError as exc:
            return [str(exc)]

    def _known(self) -> tuple[dict, int | None]:
        """Camera -> image size, and the frames per video, as far as the videos tell."""
        if self._videos is None:
            try:
                group = self.calibration
            except HairlabError:
                group = None
            self._video_problems(group, deep=False, decode=False)
        _, sizes, counts = self._videos
        n = set(counts.values())
        return sizes, (n.pop() if len(n) == 1 else None)

    def _label_rows(self) -> tuple[pd.DataFrame, list[str]]:
        if not self.labels_path.is_file():
            return pd.DataFrame(), ["file not found"]
        return read_rows(self.labels_path, list(LABELS))

    def _label_problems(self, *, required: bool = True) -> list[str]:
        rows, problems = self._label_rows()
        if not len(rows) and problems:
            return problems
        sizes, n = self._known()
        return problems + label_problems(rows, self.config, sizes, n, required=required)

    def _correction_problems(self) -> list[str]:
        rows, problems = read_rows(self.corrections_path, list(CORRECTIONS))
        if not len(rows):
            return problems
        labels, _ = self._label_rows()
        sizes, n = self._known()
        return problems + correction_problems(rows, self.config, sizes, n, first_labelled_frame(labels))


def _fixed(value: float, decimals: int, sign: str = "") -> str:
    """`value` with `decimals` decimals, never ``-0.00`` (a tiny negative rounds to zero, printed as such)."""
    return f"{round(float(value), decimals) + 0.0:{sign}.{decimals}f}"


def _lengths_problem(spans: dict) -> str:
    desc = ", ".join(f"{c}={n}" for c, n in spans.items())
    return (f"videos have different frame counts ({desc}); if the cameras were not in sync, give their "
            f"[capture.offsets] (hairlab sync finds them)")


def _stripped(df: pd.DataFrame) -> pd.DataFrame:
    """`df` with its camera and strand names stripped of spaces, as the checks read them."""
    return df.assign(camera=df.camera.astype(str).str.strip(), strand=df.strand.astype(str).str.strip())


def _wxh(size) -> str:
    return f"{size[0]}x{size[1]}"


def _prefixed(path, problems: list[str]) -> list[str]:
    """`problems` of the file `path`, at most :data:`~hairlab.checks.MAX_LINES` of them, one line each."""
    out = [f"{path}: {p}" for p in problems[:MAX_LINES]]
    if len(problems) > MAX_LINES:
        out.append(f"{path}: {len(problems) - MAX_LINES} more problem(s) not listed")
    return out


def _raise(path, problems: list[str]) -> None:
    if problems:
        raise HairlabErrors(path, problems[:MAX_LINES])
