"""The ``hairlab`` command line.

Every stage is a command; ``hairlab run`` runs them all. Problems with the
input print one line naming the file and the problem, and exit with status 2.
"""

from __future__ import annotations

import functools
import os
import signal
import sys
import threading
import warnings
from pathlib import Path

import click

from .config import export_formats
from .errors import HairlabError

CONTEXT = {"help_option_names": ["-h", "--help"]}


_WARNED: set[str] = set()


def _one_line_warnings(message, category, filename, lineno, file=None, line=None):
    # once per command: the same warning raised from two places (e.g. labels snapped by two stages) is one line
    text = f"hairlab: warning: {message}"
    if text not in _WARNED:
        _WARNED.add(text)
        click.echo(text, err=True)


def _command(fn):
    """Shared behaviour: --quiet, one-line errors with exit status 2, one-line warnings."""

    @click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
    @click.pass_context
    @functools.wraps(fn)
    def wrapper(ctx, *args, quiet=False, **kwargs):
        quiet = quiet or (ctx.obj or {}).get("quiet", False)
        warnings.showwarning = _one_line_warnings
        _WARNED.clear()
        previous = _catch_signals()
        try:
            return fn(*args, progress=not quiet, **kwargs)
        except (KeyboardInterrupt, HairlabError, MemoryError, OSError) as exc:
            message, status = _report(exc)
            click.echo(f"hairlab: {message}", err=True)
            if isinstance(exc, KeyboardInterrupt):
                # stopped: the workers are ended, the lock released, every output written whole; leave now,
                # so nothing of the interpreter's shutdown (joins, atexit) adds to the one line
                sys.stderr.flush()
                sys.stdout.flush()
                os._exit(status)
            sys.exit(status)
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)

    return wrapper


def _report(exc: BaseException) -> tuple[str, int]:
    """The one line and the exit status for an error a user can act on (anything else is a bug: a traceback)."""
    if isinstance(exc, KeyboardInterrupt):
        name, signum = exc.args if isinstance(exc, Interrupted) else ("SIGINT", signal.SIGINT)
        return f"stopped by {name}; finished work is kept (run again to resume)", 128 + signum
    if isinstance(exc, HairlabError):
        return f"error: {exc}{_more(exc)}", 2
    if isinstance(exc, MemoryError):
        return "error: out of memory (a [strands] or [detect] option too large for this machine?)", 2
    return f"error: {_os_error(exc)}", 2  # the environment: permissions, a full disk, a vanished folder


def _catch_signals() -> dict:
    """SIGTERM and SIGINT raise :class:`Interrupted` / KeyboardInterrupt (even in the background); the old handlers."""
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum, handler in ((signal.SIGTERM, _on_sigterm), (signal.SIGINT, signal.default_int_handler)):
            previous[signum] = signal.signal(signum, handler)
    return previous


