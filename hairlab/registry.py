"""Stages and methods by name: what hairlab runs, what each stage reads and writes, and how to add a method.

A **stage** (:class:`Stage`) is one step of ``hairlab run``: it reads earlier
outputs and the session's inputs and writes its own files (named in
:data:`OUTPUTS`; :meth:`hairlab.session.Session.output` gives their paths). The CLI,
:func:`hairlab.pipeline.run` and the napari plugin run the stages of :data:`STAGES`.

A **method** (:class:`Method`) is one way of doing a stage's work, chosen by a key
of ``hairlab.toml``; each kind of method has one calling convention:

==============  =======================  ==================================================================
kind            chosen by                called as
==============  =======================  ==================================================================
detector        ``[detect] method``      ``fn(rgb, background, options, *, roi, color_model) -> Regions``
tracker         ``[track] method``       ``fn(detections, seeds, *, hair, n_frames, cameras, options,
                                         outlier_threshold, corrections, progress) -> TRACKS2D``
triangulator    ``[triangulate] method`` ``fn(observations, cameras, options) -> (points, used)``
fill            ``[triangulate] fill``   ``fn(points3d, *, max_interpolated_gap, spacing) -> POINTS3D``
smoother        ``[smooth] method``      ``fn(points3d, cameras, *, fps, options) -> POINTS3D``
strand_cleanup  ``[strands] method``     ``fn(xyz, status, df, *, angle_threshold, spacing,
                                         max_interpolated_gap) -> rejected``
exporter        ``[export] formats``     ``fn(path, strands, *, roots, cards, fps, card_width, card_taper,
                                         options) -> Path`` (its file: ``OUTPUTS[name]``)
==============  =======================  ==================================================================

The built-in methods are listed here by import path, so that reading a
configuration imports none of them; :func:`register` adds one at run time (see
``docs/extending.md``), and the configuration accepts its name from then on.

Example
-------
>>> names("tracker")
('multiview', 'nearest')
>>> stage("triangulate").writes
('points3d',)
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field

__all__ = ["Method", "Stage", "KINDS", "STAGES", "OUTPUTS", "register", "method", "methods", "names", "stage",
           "choices", "unregister"]

#: kind -> the (section, key) of ``hairlab.toml`` that chooses it
KINDS = {
    "detector": ("detect", "method"),
    "tracker": ("track", "method"),
    "triangulator": ("triangulate", "method"),
    "fill": ("triangulate", "fill"),
    "smoother": ("smooth", "method"),
    "strand_cleanup": ("strands", "method"),
    "exporter": ("export", "formats"),
}


@dataclass(frozen=True)
class Method:
    """One registered method.

    Attributes
    ----------
    kind, name : str
        See :data:`KINDS`; `name` is the value of the configuration key.
    target : str or callable
        The function, or ``"module:attribute"``, imported when first used.
    summary : str
        One line for ``--help`` texts and the plugin.
    flags : dict
        What callers need to know about it: ``learns_colors`` (a detector that wants each
        camera's :class:`~hairlab.detect.ColorModel`), ``needs_cameras`` (a tracker that needs
        the calibration), ``incremental`` (a tracker whose corrections rerun only what they
        change, :func:`hairlab.track.make_tracker`), ``follow_head`` (a strand cleanup whose
        roots follow the head), ``pair`` (a triangulator of two cameras), ``needs_roots``,
        ``needs_cards`` (an exporter given the ROOTS or CARDS table; else None), ``streams`` (an
        exporter that takes the strands as a :class:`hairlab.export._common.Take`, a block of
        frames at a time, instead of whole tables), ``file`` (an
        exporter's file in ``output/``, for a name not in :data:`OUTPUTS`).
    """

    kind: str
    name: str
    target: str | Callable
    summary: str = ""
    flags: dict = field(default_factory=dict)

    def load(self) -> Callable:
        """The function (importing its module the first time)."""
        if callable(self.target):
            return self.target
        module, _, attr = self.target.partition(":")
        return getattr(importlib.import_module(module), attr)

    def flag(self, key: str) -> bool:
        """Whether the method has flag `key` (see the class docstring)."""
        return bool(self.flags.get(key, False))


_METHODS: dict[str, dict[str, Method]] = {kind: {} for kind in KINDS}


def register(kind: str, name: str, target: str | Callable | None = None, *, summary: str = "",
             replace: bool = False, **flags):
    """Register a method; with no `target`, a decorator.

    Parameters
    ----------
    kind : str
        One of :data:`KINDS`.
    name : str
        The configuration value that chooses it (e.g. ``[detect] method = "mine"``).
    target : callable or str, optional
        The function, or ``"module:attribute"``.
    summary : str
        One line describing it.
    replace : bool
        Allow replacing a method of that name (else ValueError).
    **flags
        See :class:`Method`.

    Examples
    --------
    >>> @register("fill", "hold-demo", summary="hold every gap")
    ... def hold(points3d, *, max_interpolated_gap, spacing):
    ...     return points3d
    >>> "hold-demo" in names("fill")
    True
    >>> unregister("fill", "hold-demo")
    """
    if kind not in KINDS:
        raise ValueError(f"kind: unknown method kind {kind!r} (known: {', '.join(KINDS)})")
    if not name or not isinstance(name, str):
        raise ValueError(f"name: expected a non-empty string, got {name!r}")
    if name in _METHODS[kind] and not replace:
        raise ValueError(f"name: a {kind} named {name!r} is registered already (replace=True to replace it)")

    def add(fn):
        _METHODS[kind][name] = Method(kind, name, fn, summary or _first_line(fn), dict(flags))
        return fn

    return add(target) if target is not None else add


def unregister(kind: str, name: str) -> None:
    """Remove a method registered by :func:`register` (for tests and notebooks)."""
    _METHODS[kind].pop(name, None)


def _first_line(fn) -> str:
    doc = getattr(fn, "__doc__", None) if callable(fn) else None
    return doc.strip().splitlines()[0] if doc else ""


def methods(kind: str) -> dict[str, Method]:
    """The methods of `kind`, name -> :class:`Method`, in registration order."""
    if kind not in KINDS:
        raise ValueError(f"kind: unknown method kind {kind!r} (known: {', '.join(KINDS)})")
    return dict(_METHODS[kind])


def names(kind: str) -> tuple[str, ...]:
    """The names of the methods of `kind`."""
    return tuple(methods(kind))


def method(kind: str, name: str) -> Method:
    """The method `name` of `kind`; ValueError naming the known ones."""
    known = methods(kind)
    if name not in known:
        section, key = KINDS[kind]
        raise ValueError(f"{key}: unknown {kind} {name!r} (known: {', '.join(known)})")
    return known[name]


def choices(section: str, key: str) -> tuple[str, ...] | None:
    """The valid values of ``[section] key`` if a kind of method is chosen by it (else None)."""
    for kind, where in KINDS.items():
        if where == (section, key) and _METHODS[kind]:
            return names(kind)
    return None


# -- the built-in methods (import paths: nothing is imported until a method is used) ---------------
for _kind, _name, _target, _summary, _flags in (
    ("detector", "default", "hairlab.detect.default:default_regions",
     "colour models from the labels, weighted moments, split and merged stripes", {"learns_colors": True}),
    ("detector", "paper", "hairlab.detect.paper:paper_regions", "the paper's RGB ratios and centroids (§4.2)", {}),
    ("tracker", "multiview", "hairlab.track.multiview:_multiview_tracker",
     "3D prediction, one-to-one matching by dye in every camera", {"needs_cameras": True, "incremental": True}),
    ("tracker", "nearest", "hairlab.track.nearest:_nearest_tracker",
     "the paper's 2D nearest neighbour (§4.2.3)", {}),
    ("triangulator", "robust", "hairlab.triangulate:triangulate_robust",
     "N-view DLT, outlier views rejected, refined", {}),
    ("triangulator", "dlt", "hairlab.triangulate:triangulate_dlt", "plain N-view DLT", {}),
    ("triangulator", "parallel", "hairlab.triangulate:triangulate_stereo",
     "the paper's rectified two-camera stereo (eq. 2)", {"pair": True}),
    ("fill", "spline", "hairlab.triangulate:fill_spline",
     "short gaps cubic, long gaps follow the neighbours", {}),
    ("fill", "paper", "hairlab.triangulate:fill_paper", "short gaps linear, then hold (§4.4)", {}),
    ("smoother", "kalman", "hairlab.smooth:smooth_kalman",
     "constant-acceleration Kalman/RTS, bounded by each point's measurement error", {}),
    ("smoother", "none", "hairlab.smooth:smooth_none", "no smoothing", {}),
    ("strand_cleanup", "default", "hairlab.strands:reject_default",
     "rejected points refilled, the root follows the head", {"follow_head": True}),
    ("strand_cleanup", "paper", "hairlab.strands:reject_paper",
     "rejected points take the previous frame, the root stays still (§5.1)", {}),
    ("exporter", "usd", "hairlab.export.usd:_usd_exporter",
     "USD (hair.usda or .usdc): pinned curves and the card mesh, for Maya, Blender, Houdini",
     {"needs_cards": True, "streams": True}),
    ("exporter", "gltf", "hairlab.export.gltf:_gltf_exporter",
     "glTF 2.0 (hair.glb): skinned, textured cards for game engines", {"needs_roots": True}),
    ("exporter", "abc", "hairlab.export.alembic:_alembic_exporter",
     "Alembic groom (hair.abc) for Unreal's groom importer", {"needs_roots": True}),
    ("exporter", "csv", "hairlab.export.table:_csv_exporter", "the strands table as CSV (strands.csv)",
     {"streams": True}),
):
    register(_kind, _name, _target, summary=_summary, **_flags)


# -- the stages ---------------------------------------------------------------------------------
#: output name -> file in ``SESSION/output/`` (``{usd_format}`` is ``[export] usd_format``)
OUTPUTS = {
    "detections": "detections.parquet",
    "color_models": "color_models.json",
    "tracks2d": "tracks2d.parquet",
    "points3d": "points3d.parquet",
    "agreement": "agreement.csv",
    "review": "review.csv",
    "strands": "strands.parquet",
    "roots": "roots.parquet",
    "cards": "cards.parquet",
    "usd": "hair.{usd_format}",
    "gltf": "hair.glb",
    "abc": "hair.abc",
    "csv": "strands.csv",
}


@dataclass(frozen=True)
class Stage:
    """One stage of ``hairlab run``.

    Attributes
    ----------
    name : str
        Its CLI command and :func:`hairlab.pipeline` function (``run_<name>``).
    summary : str
    reads : tuple of str
        Outputs of earlier stages (:data:`OUTPUTS`) and inputs it reads: ``videos``,
        ``calibration``, ``labels``, ``corrections``, ``background``.
    writes : tuple of str
        Its outputs (:data:`OUTPUTS`); of the export stage, those of the chosen formats.
    section : str or None
        The ``hairlab.toml`` section holding its options.
    """

    name: str
    summary: str
    reads: tuple[str, ...]
    writes: tuple[str, ...]
    section: str | None

    def run(self, session, **kwargs):
        """Run it on `session` (:func:`hairlab.pipeline.run_<name>`)."""
        from . import pipeline

        return getattr(pipeline, f"run_{self.name}")(session, **kwargs)


STAGES: tuple[Stage, ...] = (
    Stage("detect", "stripe regions in every video", ("videos", "background", "labels"),
          ("detections", "color_models"), "detect"),
    Stage("track", "name and follow every stripe point in every camera",
          ("detections", "calibration", "labels", "corrections"), ("tracks2d",), "track"),
    Stage("triangulate", "named 2D points to 3D, gaps filled, smoothed ([smooth])", ("tracks2d", "calibration"),
          ("points3d",), "triangulate"),
    Stage("strands", "clean, resample and densify the strands, build the cards", ("points3d", "calibration"),
          ("strands", "roots", "cards"), "strands"),
    Stage("agreement", "per camera and frame, the 3D stripes reprojected against the detected dye regions",
          ("points3d", "roots", "videos", "calibration", "background", "color_models"), ("agreement",), "agreement"),
    Stage("review", "the 2D points most likely wrong, ranked; the camera-frames where the agreement drops",
          ("tracks2d", "points3d", "detections", "agreement", "calibration"), ("review",), "agreement"),
    Stage("export", "strands and cards for DCC tools and engines (the [export] formats)", ("strands", "roots", "cards"),
          ("usd", "gltf", "abc", "csv"), "export"),
)


def stage(name: str) -> Stage:
    """The stage `name`; ValueError naming the known ones."""
    for s in STAGES:
        if s.name == name:
            return s
    raise ValueError(f"stage: unknown stage {name!r} (known: {', '.join(s.name for s in STAGES)})")
