"""hairlab's heavy work in a process of its own: retracking and the pipeline's Run. No Qt.

Work in a thread of napari's process holds the GIL for most of its time (pandas,
the tracker's Python loops, parquet, numba's kernels), and the UI thread needs the
GIL for every draw, so it stalls while the work runs. Here the work runs in one
worker process, spawned once per napari process and shared by its sessions. The
UI's worker thread sends the request, waits without the GIL and gets back tables
and the layers' payload, ready to hand over.

- :func:`retrack`: the worker keeps each session's tracker (the last few
  sessions), keyed by the session's folder, as
  :meth:`~._state.SessionState.retrack` keeps it in a thread. A request carries the
  session's :attr:`~._state.SessionState.generation` (the names the tracker is built
  on: a new generation, a new tracker) and
  :attr:`~._state.SessionState.tracks_version` (the table the retrack starts from);
  the names and the table themselves travel only when the worker lacks them.
- :func:`run`: the pipeline's stages (:func:`run_stages`), and :func:`calls`: any
  function that reports progress (the Sync tab's ``hairlab.sync.sync_session``), their
  progress coming back through the pipe.

If no process can be started, :class:`Unavailable` says so and the callers work
in their own thread from then on (as they do with ``enabled = False``).
"""

from __future__ import annotations

import atexit
import logging
import queue
import threading
from collections import OrderedDict

import pandas as pd

log = logging.getLogger(__name__)

__all__ = ["retrack", "prepare", "run", "calls", "run_stages", "run_and_load", "warm", "restart", "Unavailable"]

KEEP = 2  # sessions whose trackers the worker keeps

#: Work in the worker process; False: in the caller's thread (the same tables, the UI less responsive)
enabled = True


class Unavailable(RuntimeError):
    """No worker process can be started here."""


def run_stages(session, stages, report=lambda stage, fraction: None) -> None:
    """Run hairlab's pipeline `stages` in order on `session`; `report(stage, fraction)` as they go."""
    from hairlab import registry

    for i, stage in enumerate(stages):
        report(stage, i / len(stages))
        kwargs = {}
        if stage == "detect":
            kwargs["on_progress"] = lambda d, t, i=i, stage=stage: report(stage, (i + d / t) / len(stages))
        registry.stage(stage).run(session, **kwargs)
    report("done", 1.0)


def run_and_load(root, stages, report, layout, points, colors):
    """Run `stages`, read back what the plugin shows and convert it for the layers: (tracks, review, payload)."""
    from hairlab.session import Session

    from ._layers import tracks_payload
    from ._state import read_review, read_tracks

    run_stages(root, stages, report)
    s = Session(root)
    tracks = read_tracks(s)
    payload = tracks_payload(tracks, layout, points, colors) if tracks is not None else None
    return tracks, read_review(s), payload


# -- in napari's process ---------------------------------------------------------------------
class _Worker:
    """The worker process and its pipe. One request at a time: a request holds the lock until its answer.

    The worker is a plain ``python -c`` process, not a multiprocessing child: spawning one
    would run the user's main script again there (a napari script without an
    ``if __name__ == "__main__"`` guard would open a second viewer in it).
    """

    def __init__(self):
        import os
        import subprocess
        import sys
        from multiprocessing.connection import Pipe

        here, there = Pipe()
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))  # what this process imports
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", f"from napari_hairlab._worker import _main; _main({there.fileno()})"],
                pass_fds=[there.fileno()], env=env, stdin=subprocess.DEVNULL)
        except OSError as exc:
            raise Unavailable(f"cannot start {sys.executable}: {exc}") from exc
        finally:
            there.close()
        self.conn = here
        self.lock = threading.Lock()

    def request(self, fn, args=(), kwargs=None, *, progress=None):
        """``fn(*args, **kwargs)`` there; each progress report is passed to `progress` (or dropped)."""
        with self.lock:
            try:
                self.conn.send((fn, args, kwargs or {}, progress is not None))
                while True:
                    kind, value = self.conn.recv()
                    if kind != "progress":
                        break
                    try:
                        progress(value)
                    except BaseException:  # the answer is still to come: this worker cannot take another
                        self.close()
                        raise
            except (EOFError, OSError) as exc:  # it died (killed, out of memory)
                self.close()
                raise _Died(str(exc) or type(exc).__name__) from None
        if kind == "error":
            raise value
        return value

    def close(self) -> None:
        try:
            self.conn.close()
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()


