"""``hairlab.toml``: the session configuration, parsed and validated.

The file has one table per stage. Every key is declared here, with its type and
default; an unknown key, a wrong type or a missing required key raises
:class:`~hairlab.errors.HairlabError` naming the file and the key.

Example
-------
>>> cfg = config_from_dict({
...     "capture": {"fps": 29.97, "videos": {"cam0": "videos/cam0.mp4"}},
...     "hair": {"strands": ["s00"], "stripe_colors": {"s00": ["red"] * 6}},
... })
>>> cfg.hair.stripe_spacing
0.04
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from . import registry
from .errors import HairlabError, HairlabErrors
from .tables import DYES

__all__ = [
    "Config", "CaptureConfig", "HairConfig", "LabelsConfig", "DetectConfig",
    "TrackConfig", "TriangulateConfig", "SmoothConfig", "AgreementConfig", "StrandsConfig", "ExportConfig",
    "export_formats",
    "load_config", "config_from_dict", "config_to_dict", "save_config",
]

REQUIRED = dataclasses.MISSING


@dataclass(frozen=True)
class CaptureConfig:
    """``[capture]``: the frame rate, one video per camera, the calibration file, background plates."""

    fps: float
    videos: dict[str, str]
    calibration: str = "calibration.toml"
    #: optional background plates (videos of the empty backdrop), camera -> path
    background: dict[str, str] = field(default_factory=dict)
    #: cameras not in sync, camera -> offset in frames (whole and sub-frame): that camera's frame i is
    #: the instant i + offset of the reference camera (the first of `videos`, offset 0); outputs are
    #: indexed by the reference camera's frames; a camera not listed is in sync (``hairlab sync`` finds them)
    offsets: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class HairConfig:
    """``[hair]``: the hair description every stage takes (strands, their dyes, the stripe spacing)."""

    #: strand names in their order round the head (tracking finds a strand nobody labelled between
    #: its neighbours in this list)
    strands: list[str]
    #: strand -> dye per stripe, root to tip (kept in the order of `strands`)
    stripe_colors: dict[str, list[str]]
    stripes_per_strand: int = 6
    stripe_spacing: float = 0.04  # metres, centre to centre

    @property
    def points(self):
        """(strand, stripe) of every stripe point, strands in their order round the head: the one index
        of the tracks and 3D points (a ``pandas.MultiIndex``)."""
        import pandas as pd

        return pd.MultiIndex.from_product([self.strands, range(self.stripes_per_strand)], names=["strand", "stripe"])


@dataclass(frozen=True)
class LabelsConfig:
    """``[labels]``: the user's files (first-frame names, corrections, not visible) and click snapping."""

    first_frame: str = "labels/first_frame.csv"
    #: the user's fixes of tracking failures (optional file): camera,frame,strand,stripe,x,y,lost
    corrections: str = "labels/corrections.csv"
    #: stripes the user marked as not visible in a camera's first frame (optional file): camera,strand,stripe
    not_visible: str = "labels/not_visible.csv"
    #: a click snaps to the nearest detection of the stripe's dye within this many pixels
    snap_tolerance: float = 12.0


@dataclass(frozen=True)
class DetectConfig:
    """``[detect]``: the options of the detect stage (:mod:`hairlab.detect`)."""

    #: "default" (colour models from the labels, weighted moments, split and merged stripes) or "paper" (§4.2)
    method: str = "default"
    #: a pixel is of dye c when c's share of R+G+B exceeds this
    ratio_threshold: float = 0.5
    #: ... and R+G+B is at least this (ratios of dark pixels are noise)
    min_brightness: int = 120
    #: background subtraction: max |frame - background| over channels at least this
    background_threshold: int = 40
    #: structuring element size for erosion then dilation (pixels)
    morph_kernel: int = 3
    #: median filter aperture (odd, pixels)
    median_size: int = 3
    #: connected regions smaller than this (pixels) are noise
    min_area: int = 12
    #: default detector: a pixel is of a dye within this many standard deviations of its colour
    #: (docs/tuning.md: why 8)
    color_distance: float = 8.0
    #: default detector: a region this many times the upper quartile of its frame's region areas holds
    #: several stripes (0: never split; docs/tuning.md: why 1.3)
    split_factor: float = 1.3
    #: default detector: regions are found at half resolution (and measured at full) in a camera whose
    #: named stripes cover at least this many pixels (0: always at full resolution)
    coarse_area: float = 400.0


