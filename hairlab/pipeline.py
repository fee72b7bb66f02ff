"""The stages run on a session: each reads its inputs, writes one table atomically.

``video -> detections -> tracks2d -> points3d -> strands (+ roots, cards) -> exports``.
The CLI, the napari plugin and notebooks call these; each stage is a thin
wrapper over the pure functions of its module (:mod:`hairlab.detect`,
:mod:`hairlab.track`, :mod:`hairlab.triangulate`, :mod:`hairlab.strands`,
:mod:`hairlab.export`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .geometry import pixel_size
from .io import (
    BLOCK_FRAMES,
    ParquetAppender,
    frame_blocks,
    frame_span,
    read_frames,
    read_parquet,
    write_parquet,
    write_text,
)
from .lock import session_lock
from .session import Session
from .tables import CARDS, DETECTION_SHAPE, DETECTIONS, POINTS3D, ROOTS, STRANDS, TRACKS2D, conform, empty

# the stages' modules are imported by the stage that needs them: `hairlab detect` does not load
# the tracker's SciPy, nor a detection worker the triangulation (a second of start-up each)

__all__ = ["run_detect", "run_track", "run_triangulate", "run_agreement", "run_review", "run_strands", "run_export",
           "run", "run_sessions", "RunReport", "RunFailure", "pixel_size", "color_models", "color_models_stale",
           "learns_colors"]


def _session(session) -> Session:
    return session if isinstance(session, Session) else Session(session)


@contextlib.contextmanager
def _stage(session, *, labels: bool | None = None, decode: bool = True):
    """Check what a stage reads, then hold the session lock (:mod:`hairlab.lock`) while it writes.

    `labels`: True checks the labels and corrections, False only labels that exist, None
    no input file (the stage reads only the configuration and earlier outputs). `decode`:
    False when the stage decodes every frame itself (detection: the check then counts packets).
    """
    s = _session(session)
    if labels is not None:
        s.validate(labels=labels, decode=decode)
    with session_lock(s.output_dir):
        yield s


def _worker_init(parent: int) -> None:
    """In each detection worker: leave Ctrl-C to the parent, and die with it (:func:`_watch_parent`)."""
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    tqdm.set_lock(threading.RLock())  # not tqdm's default, a semaphore that a terminated worker would leak
    _die_with_parent()
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="watch-parent").start()


def _die_with_parent() -> None:
    """Linux: ask the kernel for SIGKILL when the parent dies (best effort elsewhere)."""
    import ctypes
    import signal
    import sys

    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


def _watch_parent(parent: int, interval: float = 0.5) -> None:
    """End this process as soon as `parent` is gone (it was re-parented)."""
    while os.getppid() == parent:
        time.sleep(interval)
    os._exit(1)


def _detect_chunk(video: str, camera: str, background: str | None, options: dict, start: int,
                  stop: int, color_model: dict | None = None) -> pd.DataFrame:
    """One task: frames [start, stop) of one camera. Opens its own decoder, returns a table (never frames)."""
    from .config import DetectConfig
    from .detect import ColorModel, detect_video

    plate = _plate(background) if background else None
    model = ColorModel.from_dict(color_model) if color_model else None
    return detect_video(video, camera=camera, background=plate, options=DetectConfig(**options), start=start,
                        stop=stop, color_model=model)


def learns_colors(config) -> bool:
    """Whether the configured detector learns each camera's colours from the labels (a registry flag)."""
    from .registry import method

    return method("detector", config.detect.method).flag("learns_colors")


def color_models_stale(session) -> bool:
    """True if the detector learns colour models and ``output/color_models.json`` is missing or older
    than the labels it should be learnt from (detection must run again before tracking)."""
    s = _session(session)
    if not learns_colors(s.config) or not s.labels_path.exists():
        return False
    models = s.output("color_models")
    return not models.exists() or models.stat().st_mtime < s.labels_path.stat().st_mtime


