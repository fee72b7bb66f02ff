"""How well the 3D result, seen through each camera, agrees with what that camera saw.

The paper judges its result by eye: the estimated stripe positions, projected into
a camera, coincide with the dyed regions of its image. This module makes that a
number per camera and frame, from the images alone (no ground truth):

- ``inside``: the share of the stripe centres (3D points, projected with the
  camera's lens model, not hidden behind the head) that fall on a detected region
  of their own dye (within `radius` px);
- ``overlap``: the intersection over union of the rendered bands (each stripe
  drawn as a band `band_length` long and `width` wide along its strand) with the
  detected regions of the same dye.

A camera or frame where these drop is a place to look: on synthetic captures they
fall where the 3D error against the truth rises (``tests/test_agreement.py``).
:func:`agreement_table` streams each camera's video once; :func:`frame_agreement` is
the pure per-image part; :func:`agreement_problems` lists the drops, worst first.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd

from .config import AgreementConfig

__all__ = ["frame_agreement", "agreement_table", "agreement_problems", "visible_from", "AGREEMENT"]

#: the table's columns
AGREEMENT = {"camera": "str", "frame": "int64", "points": "int64", "inside": "float64", "overlap": "float64",
             "measured": "float64", "strand": "str", "stripe": "int64", "x": "float64", "y": "float64"}
# strand, stripe, x, y: where to look first, the judged stripe whose projected centre lies
# farthest from a region of its dye (empty strand, stripe -1 when every centre is inside)


def visible_from(center: np.ndarray, points: np.ndarray, head: np.ndarray, head_radius: float) -> np.ndarray:
    """(N,) bool: `points` (N, 3) not hidden from a camera at `center` (3,) by the head sphere.

    NaN points are not visible.
    """
    points = np.asarray(points, float).reshape(-1, 3)
    d = points - center
    dist = np.linalg.norm(d, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d / dist[:, None]
        oc = center - head
        b = (u * oc).sum(axis=1)
        disc = b**2 - (oc @ oc - head_radius**2)
        t_near = -b - np.sqrt(np.where(disc > 0, disc, np.nan))
        hidden = (disc > 0) & (t_near > 0) & (t_near < dist - 1e-4)
    return np.isfinite(points).all(axis=1) & ~np.nan_to_num(hidden, nan=False).astype(bool)


def frame_agreement(labels: np.ndarray, centres: np.ndarray, bands: np.ndarray, widths: np.ndarray,
                    dyes: np.ndarray, *, radius: float = AgreementConfig.radius,
                    return_distance: bool = False) -> tuple:
    """Agreement of one camera image's detected dye regions with the projected stripes.

    Parameters
    ----------
    labels : (H, W) uint8 array
        Detected regions: 0 none, 1 + dye index (:func:`hairlab.detect.dye_labels`).
    centres : (N, 2) array
        Projected stripe centres, pixel x, y (only the stripes to judge).
    bands : (N, 2, 2) array
        Each band's two ends in pixels.
    widths : (N,) array
        Each band's width in pixels.
    dyes : (N,) int array
        Dye index (0 red, 1 green, 2 blue) of each stripe.
    radius : float
        A centre within this many pixels of its dye's region counts as inside.

    Returns
    -------
    inside : float
        Share of `centres` on their dye (NaN for none).
    overlap : float
        Intersection over union of the drawn bands and the regions, over all dyes (NaN when both are empty).
    hit : (N,) bool array
        Which centres were inside.
    distance : (N,) array
        With `return_distance`: each centre's distance (px) to the nearest pixel of its dye's
        regions (inf when its dye has none, NaN outside the image).
    """
    import cv2

    labels = np.asarray(labels)
    H, W = labels.shape
    centres = np.asarray(centres, float).reshape(-1, 2)
    hit = np.zeros(len(centres), bool)
    drawn = np.zeros((H, W), np.uint8)
    r = max(int(np.ceil(radius)), 0)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)) if r else None
    xy = np.rint(centres).astype(int) if len(centres) else np.zeros((0, 2), int)
    inimg = (xy[:, 0] >= 0) & (xy[:, 0] < W) & (xy[:, 1] >= 0) & (xy[:, 1] < H)
    inter = union = 0
    dist = np.full(len(centres), np.nan)
    for k in range(3):
        region = (labels == k + 1).astype(np.uint8)
        grown = cv2.dilate(region, kernel) if kernel is not None else region
        sel = np.flatnonzero((dyes == k) & inimg)
        hit[sel] = grown[xy[sel, 1], xy[sel, 0]] > 0
        if return_distance and len(sel):
            if region.any():
                dt = cv2.distanceTransform(1 - region, cv2.DIST_L2, 3)
                dist[sel] = dt[xy[sel, 1], xy[sel, 0]]
            else:
                dist[sel] = np.inf
        drawn[:] = 0
        for i in np.flatnonzero(dyes == k):
            a, b = bands[i]
            if np.isfinite(a).all() and np.isfinite(b).all() and np.isfinite(widths[i]):
                # a rectangle, square-ended: a thick line's round caps would lengthen every band by its width
                t = b - a
                n = np.array([-t[1], t[0]]) / max(np.hypot(*t), 1e-9) * max(widths[i], 1.0) / 2
                quad = np.array([a + n, b + n, b - n, a - n])
                cv2.fillConvexPoly(drawn, np.rint(quad * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
        inter += int(np.count_nonzero(drawn & region))
        union += int(np.count_nonzero(drawn | region))
    inside = float(hit[inimg].mean()) if inimg.any() else float("nan")
    out = inside, (inter / union if union else float("nan")), hit & inimg
    return out + (dist,) if return_distance else out


def _stripe_bands(chain: np.ndarray, half: float) -> np.ndarray:
    """(S, J, 2, 3) ends of each stripe's band: `half` metres either side along the strand."""
    # direction along the strand at each stripe: from the point before (the root for the first) to the one after
    prev = chain[:, :-1]
    nxt = np.concatenate([chain[:, 2:], 2 * chain[:, -1:] - chain[:, -2:-1]], axis=1)
    d = nxt - prev
    with np.errstate(invalid="ignore"):
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    c = chain[:, 1:]
    return np.stack([c - half * d, c + half * d], axis=2)