class Interrupted(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that every ``finally`` runs (workers ended, lock released)."""


def _on_sigterm(signum, frame):
    raise Interrupted(signal.Signals(signum).name, signum)


def _more(exc: HairlabError) -> str:
    n = len(exc.lines) - 1
    return f" (and {n} more problem(s): hairlab check lists them)" if n > 0 else ""


def _os_error(exc: OSError) -> str:
    """One line for an error of the environment, naming the file: "<file>: <what> (errno N)"."""
    what = exc.strerror or str(exc) or type(exc).__name__
    where = f"{exc.filename}: " if exc.filename is not None else ""  # none: the line is already "hairlab: ..."
    code = f" (errno {exc.errno})" if exc.errno else ""
    return " ".join(f"{where}{what}{code}".split())


class _OneLineError(click.ClickException):
    """A bad option or argument, reported as every other error: one line, exit status 2."""

    exit_code = 2

    def show(self, file=None) -> None:
        click.echo(f"hairlab: error: {self.format_message()}", err=True)


def _one_line_usage(exc: click.UsageError) -> _OneLineError:
    sub = exc.ctx.command_path.split(" ", 1)[1:] if exc.ctx is not None else []  # "detect", not "hairlab detect"
    where = f"{sub[0]}: " if sub else ""
    return _OneLineError(f"{where}{' '.join(exc.format_message().split())} (--help lists the options)")


class _Group(click.Group):
    """hairlab's command group: usage errors in one line (not Click's usage block)."""

    def make_context(self, *args, **kwargs):
        try:
            return super().make_context(*args, **kwargs)
        except click.UsageError as exc:
            raise _one_line_usage(exc) from None

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except click.UsageError as exc:
            raise _one_line_usage(exc) from None


@click.group(cls=_Group, context_settings=CONTEXT)
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
@click.version_option(package_name="hairlab")
@click.pass_context
def main(ctx, quiet):
    """hairlab: 3D hair motion capture from multi-view video of dyed-stripe hair."""
    ctx.obj = {"quiet": quiet}


def _size(value: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in value.lower().split("x"))
        return w, h
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT, got {value!r}") from None


@main.command(context_settings=CONTEXT)
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--frames", default=60, show_default=True, help="Frames to render.")
@click.option("--size", default="1920x1080", show_default=True, help="Image size WIDTHxHEIGHT.")
@click.option("--seed", default=0, show_default=True)
@click.option("--cameras", default=8, show_default=True, help="Cameras on the circle.")
@click.option("--wind", default=1.0, show_default=True, help="Wind strength (1 = gusty breeze).")
@click.option("--head-motion", default=0.0, show_default=True, help="Head motion (0 = still, 1 = moving).")
@click.option("--label-cameras", default=None, help="Comma-separated cameras with first-frame labels (default all).")
@click.option("--force", is_flag=True, help="Replace an existing OUT/session.")
@click.option("--fisheye", is_flag=True, help="Fisheye lenses (OpenCV's cv2.fisheye model) instead of pinhole ones.")
@click.option("--format", "footage", type=click.Choice(["mp4", "png", "png16"]), default="mp4", show_default=True,
              help="Footage: H.264 videos, or numbered 8- or 16-bit PNG sequences (videos/CAM/CAM_%05d.png).")
@click.option("--studio", is_flag=True,
              help="Studio-like footage: every effect below on, each strength drawn from the seed.")
@click.option("--studio-strength", default=1.0, show_default=True, help="Scales the --studio effects (0..1.5).")
@click.option("--shutter", type=float, default=None, help="Shutter time as a share of the frame (0..1): motion blur.")
@click.option("--specular", type=float, default=None, help="Highlights along the strands (0..2).")
@click.option("--fibre", type=float, default=None, help="Fibre texture on the strands (0..1).")
@click.option("--band-jitter", type=float, default=None,
              help="Hand-dyed bands: up to this much shorter and shifted (metres).")
@click.option("--body/--no-body", default=None, help="Neck and shoulders in clothing under the hair.")
@click.option("--backdrop", type=float, default=None, help="Backdrop shading and wrinkles (0..1).")
@click.option("--shadow", type=float, default=None, help="The subject's shadow on the backdrop (0..1).")
@click.option("--objects", type=int, default=None, help="At most this many dye-coloured objects per view.")
@click.option("--crf", type=int, default=None, help="H.264 compression (constant rate factor; default 16).")
@click.option("--noise", type=float, default=None, help="Sensor noise (8-bit levels; default 2).")
@click.option("--offsets", default=None, metavar="CAM=FRAMES,...",
              help="Cameras not in sync: each one's offset in frames against cam0 (cam3=2.4,cam5=-1.3).")
@click.option("--drop", multiple=True, metavar="CAM:F,F,...",
              help="Frames a camera dropped, in its own numbering (cam6:40,41); repeat for more cameras.")
@_command
def synth(out, frames, size, seed, cameras, wind, head_motion, label_cameras, force, fisheye, footage, studio,
          studio_strength, offsets, drop, progress, **effects):
    """Write a synthetic capture: OUT/session (videos, calibration, labels) and OUT/truth.

    --studio makes it look like a studio's footage (motion blur, highlights, fibres, hand-dyed
    bands, clothing, a shaded backdrop with shadow and props, stronger compression); the
    individual options override its strengths, or turn single effects on in a clean capture.
    """
    from .synth import SynthOptions, studio_options, synthesize

    given = {k: v for k, v in effects.items() if v is not None}
    common = dict(frames=frames, size=_size(size), cameras=cameras, wind=wind, head_motion=head_motion,
                  fisheye=fisheye, format=footage,
                  label_cameras=tuple(label_cameras.split(",")) if label_cameras else None)
    try:
        common["offsets"], common["drop"] = _offsets_option(offsets), _drop_option(drop)
        if studio:
            opts = studio_options(seed=seed, strength=studio_strength, **common, **given)
        else:
            opts = SynthOptions(seed=seed, **common, **given)
    except ValueError as exc:  # one line naming the flag, as every other bad input
        raise HairlabError(None, _flag_named(str(exc))) from None
    try:
        paths = synthesize(out, opts, progress=progress, overwrite=force)
    except (FileExistsError, ValueError) as exc:
        raise HairlabError(out, str(exc)) from None
    click.echo(f"session  {paths['session']}\ntruth    {paths['truth']}")


def _flag_named(message: str) -> str:
    """``"offsets: ..."`` (a ValueError naming the parameter) -> ``"--offsets: ..."`` (the flag)."""
    name, colon, rest = message.partition(":")
    if colon and name.isidentifier():
        return f"--{name.replace('_', '-')}:{rest}"
    return message


def _offsets_option(text: str | None) -> dict[str, float]:
    """``cam3=2.4,cam5=-1.3`` -> {"cam3": 2.4, "cam5": -1.3} (ValueError naming --offsets)."""
    out = {}
    for item in filter(None, (t.strip() for t in (text or "").split(","))):
        cam, eq, value = item.partition("=")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"offsets: expected CAM=FRAMES, got {item!r}") from None
        if not eq:
            raise ValueError(f"offsets: expected CAM=FRAMES, got {item!r}")
        if cam.strip() in out:
            raise ValueError(f"offsets: {cam.strip()} given twice")
        out[cam.strip()] = v
    return out


def _drop_option(items) -> tuple[tuple[str, int], ...]:
    """``("cam6:40,41", "cam2:9")`` -> (("cam6", 40), ("cam6", 41), ("cam2", 9)) (ValueError naming --drop)."""
    out = []
    for item in items:
        cam, colon, frames = item.partition(":")
        try:
            got = [(cam.strip(), int(f)) for f in frames.split(",") if f.strip()]
        except ValueError:
            raise ValueError(f"drop: expected CAM:FRAME,FRAME, got {item!r}") from None
        if not colon or not frames.strip():
            raise ValueError(f"drop: expected CAM:FRAME,FRAME, got {item!r}")
        for pair in got:
            if pair in out:
                raise ValueError(f"drop: {pair[0]} frame {pair[1]} given twice")
            out.append(pair)
    return tuple(out)


SESSION = click.argument("session", type=click.Path(exists=False, path_type=Path))


@main.command(context_settings=CONTEXT)
@SESSION
@click.option("--deep", is_flag=True, help="Decode every frame of every video (else only the last).")
@_command
def check(session, deep, progress):
    """Validate a session and list every problem found, one line each (file: where: what)."""
    from .session import Session

    s = None
    try:
        s = Session(session)
        problems = s.problems(deep=deep)
    except HairlabError as exc:  # the configuration itself: nothing else can be checked
        problems = exc.lines
    for p in problems:
        click.echo(p)
    if s is not None and not any("video" in p for p in problems):
        try:  # cameras out of sync or frames dropped: what each camera covers, where they overlap
            lines = s.timeline()
            if s.config.capture.offsets or any(" dropped (" in line for line in lines):
                for line in lines:
                    click.echo(line)
        except HairlabError:
            pass
    if problems:
        click.echo(f"hairlab: {len(problems)} problem(s) found", err=True)
        sys.exit(2)
    click.echo(f"{session}: ok")


@main.command(context_settings=CONTEXT)
@SESSION
@click.option("--workers", default=1, show_default=True, type=click.IntRange(min=1),
              help="Worker processes on this machine (tasks: cameras x frame chunks).")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Run the tasks on an existing dask.distributed cluster instead.")
@click.option("--chunk", "chunk_frames", default=100, show_default=True, type=click.IntRange(min=1),
              help="Frames per task.")
@_command
def detect(session, workers, scheduler, chunk_frames, progress):
    """Detect stripe regions in every video -> output/detections.parquet.

    Finished tasks are kept until the table is written, so an interrupted run resumes.
    """
    from .pipeline import run_detect

    click.echo(run_detect(session, workers=workers, scheduler=scheduler, chunk_frames=chunk_frames,
                          progress=progress))


@main.command(context_settings=CONTEXT)
@SESSION
@_command
def track(session, progress):
    """Name and track stripe points in every camera -> output/tracks2d.parquet."""
    from .pipeline import run_track

    click.echo(run_track(session, progress=progress))


@main.command(context_settings=CONTEXT)
@SESSION
@_command
def triangulate(session, progress):
    """Triangulate named points and fill gaps -> output/points3d.parquet."""
    from .pipeline import run_triangulate

    click.echo(run_triangulate(session, progress=progress))


@main.command(context_settings=CONTEXT)
@SESSION
@_command
def strands(session, progress):
    """Clean and densify strands, build hair cards -> output/strands.parquet, roots.parquet, cards.parquet."""
    from .io import read_parquet
    from .pipeline import run_strands
    from .tables import STRANDS

    out = run_strands(session, progress=progress)
    table = read_parquet(out["strands"], list(STRANDS))
    kinds = table.drop_duplicates("strand").kind.value_counts()
    click.echo(", ".join(f"{kinds.get(k, 0)} {k}" for k in ("captured", "densified", "interior"))
               + f" strands x {table.node.max() + 1} nodes x {table.frame.nunique()} frames")
    for p in out.values():
        click.echo(p)


@main.command(context_settings=CONTEXT)
@SESSION
@click.option("--format", "formats", multiple=True, type=click.Choice(export_formats()),
              help="An exporter (hairlab methods): usd (output/hair.usda), gltf (output/hair.glb), "
                   "abc (output/hair.abc, an Unreal groom) or csv (output/strands.csv); "
                   "repeat for several. Default: [export] formats.")
@_command
def export(session, formats, progress):
    """Export strands and hair cards for Maya, Blender, Houdini (USD), game engines (glTF), Unreal (Alembic)."""
    from .pipeline import run_export

    for p in run_export(session, formats or None, progress=progress).values():
        click.echo(p)


@main.command(context_settings=CONTEXT)
@click.argument("sessions", nargs=-1, required=True, type=click.Path(exists=False, path_type=Path),
                metavar="SESSION [SESSION ...]")
@click.option("--scheduler", default=None, metavar="tcp://HOST:PORT",
              help="Run each take as a task on an existing dask.distributed cluster (the one detect uses).")
@click.option("--workers", default=1, show_default=True, type=click.IntRange(min=1),
              help="Takes run at once in worker processes on this machine (several sessions).")
@_command
def run(sessions, scheduler, workers, progress):
    """Run every stage in order (detect, track, triangulate, strands, agreement, review, export).

    Several sessions are several takes: each runs as a task (one progress line each), a take that
    fails stops no other, and its error is listed at the end (exit status 2, or 1 for a bug).
    """
    from tqdm.auto import tqdm

    from .pipeline import RunReport, run_sessions
    from .pipeline import run as run_all

    if len(sessions) == 1 and not scheduler:
        report = run_all(sessions[0], progress=progress)
        click.echo("\n".join(report.lines()))
        return
    ended = []

    def done(r):
        # each ok line as its take ends, so that a stop later still leaves it said
        ended.append(r)
        if isinstance(r, RunReport):
            tqdm.write(f"{r.session}: ok, {r.frames} frames, {r.measured} of {r.points} points triangulated, "
                       f"median reprojection {r.median_reprojection_error:.3f} px, {r.seconds:.1f} s", file=sys.stdout)
            sys.stdout.flush()

    try:
        results = run_sessions(sessions, scheduler=scheduler, workers=workers, progress=progress, on_done=done)
    except KeyboardInterrupt:
        _failures(ended)
        n = len(dict.fromkeys(p.resolve() for p in sessions))
        ok = sum(isinstance(r, RunReport) for r in ended)
        click.echo(f"hairlab: stopped with {len(ended)} of {n} take(s) finished ({ok} ok, {len(ended) - ok} "
                   f"failed); the other {n - len(ended)} did not finish", err=True)
        raise
    failed = _failures(results)
    if failed:
        click.echo(f"hairlab: {len(failed)} of {len(results)} take(s) failed", err=True)
        sys.exit(1 if any(r.status == 1 for r in failed) else 2)


def _failures(results: list) -> list:
    """Print each failed take's line; the failures."""
    from .pipeline import RunFailure

    failed = [r for r in results if isinstance(r, RunFailure)]
    for r in failed:
        click.echo(f"hairlab: take {r.session}: {r.message}", err=True)
    return failed


