"""hairlab tables <-> napari layer data, as pure functions with inverses.

The plugin shows every camera side by side in one mosaic, one layer per kind
(:class:`Layout` says where each camera sits). napari orders point coordinates
(frame, row, column) = (frame, y, x) in mosaic pixels; hairlab uses x = column,
y = row of each camera's own image. Both changes happen here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from hairlab.tables import DYES, LABELS, TRACKS2D, conform, empty

__all__ = ["Layout", "tracks_to_points", "points_to_tracks", "labels_to_points", "points_to_labels",
           "tracks_to_tracks_layer", "tracks_layer_to_tracks", "face_colors", "point_colors", "point_symbols",
           "strand_face_colors", "strand_codes", "strand_palette", "COLOR_BY", "dye_codes", "thin_labels",
           "place_labels", "DYE_COLORS", "MARKS"]

#: face colour per dye (RGBA)
DYE_COLORS = {"red": (0.95, 0.15, 0.15, 1.0), "green": (0.1, 0.85, 0.25, 1.0), "blue": (0.2, 0.4, 1.0, 1.0)}
_FEATURES = ["camera", "strand", "stripe", "status", "confidence"]
#: what the tracked points and trajectories are coloured by (C switches)
COLOR_BY = ("dye", "strand")


@dataclass(frozen=True, eq=False)
class Layout:
    """Where each camera sits in the mosaic: a grid, cameras row by row, a small gap between.

    Parameters
    ----------
    cameras : tuple of str
    offsets : (C, 2) int array
        Row, column of each camera's top-left pixel in the mosaic.
    sizes : (C, 2) int array
        Height, width of each camera's image.
    """

    cameras: tuple
    offsets: np.ndarray
    sizes: np.ndarray

    #: offsets are multiples of this, so every level of the mosaic pyramid has whole-pixel offsets
    ALIGN = 8

    @classmethod
    def grid(cls, cameras, sizes, *, columns: int | None = None, gap: float = 0.04) -> "Layout":
        """Cameras of `sizes` ((C, 2) height, width) row by row in a near-16:9 grid."""
        sizes = np.asarray(sizes, int).reshape(-1, 2)
        h, w = sizes.max(axis=0)
        n = len(sizes)
        cols = columns or int(np.ceil(np.sqrt(n * 16 / 9 * h / w)))
        cols = max(1, min(cols, n))
        step = np.ceil(np.array([h, w]) * (1 + gap) / cls.ALIGN).astype(int) * cls.ALIGN
        i = np.arange(n)
        return cls(tuple(cameras), np.c_[i // cols, i % cols] * step, sizes)

    @property
    def shape(self) -> tuple[int, int]:
        """Height, width of the whole mosaic."""
        end = (self.offsets + self.sizes).max(axis=0) if len(self.sizes) else np.zeros(2, int)
        return int(end[0]), int(end[1])

    def index(self, cameras) -> np.ndarray:
        """(N,) int: the position of each of `cameras` (names) in :attr:`cameras`."""
        pos = {c: i for i, c in enumerate(self.cameras)}
        return np.array([pos[c] for c in np.asarray(cameras, dtype=object).ravel()], dtype=int)

    def to_mosaic(self, cameras, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Mosaic (row, column) of pixels (`x`, `y`) of `cameras` (arrays of one length)."""
        off = self.offsets[self.index(cameras)].reshape(-1, 2)
        return np.asarray(y, float) + off[:, 0], np.asarray(x, float) + off[:, 1]

    def locate(self, row, col) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera index (-1 where on none) and pixel x, y there, of mosaic positions (`row`, `col`)."""
        row, col = np.atleast_1d(np.asarray(row, float)), np.atleast_1d(np.asarray(col, float))
        ry, rx = row[:, None] - self.offsets[:, 0], col[:, None] - self.offsets[:, 1]
        inside = (ry >= 0) & (rx >= 0) & (ry < self.sizes[:, 0]) & (rx < self.sizes[:, 1])
        cam = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
        k = np.clip(cam, 0, None)
        return cam, rx[np.arange(len(cam)), k], ry[np.arange(len(cam)), k]

    def to_dict(self) -> dict:
        """The layout as plain lists (a layer's metadata); :meth:`from_dict` is its inverse."""
        return {"cameras": list(self.cameras), "offsets": self.offsets.tolist(), "sizes": self.sizes.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Layout":
        """The layout :meth:`to_dict` gave."""
        return cls(tuple(d["cameras"]), np.asarray(d["offsets"], int).reshape(-1, 2),
                   np.asarray(d["sizes"], int).reshape(-1, 2))


def _xy_rows(table: pd.DataFrame, layout: Layout) -> tuple[pd.DataFrame, np.ndarray]:
    """Rows of `table` with a position in a camera of `layout`, and their (frame, row, col) data."""
    t = table[table.x.notna() & table.y.notna() & table.camera.isin(layout.cameras)] if len(table) else table
    if not len(t):
        return t, np.empty((0, 3))
    r, c = layout.to_mosaic(t.camera.to_numpy(), t.x.to_numpy(float), t.y.to_numpy(float))
    return t, np.column_stack([t.frame.to_numpy(float), r, c])


def _from_data(data, features: pd.DataFrame, layout: Layout) -> pd.DataFrame:
    """camera, frame, x, y of mosaic (frame, row, col) `data` whose camera is in `features`."""
    data = np.asarray(data, dtype=float).reshape(-1, 3)
    cams = features.camera.astype(str).to_numpy()
    off = layout.offsets[layout.index(cams)].reshape(-1, 2) if len(cams) else np.zeros((0, 2))
    return pd.DataFrame({"camera": cams, "frame": np.rint(data[:, 0]).astype(np.int64),
                         "x": data[:, 2] - off[:, 1], "y": data[:, 1] - off[:, 0]})


def tracks_to_points(tracks2d: pd.DataFrame, layout: Layout) -> tuple[np.ndarray, pd.DataFrame]:
    """TRACKS2D rows of every camera as napari Points data in the mosaic.

    Returns
    -------
    data : (N, 3) array
        (frame, row, col) per point in mosaic pixels; lost points (NaN x, y) are left out.
    features : pandas.DataFrame
        camera, strand, stripe, status, confidence per point.
    """
    t, data = _xy_rows(tracks2d, layout)
    if "confidence" not in t.columns:  # tables written before the column existed
        t = t.assign(confidence=1.0)
    return data, t[_FEATURES].reset_index(drop=True)


def points_to_tracks(data: np.ndarray, features: pd.DataFrame, layout: Layout) -> pd.DataFrame:
    """Inverse of :func:`tracks_to_points`: napari Points data back to TRACKS2D rows."""
    if not len(np.asarray(data).reshape(-1, 3)):
        return empty(TRACKS2D)
    df = _from_data(data, features, layout).assign(
        strand=features.strand.astype(str).to_numpy(), stripe=features.stripe.to_numpy(),
        status=features.status.to_numpy(),
        confidence=features.confidence.to_numpy() if "confidence" in features else 1.0)
    return conform(df, TRACKS2D)


def labels_to_points(labels: pd.DataFrame, layout: Layout) -> tuple[np.ndarray, pd.DataFrame]:
    """First-frame names (:data:`~hairlab.tables.LABELS`) of every camera as napari Points data.

    Names without a position (the user's "not visible here") are left out.

    Returns
    -------
    data : (N, 3) array
        (frame, row, col) per name in mosaic pixels.
    features : pandas.DataFrame
        camera, strand, stripe per name.
    """
    lab, data = _xy_rows(labels, layout)
    if not len(lab):
        return data, pd.DataFrame({"camera": pd.Series(dtype="str"), "strand": pd.Series(dtype="str"),
                                   "stripe": pd.Series(dtype="int64")})
    return data, pd.DataFrame({"camera": lab.camera.astype(str).to_numpy(), "strand": lab.strand.astype(str).to_numpy(),
                               "stripe": lab.stripe.astype(np.int64).to_numpy()})


def points_to_labels(data: np.ndarray, features: pd.DataFrame, layout: Layout) -> pd.DataFrame:
    """Inverse of :func:`labels_to_points`: napari Points data back to LABELS rows."""
    if not len(np.asarray(data).reshape(-1, 3)):
        return empty(LABELS)
    df = _from_data(data, features, layout).assign(strand=features.strand.astype(str).to_numpy(),
                                                   stripe=features.stripe.to_numpy())
    return conform(df, LABELS)


def tracks_to_tracks_layer(tracks2d: pd.DataFrame, layout: Layout,
                           points: list[tuple[str, int]]) -> tuple[np.ndarray, pd.DataFrame]:
    """Every camera's trajectories as napari Tracks data in the mosaic.

    Parameters
    ----------
    tracks2d : pandas.DataFrame
        :data:`~hairlab.tables.TRACKS2D`.
    layout : Layout
    points : list of (strand, stripe)
        Every point of the hair, in order: track id = camera index x len(points) + index here.

    Returns
    -------
    data : (N, 4) array
        (track id, frame, row, col), sorted by track then frame; lost points left out.
    features : pandas.DataFrame
        camera, strand, stripe, status, confidence per row.
    """
    data, feats = tracks_to_points(tracks2d, layout)
    ids = {p: i for i, p in enumerate(points)}
    pid = np.array([ids[(s, int(j))] for s, j in zip(feats.strand, feats.stripe)], dtype=int)
    tid = (layout.index(feats.camera.to_numpy()) * len(points) + pid).astype(float) if len(feats) else np.zeros(0)
    out = np.column_stack([tid, data]) if len(data) else np.empty((0, 4))
    order = np.lexsort((out[:, 1], out[:, 0])) if len(out) else np.arange(0)
    return out[order], feats.iloc[order].reset_index(drop=True)


def tracks_layer_to_tracks(data: np.ndarray, features: pd.DataFrame, layout: Layout) -> pd.DataFrame:
    """Inverse of :func:`tracks_to_tracks_layer`: napari Tracks data back to TRACKS2D rows."""
    data = np.asarray(data, dtype=float).reshape(-1, 4)
    return points_to_tracks(data[:, 1:], features, layout)


#: below this confidence a tracked point gets an orange ring (worth a look)
LOW_CONFIDENCE = 0.5
_OUTLINE = (0.05, 0.05, 0.05, 1.0)   # dark: shows on the white backdrop and on every dye
_LOW = (1.0, 0.55, 0.0, 1.0)
#: the marks, for the legend: (what, symbol, outline)
MARKS = {
    "tracked": ("a detection tracked to this point", "disc", "dark outline"),
    "yours": ("your name or correction", "diamond", "dark outline"),
    "low": ("tracked, but not sure (low confidence)", "disc", "orange outline"),
    "predicted": ("no detection: where the 3D point projects", "cross", "dark outline"),
    "proposed": ("proposed name: Enter accepts", "ring", "magenta"),
    "selected": ("selected", "ring", "yellow"),
}


def point_colors(features: pd.DataFrame, stripe_colors: dict[str, list[str]], *,
                 color_by: str = "dye") -> tuple[np.ndarray, np.ndarray]:
    """(face, border) RGBA per tracked point: the dye (or, `color_by` "strand", the strand's colour,
    :func:`strand_face_colors`) inside a dark outline (visible on the backdrop and on its own dye); an
    orange ring where confidence is low. A predicted point keeps both: :func:`point_symbols` tells it
    apart by its shape (a cross), which shows on any dye, where a hollow ring vanished on its own."""
    if color_by not in COLOR_BY:
        raise ValueError(f"color_by: expected one of {', '.join(COLOR_BY)}, got {color_by!r}")
    face = face_colors(features, stripe_colors) if color_by == "dye" else strand_face_colors(features, stripe_colors)
    border = np.tile(_OUTLINE, (len(face), 1))
    if not len(features):
        return face, border
    status = features.status.to_numpy()
    low = (status == "tracked") & (features.confidence.to_numpy(float) < LOW_CONFIDENCE)
    border[low] = _LOW
    return face, border


def point_symbols(features: pd.DataFrame) -> np.ndarray:
    """(N,) symbol per point: a diamond where the user put it (labelled, corrected), a cross where no
    detection was found (predicted: where the 3D point projects), else a disc."""
    if "status" not in features:
        return np.full(len(features), "diamond", dtype=object)
    status = features.status.to_numpy()
    return np.select([np.isin(status, ["corrected", "labelled"]), status == "predicted"], ["diamond", "cross"],
                     "disc").astype(object)


def face_colors(features: pd.DataFrame, stripe_colors: dict[str, list[str]]) -> np.ndarray:
    """(N, 4) RGBA per point: the stripe's dye."""
    if not len(features):
        return np.empty((0, 4))
    table = np.array([DYE_COLORS[d] for d in DYES])
    return table[dye_codes(features, stripe_colors)]


def strand_face_colors(features: pd.DataFrame, stripe_colors: dict[str, list[str]]) -> np.ndarray:
    """(N, 4) RGBA per point: its strand's colour (:func:`hairlab.plots.strand_rgb` over the strands in
    the order of `stripe_colors`, i.e. ``[hair] strands``: the palette of ``hairlab view --color-by strand``)."""
    from hairlab.plots import strand_rgb

    if not len(features):
        return np.empty((0, 4))
    return np.c_[strand_rgb(features.strand.astype(str).to_numpy(), list(stripe_colors)), np.ones(len(features))]


def strand_codes(features: pd.DataFrame, stripe_colors: dict[str, list[str]]) -> np.ndarray:
    """(N,) int per point: its strand's index in the order of `stripe_colors` (unknown strands after, sorted)."""
    order = list(stripe_colors)
    order += sorted(set(features.strand.astype(str)) - set(order))
    return pd.Index(order).get_indexer(features.strand.astype(str)).astype(int)


def strand_palette(stripe_colors: dict[str, list[str]],
                   codes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A step colour map over the strands, and the level in it of each of `codes` (:func:`strand_codes`).

    A Tracks layer maps its colour property through its colour map as it is (0..1, no
    scaling); code k sits at level ``k / (n - 1)``, inside bin k of the n bins.

    Returns
    -------
    colors : (n, 4) array
        Every strand's :func:`strand_face_colors` colour, in code order (n at least 2).
    controls : (n + 1,) array
        Bin edges in 0..1 (a colour map with ``interpolation="zero"``).
    levels : (N,) array
        Each code's level in 0..1.
    """
    from hairlab.plots import strand_rgb

    codes = np.asarray(codes, int)
    order = list(stripe_colors)
    n = max(int(codes.max()) + 1 if len(codes) else 0, len(order), 2)  # napari wants two colours at least
    names = order + [f"?{i}" for i in range(len(order), n)]  # codes past the known strands: sorted unknown ones
    rgb = strand_rgb(names, names)
    return np.c_[rgb, np.ones(n)], np.linspace(0.0, 1.0, n + 1), codes / (n - 1)


def dye_codes(features: pd.DataFrame, stripe_colors: dict[str, list[str]]) -> np.ndarray:
    """(N,) int per point: 0 red, 1 green, 2 blue (the index in :data:`hairlab.tables.DYES`)."""
    code = {d: i for i, d in enumerate(DYES)}
    lut = {(s, j): code[d] for s, dyes in stripe_colors.items() for j, d in enumerate(dyes)}
    return np.array([lut[(s, int(j))] for s, j in zip(features.strand, features.stripe)], dtype=int)


def place_labels(rows: np.ndarray, cols: np.ndarray, priority: np.ndarray, *, width: float, height: float,
                 offsets=((0.0, 0.0),), clearance: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which names to draw, and on which side of its point each goes, so that no two overlap and none
    covers another point where it can help it (greedy, the most important first).

    Parameters
    ----------
    rows, cols : (N,) arrays
        The points named (world pixels).
    priority : (N,) array
        Higher first.
    width, height : float
        A name's box in world pixels.
    offsets : sequence of (row, col)
        Where a box's centre may sit from its point (world pixels), in order of preference.
    clearance : float, optional
        With it, a box is not put over another point (within `clearance` of its edge) where
        another of `offsets` is free of points and of other names; where none is, it takes
        the first (if free of other names). A name goes to another place only where it
        covers no point there. Without it, points are not looked at. Where the points are denser than
        the boxes (more than two in a box's area at the median), a name always covers some:
        each stays in its first place.

    Returns
    -------
    keep : (N,) bool array
        True for the names to draw.
    where : (N,) int array
        The index in `offsets` of each drawn name's place (0 where not drawn).
    """
    n = len(rows)
    keep, where = np.zeros(n, bool), np.zeros(n, int)
    if not n or width <= 0 or height <= 0:
        return keep, where
    rows, cols = np.asarray(rows, float), np.asarray(cols, float)
    off = np.asarray(offsets, float).reshape(-1, 2)
    covered = np.zeros((n, len(off)), bool)  # (name, place): its box over another point
    if clearance is not None:
        cells = np.c_[np.floor(rows / height), np.floor(cols / width)].astype(np.int64)
        _, counts = np.unique(cells, axis=0, return_counts=True)
        if np.median(counts) <= 2:
            from scipy.spatial import cKDTree

            hy, hx = height / 2 + clearance, width / 2 + clearance
            # a box is a square in rows x (cols scaled by hy / hx): points within it by the max norm
            tree = cKDTree(np.c_[rows, cols * (hy / hx)])
            cy, cx = rows[:, None] + off[None, :, 0], cols[:, None] + off[None, :, 1]
            inside = tree.query_ball_point(np.c_[cy.ravel(), cx.ravel() * (hy / hx)], r=hy, p=np.inf,
                                           return_length=True).reshape(n, len(off))
            own = (np.abs(rows[:, None] - cy) <= hy) & (np.abs(cols[:, None] - cx) <= hx)
            covered = inside - own > 0
        else:  # every side covers points: names stay in their first place (as many, as dense, as ever)
            off, covered = off[:1], covered[:, :1]
    look = clearance is not None and len(off) > 1

    # each place's box centre and its cell in a width x height grid: boxes overlap only with boxes centred
    # in the neighbouring cells, and two centred in one cell always do (most names fail at once at grid zoom)
    K = len(off) if look else 1
    cy, cx = rows[:, None] + off[None, :K, 0], cols[:, None] + off[None, :K, 1]
    ys, xs, cover = cy.ravel().tolist(), cx.ravel().tolist(), covered[:, :K].ravel().tolist()
    rs = np.floor(cy / height).astype(np.int64).ravel().tolist()
    cs = np.floor(cx / width).astype(np.int64).ravel().tolist()
    near = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    taken: dict[tuple[int, int], tuple[float, float]] = {}
    for i in np.argsort(-np.asarray(priority, float), kind="stable").tolist():
        chosen = -1
        for j in range(i * K, i * K + K):
            r, c = rs[j], cs[j]
            if (r, c) in taken:
                continue
            y, x = ys[j], xs[j]
            if any((o := taken.get((r + dr, c + dc))) is not None and abs(o[0] - y) < height
                   and abs(o[1] - x) < width for dr, dc in near):
                continue
            if j == i * K:
                chosen = j  # the first place, unless another is free of points too
            if not cover[j]:
                chosen = j
                break
        if chosen < 0:
            continue
        keep[i], where[i] = True, chosen - i * K
        taken[(rs[chosen], cs[chosen])] = (ys[chosen], xs[chosen])
    return keep, where


def thin_labels(rows: np.ndarray, cols: np.ndarray, priority: np.ndarray, *, width: float,
                height: float) -> np.ndarray:
    """Which names to draw so that no two overlap: the most important first (greedy).

    Parameters
    ----------
    rows, cols : (N,) arrays
        Where each name is anchored (world pixels).
    priority : (N,) array
        Higher first (the selected point, the hovered one, proposals, doubtful and
        recently edited points, strand roots).
    width, height : float
        A name's box in world pixels (its size on screen divided by the zoom).

    Returns
    -------
    (N,) bool array
        True for the names to draw.

    Examples
    --------
    >>> thin_labels(np.array([0.0, 0.0, 0.0]), np.array([0.0, 5.0, 50.0]), np.array([1.0, 2.0, 0.0]),
    ...             width=20.0, height=10.0).tolist()
    [False, True, True]
    """
    return place_labels(rows, cols, priority, width=width, height=height)[0]