def color_models(session) -> dict:
    """Each labelled camera's dye colours (:func:`hairlab.detect.learn_color_model`) from its named frame.

    Returns camera -> ColorModel, for the cameras whose labels gave one; cameras
    without labels are left out (the default detector uses the ratio test there).
    """
    from .detect import learn_color_model
    from .video import VideoReader

    s = _session(session)
    cfg = s.config
    if not s.labels_path.exists():
        return {}
    labels = s.labels()
    out = {}
    for (cam, frame), g in labels.groupby(["camera", "frame"]):
        if cam in out:
            continue
        with VideoReader(s.video_path(cam)) as v:
            img = v.read(int(frame))
        bg = cfg.capture.background.get(cam)
        pts = g.assign(color=[cfg.hair.stripe_colors[a][int(b)] for a, b in zip(g.strand, g.stripe)])
        model = learn_color_model(img, pts, background=_plate(str(s.path(bg))) if bg else None, options=cfg.detect)
        if model is not None:
            out[cam] = model
    return out


@functools.lru_cache(maxsize=16)
def _plate(path: str) -> np.ndarray:
    # each worker computes a camera's background plate once, not once per chunk
    from .detect import background_plate

    return background_plate(path)


def _chunks(s: Session, chunk_frames: int, models: dict) -> list[tuple]:
    cfg = s.config
    out = []
    for cam in cfg.cameras:
        bg = cfg.capture.background.get(cam)
        model = models[cam].to_dict() if cam in models else None
        n = s.frame_span(cam)  # each camera's own frames (cameras out of sync may differ in length)
        for a in range(0, n, chunk_frames):
            out.append((str(s.video_path(cam)), cam, str(s.path(bg)) if bg else None,
                        dataclasses.asdict(cfg.detect), a, min(a + chunk_frames, n), model))
    return out


def _parts_dir(s: Session, tasks: list[tuple]) -> Path:
    """The folder of finished chunks, emptied if they came from other inputs or options."""
    import hashlib
    import shutil

    parts = s.output_dir / ".detections-parts"
    videos = sorted({(t[0], t[2]) for t in tasks}, key=str)
    from .video import footage_stamp

    stamp = json.dumps({"options": tasks[0][3] if tasks else {}, "chunks": [t[1:2] + t[4:] for t in tasks],
                        "videos": [(v, *footage_stamp(v)) for pair in videos for v in pair
                                   if v]}, default=str, sort_keys=True)
    key = hashlib.sha256(stamp.encode()).hexdigest()
    manifest = parts / "manifest.txt"
    if parts.exists() and (not manifest.exists() or manifest.read_text() != key):
        shutil.rmtree(parts)
    parts.mkdir(parents=True, exist_ok=True)
    if not manifest.exists():
        manifest.write_text(key)
    return parts


def _part_path(parts: Path, task: tuple) -> Path:
    return parts / f"{task[1]}-{task[4]:07d}-{task[5]:07d}.parquet"


def run_detect(session, *, workers: int = 1, scheduler: str | None = None, chunk_frames: int = 100,
               progress: bool = False, on_progress=None) -> Path:
    """Detect stripes in every camera's video; writes ``output/detections.parquet``.

    The work is split into tasks of `chunk_frames` frames of one camera. Each
    finished task is kept in ``output/.detections-parts/``, so a run interrupted
    half-way resumes without redoing them (the folder is emptied when the videos or
    the ``[detect]`` options changed, and removed once the table is written).

    Parameters
    ----------
    session : path-like or Session
    workers : int
        Local worker processes (1: in this process).
    scheduler : str, optional
        Address of a running dask.distributed scheduler (``tcp://HOST:PORT``); the same
        tasks run there, each opening its own decoder and returning a table. The
        workers must see the session's files at the same paths.
    chunk_frames : int
        Frames per task.
    progress : bool
        Show a tqdm bar.
    on_progress : callable, optional
        Called as ``on_progress(done, total)`` (tasks) after each task, for a GUI's progress bar.

    The result is the same whichever way it ran.
    """
    if workers < 1 or chunk_frames < 1:
        raise ValueError(f"workers, chunk_frames: expected >= 1, got {workers}, {chunk_frames}")
    # detection needs no names (the user names points on the detections), but checks those there are
    # detection decodes every frame and names a video that ends early: the check need not decode too
    with _stage(session, labels=False, decode=False) as s:
        models = color_models(s) if learns_colors(s.config) else {}
        tasks = _chunks(s, chunk_frames, models)
        parts = _parts_dir(s, tasks)
        todo = [t for t in tasks if not _part_path(parts, t).exists()]
        bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc="detect", unit="chunk",
                   disable=not progress)
        n_done = [len(tasks) - len(todo)]

        def done(task, table):
            write_parquet(table, _part_path(parts, task))
            bar.update()
            n_done[0] += 1
            if on_progress is not None:
                on_progress(n_done[0], len(tasks))

        _run_tasks(todo, done, workers=workers, scheduler=scheduler)
        bar.close()
        s._decoded = True  # every frame decoded: the later stages of a run need not check that again
        return _write_detections(s, tasks, parts, models)