@main.command(context_settings=CONTEXT)
@SESSION
@click.option("--max-offset", default=8.0, show_default=True, type=click.FloatRange(min=0.5),
              help="Largest offset searched, in frames either way.")
@click.option("--yes", is_flag=True, help="Replace offsets already in hairlab.toml without asking.")
@click.option("--dry-run", is_flag=True, help="Print the offsets, write nothing to hairlab.toml.")
@click.option("--plot", "plot_path", default=None, type=click.Path(path_type=Path),
              help="Where to save the plot of error against offset [default: SESSION/output/sync.png].")
@_command
def sync(session, max_offset, yes, dry_run, plot_path, progress):
    """Estimate the cameras' time offsets from the hair and write them as [capture.offsets].

    Prints each camera's offset (frames against the first camera) with its standard error,
    saves a plot of the error against the offset per camera, and writes the offsets to
    SESSION/hairlab.toml (asking first if it holds offsets already; without a terminal to ask,
    only with --yes). Only the [capture.offsets] table of the file is rewritten: the rest,
    comments included, stays as it was. Videos of different lengths without offsets, or a
    broken offsets value, are synced from offsets 0. Then run the pipeline again.
    """
    import tomllib

    import numpy as np
    from tqdm.auto import tqdm

    from .sync import open_for_sync, plot_sync, sync_session, write_offsets

    s, note = open_for_sync(session)
    if note:
        click.echo(f"hairlab: {note}", err=True)
    in_file = "offsets" in tomllib.loads(s.config_path.read_text()).get("capture", {})
    if in_file and not (yes or dry_run) and not _interactive():
        # nobody to ask: say so now, not after the whole computation
        raise HairlabError(None, f"offsets not written: {s.config_path} already has offsets "
                                 f"(use --yes to replace them)")
    existing = {} if note else dict(s.config.capture.offsets)
    steps = _sync_steps(len(s.config.cameras))
    with tqdm(total=steps, desc="sync", unit="step", disable=not progress) as bar:
        def on_progress(done, total):
            bar.total = total
            bar.n = done
            bar.refresh()

        result = sync_session(s, max_offset=max_offset, start=existing or None, progress=on_progress)
    for line in result.lines():
        click.echo(line)
    plot_path = plot_path or s.output_dir / "sync.png"
    from .io import atomic_path

    with atomic_path(plot_path, suffix=".tmp.png") as tmp:
        plot_sync(result).savefig(tmp, dpi=110)
    click.echo(f"plot     {plot_path}")
    missing = [c for c, v in result.offsets.items() if not np.isfinite(v)]
    if missing:
        raise HairlabError(s.config_path, f"offsets not written: {', '.join(missing)} could not be placed in time "
                                          f"(see above)")
    if dry_run:
        return
    if in_file and not yes:
        old = ", ".join(f"{c}={v:g}" for c, v in existing.items()) or "not valid"
        if not click.confirm(f"{s.config_path} has offsets ({old}); replace them? (only that table is "
                             f"rewritten: comments stay)", default=False):
            click.echo("offsets not written")
            return
    click.echo(f"written  {write_offsets(s, result.offsets, uncertainty=result.uncertainty)}")