class _Died(RuntimeError):
    pass


_WORKER: _Worker | None = None
_LOCK = threading.Lock()
_NEED_STATE = "need-state"


def _worker() -> _Worker:
    global _WORKER
    with _LOCK:
        if _WORKER is None or _WORKER.proc.poll() is not None:
            _WORKER = _Worker()
        return _WORKER


def restart() -> None:
    """Let the worker process go; the next request starts a new one (sent everything again)."""
    global _WORKER
    with _LOCK:
        if _WORKER is not None:
            _WORKER.close()
        _WORKER = None


@atexit.register
def _at_exit() -> None:
    restart()


def _background(fn, *args) -> None:
    """`fn(*args)` in the worker, waited for by a thread of its own (nothing waits for it here)."""
    def run():
        try:
            _submit(fn, *args)
        except Exception as exc:  # noqa: BLE001  the next request reports it, or falls back
            log.debug("background request failed: %s", exc)

    threading.Thread(target=run, daemon=True, name="hairlab-worker-request").start()


def warm() -> None:
    """Start the worker process and its imports now, so the first request does not wait for them."""
    _background(_warm)


def prepare(state) -> None:
    """Build `state`'s tracker in the worker now (without waiting), so that the first correction retracks only
    the frames it changes instead of the whole take."""
    key = (str(state.root), state.generation, state.tracks_version)
    if state.tracks is None or not len(state.labels) or state.worker_holds == key:
        return
    state.worker_holds = key  # if building fails there, the retrack is told and sends everything again
    _background(_prepare, *key, (state.labels, state.tracks), state.corrections)


def _submit(fn, *args):
    """`fn(*args)` in the worker; a worker that died is replaced once."""
    for attempt in range(2):
        try:
            return _worker().request(fn, args)
        except _Died as exc:
            if attempt:
                raise Unavailable(f"the worker process died twice ({exc})") from None
            if fn is _serve:
                return _NEED_STATE  # the new one holds no session


def retrack(state, corrections: pd.DataFrame, layout=None) -> tuple[pd.DataFrame, range | None, dict | None]:
    """:meth:`~._state.SessionState.retrack` of `state` in the worker process (what it returns).

    Blocks until the worker answers (a worker thread's call). Raises :class:`Unavailable`
    if no process can be started, and whatever the retrack raised.
    """
    key = (str(state.root), state.generation, state.tracks_version)
    for attempt in range(2):
        send = state.worker_holds != key or attempt  # what the worker may lack
        whole = (state.labels, state.tracks) if send else None
        out = _submit(_serve, *key, whole, corrections, layout, state.points, state.colors)
        if isinstance(out, str) and out == _NEED_STATE:  # it lost them (a new worker, or other sessions)
            continue
        state.worker_holds = (key[0], key[1], key[2] + 1)  # the table after this one is the worker's too
        return out
    raise Unavailable("the worker process did not take the session")


def calls(fn, *args, **kwargs):
    """A generator: ``fn(*args, progress=..., **kwargs)`` in the worker process (in a thread of this one where
    none can start, or with ``enabled = False``); yields each tuple `fn` passes to ``progress(...)``, and
    returns what `fn` returns (``result = yield from calls(...)``).

    `fn` is a module-level function (sent by name). Blocks between reports (a worker thread's call).
    """
    global enabled
    if enabled:
        try:
            return (yield from _streamed(lambda report: _worker().request(fn, args, kwargs, progress=report)))
        except Unavailable as exc:
            log.warning("running %s in this process: %s", getattr(fn, "__name__", fn), exc)
            enabled = False
    return (yield from _streamed(lambda report: fn(*args, progress=lambda *a: report(a), **kwargs)))