def _run_tasks(todo: list[tuple], done, *, workers: int, scheduler: str | None) -> None:
    """Run the detection tasks here, in `workers` processes, or on a dask cluster; `done(task, table)` each."""
    if scheduler:
        from distributed import Client, as_completed

        with Client(scheduler) as client:
            futures = {client.submit(_detect_chunk, *t, pure=False): t for t in todo}
            for fut in as_completed(futures):
                done(futures[fut], fut.result())
    elif workers > 1 and len(todo) > 1:
        _run_in_processes(todo, done, workers)
    else:
        for run in _consecutive(todo):
            for t, table in _detect_run(run):
                done(t, table)


def _consecutive(todo: list[tuple]) -> list[list[tuple]]:
    """The tasks in runs of one camera's consecutive chunks (each run: one decoder, :func:`_detect_run`)."""
    runs: list[list[tuple]] = []
    for t in todo:
        last = runs[-1][-1] if runs else None
        if last is not None and last[:4] == t[:4] and last[6] == t[6] and last[5] == t[4]:
            runs[-1].append(t)
        else:
            runs.append([t])
    return runs


def _detect_run(run: list[tuple]):
    """(task, table) of consecutive chunks of one camera, decoded in one pass (what :func:`_detect_chunk` gives
    for each)."""
    from .config import DetectConfig
    from .detect import ColorModel, detect_ranges

    video, camera, background, options, _, _, color_model = run[0]
    plate = _plate(background) if background else None
    model = ColorModel.from_dict(color_model) if color_model else None
    tables = detect_ranges(video, [(t[4], t[5]) for t in run], camera=camera, background=plate,
                           options=DetectConfig(**options), color_model=model)
    for t, (_, table) in zip(run, tables):
        yield t, table


def _run_in_processes(todo: list[tuple], done, workers: int) -> None:
    """A process pool whose workers end with this run: on success, on any error, on an interrupt."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))
    try:
        futures = {pool.submit(_detect_chunk, *t): t for t in todo}
        for fut in as_completed(futures):
            done(futures[fut], fut.result())
    except BaseException:
        _end_workers(pool)
        raise
    pool.shutdown()


def _end_workers(pool) -> None:
    """Stop a process pool now: its workers terminated (running tasks not waited for), its queues closed."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        p.terminate()
    for p in procs:
        p.join(timeout=5)
    pool.shutdown(wait=True, cancel_futures=True)


def _write_detections(s: Session, tasks: list[tuple], parts: Path, models: dict) -> Path:
    """Gather the finished tasks into ``output/detections.parquet``, then the colour models (once all succeeded).

    The parts are appended one at a time (:class:`hairlab.io.ParquetAppender`): the table of a
    whole take is never in memory.
    """
    import shutil

    schema = {**DETECTIONS, **DETECTION_SHAPE}
    out = s.output("detections")
    with ParquetAppender(out) as table:
        for t in tasks:
            part = read_parquet(_part_path(parts, t), list(DETECTIONS))
            table.write(conform(part, schema) if len(part) else empty(schema))
    if not tasks:
        write_parquet(empty(schema), out)
    if models:
        write_text(json.dumps({c: m.to_dict() for c, m in models.items()}, indent=1), s.output("color_models"))
    shutil.rmtree(parts, ignore_errors=True)
    return out