def _sync_steps(n_cameras: int) -> int:
    """sync_session's steps: its rounds x (the tracking + each camera)."""
    from .sync import SYNC_ROUNDS

    return SYNC_ROUNDS * (n_cameras + 1)


def _interactive() -> bool:
    """Whether a question can be asked (stdin is a terminal)."""
    return sys.stdin is not None and sys.stdin.isatty()


def _frame_range(value: str | None) -> range | None:
    if value is None:
        return None
    try:
        parts = [int(v) if v.strip() else None for v in value.split(":")]
        if len(parts) not in (2, 3):
            raise ValueError
        step = (parts[2] if len(parts) == 3 else 1) or 1
        return range(parts[0] or 0, parts[1] if parts[1] is not None else 1 << 31, step)
    except ValueError:
        raise click.BadParameter(f"expected START:STOP or START:STOP:STEP (STOP excluded), got {value!r}",
                                 param_hint="--frames") from None


@main.command(context_settings=CONTEXT)
@SESSION
@click.option("--frame", type=int, default=None, help="Frame to show (default: the first).")
@click.option("--camera", default=None, help="Look through this calibrated camera (its intrinsics, pose, lens).")
@click.option("--screenshot", type=click.Path(dir_okay=False, path_type=Path),
              help="Render FRAME to this PNG, off-screen.")
