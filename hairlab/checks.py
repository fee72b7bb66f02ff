"""Checks of what a run reads: label and correction rows, camera calibrations, videos.

Each function returns a list of problems, one line each, without the file name
(:class:`~hairlab.session.Session` adds it); an empty list means the input is fine.
Rows are named by their line in the file (the header is line 1).
"""

from __future__ import annotations

import csv
import os
import re

import numpy as np
import pandas as pd

__all__ = ["MAX_LINES", "read_rows", "label_problems", "correction_problems", "camera_problems", "video_problems",
           "first_labelled_frame"]

#: at most this many problems are listed per file (then how many more there are)
MAX_LINES = 20

_TRUE, _FALSE = ("true", "1", "yes", "lost"), ("false", "0", "no", "")


def read_rows(path: str | os.PathLike, columns: list[str]) -> tuple[pd.DataFrame, list[str]]:
    """A CSV table as text (every cell stripped, ``""`` if empty) and the problems of its shape.

    Parameters
    ----------
    path : path-like
        The file.
    columns : list of str
        Columns the header must name.

    Returns
    -------
    rows : pandas.DataFrame
        The well-formed data lines, every value a str, indexed by line number (empty if a
        column is missing).
    problems : list of str
        A missing column, a blank row, a row with more or fewer fields than the header.
    """
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            lines = list(csv.reader(f, skipinitialspace=True))
    except UnicodeDecodeError:
        return pd.DataFrame(), ["not a readable CSV file (not UTF-8 text)"]
    except csv.Error as exc:
        return pd.DataFrame(), [f"not a readable CSV file ({exc})"]
    if not lines:
        return pd.DataFrame(columns=columns), []
    header = [c.strip() for c in lines[0]]
    missing = [c for c in columns if c not in header]
    if missing:
        return pd.DataFrame(), [f"missing column(s) {', '.join(missing)}; expected {','.join(columns)}"]
    if len(set(header)) != len(header):
        return pd.DataFrame(), [f"the header names a column twice ({','.join(header)})"]
    problems, good = [], {}
    for i, row in enumerate(lines[1:], start=2):
        if len(row) <= 1 and not "".join(row).strip():
            problems.append(f"row {i} is blank")
        elif not any(c.strip() for c in row):
            problems.append(f"row {i} has only empty fields")
        elif len(row) != len(header):
            problems.append(f"row {i} has {len(row)} fields, the header {len(header)}")
        else:
            good[i] = [c.strip() for c in row]
    rows = pd.DataFrame(list(good.values()), columns=header, index=list(good), dtype=str)
    return rows, problems


#: a number as pandas reads one from CSV (no "1_000" or "0x10", which Python's float() would take)
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^[+-]?(inf|infinity|nan)$", re.IGNORECASE)


def _number(text: str) -> float | None:
    return float(text) if _NUMBER.match(text) else None


def _whole(text: str) -> int | None:
    v = _number(text)
    return int(v) if v is not None and np.isfinite(v) and v == round(v) else None


def _describe(col: str, text: str) -> str:
    return f"{col} is empty" if text == "" else f"{col} = {text!r} is not a number"


def _cell_problems(row, line: int, cfg, sizes: dict, n_frames: int | None, *, position: bool = True) -> list[str]:
    """The problems of one label or correction row's camera, frame, strand, stripe and (if `position`) x, y."""
    out = []
    if row.camera not in cfg.cameras:
        out.append(f"row {line}: unknown camera {row.camera!r} (cameras: {', '.join(cfg.cameras)})" if row.camera
                   else f"row {line}: camera is empty")
    frame = _whole(row.frame)
    if frame is None:
        out.append(f"row {line}: frame = {row.frame!r} is not a frame number" if row.frame
                   else f"row {line}: frame is empty")
    elif frame < 0 or (n_frames is not None and frame >= n_frames):
        last = "" if n_frames is None else f"..{n_frames - 1}"
        out.append(f"row {line}: frame {frame} is outside the video's frames 0{last}")
    if row.strand not in cfg.hair.stripe_colors:
        out.append(f"row {line}: unknown strand {row.strand!r}" if row.strand else f"row {line}: strand is empty")
    stripe, top = _whole(row.stripe), cfg.hair.stripes_per_strand - 1
    if stripe is None or not 0 <= stripe <= top:
        what = "is empty" if row.stripe == "" else f"= {row.stripe!r} is not a stripe number 0..{top}"
        out.append(f"row {line}: stripe {what}")
    if position:
        out += _position_problems(row, line, sizes.get(row.camera))
    return out