def run_track(session, *, progress: bool = False, block_frames: int = BLOCK_FRAMES) -> Path:
    """Snap labels, track, apply ``labels/corrections.csv``; writes ``output/tracks2d.parquet``.

    Cameras in sync: the detections are read, tracked and written `block_frames` frames at a time
    (:func:`hairlab.track.track_blocks`; the tracks between its passes put aside in a temporary file of
    ``output/``), the table equal to :func:`hairlab.track.track`'s of the whole take. Cameras out of sync
    are tracked whole, on the common timeline (:func:`hairlab.timeline.track_on_timeline`).
    """
    import tempfile

    from .track import track_blocks

    with _stage(session, labels=True) as s:
        cfg = s.config
        path = s.output("detections")
        options = dict(hair=cfg.hair, cameras=s.calibration, options=cfg.track,
                       snap_tolerance=cfg.labels.snap_tolerance, outlier_threshold=cfg.triangulate.outlier_threshold,
                       progress=progress, band_width=cfg.agreement.width,
                       band_length=cfg.agreement.band_length)
        if cfg.capture.offsets:  # cameras out of sync: tracked on the common timeline (hairlab.timeline)
            from .timeline import track_on_timeline

            det = read_parquet(path, list(DETECTIONS))
            s.n_frames  # noqa: B018 - checks the timeline first
            tracks = track_on_timeline(det, s.labels(), offsets=s.offsets, corrections=s.corrections(),
                                       spans={c: s.frame_span(c) for c in cfg.cameras}, **options)
            return write_parquet(tracks, s.output("tracks2d"))
        read_frames(path, 0, 0, list(DETECTIONS))  # a missing or unreadable table named before any work

        def detections(a, b):
            return read_frames(path, a, b, list(DETECTIONS))

        with tempfile.TemporaryDirectory(dir=s.output_dir, prefix=".track-") as tmp, \
                ParquetAppender(s.output("tracks2d")) as out:
            for part in track_blocks(detections, s.labels(), n_frames=s.n_frames, corrections=s.corrections(),
                                     block_frames=block_frames, spill=tmp, **options):
                out.write(part)
        return s.output("tracks2d")


def run_triangulate(session, *, progress: bool = False, block_frames: int = BLOCK_FRAMES) -> Path:
    """Triangulate, fill gaps and smooth over time (``[smooth]``, :mod:`hairlab.smooth`); writes
    ``output/points3d.parquet``.

    Cameras in sync: the tracks are read and triangulated `block_frames` frames at a time
    (:func:`hairlab.triangulate.triangulate_blocks`); the checks over time, the filling and the
    smoothing see the whole take's 3D points. Cameras out of sync: the whole tracks, aligned in time.
    """
    from .registry import method
    from .triangulate import triangulate, triangulate_blocks

    with _stage(session, labels=False) as s:
        path = s.output("tracks2d")
        cfg = s.config
        if cfg.capture.offsets:  # each camera's tracks at the reference camera's instants
            from .timeline import align_tracks

            tracks = align_tracks(read_parquet(path, list(TRACKS2D)), s.offsets, s.n_frames)
            pts = triangulate(tracks, s.calibration, hair=cfg.hair, n_frames=s.n_frames, options=cfg.triangulate)
            del tracks
        else:
            read_frames(path, 0, 0, list(TRACKS2D))  # a missing or unreadable table named before any work
            n_frames = s.n_frames
            blocks = ((a, b, read_frames(path, a, b, list(TRACKS2D)))
                      for a, b in tqdm(list(frame_blocks(0, n_frames, block_frames)), desc="triangulate",
                                       unit="block", disable=not progress))
            pts = triangulate_blocks(blocks, s.calibration, hair=cfg.hair, n_frames=n_frames,
                                     options=cfg.triangulate)
        smoother = method("smoother", cfg.smooth.method).load()
        pts = smoother(pts, s.calibration, fps=cfg.capture.fps, options=cfg.smooth)
        return write_parquet(pts, s.output("points3d"))


def run_agreement(session, *, progress: bool = False) -> Path:
    """Per camera and frame, the reprojected stripes against the detected dye regions; writes
    ``output/agreement.csv`` (:func:`hairlab.agreement.agreement_table`; ``[agreement] enabled = false``:
    an empty table)."""
    from .agreement import AGREEMENT, agreement_table
    from .io import write_csv
    from .tables import empty

    with _stage(session, labels=False) as s:
        options = s.config.agreement
        table = agreement_table(s, options=options, progress=progress) if options.enabled else empty(AGREEMENT)
        return write_csv(table, s.output("agreement"))