@dataclass(frozen=True)
class TrackConfig:
    """``[track]``: the options of the track stage (:func:`hairlab.track.track`)."""

    #: "multiview" (3D prediction, one-to-one matching by dye in every camera) or
    #: "nearest" (the paper's 2D nearest neighbour)
    method: str = "multiview"
    #: "nearest": a point whose nearest detection is farther than this (pixels) is lost
    max_distance: float = 30.0
    #: "multiview": matching gate around the 3D prediction, and around the refined point (metres)
    gate: float = 0.02
    refine_gate: float = 0.008
    #: rounds of triangulate -> predict what other strands hide of each band -> fix the observations
    #: (:func:`hairlab.track.occlusion.observation_quality`; 0: observations as detected, weight 1)
    occlusion_passes: int = 2
    #: a band seen less than this share is dropped (``hidden``); less than `partial_visible`: ``partial``
    min_visible: float = 0.25
    partial_visible: float = 0.98


@dataclass(frozen=True)
class TriangulateConfig:
    """``[triangulate]``: the options of the triangulate stage (:func:`hairlab.triangulate.triangulate`)."""

    #: "robust" (N-view DLT, outlier views rejected, refined), "dlt" (plain N-view)
    #: or "parallel" (the paper's rectified two-camera stereo, eq. 2)
    method: str = "robust"
    #: a view reprojecting farther than this (pixels) is rejected by "robust"
    outlier_threshold: float = 3.0
    #: "robust": a point whose views kept weigh less than this in all (tracks2d ``weight``: partly hidden or
    #: merged views count for less) is not measured but filled; 0: any two views measure
    min_weight: float = 0.5
    #: "robust": a point of four views or more is solved again with each view weighted by
    #: 1 / (1 + (r / view_scale)^2) of its reprojection error r (pixels; 0: off), so views a few pixels off
    #: count for less than those that agree
    view_scale: float = 0.5
    #: a measured point whose segments to its strand neighbours are off their measured length (median over
    #: the take) by more than this share is rejected and filled (:func:`hairlab.triangulate.reject_chain_outliers`;
    #: 0: off)
    chain_tolerance: float = 0.2
    #: a point measured in two views only is kept if within this (metres) of where the filling puts it
    #: without any two-view point (:func:`hairlab.triangulate.gate_two_view`; 0: off)
    two_view_gate: float = 0.005
    #: the two cameras of method = "parallel" (default: the first two of [capture.videos])
    stereo_pair: list[str] = field(default_factory=list)
    #: "spline" (short gaps cubic, long gaps follow the neighbours) or "paper" (linear, then hold)
    fill: str = "spline"
    #: gaps of at most this many frames are interpolated in time, longer ones are filled
    #: from the neighbours ("spline") or hold ("paper"); §4.4: "under 5"
    max_interpolated_gap: int = 4


@dataclass(frozen=True)
class SmoothConfig:
    """``[smooth]``: temporal smoothing of the 3D points after triangulation (:mod:`hairlab.smooth`),
    bounded by each point's measurement error, never by a fixed window."""

    #: "kalman" (constant-acceleration Kalman/RTS, process noise chosen per track) or "none"
    method: str = "kalman"
    #: the smallest process noise tried (white-jerk spectral density, m^2/s^5) ...
    process_noise: float = 0.5
    #: ... and how many strengths are tried, each 4x the last (a gusty track picks a strong one)
    levels: int = 7
    #: smallest pixel error assumed of a measured point (its reprojection error, or this)
    floor_px: float = 0.3
    #: standard deviation (m) of a point that was filled, not measured by two cameras or more
    fill_noise: float = 0.003
    #: a smoothed point stays within this many standard deviations of its measurement (0 = unbounded;
    #: 4 = the 99.9 % quantile of a three-dimensional Gaussian's distance)
    bound: float = 4.0