@click.option("--movie", type=click.Path(dir_okay=False, path_type=Path),
              help="Render the frames to this MP4, off-screen (with --camera: its footage beside the 3D view).")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Movie frame rate (default: the capture's).")
@click.option("--frames", "frame_range", default=None, metavar="START:STOP[:STEP]",
              help="Movie frames (STOP excluded; default all).")
@click.option("--no-video", is_flag=True, help="With --camera --screenshot: over a plain background, not the video.")
@click.option("--color-by", type=click.Choice(["dye", "strand", "status", "error"]), default="dye", show_default=True,
              help="Stripe point colours.")
@click.option("--size", "window", default="1600x900", show_default=True, help="Window or image size, WIDTHxHEIGHT.")
@click.option("--no-cards", is_flag=True, help="Hide the hair cards.")
@click.option("--no-cameras", is_flag=True, help="Hide the camera rig view.")
@_command
def view(session, frame, camera, screenshot, movie, fps, frame_range, no_video, color_by, window, no_cards, no_cameras,
         progress):
    """Look at the 3D result: skeletons, stripes, densified strands, cards, head and cameras.

    With --camera and --screenshot, the scene is drawn through that camera at its image
    size, over its video frame (or a plain background with --no-video).
    """
    import os

    from .view import CameraRender, HairView, load_scene

    size = _size(window)
    frames = _frame_range(frame_range)
    off = bool(screenshot or movie)
    if not off and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise HairlabError(session, "no display for an interactive window; use --screenshot PNG or --movie MP4")
    scene = load_scene(session, cards=not no_cards)
    names = scene.session.calibration.names
    if camera is not None and camera not in names:
        raise click.BadParameter(f"{camera!r} is not in the calibration ({', '.join(names)})", param_hint="--camera")
    if no_video and not (camera and screenshot):
        raise click.BadParameter("draws a camera's view without its video: give --camera and --screenshot",
                                 param_hint="--no-video")
    f0 = int(scene.frames[0]) if frame is None else frame
    try:
        scene.index(f0)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--frame") from None
    if frames is not None:
        frames = [f for f in frames if f in set(scene.frames.tolist())]
        if not frames:
            raise click.BadParameter(f"{frame_range!r} holds no frame of the session "
                                     f"({scene.frames[0]} ... {scene.frames[-1]})", param_hint="--frames")
    if screenshot and camera is not None:
        r = CameraRender(scene, camera, color_by=color_by, cards=not no_cards, densified=no_video, head=no_video,
                         card_opacity=0.85 if no_video else 0.35)
        try:
            click.echo(r.screenshot(screenshot, f0, background=(236, 236, 232) if no_video else "video"))
        finally:
            r.close()
        if not movie:
            return
    v = HairView(scene, off_screen=off, color_by=color_by, window_size=size, cards=not no_cards,
                 cameras=not no_cameras)
    v.set_frame(f0)
    if screenshot and camera is None:
        click.echo(v.screenshot(screenshot))
    if movie:
        try:
            click.echo(v.movie(movie, frames=frames, fps=fps, camera=camera, progress=progress))
        except ValueError as exc:
            raise click.BadParameter(str(exc)) from None
    if not off:
        if camera is not None:
            v.view_from(camera)
        v.show()


@main.command(context_settings=CONTEXT)
@SESSION
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--camera", required=True, help="The camera to show.")
@click.option("--frame", "frames", type=int, multiple=True,
              help="A frame (repeat for a grid, one row each; default the first).")
@click.option("--scale", type=click.FloatRange(min=0.05, max=4.0), default=None,
              help="Panel size as a share of the camera image (default: at most 960 px wide).")
@_command
def figure(session, out, camera, frames, scale, progress):
    """The paper's figure: captured image, estimated skeleton over it, rendered cards, through one camera -> OUT.png."""
    from .figure import write_figure
    from .view import load_scene

    scene = load_scene(session)
    names = scene.session.calibration.names
    if camera not in names:
        raise click.BadParameter(f"{camera!r} is not in the calibration ({', '.join(names)})", param_hint="--camera")
    frames = list(frames) or [int(scene.frames[0])]
    for f in frames:
        try:
            scene.index(f)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--frame") from None
    click.echo(write_figure(scene, camera, frames, out, scale=scale))


@main.command(context_settings=CONTEXT)
@SESSION
@click.option("--output", "-o", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="CSV to write (default: SESSION/output/agreement.csv).")
@click.option("--top", default=10, show_default=True, help="Drops to list.")
@_command
def agreement(session, output, top, progress):
    """How well the 3D result, through each camera, agrees with its dye regions (per camera and frame)."""
    from .agreement import agreement_problems, agreement_table
    from .io import write_csv
    from .view import load_scene

    scene = load_scene(session, densified=False, cards=False)
    table = agreement_table(scene, progress=progress)
    path = write_csv(table, output or scene.session.output_dir / "agreement.csv")
    by_cam = table.groupby("camera")[["inside", "overlap"]].mean()
    for cam, r in by_cam.iterrows():
        click.echo(f"{cam:<8} inside {100 * r.inside:5.1f} %   overlap {r.overlap:.2f}")
    drops = agreement_problems(table)
    click.echo(f"{len(drops)} camera-frame(s) where it drops" + (", worst first:" if len(drops) else ""))
    for r in drops.head(top).itertuples():
        click.echo(f"  {r.camera} frame {r.frame}: inside {100 * r.inside:.0f} % "
                   f"(camera median {100 * r.median:.0f} %)")
    click.echo(path)


VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".mts")