def run_review(session, *, progress: bool = False, block_frames: int = BLOCK_FRAMES) -> Path:
    """Rank the 2D points most likely wrong and the camera-frames where the agreement drops; writes
    ``output/review.csv`` (:func:`hairlab.review.review_blocks`: the tables are read `block_frames`
    frames at a time, the list equal to :func:`hairlab.review.review_list` of the whole tables)."""
    from .agreement import AGREEMENT
    from .io import write_csv
    from .review import HALO, review_blocks

    with _stage(session, labels=False) as s:
        paths = {n: s.output(n) for n in ("tracks2d", "points3d", "detections")}
        columns = {"tracks2d": list(TRACKS2D), "points3d": list(POINTS3D), "detections": list(DETECTIONS)}
        for n, p in paths.items():  # each missing input named before any work
            read_frames(p, 0, 0, columns[n])
        start, stop = frame_span(paths["tracks2d"])

        def blocks():
            for a, b in frame_blocks(start, stop, block_frames):
                yield (a, b, read_frames(paths["tracks2d"], a - HALO, b, columns["tracks2d"]),
                       read_frames(paths["points3d"], a - HALO, b, columns["points3d"]),
                       read_frames(paths["detections"], a, b, columns["detections"]))

        agree = None
        path = s.output("agreement")
        # an agreement older than points3d judged another result (the review ran alone after a retrack)
        if s.config.agreement.enabled and path.is_file() \
                and path.stat().st_mtime >= s.output("points3d").stat().st_mtime:
            table = pd.read_csv(path, dtype={"camera": str, "strand": str})
            if set(AGREEMENT) <= set(table.columns):  # an older file lacks where to look: run agreement again
                agree = conform(table.assign(strand=table.strand.fillna("")), AGREEMENT)
        rev = review_blocks(blocks, s.calibration, hair=s.config.hair,
                            reprojection_px=s.config.triangulate.outlier_threshold, agreement=agree,
                            options=s.config.agreement)
        return write_csv(rev, s.output("review"))