def _position_problems(row, line: int, size) -> list[str]:
    out = []
    for col in ("x", "y"):
        v = _number(getattr(row, col))
        if v is None or not np.isfinite(v):
            out.append(f"row {line}: {_describe(col, getattr(row, col))}" if v is None else
                       f"row {line}: {col} = {getattr(row, col)} is not finite")
    if out or size is None:
        return out
    x, y, (w, h) = float(row.x), float(row.y), size
    if not (-0.5 <= x <= w - 0.5 and -0.5 <= y <= h - 0.5):
        out.append(f"row {line}: ({x:g}, {y:g}) is outside the {w}x{h} image of {row.camera}")
    return out


def first_labelled_frame(rows: pd.DataFrame) -> int | None:
    """The earliest frame of the label rows (where tracking starts), None if there is none."""
    frames = [f for f in map(_whole, rows.frame) if f is not None] if len(rows) else []
    return min(frames) if frames else None


def _conflicts(rows: pd.DataFrame, key: list[str], what) -> list[str]:
    """Rows that name the same point as an earlier row, differently."""
    out, seen = [], {}
    for line, r in zip(rows.index, rows.itertuples(index=False)):
        k = tuple(getattr(r, c) for c in key)
        value = what(r)
        if k in seen and seen[k][1] != value:
            out.append(f"row {line}: {r.strand} stripe {r.stripe} in {r.camera} at frame {r.frame} is given again, "
                       f"differently from row {seen[k][0]}")
        seen.setdefault(k, (line, value))
    return out


def _position_key(r) -> tuple:
    return tuple(round(_number(v), 6) if _number(v) is not None else v for v in (r.x, r.y))


def label_problems(rows: pd.DataFrame, cfg, sizes: dict, n_frames: int | None, *, required: bool = True) -> list[str]:
    """Problems of the first-frame label rows (text, from :func:`read_rows`).

    Parameters
    ----------
    rows : pandas.DataFrame
        The rows as text.
    cfg : Config
    sizes : dict
        camera -> (width, height), for the cameras whose size is known.
    n_frames : int or None
        Frames per video, if known.
    required : bool
        An empty table is a problem (tracking needs names; detection does not).
    """
    if not len(rows):
        return ["no labels: name the first-frame points of at least two cameras"] if required else []
    out = []
    for line, r in zip(rows.index, rows.itertuples(index=False)):
        out += _cell_problems(r, line, cfg, sizes, n_frames)
    if cfg.capture.offsets:
        # cameras out of sync: each camera's labels name points of one of its frames (the tracker
        # places them on the common timeline)
        starts = {}
        for r in rows.itertuples(index=False):
            if _whole(r.frame) is not None:
                starts[str(r.camera).strip()] = min(starts.get(str(r.camera).strip(), _whole(r.frame)), _whole(r.frame))
        out += [f"row {line}: frame {r.frame} is not {r.camera}'s labelled frame {starts.get(str(r.camera).strip())} "
                f"(a camera's labels name points of one frame)"
                for line, r in zip(rows.index, rows.itertuples(index=False))
                if _whole(r.frame) is not None and _whole(r.frame) != starts.get(str(r.camera).strip())]
    else:
        start = first_labelled_frame(rows)
        out += [f"row {line}: frame {r.frame} is not the labelled frame {start} (all labels name points of one frame)"
                for line, r in zip(rows.index, rows.itertuples(index=False))
                if _whole(r.frame) is not None and _whole(r.frame) != start]
    out += _conflicts(rows, ["camera", "strand", "stripe"], _position_key)
    return out


