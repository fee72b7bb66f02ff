"""A synthetic capture on disk: a complete hairlab session and, beside it, its ground truth."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ..config import CaptureConfig, Config, HairConfig, LabelsConfig, StrandsConfig, save_config
from ..io import write_csv, write_parquet
from ..tables import LABELS, TRUTH2D, TRUTH3D, conform
from ..video import write_image_sequence, write_video
from .render import render_background, render_frame
from .scene import SynthCapture, SynthOptions
from .simulate import simulate


# ---------------------------------------------------------------------------
# writing a session
# ---------------------------------------------------------------------------
def truth_points3d(capture: SynthCapture) -> pd.DataFrame:
    """The true stripe centres of `capture` as a table (``truth/points3d.parquet``).

    Returns
    -------
    pandas.DataFrame
        :data:`~hairlab.tables.TRUTH3D` rows, frame by frame, strand by strand, root to tip.
    """
    pts = capture.stripe_points  # (F, S, J, 3)
    F, S, J, _ = pts.shape
    f, s, j = np.meshgrid(np.arange(F), np.arange(S), np.arange(J), indexing="ij")
    df = pd.DataFrame({
        "frame": f.ravel(), "strand": np.asarray(capture.strand_names)[s.ravel()], "stripe": j.ravel(),
        "x": pts[..., 0].ravel(), "y": pts[..., 1].ravel(), "z": pts[..., 2].ravel(),
    })
    return conform(df, TRUTH3D)


def _footage(name: str, format: str) -> str:
    """A camera's footage, relative to the session: a video, or a numbered image sequence."""
    return f"videos/{name}.mp4" if format == "mp4" else f"videos/{name}/{name}_%05d.png"