def run_strands(session, *, progress: bool = False, block_frames: int = BLOCK_FRAMES) -> dict[str, Path]:
    """Clean, resample and densify the strands, build the cards.

    Writes ``output/strands.parquet`` (:data:`~hairlab.tables.STRANDS`),
    ``output/roots.parquet`` and ``output/cards.parquet``; the strands and cards `block_frames`
    frames at a time (:func:`hairlab.strands.build_strands_blocks`: the tables of
    :func:`~hairlab.strands.build_strands` and :func:`~hairlab.strands.build_cards`).
    """
    from .strands import build_strands_blocks

    with _stage(session, labels=None) as s:
        cfg, options = s.config, s.config.strands
        pts = read_parquet(s.output("points3d"), list(POINTS3D))
        px = pixel_size(s.calibration, pts[["x", "y", "z"]].to_numpy()) if options.smoothing > 0 else None
        roots, blocks = build_strands_blocks(pts, hair=cfg.hair, options=options, pixel_size=px,
                                             max_interpolated_gap=cfg.triangulate.max_interpolated_gap,
                                             block_frames=block_frames)
        del pts
        n_blocks = -(-roots.frame.nunique() // block_frames) if len(roots) else 1
        with ParquetAppender(s.output("strands")) as out_s, ParquetAppender(s.output("cards")) as out_c, \
                tqdm(total=n_blocks, desc="strands", unit="block", disable=not progress) as bar:
            for strands, cards in blocks:
                out_s.write(strands)
                out_c.write(cards)
                bar.update()
        return {
            "strands": s.output("strands"),
            "roots": write_parquet(roots, s.output("roots")),
            "cards": s.output("cards"),
        }


def run_export(session, formats=None, *, progress: bool = False, block_frames: int = BLOCK_FRAMES) -> dict[str, Path]:
    """Export the strands and cards with every ``[export] formats`` exporter (or `formats`), one file each:
    ``usd`` -> ``output/hair.usda`` (or ``.usdc``), ``gltf`` -> ``output/hair.glb``, ``abc`` -> ``output/hair.abc``,
    ``csv`` -> ``output/strands.csv`` (the exporters of :mod:`hairlab.registry`, kind ``"exporter"``).

    The exporters that stream (registry flag ``streams``: ``usd`` as ``.usda``, ``csv``) read the
    strands and cards `block_frames` frames at a time (:class:`hairlab.export._common.Take`); the
    others are given the whole tables.
    """
    from . import registry
    from .errors import HairlabError
    from .export._common import Take

    with _stage(session, labels=None) as s:
        cfg = s.config
        formats = list(formats or cfg.export.formats)
        exporters = [registry.method("exporter", f) for f in formats]  # ValueError naming the known ones
        whole = [m for m in exporters if not m.flag("streams")]
        for name, wanted in (("strands", True), ("roots", any(m.flag("needs_roots") for m in exporters)),
                             ("cards", any(m.flag("needs_cards") for m in exporters))):
            if wanted and not s.output(name).exists():  # the first missing input in the order they are made
                raise HairlabError(s.output(name), "file not found (run the stage that writes it first)")
        strands = read_parquet(s.output("strands"), list(STRANDS)) if whole else None
        roots = read_parquet(s.output("roots"), list(ROOTS)) if any(m.flag("needs_roots") for m in exporters) else None
        cards = read_parquet(s.output("cards"), list(CARDS)) if any(m.flag("needs_cards") for m in whole) else None
        take = None
        if len(whole) < len(exporters):
            take = Take(_table_blocks(s.output("strands"), list(STRANDS), block_frames),
                        _table_blocks(s.output("cards"), list(CARDS), block_frames)
                        if any(m.flag("needs_cards") for m in exporters) else None)
        out = {}
        for m in tqdm(exporters, desc="export", unit="file", disable=not progress):
            out[m.name] = m.load()(s.output(m.name), take if m.flag("streams") else strands, roots=roots,
                                   cards=None if m.flag("streams") else cards, fps=cfg.capture.fps,
                                   card_width=cfg.strands.card_width, card_taper=cfg.strands.card_taper,
                                   options=cfg.export)
        return out


def _table_blocks(path: Path, columns: list[str], block_frames: int):
    """A callable giving a table's blocks of `block_frames` frames, in frame order (one pass per call)."""
    read_parquet_columns = columns

    def blocks():
        start, stop = frame_span(path)
        if start == stop:  # an empty table: one empty block, its columns checked
            yield read_parquet(path, read_parquet_columns)
            return
        for a, b in frame_blocks(start, stop, block_frames):
            yield read_frames(path, a, b, read_parquet_columns)

    return blocks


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
        """The report as ``hairlab run`` prints it, one line each."""
        return [
            f"session           {self.session}",
            f"cameras           {self.cameras}",
            f"frames            {self.frames}",
            f"points            {self.points} frame x strand x stripe rows, {self.measured} triangulated "
            f"({100 * self.measured / max(self.points, 1):.1f} %)",
            f"reprojection      median {self.median_reprojection_error:.3f} px",
            f"run time          {self.seconds:.1f} s",
        ] + [f"output            {p}" for p in self.outputs.values()]


def run(session, *, progress: bool = False, on_stage=None) -> RunReport:
    """Run every stage of :data:`hairlab.registry.STAGES` in order: detect, track, triangulate, strands,
    agreement, review, export (``[export] formats``).

    `on_stage`, if given, is called as ``on_stage(name)`` after each stage (a progress line's update).
    """
    from .registry import STAGES

    t0 = time.perf_counter()
    with _stage(session, labels=True, decode=False) as s:  # detection, first, decodes every frame
        outputs = {}
        for stage in STAGES:
            written = stage.run(s, progress=progress)
            outputs.update(written if isinstance(written, dict) else {stage.writes[0]: written})
            _release_memory()
            if on_stage is not None:
                on_stage(stage.name)
        pts = read_parquet(outputs["points3d"], ["status", "reprojection_error"])
        measured = pts.status == "measured"
        med = float(np.nanmedian(pts.reprojection_error[measured])) if measured.any() else float("nan")
        return RunReport(s.root, len(s.config.cameras), s.n_frames, len(pts), int(measured.sum()), med,
                         time.perf_counter() - t0, outputs)


def _release_memory() -> None:
    """Give back what a finished stage freed (Arrow's pool and the C heap keep it), so that the next stage
    does not start on top of it."""
    import ctypes
    import gc
    import sys

    gc.collect()
    try:
        import pyarrow

        pyarrow.default_memory_pool().release_unused()
    except (ImportError, AttributeError):
        pass
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None).malloc_trim(0)
        except (OSError, AttributeError):
            pass