@main.command(context_settings=CONTEXT)
@click.option("--board", "board_spec", required=True,
              help="chessboard:COLSxROWS (inner corners) or charuco:COLSxROWS (squares).")
@click.option("--square", required=True, type=float, help="Square side (metres; lengths come out in this unit).")
@click.option("--marker", default=0.0, type=float, help="ChArUco marker side.")
@click.option("--dict", "dictionary", default="DICT_4X4_50", show_default=True, help="ChArUco dictionary.")
@click.option("--camera", "cameras", nargs=2, multiple=True, required=True, metavar="NAME SOURCE",
              help="A camera and its images (a quoted glob) or video; repeat per camera. "
                   "The first defines the world frame.")
@click.option("--output", "-o", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="calibration.toml to write.")
@click.option("--report", type=click.Path(file_okay=False, path_type=Path),
              help="Write per-camera error tables and corner images here.")
@click.option("--every", default=5, show_default=True, help="Videos: examine every N-th frame.")
@click.option("--fix-intrinsics", is_flag=True, help="Keep each camera's Zhang intrinsics in the bundle adjustment.")
@click.option("--fisheye", is_flag=True,
              help="Fisheye lenses: OpenCV's cv2.fisheye model (4 coefficients), as anipose.")
@click.option("--world-board", type=int, default=None,
              help="World frame = the board in this view (e.g. lying on the floor).")
