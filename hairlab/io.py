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
           "read_csv", "ParquetAppender", "BLOCK_FRAMES", "frame_blocks", "read_frames", "frame_span", "Spill"]

#: frames a blocked stage holds at a time (review, export): its inputs are read, and its outputs
#: written, this many frames at a time, so its memory does not grow with the length of the take
BLOCK_FRAMES = 600

#: rows converted to Arrow at a time when a table is written (the copy a write makes is this big, not the table)
ROW_GROUP = 1 << 17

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
    """Write `df` to Parquet atomically and return the path.

    A long table is converted and written :data:`ROW_GROUP` rows at a time, so the write
    holds one slice's Arrow copy, not the whole table's (what ``DataFrame.to_parquet`` does).
    """
    if len(df) <= ROW_GROUP:
        with atomic_path(path) as tmp:
            df.to_parquet(tmp, index=False)
        return Path(path)
    with ParquetAppender(path) as out:
        for a in range(0, len(df), ROW_GROUP):
            out.write(df.iloc[a:a + ROW_GROUP])
    return Path(path)


class ParquetAppender:
    """A Parquet table written a part at a time, atomically: renamed into place when the ``with`` block ends.

    Parameters
    ----------
    path : path-like
        The table.

    The first part fixes the schema (column names, types and the pandas metadata); every
    later part is cast to it. Nothing but the part being written is held, so a stage can
    write a table longer than memory. On an error inside the block nothing is written and an
    existing `path` is untouched. With no part written, the file is not made (write the
    empty table with :func:`write_parquet`).

    Examples
    --------
    >>> with ParquetAppender("output/detections.parquet") as out:  # doctest: +SKIP
    ...     for part in parts:
    ...         out.write(part)
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.rows = 0
        self._writer = self._schema = None
        self._atomic = None

    def __enter__(self) -> "ParquetAppender":
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        return self

    def write(self, df: pd.DataFrame) -> None:
        """Append the rows of `df` (its columns those of the first part)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self._writer is None:
            self._schema = pa.Schema.from_pandas(df, preserve_index=False)
            self._writer = pq.ParquetWriter(self._tmp, self._schema)
        self._writer.write_table(pa.Table.from_pandas(df, schema=self._schema, preserve_index=False))
        self.rows += len(df)

    def __exit__(self, *exc) -> None:
        if self._writer is not None:
            self._writer.close()
        if self._writer is None and exc[0] is None:
            exc = (RuntimeError, RuntimeError(f"{self.path}: no part written"), None)
            with contextlib.suppress(RuntimeError):
                self._atomic.__exit__(*exc)
            return
        self._atomic.__exit__(*exc)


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
        df = pd.read_parquet(path)  # (self_destruct would save a copy, but gives read-only columns)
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


def frame_blocks(start: int, stop: int, block_frames: int = BLOCK_FRAMES):
    """Yield ``(a, b)``: the frames [start, stop) in consecutive half-open blocks of `block_frames`."""
    if block_frames < 1:
        raise ValueError(f"block_frames: expected >= 1, got {block_frames}")
    for a in range(int(start), int(stop), int(block_frames)):
        yield a, min(a + int(block_frames), int(stop))