@dataclass
class RunFailure:
    """A take of :func:`run_sessions` that failed: its session, the one line saying why, and the exit status
    the CLI would give it alone (2: a problem with the input; 1: anything else)."""

    session: Path
    message: str
    status: int = 2


def _run_session(path: str, on_stage=None) -> "tuple[RunReport | RunFailure, list]":
    """One task of :func:`run_sessions`: :func:`run` on one session, its failure returned (never raised), so
    that one take's error stops no other; with the warnings it gave, ``(category, message)`` each, for the
    caller to show under the take's name (a worker's own warnings would reach no one, or name no take)."""
    import warnings

    from .errors import HairlabError

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # each take's warnings, not only the first take's (the registry)
        try:
            result = run(path, on_stage=on_stage)
        except HairlabError as exc:
            result = RunFailure(Path(path), f"error: {exc}")
        except (MemoryError, OSError) as exc:
            result = RunFailure(Path(path), f"error: {type(exc).__name__}: {exc}")
        except Exception as exc:  # a bug: still one take's, reported with the others at the end
            result = RunFailure(Path(path), f"failed: {type(exc).__name__}: {exc}", 1)
    said = list(dict.fromkeys((w.category, str(w.message)) for w in caught))
    return result, said


def _stages_done(path: Path, since: float, sessions: dict) -> int:
    """How many stages of a run that started at `since` (a time.time()) have written their first output.

    `sessions` caches each path's :class:`Session`; a take whose configuration cannot be read has done none
    (its task reports why: a progress poll must not stop the other takes).
    """
    from .errors import HairlabError
    from .registry import STAGES

    s = sessions.get(path)
    if s is None:
        try:
            s = sessions[path] = Session(path)
        except (HairlabError, OSError):
            return 0
    n = 0
    for stage in STAGES:
        try:
            out = s.output(stage.writes[0])
        except (KeyError, ValueError):
            break
        if not (out.exists() and out.stat().st_mtime >= since):
            break
        n += 1
    return n


def _take_labels(sessions) -> dict[str, str]:
    """Short names telling takes apart: each folder's last path parts, as few as tell it from the others.

    A folder called ``session`` (the ``TAKE/session`` layout) is named with its parent, ``TAKE/session``.

    Parameters
    ----------
    sessions : sequence of path-like
        Session folders.

    Returns
    -------
    dict of str to str
        Each folder's resolved path -> its label.
    """
    paths = list(dict.fromkeys(str(Path(p).resolve()) for p in sessions))
    parts = {p: Path(p).parts for p in paths}
    labels = {}
    for p in paths:
        k = 2 if Path(p).name == "session" else 1
        while k < len(parts[p]) and any(q != p and parts[q][-k:] == parts[p][-k:] for q in paths):
            k += 1
        labels[p] = "/".join(parts[p][-k:]).lstrip("/") or p
    return labels


class _Line:
    """A take's progress as plain lines (for a log file or a pipe): one each time it moves, no cursor moves."""

    def __init__(self, desc: str, total: int):
        self.desc, self.total, self.n = desc, total, 0

    def update(self, n: int = 1) -> None:
        self.n += n
        if n:
            self._say(f"{self.n}/{self.total} stages")

    def set_postfix_str(self, text: str) -> None:
        self._say(f"{self.n}/{self.total} stages, {text}")

    def _say(self, text: str) -> None:
        import sys

        sys.stderr.write(f"{self.desc}: {text}\n")
        sys.stderr.flush()

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        pass


def _bars(paths: list[str], labels: dict[str, str], total: int, progress: bool) -> dict:
    """One progress line per take: tqdm bars on a terminal, plain lines elsewhere, none without `progress`."""
    import sys

    if progress and not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty()):
        return {p: _Line(labels[p], total) for p in paths}
    width = max((len(labels[p]) for p in paths), default=0)
    return {p: tqdm(total=total, desc=labels[p].ljust(width), unit="stage", position=i, leave=True,
                    disable=not progress, bar_format="{desc} {bar:20} {n_fmt}/{total_fmt} stages{postfix}")
            for i, p in enumerate(paths)}