def _streamed(call):
    """A generator: ``call(report)`` in a thread of its own; yields what it reports, returns what it returns."""
    reports: queue.Queue = queue.Queue()
    out: dict = {}

    def run():
        try:
            out["value"] = call(reports.put)
        except _Died as exc:
            out["error"] = Unavailable(f"the worker process died ({exc})")
        except BaseException as exc:  # noqa: BLE001  raised in the caller's thread below
            out["error"] = exc
        reports.put(_END)

    threading.Thread(target=run, daemon=True, name="hairlab-worker-call").start()
    while (item := reports.get()) is not _END:
        yield item
    if "error" in out:
        raise out["error"]
    return out["value"]


_END = object()


def run(root, stages, report, layout, points, colors):
    """:func:`run_and_load` in the worker process, `report(stage, fraction)` called here as it goes.

    Blocks until the stages are done (a worker thread's call).
    """
    steps = calls(_run, str(root), list(stages), layout, points, colors)
    while True:
        try:
            report(*next(steps))
        except StopIteration as done:
            return done.value


# -- in the worker process -------------------------------------------------------------------
class _Held:
    """One session in the worker: its names, its current tracks, its tracker, its detections."""

    def __init__(self, root: str, generation: int, labels: pd.DataFrame, tracks: pd.DataFrame | None):
        from hairlab.session import Session

        self.session = Session(root)
        self.generation, self.labels, self.tracks = generation, labels, tracks
        self.version = None
        self.tracker = None
        self._det = None

    def detections(self) -> pd.DataFrame:
        if self._det is None:
            from hairlab.io import read_parquet

            self._det = read_parquet(self.session.output("detections"))
        return self._det


_HELD: "OrderedDict[str, _Held]" = OrderedDict()


def _main(fd: int) -> None:
    """The worker's loop: a request, its progress reports, its answer; until napari's end of the pipe closes."""
    import os
    from multiprocessing.connection import Connection

    os.nice(10)  # napari's drawing (its process and the software renderer's threads) comes first
    conn = Connection(fd)
    while True:
        try:
            fn, args, kwargs, reporting = conn.recv()
        except (EOFError, OSError):
            return
        if reporting:
            kwargs = dict(kwargs, progress=lambda *a: conn.send(("progress", a)))
        try:
            answer = ("done", fn(*args, **kwargs))
        except Exception as exc:  # noqa: BLE001  raised again in napari's process
            answer = ("error", exc)
        try:
            conn.send(answer)
        except Exception as exc:  # noqa: BLE001  an answer that does not pickle
            conn.send(("error", RuntimeError(f"{type(exc).__name__}: {exc}")))


def _warm() -> None:
    import hairlab.track  # noqa: F401  the imports and numba's compiled kernels

    from . import _layers  # noqa: F401


def _serve(root: str, generation: int, version: int, whole, corrections, layout, points, colors):
    from ._state import retrack_tables

    held = _HELD.get(root)
    if held is None or held.generation != generation:  # new names: a new tracker
        if whole is None:
            return _NEED_STATE
        held = _HELD[root] = _Held(root, generation, *whole)
    elif held.version != version:  # the caller's table is not the last one sent back: start from the caller's
        if whole is None:
            return _NEED_STATE
        held.tracks = whole[1]
    _HELD.move_to_end(root)
    while len(_HELD) > KEEP:
        _HELD.popitem(last=False)
    held.version = None  # if the retrack fails, what it held is no longer known to be the caller's
    tracks, frames, held.tracker = retrack_tables(held.session, held.detections(), held.labels, held.tracks,
                                                  held.tracker, corrections)
    held.tracks, held.version = tracks, version + 1
    payload = None
    if layout is not None:
        from ._layers import tracks_payload

        payload = tracks_payload(tracks, layout, points, colors)
    return tracks, frames, payload


def _prepare(root: str, generation: int, version: int, whole, corrections) -> None:
    from ._state import build_tracker

    _HELD.pop(root, None)
    held = _Held(root, generation, *whole)
    held.tracker = build_tracker(held.session, held.detections(), held.labels, corrections)
    held.version = version
    _HELD[root] = held
    while len(_HELD) > KEEP:
        _HELD.popitem(last=False)


def _run(root: str, stages: list[str], layout, points, colors, *, progress):
    _HELD.pop(root, None)  # its outputs change: the session's next retrack starts afresh
    return run_and_load(root, stages, lambda stage, fraction: progress(stage, float(fraction)), layout, points,
                        colors)
