import subprocess
import sys

import imageio.v3 as iio
import numpy as np

from hairlab.figure import GAP, GAP_RGB, paper_figure
from hairlab.video import VideoReader


def test_figure_command_writes_three_panels_of_the_cameras_aspect(ran_capture, tmp_path):
    out = tmp_path / "fig.png"
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "figure", str(ran_capture["session"]), str(out),
                        "--camera", "cam1", "--frame", "6"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    img = iio.imread(out)[..., :3]
    w, h = 640, 360
    assert img.shape == (h, 3 * w + 2 * GAP, 3)
    panels = [img[:, k * (w + GAP):k * (w + GAP) + w] for k in range(3)]
    for k in (1, 2):  # the gaps between them
        assert (img[:, k * (w + GAP) - GAP:k * (w + GAP)] == GAP_RGB).all()
    assert all(p.shape[1] / p.shape[0] == w / h for p in panels)
    with VideoReader(ran_capture["session"] / "videos" / "cam1.mp4") as v:
        video = v.read(6)
    a, b, c = (p.astype(int) for p in panels)
    below = slice(40, None)  # under the captions
    assert np.array_equal(a[below], video[below])  # a) the captured image
    drawn = np.abs(b - video).max(axis=-1) > 30
    assert 0.002 < drawn.mean() < 0.2  # b) the skeleton over it, the rest the image
    assert np.abs(c - video).max(axis=-1).mean() > 5  # c) the rendered cards, not the image
    bad = subprocess.run([sys.executable, "-m", "hairlab.cli", "figure", str(ran_capture["session"]),
                          str(tmp_path / "x.png"), "--camera", "cam1", "--frame", "99"], capture_output=True, text=True)
    assert bad.returncode == 2 and "frame" in bad.stderr and not (tmp_path / "x.png").exists()


def test_several_frames_make_rows(ran_capture):
    img = paper_figure(ran_capture["session"], "cam0", [1, 5, 9], scale=0.5)
    assert img.shape == (3 * 180 + 2 * GAP, 3 * 320 + 2 * GAP, 3)
    rows = [img[k * (180 + GAP):k * (180 + GAP) + 180] for k in range(3)]
    assert np.abs(rows[0].astype(int) - rows[2]).mean() > 0.5  # the hair moved between them