def run_sessions(sessions, *, scheduler: str | None = None, workers: int = 1, progress: bool = False,
                 on_done=None) -> list:
    """Run several takes (:func:`run` on each session) as tasks; one take's failure stops no other.

    Parameters
    ----------
    sessions : sequence of path-like
        Session folders (a folder named twice runs once, with a warning).
    scheduler : str, optional
        Address of a running dask.distributed scheduler (``tcp://HOST:PORT``), the one
        ``hairlab detect --scheduler`` uses; each take is one task there (its stages run one
        after another in that worker, detection with one process). The workers must see the
        sessions at the same paths.
    workers : int
        Without a scheduler: takes run at once in local worker processes (1: one after another here).
    progress : bool
        One line per take, named by the last parts of its path that tell it from the others
        (``T1/session``): the stages it has finished (read from its ``output/`` folder, wherever it
        runs); a tqdm bar on a terminal, else a plain line each time it moves.
    on_done : callable, optional
        Called as ``on_done(result)`` as each take ends (before the others have).

    Returns
    -------
    list of RunReport or RunFailure
        In the order of `sessions`. A take's warnings are shown as it ends, prefixed by its label.
    """
    import warnings

    from .registry import STAGES

    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    given = [str(Path(p).resolve()) for p in sessions]
    paths = list(dict.fromkeys(given))
    labels = _take_labels(paths)
    for p in paths:
        if given.count(p) > 1:
            warnings.warn(f"{labels[p]}: given {given.count(p)} times; runs once, the other(s) skipped",
                          stacklevel=2)
    since = time.time() - 1  # file times may be a second coarse
    bars = _bars(paths, labels, len(STAGES), progress)
    results: dict[str, object] = {}
    sessions_read: dict = {}

    def finished(p, outcome):
        result, said = outcome
        results[p] = result
        for category, message in said:
            warnings.warn(f"{labels[p]}: {message}", category, stacklevel=2)
        bar = bars[p]
        if isinstance(result, RunReport):
            bar.update(bar.total - bar.n)
            bar.set_postfix_str(f"done in {result.seconds:.0f} s")
        else:
            bar.set_postfix_str("FAILED")
        bar.refresh()
        if on_done is not None:
            on_done(result)

    def poll():
        for p, bar in bars.items():
            if p not in results:
                n = _stages_done(p, since, sessions_read)
                if n > bar.n:
                    bar.update(n - bar.n)

    try:
        if scheduler:
            from distributed import Client, as_completed

            with Client(scheduler) as client:
                futures = {client.submit(_run_session, p, pure=False): p for p in paths}
                pending = as_completed(futures)
                while not pending.is_empty():
                    if pending.has_ready():
                        for fut in pending.next_batch(block=False):
                            finished(futures[fut], _result(fut, futures[fut]))
                    else:
                        poll()
                        time.sleep(0.5)
        elif workers > 1 and len(paths) > 1:
            _sessions_in_processes(paths, workers, finished, poll)
        else:
            for p in paths:
                def stage_done(name, p=p):
                    bars[p].update()

                finished(p, _run_session(p, stage_done))
    finally:
        for bar in bars.values():
            bar.close()
    return [results[p] for p in paths]


def _result(fut, path: str) -> "tuple[RunReport | RunFailure, list]":
    """A take's outcome (:func:`_run_session`), or its failure if the task itself died (a worker lost, the
    result unreadable)."""
    try:
        return fut.result()
    except Exception as exc:
        return RunFailure(Path(path), f"failed: its worker: {type(exc).__name__}: {exc}", 1), []


def _sessions_in_processes(paths: list[str], workers: int, finished, poll) -> None:
    """Takes in a process pool that ends with this run (as the detection pool does)."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    pool = ProcessPoolExecutor(min(workers, len(paths)), mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))
    try:
        pending = {pool.submit(_run_session, p): p for p in paths}
        while pending:
            done, _ = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                p = pending.pop(fut)
                finished(p, _result(fut, p))
            poll()
    except BaseException:
        _end_workers(pool)
        raise
    pool.shutdown()