@dataclass(frozen=True)
class AgreementConfig:
    """``[agreement]``: the agreement stage (:func:`hairlab.agreement.agreement_table`) and its rows
    in the review list (:func:`hairlab.agreement.agreement_problems`)."""

    #: measure the agreement in ``hairlab run`` (off: an empty table, no agreement rows in the review list)
    enabled: bool = True
    #: a projected stripe centre within this many pixels of a region of its dye is inside
    radius: float = 2.0
    #: a stripe's dyed band: its width and its length (metres; length 0 = half the stripe spacing)
    width: float = 0.012
    band_length: float = 0.0
    #: the measure the review list judges: "inside" (share of centres on their dye) or "overlap" (band IoU)
    column: str = "inside"
    #: a camera-frame is a place to look when the measure is below the camera's median by more
    #: than `drop`, or below `floor`
    drop: float = 0.15
    floor: float = 0.5


@dataclass(frozen=True)
class StrandsConfig:
    """``[strands]``: the options of the strands stage (:func:`hairlab.strands.build_strands`, ``build_cards``)."""

    #: "default" (rejected points refilled, the root follows the head) or "paper"
    #: (rejected points take the previous frame, the root stays still)
    method: str = "default"
    #: nodes per strand after spline resampling (node 0 = root)
    nodes: int = 16
    #: a stripe where the strand bends more than this (degrees, eq. 4) is rejected
    angle_threshold: float = 60.0
    #: root to stripe 0 (metres); 0 = one stripe spacing
    root_offset: float = 0.0
    #: temporal smoothing, Gaussian sigma in frames (0 = off); never moves a measured
    #: point further than its measurement error
    smoothing: float = 0.0
    #: d: new strands between each pair of neighbouring strands (eq. 6)
    densify: int = 1
    #: m: interior layers under each surface strand, motion decaying toward the scalp (eq. 7)
    layers: int = 0
    #: surface-to-scalp depth of the interior layers (metres)
    layer_depth: float = 0.01
    #: hair-card width at the root (metres) and at the tip (fraction of the root width)
    card_width: float = 0.02
    card_taper: float = 0.5


@dataclass(frozen=True)
class ExportConfig:
    """``[export]``: what ``hairlab run`` exports (:func:`hairlab.pipeline.run_export`)."""

    #: what ``hairlab run`` exports: any of the exporters (``hairlab methods``): "usd", "gltf", "abc", "csv"
    formats: list[str] = field(default_factory=lambda: ["usd"])
    #: "usda" (text) or "usdc" (binary)
    usd_format: str = "usda"
    #: Alembic groom units ("cm": Unreal's, "m", "mm") and frame ("z": Unreal's Z up, left-handed; "y": Y up,
    #: Maya's, Houdini's, Blender's)
    abc_units: str = "cm"
    abc_up: str = "z"