def parse_lost(text: str) -> bool | None:
    """``lost`` as a bool: true, 1, yes (or lost) / false, 0, no or empty; None if it is neither."""
    t = text.strip().lower()
    return True if t in _TRUE else False if t in _FALSE else None


def correction_problems(rows: pd.DataFrame, cfg, sizes: dict, n_frames: int | None, start: int | None) -> list[str]:
    """Problems of the correction rows (text, from :func:`read_rows`); `start`: the first labelled frame."""
    out = []
    for line, r in zip(rows.index, rows.itertuples(index=False)):
        lost = parse_lost(r.lost)
        if lost is None:
            out.append(f"row {line}: lost = {r.lost!r} is not true or false")
        elif lost and (r.x or r.y):
            out.append(f"row {line}: lost = {r.lost} but a position is given (leave x, y empty, or lost false)")
        out += _cell_problems(r, line, cfg, sizes, n_frames, position=lost is False)
        frame = _whole(r.frame)
        if start is not None and frame is not None and 0 <= frame < start:
            out.append(f"row {line}: frame {frame} is before the labelled frame {start}, where tracking starts")
    out += _conflicts(rows, ["camera", "frame", "strand", "stripe"], lambda r: (parse_lost(r.lost), _position_key(r)))
    return out


def camera_problems(cam) -> list[str]:
    """Problems of one calibrated camera: values that are not finite or not physically sensible.

    Focal lengths must be positive, the matrix upper triangular with last row 0 0 1 (so it is
    not singular), the principal point inside the image, the image size positive.
    """
    out = []
    for name, value in (("matrix", cam.matrix), ("distortions", cam.dist), ("rotation", cam.rvec),
                        ("translation", cam.tvec)):
        if not np.isfinite(value).all():
            out.append(f"{name} has values that are not finite ({np.array2string(value.ravel(), precision=4)})")
    w, h = cam.size
    if w <= 0 or h <= 0:
        out.append(f"size {w}x{h} is not a positive image size")
    K = cam.matrix
    if out:
        return out
    if not K[0, 0] > 0 or not K[1, 1] > 0:
        out.append(f"focal lengths fx = {K[0, 0]:g}, fy = {K[1, 1]:g} must be positive")
    if K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        out.append("matrix is not a camera matrix (expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]])")
    elif abs(np.linalg.det(K)) < 1e-12:
        out.append("matrix is singular")
    cx, cy = K[0, 2], K[1, 2]
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        out.append(f"principal point ({cx:g}, {cy:g}) is outside the {w}x{h} image")
    return out


def video_problems(video, *, deep: bool = False, reads: int | None = None, decode: bool = True) -> list[str]:
    """Problems of an open :class:`~hairlab.video.VideoReader`: no frames, or fewer than it claims.

    The cheap check decodes the last frame a run reads (a video cut short cannot): the last of
    all, or of the first `reads` frames (a background plate's); `deep` decodes every frame;
    ``decode=False`` decodes none, it counts the packets the file holds (for detection, which
    decodes every frame and names a video that ends early).
    """
    from .video import ImageSequence, sequence_problems

    if isinstance(video, ImageSequence):
        return sequence_problems(video, deep=deep)
    n = video.frame_count
    if n == 0:
        return ["video has no frames"]
    # the last index by timestamps: a video with dropped frames holds fewer frames than it spans
    last = video.frame_span - 1 if reads is None else min(n, reads) - 1
    if not decode and not deep:
        readable = video.count_packets()
        need = n if reads is None else min(n, reads)  # frames in the file (a dropped frame is not one)
        return [] if readable >= need else [f"frame {last} cannot be decoded: at most {readable} of the {n} "
                                             f"frames the container promises are in the file (is it cut short?)"]
    decoded = video.count_decodable() if deep else (n if video.can_read(last) else None)
    if decoded is None:
        readable = video.count_packets()
        return [f"frame {last} cannot be decoded: at most {readable} of the {n} frames the container "
                f"promises are in the file (is it cut short?)"]
    if decoded != n:
        return [f"decodes {decoded} of the {n} frames the container promises (is it cut short or damaged?)"]
    return []