@click.option("--world-points", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              help="World frame from named points: CSV camera,name,x,y,X,Y,Z.")
@_command
def calibrate(board_spec, square, marker, dictionary, cameras, output, report, every, fix_intrinsics, fisheye,
              world_board, world_points, progress):
    """Calibrate cameras from board images or videos -> calibration.toml (anipose format)."""
    from tqdm.auto import tqdm

    from . import calibration as cal

    try:
        board = cal.Board.parse(board_spec, square=square, marker=marker, dictionary=dictionary)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
    names = [n for n, _ in cameras]
    if len(set(names)) != len(names):
        raise click.BadParameter("each --camera needs its own name")
    views = []
    for name, source in tqdm(cameras, desc="detect board", unit="camera", disable=not progress):
        if Path(source).suffix.lower() in VIDEO_SUFFIXES:
            views.append(cal.views_from_video(name, source, board, every=every))
        else:
            views.append(cal.views_from_images(name, source, board))
    result = cal.calibrate_rig(views, board, refine_intrinsics=not fix_intrinsics, fisheye=fisheye)
    group = result.group
    if world_board is not None:
        try:
            group = cal.align_to_board(result, world_board)
        except ValueError as exc:
            raise HairlabError(output, str(exc)) from None
    elif world_points is not None:
        group = _align_world_points(group, world_points)
    group.dump(output)
    if report:
        cal.write_report(result, board, report)
    width = max(len(n) for n in names)
    for name in names:
        click.echo(f"{name:<{width}}  rms {result.camera_rms[name]:.3f} px  views {result.views_used[name]}")
    click.echo(f"{'total':<{width}}  rms {result.rms:.3f} px  -> {output}")