def frame_span(path: str | os.PathLike) -> tuple[int, int]:
    """``(first, last + 1)`` of a table's ``frame`` column, from the Parquet footer's statistics
    (nothing else is read); ``(0, 0)`` for an empty table."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise HairlabError(path, "file not found (run the stage that writes it first)")
    try:
        meta = pq.ParquetFile(path).metadata
        col = meta.schema.to_arrow_schema().get_field_index("frame")
    except Exception as exc:
        raise HairlabError(path, f"not a readable Parquet file ({type(exc).__name__}: {exc})") from None
    if col < 0:
        raise HairlabError(path, "missing column(s) frame")
    lo = hi = None
    for i in range(meta.num_row_groups):
        rg = meta.row_group(i)
        if not rg.num_rows:
            continue
        st = rg.column(col).statistics
        if st is None or not st.has_min_max:  # no statistics: read the column
            f = pq.read_table(path, columns=["frame"]).column("frame").to_numpy()
            return (int(f.min()), int(f.max()) + 1) if len(f) else (0, 0)
        lo = st.min if lo is None else min(lo, st.min)
        hi = st.max if hi is None else max(hi, st.max)
    return (0, 0) if lo is None else (int(lo), int(hi) + 1)


def read_frames(path: str | os.PathLike, start: int, stop: int,
                columns: list[str] | tuple[str, ...] = ()) -> pd.DataFrame:
    """The rows of a Parquet table with ``start <= frame < stop``, the row order kept.

    Only the row groups whose frame statistics overlap the range are read, so reading a
    take block by block costs one pass over the file when its row groups hold neighbouring
    frames (every table hairlab writes in blocks or sorted by frame). `columns` must be
    present (:func:`read_parquet`'s check).
    """
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise HairlabError(path, "file not found (run the stage that writes it first)")
    try:
        table = pq.read_table(path, filters=[("frame", ">=", int(start)), ("frame", "<", int(stop))])
        df = table.to_pandas()
    except Exception as exc:
        raise HairlabError(path, f"not a readable Parquet file ({type(exc).__name__}: {exc})") from None
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise HairlabError(path, f"missing column(s) {', '.join(missing)}")
    return df


class Spill:
    """Blocks of a table put aside while a stage works, and read back in order as often as it needs.

    Parameters
    ----------
    folder : path-like, optional
        Where to keep them: a temporary Parquet file there, one row group per block, removed by
        :meth:`close` (the ``with`` block's end); None keeps them in memory (a short take).

    Examples
    --------
    >>> with Spill() as spill:
    ...     spill.add(0, 2, pd.DataFrame({"frame": [0, 1]}))
    ...     [(a, b, len(df)) for a, b, df in spill.blocks()]
    [(0, 2, 2)]
    """

    def __init__(self, folder: str | os.PathLike | None = None):
        self._folder = None if folder is None else Path(folder)
        self._index: list[tuple[int, int, int | None]] = []  # (a, b, row group or None: empty)
        self._parts: list[pd.DataFrame] = []
        self._writer = self._schema = self._empty = self.path = None

    def __enter__(self) -> "Spill":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add(self, a: int, b: int, df: pd.DataFrame) -> None:
        """Put aside the rows of frames [a, b) (its columns and types those of the first block)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self._empty is None:
            self._empty = df.iloc[:0].copy()
        if self._folder is None:
            self._index.append((int(a), int(b), len(self._parts)))
            self._parts.append(df)
            return
        if not len(df):
            self._index.append((int(a), int(b), None))
            return
        if self._writer is None:
            # named like atomic_path's temporaries: a killed run's is removed (remove_stale_temporaries)
            fd, tmp = tempfile.mkstemp(prefix=".spill.", suffix=".tmp.parquet", dir=self._folder)
            os.close(fd)
            self.path = Path(tmp)
            self._schema = pa.Schema.from_pandas(df, preserve_index=False)
            self._writer = pq.ParquetWriter(self.path, self._schema)
        self._writer.write_table(pa.Table.from_pandas(df, schema=self._schema, preserve_index=False),
                                 row_group_size=max(len(df), 1))
        self._index.append((int(a), int(b), sum(1 for *_, g in self._index if g is not None)))

    def blocks(self):
        """Yield ``(a, b, rows)`` of every block put aside, in the order they came."""
        import pyarrow.parquet as pq

        if self._writer is not None:
            self._writer.close()
            self._writer = None
        reader = pq.ParquetFile(self.path) if self.path is not None else None
        for a, b, g in self._index:
            if g is None:
                yield a, b, self._empty.copy()
            elif self._folder is None:
                yield a, b, self._parts[g]
            else:
                yield a, b, reader.read_row_group(g).to_pandas()

    def close(self) -> None:
        """Forget the blocks and remove the file."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self.path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        self._index, self._parts, self.path = [], [], None
