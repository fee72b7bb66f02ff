"""One writer per session: a lock file in ``output/`` naming the process and when it started.

A second ``hairlab`` process that would write the same session is refused with a
one-line :class:`~hairlab.errors.HairlabError`; a lock left by a process that no
longer runs (killed, crashed, machine restarted) is taken over, and the temporary
files that process left in ``output/`` are removed.

Example
-------
>>> with session_lock(session.output_dir):          # doctest: +SKIP
...     write_parquet(table, session.output("tracks2d"))
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from pathlib import Path

from .errors import HairlabError
from .io import remove_stale_temporaries

__all__ = ["LOCK_NAME", "session_lock"]

LOCK_NAME = ".hairlab.lock"

_held: dict[Path, int] = {}  # lock file -> how many times this process holds it (stages nest in `run`)
_guard = threading.Lock()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _start_ticks(pid: int) -> str | None:
    """When process `pid` started (Linux: clock ticks since boot), None where that cannot be told.

    A lock names its process by pid *and* start, so a pid reused by another program is not taken
    for the writer.
    """
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _owner(path: Path) -> dict | None:
    """The lock's content, or None if it is unreadable (a writer died between create and write)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _stale(owner: dict | None, path: Path) -> bool:
    if owner is None:
        return time.time() - path.stat().st_mtime > 10  # give a writer time to fill it in
    if owner.get("host") != socket.gethostname():
        return False  # another machine's process: cannot tell, do not take it
    pid = int(owner.get("pid", -1))
    if not _alive(pid):
        return True
    ticks = owner.get("ticks")
    return ticks is not None and _start_ticks(pid) not in (None, ticks)  # the pid now runs something else


def _create(path: Path) -> bool:
    """Create the lock file for this process; False if it exists."""
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        json.dump({"pid": os.getpid(), "host": socket.gethostname(), "ticks": _start_ticks(os.getpid()),
                   "started": time.strftime("%Y-%m-%d %H:%M:%S %Z")}, f)
    return True


def _acquire(path: Path) -> None:
    for _ in range(3):
        if _create(path):
            remove_stale_temporaries(path.parent)
            return
        owner = _owner(path)
        if not _stale(owner, path):
            who = (f"hairlab process {owner.get('pid')} on {owner.get('host')} since {owner.get('started')}"
                   if owner else "another hairlab process")
            raise HairlabError(path, f"the session is being written by {who}; wait for it to finish "
                                     f"(or delete this file if that process is gone)")
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # a dead process's lock: take it over
    raise HairlabError(path, "could not take the session lock (other processes keep taking it)")


@contextlib.contextmanager
def session_lock(output_dir: str | os.PathLike):
    """Hold the lock of the session whose output folder is `output_dir` (re-entrant in one process).

    Raises
    ------
    HairlabError
        Another live process holds it.
    OSError
        The folder cannot be written (permissions, a full disk).
    """
    output_dir = Path(output_dir)
    path = (output_dir / LOCK_NAME).absolute()
    with _guard:
        if not _held.get(path):
            output_dir.mkdir(parents=True, exist_ok=True)
            _acquire(path)
        _held[path] = _held.get(path, 0) + 1
    try:
        yield path
    finally:
        with _guard:
            _held[path] -= 1
            if not _held[path]:
                del _held[path]
                if (_owner(path) or {}).get("pid") == os.getpid():
                    with contextlib.suppress(OSError):
                        path.unlink()