def _align_world_points(group, path):
    import numpy as np

    from .calibration import align_to_points
    from .io import read_csv

    df = read_csv(path, ["camera", "name", "x", "y", "X", "Y", "Z"])
    names = sorted(df.name.astype(str).unique())
    obs = np.full((len(group), len(names), 2), np.nan)
    for row in df.itertuples():
        if row.camera in group.names:
            obs[group.names.index(row.camera), names.index(str(row.name))] = (row.x, row.y)
    measured = group.triangulate(obs)
    world = df.groupby(df.name.astype(str))[["X", "Y", "Z"]].first().loc[names].to_numpy(float)
    ok = np.isfinite(measured).all(axis=1)
    if ok.sum() < 3:
        raise HairlabError(path, "fewer than 3 named points are seen by two cameras")
    return align_to_points(group, measured[ok], world[ok])


@main.command(context_settings=CONTEXT)
@SESSION
@click.argument("truth", type=click.Path(exists=False, file_okay=False, path_type=Path))
@click.option("--within", default=20.0, show_default=True, help="Error threshold in mm.")
@_command
def evaluate(session, truth, within, progress):
    """Compare output/points3d.parquet with a synthetic capture's truth folder."""
    from .evaluate import compare_points3d
    from .io import read_parquet
    from .session import Session
    from .tables import POINTS3D, TRUTH3D

    s = Session(session)
    est = read_parquet(s.output("points3d"), list(POINTS3D))
    if not (Path(truth) / "points3d.parquet").is_file():
        raise HairlabError(truth, "not a truth folder: no points3d.parquet (hairlab synth writes the truth "
                                  "beside the session, in OUT/truth)")
    ref = read_parquet(Path(truth) / "points3d.parquet", list(TRUTH3D))
    r = compare_points3d(est, ref, within_mm=within)
    click.echo(
        f"truth points      {r['points']}\n"
        f"covered           {100 * r['covered']:.1f} %  (measured {100 * r['measured']:.1f} %)\n"
        f"within {within:g} mm     {100 * r['within']:.2f} %\n"
        f"error, all        median {r['median_mm']:.2f} mm, RMSE {r['rmse_mm']:.2f} mm\n"
        f"error, measured   median {r['measured_median_mm']:.2f} mm, RMSE {r['measured_rmse_mm']:.2f} mm\n"
        f"95th percentile   {r['p95_mm']:.2f} mm\n"
        f"jitter            95th percentile {r['jitter_p95_mm']:.2f} mm, max {r['jitter_max_mm']:.2f} mm"
        "  (frame-to-frame second difference of the error)\n"
        f"error over time   {' '.join(f'{v:.2f}' for v in r['tenths_mm'])} mm per tenth of the take; "
        f"last / first {r['last_first']:.2f}")
    if r["by_status"]:
        click.echo("error by status   (share of points, RMSE, 95th percentile, share of the squared error)")
        for kind, v in r["by_status"].items():
            click.echo(f"  {kind:<15} {100 * v['share']:5.1f} %  {v['rmse_mm']:6.2f} mm  {v['p95_mm']:6.2f} mm  "
                       f"{100 * v['squared']:5.1f} %")


@main.command(context_settings=CONTEXT)
@_command
def methods(progress):
    """List the stages (what each reads and writes) and the methods each config key can choose."""
    from . import registry

    click.echo("stages (hairlab run runs them in this order):")
    for s in registry.STAGES:
        section = f"[{s.section}]" if s.section else "-"
        click.echo(f"  {s.name:<12} {section:<14} reads {', '.join(s.reads)}; writes {', '.join(s.writes)}")
    for kind, (section, key) in registry.KINDS.items():
        found = registry.methods(kind)
        if not found:
            continue
        click.echo(f"{kind} ([{section}] {key}):")
        for name, m in found.items():
            click.echo(f"  {name:<12} {m.summary}")


if __name__ == "__main__":  # pragma: no cover
    main()