def agreement_table(session, *, cameras=None, frames=None, options: AgreementConfig | None = None,
                    radius: float | None = None, band_length: float | None = None, width: float | None = None,
                    progress: bool = False) -> pd.DataFrame:
    """Per camera and frame: how well the projected stripes agree with the detected dye regions.

    Parameters
    ----------
    session : path-like, Session or hairlab.view.Scene
        A triangulated session (``output/points3d.parquet``).
    cameras : sequence of str, optional
        Default: every camera of the calibration.
    frames : sequence of int, optional
        Default: every frame of points3d.
    options : AgreementConfig, optional
        ``[agreement]`` (default: the session's).
    radius, band_length, width : float, optional
        Override `options`: pixels (see :func:`frame_agreement`); a stripe's dyed band in
        metres (band length 0: half the ``[hair] stripe_spacing``).
    progress : bool

    Returns
    -------
    pandas.DataFrame
        :data:`AGREEMENT`: camera, frame, points (stripes judged: in front of the head and
        in the image), inside, overlap, measured (share of the judged points measured, not filled),
        and strand, stripe, x, y of the judged stripe farthest off its dye (where to look).
    """
    from tqdm.auto import tqdm

    from .detect import ColorModel, background_plate, dye_labels
    from .video import VideoReader
    from .view import Scene, load_scene

    scene = session if isinstance(session, Scene) else load_scene(session, densified=False, cards=False)
    s = scene.session
    cfg = s.config
    group = s.calibration
    cameras = list(group.names if cameras is None else cameras)
    opt = options if options is not None else cfg.agreement
    radius = opt.radius if radius is None else radius
    width = opt.width if width is None else width
    band_length = opt.band_length if band_length is None else band_length
    half = 0.5 * (band_length if band_length > 0 else 0.5 * cfg.hair.stripe_spacing)
    S, J = scene.dyes.shape
    names = np.repeat(np.asarray(scene.strand_names, dtype=object), J)
    stripe_no = np.tile(np.arange(J), S)
    want = set(int(f) for f in (scene.frames if frames is None else frames))
    if not want or not cameras:
        from .tables import conform, empty

        return empty(AGREEMENT)
    code = {d: i for i, d in enumerate(("red", "green", "blue"))}
    dyes = np.array([code[d] for d in scene.dyes.ravel()])
    models = {}
    path = s.output_dir / "color_models.json"
    if cfg.detect.method == "default" and path.is_file():
        try:
            models = {c: ColorModel.from_dict(d) for c, d in json.loads(path.read_text()).items()}
        except (ValueError, KeyError) as exc:
            warnings.warn(f"{path}: unreadable colour models, the ratio test used ({exc})", stacklevel=2)
    rows = []
    total = len(cameras) * len(want)
    bar = tqdm(total=total, desc="agreement", unit="image", disable=not progress)
    for cam_name in cameras:
        cam = group[cam_name]
        bg = cfg.capture.background.get(cam_name)
        plate = background_plate(s.path(bg)) if bg else None
        lo, hi = min(want), max(want) + 1
        with VideoReader(s.video_path(cam_name)) as video:
            for f, rgb in video.frames(lo, hi):
                if f not in want:
                    continue
                i = scene.index(f)
                chain = scene.chain(i)
                pts = scene.stripes[i].reshape(-1, 3)
                vis = visible_from(cam.center, pts, scene.head[i], scene.head_radius)
                uv = cam.project(pts)
                ends = _stripe_bands(chain, half).reshape(-1, 2, 3)
                buv = cam.project(ends.reshape(-1, 3)).reshape(-1, 2, 2)
                depth = cam.world_to_camera(pts)[:, 2]
                with np.errstate(invalid="ignore", divide="ignore"):
                    wpx = width * cam.matrix[0, 0] / depth
                W, H = cam.size
                ok = vis & np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) \
                    & (uv[:, 1] < H) & (depth > 0)
                lab = dye_labels(rgb, background=plate, options=cfg.detect, color_model=models.get(cam_name))
                inside, overlap, hit, dist = frame_agreement(lab, uv[ok], buv[ok], wpx[ok], dyes[ok],
                                                             radius=radius, return_distance=True)
                st = scene.status[i].ravel()[ok]
                miss = np.flatnonzero(~hit & np.isfinite(np.nan_to_num(dist, posinf=1e9)))
                if len(miss):
                    w = miss[np.argmax(np.nan_to_num(dist[miss], posinf=1e9))]
                    at = np.flatnonzero(ok)[w]
                    where = (str(names[at]), int(stripe_no[at]), float(uv[at, 0]), float(uv[at, 1]))
                else:
                    where = ("", -1, float("nan"), float("nan"))
                rows.append((cam_name, int(f), int(ok.sum()), inside, overlap,
                             float((st == "measured").mean()) if ok.any() else float("nan")) + where)
                bar.update()
    bar.close()
    from .tables import conform, empty

    if not rows:
        return empty(AGREEMENT)
    return conform(pd.DataFrame(rows, columns=list(AGREEMENT)), AGREEMENT)


def agreement_problems(table: pd.DataFrame, *, column: str = AgreementConfig.column,
                       drop: float = AgreementConfig.drop, floor: float = AgreementConfig.floor) -> pd.DataFrame:
    """Camera-frames where the agreement drops: below the camera's median by more than `drop`, or below `floor`.

    Returns
    -------
    pandas.DataFrame
        The rows of `table` that qualify, with ``median`` (the camera's) and ``shortfall``
        (median - value), worst first.
    """
    if column not in ("inside", "overlap"):
        raise ValueError(f"column: expected 'inside' or 'overlap', got {column!r}")
    t = table.copy()
    t["median"] = t.groupby("camera")[column].transform("median")
    t["shortfall"] = t["median"] - t[column]
    bad = (t.shortfall > drop) | (t[column] < floor)
    return t[bad].sort_values("shortfall", ascending=False).reset_index(drop=True)