@dataclass(frozen=True)
class Config:
    """A whole ``hairlab.toml``: one section per stage, each with its defaults (the only ones)."""

    capture: CaptureConfig
    hair: HairConfig
    labels: LabelsConfig = field(default_factory=LabelsConfig)
    detect: DetectConfig = field(default_factory=DetectConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    triangulate: TriangulateConfig = field(default_factory=TriangulateConfig)
    smooth: SmoothConfig = field(default_factory=SmoothConfig)
    agreement: AgreementConfig = field(default_factory=AgreementConfig)
    strands: StrandsConfig = field(default_factory=StrandsConfig)
    export: ExportConfig = field(default_factory=ExportConfig)

    @property
    def cameras(self) -> list[str]:
        """Camera names in the order of ``[capture.videos]``."""
        return list(self.capture.videos)

    def stripe_color(self, strand: str, stripe: int) -> str:
        """The dye of `stripe` (0 at the root) of `strand`."""
        return self.hair.stripe_colors[strand][stripe]


#: choices that are not methods (the methods' names come from :mod:`hairlab.registry`)
_CHOICES = {
    ("export", "usd_format"): ("usda", "usdc"),
    ("export", "abc_units"): ("cm", "m", "mm"),
    ("export", "abc_up"): ("z", "y"),
    ("agreement", "column"): ("inside", "overlap"),
}


def export_formats() -> tuple[str, ...]:
    """The valid ``[export] formats``: the registered exporters (:mod:`hairlab.registry`)."""
    return registry.names("exporter")


def _choices(section: str, key: str) -> tuple[str, ...] | None:
    """The valid values of ``[section] key``, or None if it is not a choice."""
    if (section, key) == ("export", "formats"):
        return None  # a list, checked item by item in :func:`_semantic_problems`
    return registry.choices(section, key) or _CHOICES.get((section, key))


def _toml(value) -> str:
    """`value` as TOML writes it (``true``, not Python's ``True``), for messages."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def _check_type(value, tp, where: str, path) -> object:
    """Return `value` converted to `tp`, or raise naming `where`."""
    origin = typing.get_origin(tp)
    if tp is bool:
        if not isinstance(value, bool):
            raise HairlabError(path, f"{where} must be true or false, got {_toml(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise HairlabError(path, f"{where} must be a number, got {_toml(value)}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise HairlabError(path, f"{where} must be an integer, got {_toml(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise HairlabError(path, f"{where} must be a string, got {_toml(value)}")
        return value
    if origin is list:
        (item,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise HairlabError(path, f"{where} must be a list, got {_toml(value)}")
        return [_check_type(v, item, f"{where}[{i}]", path) for i, v in enumerate(value)]
    if origin is dict:
        _, item = typing.get_args(tp)
        if not isinstance(value, dict):
            raise HairlabError(path, f"{where} must be a table, got {_toml(value)}")
        return {str(k): _check_type(v, item, f"{where}.{k}", path) for k, v in value.items()}
    raise TypeError(tp)  # pragma: no cover - schema error


def _section(cls, data, name: str, path, problems: list[str]):
    """The section `name` as `cls`; its problems are appended to `problems` (None if it cannot be built)."""
    if not isinstance(data, dict):
        problems.append(f"[{name}] must be a table")
        return None
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            problems.append(f"unknown key '{key}' in [{name}] (known: {', '.join(fields)})")
    kwargs, complete = {}, True
    for fname, f in fields.items():
        if fname in data:
            try:
                value = _check_type(data[fname], hints[fname], f"{name}.{fname}", path)
            except HairlabError as exc:
                problems.append(exc.problem)
                complete = complete and not (f.default is REQUIRED and f.default_factory is REQUIRED)
                continue
            choices = _choices(name, fname)
            if choices and value not in choices:
                problems.append(f"{name}.{fname} = {value!r} is not one of {', '.join(choices)}")
                continue
            kwargs[fname] = value
        elif f.default is REQUIRED and f.default_factory is REQUIRED:
            problems.append(f"missing required key '{fname}' in [{name}]")
            complete = False
    return cls(**kwargs) if complete else None


def config_from_dict(data: dict, path: str | os.PathLike | None = None) -> Config:
    """Validate a parsed ``hairlab.toml`` and return a :class:`Config`.

    Parameters
    ----------
    data : dict
        The parsed TOML document.
    path : path-like, optional
        The file it came from, named in error messages.

    Raises
    ------
    HairlabErrors
        Every problem found (its message is the first; ``.lines`` lists them all).
    """
    hints = typing.get_type_hints(Config)
    sections = {f.name: f for f in dataclasses.fields(Config)}
    problems: list[str] = [f"unknown section [{key}] (known: {', '.join(sections)})" for key in data
                           if key not in sections]
    kwargs, complete = {}, True
    for name, f in sections.items():
        if name in data:
            kwargs[name] = _section(hints[name], data[name], name, path, problems)
            complete = complete and kwargs[name] is not None
        elif f.default_factory is REQUIRED:
            problems.append(f"missing required section [{name}]")
            complete = False
    if complete:
        cfg = Config(**{k: v for k, v in kwargs.items() if v is not None})
        problems += _range_problems(cfg) + _semantic_problems(cfg)
    if problems:
        raise HairlabErrors(path, problems)
    # stripe_colors in the order of hair.strands (the order round the head, which tracking relies on)
    hair = cfg.hair
    colors = {s: hair.stripe_colors[s] for s in hair.strands}
    return dataclasses.replace(cfg, hair=dataclasses.replace(hair, stripe_colors=colors))


#: (section, key) -> (low, high, low included, high included, unit): the valid range of every number
_RANGES = {
    ("capture", "fps"): (0, 1000, False, True, "frames per second"),
    ("hair", "stripes_per_strand"): (1, 100, True, True, ""),
    ("hair", "stripe_spacing"): (0, 1, False, True, "m"),
    ("labels", "snap_tolerance"): (0, 1000, True, True, "px"),
    ("detect", "ratio_threshold"): (0, 1, False, False, ""),
    ("detect", "min_brightness"): (0, 765, True, True, "R+G+B"),
    ("detect", "background_threshold"): (0, 255, True, True, ""),
    ("detect", "morph_kernel"): (1, 51, True, True, "px"),
    ("detect", "median_size"): (1, 51, True, True, "px, odd"),
    ("detect", "min_area"): (0, 1_000_000, True, True, "px"),
    ("detect", "color_distance"): (0, 100, False, True, "standard deviations"),
    ("detect", "split_factor"): (0, 100, True, True, "0 = never split"),
    ("detect", "coarse_area"): (0, 1e9, True, True, "px; 0 = never"),
    ("track", "max_distance"): (0, 10_000, False, True, "px"),
    ("track", "gate"): (0, 10, False, True, "m"),
    ("track", "refine_gate"): (0, 10, False, True, "m"),
    ("triangulate", "outlier_threshold"): (0, 10_000, False, True, "px"),
    ("triangulate", "view_scale"): (0, 10_000, True, True, "px; 0 = off"),
    ("triangulate", "max_interpolated_gap"): (0, 100_000, True, True, "frames"),
    ("smooth", "process_noise"): (0, 1e9, False, True, "m^2/s^5"),
    ("smooth", "levels"): (1, 20, True, True, ""),
    ("smooth", "floor_px"): (0, 100, True, True, "px"),
    ("smooth", "fill_noise"): (0, 1, False, True, "m"),
    ("smooth", "bound"): (0, 100, True, True, "standard deviations; 0 = unbounded"),
    ("agreement", "radius"): (0, 1000, True, True, "px"),
    ("agreement", "width"): (0, 1, False, True, "m"),
    ("agreement", "band_length"): (0, 1, True, True, "m; 0 = half the stripe spacing"),
    ("agreement", "drop"): (0, 1, True, True, ""),
    ("agreement", "floor"): (0, 1, True, True, ""),
    ("strands", "nodes"): (2, 256, True, True, ""),
    ("strands", "angle_threshold"): (0, 180, False, True, "degrees"),
    ("strands", "root_offset"): (0, 1, True, True, "m; 0 = one stripe spacing"),
    ("strands", "smoothing"): (0, 1000, True, True, "frames; 0 = off"),
    ("strands", "densify"): (0, 16, True, True, ""),
    ("strands", "layers"): (0, 16, True, True, ""),
    ("strands", "layer_depth"): (0, 1, True, True, "m"),
    ("strands", "card_width"): (0, 1, False, True, "m"),
    ("strands", "card_taper"): (0, 1, False, True, "tip width / root width"),
}


def _range_text(low, high, low_in, high_in, unit) -> str:
    text = f"{'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}"
    return f"{text} ({unit})" if unit else text


def _range_problems(cfg: Config) -> list[str]:
    """A line for every number outside its valid range (:data:`_RANGES`), NaN and infinity included."""
    out, outside = [], set()
    for (section, key), (low, high, low_in, high_in, unit) in _RANGES.items():
        v = getattr(getattr(cfg, section), key)
        inside = (low <= v if low_in else low < v) and (v <= high if high_in else v < high)
        if not inside:  # NaN fails both comparisons
            valid = _range_text(low, high, low_in, high_in, unit)
            out.append(f"{section}.{key} = {v} is outside its valid range {valid}")
            outside.add(key)
    if "median_size" not in outside and cfg.detect.median_size % 2 != 1:
        out.append(f"detect.median_size = {cfg.detect.median_size} must be odd")
    if 0 < cfg.detect.split_factor < 1:
        out.append(f"detect.split_factor = {cfg.detect.split_factor} must be 0 (never split) or at least 1")
    return out


def _semantic_problems(cfg: Config) -> list[str]:
    """A line for every inconsistency between keys (cameras, strands, dyes, stereo pair, formats)."""
    cap, hair = cfg.capture, cfg.hair
    out = []
    if not cap.videos:
        out.append("capture.videos lists no camera")
    out += [f"capture.background names camera '{cam}' that capture.videos lacks" for cam in cap.background
            if cam not in cap.videos]
    out += [f"capture.offsets names camera '{cam}' that capture.videos lacks" for cam in cap.offsets
            if cam not in cap.videos]
    out += [f"capture.offsets.{cam} = {v} must be a finite number of frames within +-100000"
            for cam, v in cap.offsets.items() if not abs(v) <= 100_000]
    ref = next(iter(cap.videos), None)
    if ref in cap.offsets and cap.offsets[ref] != 0 and abs(cap.offsets[ref]) <= 100_000:
        out.append(f"capture.offsets.{ref} = {cap.offsets[ref]}: {ref}, the first camera of capture.videos, is the "
                   f"reference (offset 0)")
    if not hair.strands:
        out.append("hair.strands is empty")
    if len(set(hair.strands)) != len(hair.strands):
        out.append("hair.strands has duplicate names")
    out += [f"hair.stripe_colors lacks strand '{s}'" for s in hair.strands if s not in hair.stripe_colors]
    for strand, colors in hair.stripe_colors.items():
        if strand not in hair.strands:
            out.append(f"hair.stripe_colors names unknown strand '{strand}'")
        if len(colors) != hair.stripes_per_strand:
            out.append(f"hair.stripe_colors.{strand} has {len(colors)} colours, "
                       f"expected stripes_per_strand = {hair.stripes_per_strand}")
        out += [f"hair.stripe_colors.{strand}: unknown colour '{c}' (use {', '.join(DYES)})" for c in colors
                if c not in DYES]
    pair = cfg.triangulate.stereo_pair
    if pair and (len(pair) != 2 or any(c not in cap.videos for c in pair) or pair[0] == pair[1]):
        out.append(f"triangulate.stereo_pair must name two different cameras of capture.videos, got {pair}")
    if registry.method("triangulator", cfg.triangulate.method).flag("pair") and len(cap.videos) < 2:
        out.append(f"triangulate.method = {cfg.triangulate.method!r} needs two cameras")
    formats = export_formats()
    out += [f"export.formats: unknown format '{f}' (use {', '.join(formats)})" for f in cfg.export.formats
            if f not in formats]
    return out


def load_config(path: str | os.PathLike) -> Config:
    """Read and validate ``hairlab.toml``."""
    path = Path(path)
    if not path.is_file():
        raise HairlabError(path, "file not found")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise HairlabError(path, f"not valid TOML ({exc})") from None
    return config_from_dict(data, path)


def config_to_dict(cfg: Config) -> dict:
    """The TOML document for `cfg` (inverse of :func:`config_from_dict`)."""
    out = dataclasses.asdict(cfg)
    for key in ("background", "offsets"):
        if not out["capture"][key]:
            del out["capture"][key]
    return out


def save_config(cfg: Config, path: str | os.PathLike) -> None:
    """Write `cfg` as TOML, atomically."""
    from .io import write_text

    write_text(tomli_w.dumps(config_to_dict(cfg)), path)
