"""Atomic file output and checked table input.

Outputs are written to a temporary file in the destination folder and renamed
into place, so an interrupted or failed run never leaves a half-written file
and never destroys the previous result.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from pathlib import Path

import pandas as pd

from .errors import HairlabError

__all__ = ["atomic_path", "remove_stale_temporaries", "write_parquet", "write_csv", "write_text", "read_parquet",
           "read_csv"]

#: the name :func:`atomic_path` gives a temporary file: ``.<name>.<8 random characters>.tmp[<suffix>]``
_TEMPORARY = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp(\.[A-Za-z0-9]+)?$")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str = ".tmp"):
    """Yield a temporary path next to `path`; rename it onto `path` on success.

    On any exception the temporary file is removed and `path` is untouched.
    `suffix` ends the temporary name (for writers that pick a format by extension).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename in (None, tmp, str(tmp)):
            # a full disk or a lost permission while writing: name the output, not its temporary file
            raise OSError(exc.errno, exc.strerror or str(exc), os.fspath(path)) from exc
        raise


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Remove the temporary files a killed run left in `folder` and its hidden subfolders; return them.

    Call it only while holding the session lock (:func:`hairlab.lock.session_lock`), when
    no other process can be writing there.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    dirs = [folder] + [d for d in folder.iterdir() if d.is_dir() and d.name.startswith(".")]
    removed = [p for d in dirs for p in d.iterdir() if p.is_file() and _TEMPORARY.match(p.name)]
    for p in removed:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    return removed


def write_parquet(df: pd.DataFrame, path: str | os.PathLike) -> Path:
    """Write `df` to Parquet atomically and return the path."""
    with atomic_path(path) as tmp:
        df.to_parquet(tmp, index=False)
    return Path(path)


def write_csv(df: pd.DataFrame, path: str | os.PathLike) -> Path:
    """Write `df` to CSV atomically (no index) and return the path."""
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False)
    return Path(path)


def write_text(text: str, path: str | os.PathLike) -> Path:
    """Write `text` atomically and return the path."""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)
    return Path(path)


def read_parquet(path: str | os.PathLike, columns: list[str] | tuple[str, ...] = ()) -> pd.DataFrame:
    """Read a Parquet table, raising :class:`HairlabError` naming the file on failure.

    Parameters
    ----------
    path : path-like
        The file.
    columns : sequence of str
        Columns that must be present.
    """
    path = Path(path)
    if not path.is_file():
        raise HairlabError(path, "file not found (run the stage that writes it first)")
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several unrelated types for corrupt files
        raise HairlabError(path, f"not a readable Parquet file ({type(exc).__name__}: {exc})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise HairlabError(path, f"missing column(s) {', '.join(missing)}")
    return df


def read_csv(path: str | os.PathLike, columns: list[str] | tuple[str, ...] = ()) -> pd.DataFrame:
    """Read a CSV table, raising :class:`HairlabError` naming the file on failure."""
    path = Path(path)
    if not path.is_file():
        raise HairlabError(path, "file not found")
    try:
        df = pd.read_csv(path, skipinitialspace=True)
    except pd.errors.EmptyDataError:
        df = pd.DataFrame(columns=list(columns))
    except Exception as exc:
        raise HairlabError(path, f"not a readable CSV file ({exc})") from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise HairlabError(path, f"missing column(s) {', '.join(missing)}; expected {','.join(columns)}")
    return df