def synthesize(out: str | os.PathLike, options: SynthOptions = SynthOptions(), *, progress: bool = True,
               overwrite: bool = False) -> dict[str, Path]:
    """Simulate, render and write a session and its ground truth.

    Parameters
    ----------
    out : path-like
        Output folder; receives ``session/`` and ``truth/``.
    options : SynthOptions
    progress : bool
        Show a progress bar.
    overwrite : bool
        Replace an existing ``out/session``.

    Returns
    -------
    dict
        Paths: ``session``, ``truth``, ``config``.
    """
    out = Path(out)
    session, truth = out / "session", out / "truth"
    if (session / "hairlab.toml").exists() and not overwrite:
        raise FileExistsError(f"{session} already holds a session (use overwrite=True / --force)")
    o = options
    # cameras out of sync see instants before frame 0 and after the last: simulate those too
    # (with a margin for the cubic between frames); the motion of frames 0..F-1 is unchanged
    offsets = np.array([o.offsets.get(f"cam{i}", 0.0) for i in range(o.cameras)])
    pad = (int(np.ceil(max(0.0, -offsets.min()))) + 2, int(np.ceil(max(0.0, offsets.max()))) + 2) \
        if np.any(offsets) else (0, 0)
    full = simulate(options, pad=pad)
    F0 = o.frames
    capture = dataclasses.replace(full, nodes=full.nodes[pad[0]:pad[0] + F0], head=full.head[pad[0]:pad[0] + F0])
    cams = capture.cameras
    dropped = {c: {f for cam, f in o.drop if cam == c} for c in cams.names}
    (session / "videos").mkdir(parents=True, exist_ok=True)
    (session / "labels").mkdir(parents=True, exist_ok=True)
    (session / "output").mkdir(parents=True, exist_ok=True)
    truth.mkdir(parents=True, exist_ok=True)

    P3 = capture.stripe_points
    F, S, J, _ = P3.shape
    rows2d = []
    bar = tqdm(total=F * len(cams) - len(o.drop), desc="synth: rendering", unit="frame", disable=not progress)
    bits = 16 if o.format == "png16" else 8
    for ci, cam in enumerate(cams.cameras):
        # this camera's frame f shows the instant f + offset (frames of the padded simulation: + pad[0])
        times = pad[0] + np.arange(F) + offsets[ci]
        P3c = P3 if not offsets[ci] else np.stack([full.nodes_at(t)[:, capture.stripe_nodes] for t in times])
        proj = cam.project(P3c.reshape(-1, 3)).reshape(F, S, J, 2)
        depth = cam.world_to_camera(P3c.reshape(-1, 3))[:, 2].reshape(F, S, J)
        vis = np.zeros((F, S, J))
        kept = np.array([f for f in range(F) if f not in dropped[cam.name]])

        def frames(ci=ci, vis=vis, times=times, kept=kept):  # consumed by write_video before the loop moves on
            for f in kept:
                img, vis[f] = render_frame(full, ci, int(f), time=float(times[f]), depth=bits)
                bar.update(1)
                yield img

        plates = (render_background(capture, ci, f, depth=bits) for f in range(3))
        if o.format == "mp4":
            write_video(session / "videos" / f"{cam.name}.mp4", frames(), o.fps, crf=o.crf,
                        indices=kept if len(kept) < F else None)
            write_video(session / "videos" / f"{cam.name}_empty.mp4", plates, o.fps, crf=o.crf)
        else:
            write_image_sequence(session / _footage(cam.name, o.format), frames())
            write_image_sequence(session / _footage(f"{cam.name}_empty", o.format), plates)
        W, H = cam.size
        inside = (depth > 0) & (proj[..., 0] >= -0.5) & (proj[..., 0] <= W - 0.5) \
            & (proj[..., 1] >= -0.5) & (proj[..., 1] <= H - 0.5)
        f, s, j = np.meshgrid(kept, np.arange(S), np.arange(J), indexing="ij")  # a dropped frame has no truth
        rows2d.append(pd.DataFrame({
            "camera": cam.name, "frame": f.ravel(), "strand": np.asarray(capture.strand_names)[s.ravel()],
            "stripe": j.ravel(), "x": proj[kept][..., 0].ravel(), "y": proj[kept][..., 1].ravel(),
            "visible": vis[kept].ravel(), "in_frame": inside[kept].ravel(),
        }))
    bar.close()
    truth2d = conform(pd.concat(rows2d, ignore_index=True), TRUTH2D)

    cams.dump(session / "calibration.toml")
    cams.dump(truth / "calibration.toml")
    write_parquet(truth_points3d(capture), truth / "points3d.parquet")
    write_parquet(truth2d, truth / "points2d.parquet")
    write_parquet(pd.DataFrame(capture.head, columns=["x", "y", "z", "yaw"]).rename_axis("frame").reset_index(),
                  truth / "head.parquet")
    F, S = capture.nodes.shape[:2]
    r = capture.nodes[:, :, 0]
    write_parquet(pd.DataFrame({"frame": np.repeat(np.arange(F), S), "strand": np.tile(capture.strand_names, F),
                                "x": r[..., 0].ravel(), "y": r[..., 1].ravel(), "z": r[..., 2].ravel()}),
                  truth / "roots.parquet")

    # the user's first-frame clicks: every stripe at least half visible, a pixel or so off
    label_cams = list(o.label_cameras) if o.label_cameras is not None else cams.names
    unknown = [c for c in label_cams if c not in cams.names]
    if unknown:
        raise ValueError(f"label_cameras: unknown camera(s) {unknown}")
    # (in every camera's first frame, as a user who does not know the offsets would name them)
    t0 = truth2d[(truth2d.frame == 0) & truth2d.in_frame & (truth2d.visible >= 0.5)
                 & truth2d.camera.isin(label_cams)]
    rng = np.random.default_rng(capture.appearance["click_seed"])
    labels = t0[["camera", "frame", "strand", "stripe", "x", "y"]].copy()
    labels[["x", "y"]] += rng.normal(0, o.click_noise, (len(labels), 2))
    labels[["x", "y"]] = labels[["x", "y"]].round(1)
    write_csv(conform(labels, LABELS), session / "labels" / "first_frame.csv")

    cfg = Config(
        capture=CaptureConfig(
            fps=o.fps, calibration="calibration.toml",
            videos={c: _footage(c, o.format) for c in cams.names},
            background={c: _footage(f"{c}_empty", o.format) for c in cams.names},
        ),
        hair=HairConfig(strands=capture.strand_names, stripe_colors=capture.stripe_colors,
                        stripes_per_strand=o.stripes, stripe_spacing=o.spacing),
        labels=LabelsConfig(),
        # what the user would measure with a ruler: scalp to the first stripe centre
        strands=StrandsConfig(root_offset=round(float(np.mean(np.linalg.norm(
            capture.stripe_points[:, :, 0] - capture.nodes[:, :, 0], axis=-1))), 4)),
    )
    save_config(cfg, session / "hairlab.toml")
    meta = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(o).items()}
    import json

    (truth / "synth.json").write_text(json.dumps(meta, indent=1))
    return {"session": session, "truth": truth, "config": session / "hairlab.toml"}
