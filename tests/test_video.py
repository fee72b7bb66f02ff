import numpy as np
import pytest

from hairlab.errors import HairlabError
from hairlab.video import VideoReader, fps_fraction, write_video


def test_ntsc_rate_is_exact():
    assert fps_fraction(29.97) == 30000 / 1001 or fps_fraction(29.97).denominator == 1001


def test_write_read_and_seek(tmp_path):
    frames = []
    for i in range(20):
        img = np.full((64, 96, 3), 15 * (i % 5), np.uint8)
        img[:8, : 4 * i + 4] = 255  # a bar whose length encodes the index
        frames.append(img)
    path = tmp_path / "v.mp4"
    assert write_video(path, iter(frames), 29.97, crf=10) == 20
    with VideoReader(path) as v:
        assert v.frame_count == 20 and v.size == (96, 64)
        assert abs(v.fps - 29.97) < 0.01
        seq = list(v.frames())
        assert [i for i, _ in seq] == list(range(20))
        for i in (0, 7, 13, 19, 3):
            img = v.read(i)
            np.testing.assert_array_equal(img, seq[i][1])
            bar = int((img[4, :, 0] > 128).sum())
            assert abs(bar - (4 * i + 4)) <= 1
        with pytest.raises(IndexError):
            v.read(20)
        # the check skips unreferenced frames on its way, and reads every frame (B-frames too) after it
        assert all(v.can_read(i) for i in (19, 0, 13, 6)) and not v.can_read(20) and not v.can_read(-1)
        np.testing.assert_array_equal(v.read(13), seq[13][1])


def test_missing_and_broken_video(tmp_path):
    with pytest.raises(HairlabError, match="video file not found"):
        VideoReader(tmp_path / "nope.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all" * 10)
    with pytest.raises(HairlabError, match="bad.mp4: not a readable video"):
        VideoReader(bad)


def test_failed_write_leaves_previous_file(tmp_path):
    path = tmp_path / "v.mp4"
    write_video(path, [np.zeros((32, 32, 3), np.uint8)] * 3, 30)
    before = path.read_bytes()

    def broken():
        yield np.zeros((32, 32, 3), np.uint8)
        raise RuntimeError("renderer crashed")

    with pytest.raises(RuntimeError):
        write_video(path, broken(), 30)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]


# ---------------------------------------------------------------------------
# image sequences
# ---------------------------------------------------------------------------
def _frames(n, dtype=np.uint8, size=(48, 32)):
    rng = np.random.default_rng(0)
    top = 255 if dtype == np.uint8 else 65535
    return [rng.integers(0, top + 1, (size[1], size[0], 3)).astype(dtype) for _ in range(n)]


def test_image_sequence_reads_like_a_video(tmp_path):
    from hairlab.video import ImageSequence, write_image_sequence

    frames = _frames(5)
    assert write_image_sequence(tmp_path / "cam0" / "cam0_%05d.png", frames, start=1001) == 5
    for pattern in ("cam0/cam0_%05d.png", "cam0/cam0_*.png", "cam0/cam0_%d.png"):
        with VideoReader(tmp_path / pattern) as seq:
            assert isinstance(seq, ImageSequence)
            assert seq.frame_count == 5 and seq.size == (48, 32) and seq.numbers == list(range(1001, 1006))
            np.testing.assert_array_equal(seq.read(3), frames[3])  # frame i: the i-th number
            got = list(seq.frames(1, 4))
            assert [i for i, _ in got] == [1, 2, 3]
            np.testing.assert_array_equal(got[0][1], frames[1])
            lazy = next(seq.frames(2, format=None))[1]  # nothing read until converted (the plugin's path)
            np.testing.assert_array_equal(lazy.to_ndarray(format="rgb24"), frames[2])
            with pytest.raises(IndexError, match="frame 5 out of range"):
                seq.read(5)
    # a video is still a video; a pattern that matches nothing is one line naming it
    assert not isinstance(VideoReader.__new__(VideoReader, tmp_path / "cam0.mp4"), ImageSequence)
    with pytest.raises(HairlabError, match="no file matches"):
        VideoReader(tmp_path / "cam1" / "cam1_%05d.png")


def test_sixteen_bit_frames_keep_their_precision(tmp_path):
    from hairlab.video import write_image_sequence

    frames = _frames(2, np.uint16)
    write_image_sequence(tmp_path / "s" / "s_%03d.png", frames)
    write_image_sequence(tmp_path / "t" / "t_%03d.tif", frames)
    for pattern in ("s/s_%03d.png", "t/t_%03d.tif"):
        with VideoReader(tmp_path / pattern) as seq:
            full = seq.read(1, format="rgb")
            assert full.dtype == np.float32
            np.testing.assert_allclose(full * 257, frames[1], rtol=0, atol=1e-2)  # every 16-bit level kept
            assert len(np.unique(full[..., 0])) > 256
            np.testing.assert_array_equal(seq.read(1), ((frames[1].astype(np.uint32) + 128) // 257).astype(np.uint8))
    # float TIFF (linear 0..1): 8-bit levels, x 255, nothing rounded
    import cv2

    (tmp_path / "f").mkdir()
    flt = np.random.default_rng(1).uniform(0, 1, (32, 48, 3)).astype(np.float32)
    assert cv2.imwrite(str(tmp_path / "f" / "f_7.tif"), flt[..., ::-1])
    with VideoReader(tmp_path / "f" / "f_%d.tif") as seq:
        assert seq.dtype == np.float32 and seq.numbers == [7]
        np.testing.assert_allclose(seq.read(0, format="rgb"), flt * 255, rtol=1e-6)
        np.testing.assert_array_equal(seq.read(0), np.clip(flt * 255 + 0.5, 0, 255).astype(np.uint8))
    # 8-bit footage comes through as it is
    write_image_sequence(tmp_path / "e" / "e_%03d.jpg", _frames(1))
    with VideoReader(tmp_path / "e" / "e_%03d.jpg") as seq:
        assert seq.read(0, format="rgb").dtype == np.uint8


def test_detection_keeps_the_fractions_of_high_precision_frames():
    """A float frame in 8-bit levels is classified with its fractions, and an integral one exactly as uint8."""
    from hairlab.detect import detect_frame
    from hairlab.synth import SynthOptions, render_frame, simulate

    cap = simulate(SynthOptions(frames=1, size=(320, 180), cameras=1, seed=1))
    img8, _ = render_frame(cap, 0, 0)
    img16, _ = render_frame(cap, 0, 0, depth=16)
    a = detect_frame(img8)
    b = detect_frame(img8.astype(np.float32))
    pd_assert = __import__("pandas").testing.assert_frame_equal
    pd_assert(a.reset_index(drop=True), b.reset_index(drop=True))
    c = detect_frame(img16.astype(np.float32) / 257)
    assert abs(len(c) - len(a)) <= 2 and len(c) > 10
    # the 16-bit frame's fractions reach the detector: it agrees with the rounded frame, and where a
    # pixel's fraction decides its class the centroid moves (a rounded frame would give identical ones)
    m = c.merge(a, on=["color"], suffixes=("", "_8")).assign(
        d=lambda t: np.hypot(t.x - t.x_8, t.y - t.y_8)).groupby(["x", "y"]).d.min()
    assert (m < 0.5).mean() > 0.9 and (m > 1e-6).sum() >= 3


def test_check_tells_missing_duplicate_and_mismatched_frames(tmp_path):
    import cv2

    from hairlab.video import sequence_problems, write_image_sequence

    write_image_sequence(tmp_path / "a" / "a_%04d.png", _frames(6), start=1)
    (tmp_path / "a" / "a_0003.png").unlink()
    (tmp_path / "a" / "a_0005.png").unlink()
    cv2.imwrite(str(tmp_path / "a" / "a_0006.png"), np.zeros((20, 48, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "a" / "a_02.png"), np.zeros((32, 48, 3), np.uint8))  # duplicate of 2 for a glob
    with VideoReader(tmp_path / "a" / "a_%04d.png") as seq:
        probs = sequence_problems(seq)
    assert probs == ["frame number(s) 3, 5 missing between 1 and 6",
                     "a_0006.png: size 48x20 differs from the first image's 48x32"]
    with VideoReader(tmp_path / "a" / "a_*.png") as seq:
        assert "frame number(s) 2 appear more than once (a_0002.png and a_02.png)" in sequence_problems(seq)


def test_a_session_of_image_sequences(tmp_path):
    """synth --format png16 writes one; check passes it; a broken sequence is refused in one line per problem."""
    import subprocess
    import sys

    from hairlab.session import Session

    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "synth", str(tmp_path / "x"), "--frames", "3",
                        "--size", "320x180", "--cameras", "3", "--format", "png16", "-q"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    session = tmp_path / "x" / "session"
    s = Session(session)
    assert s.config.capture.videos["cam1"] == "videos/cam1/cam1_%05d.png" and s.n_frames == 3
    with VideoReader(s.video_path("cam1")) as seq:
        assert seq.dtype == np.uint16 and seq.size == (320, 180)
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "check", str(session), "-q"], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    (session / "videos" / "cam1" / "cam1_00001.png").unlink()
    r = subprocess.run([sys.executable, "-m", "hairlab.cli", "check", str(session), "-q"], capture_output=True,
                       text=True)
    assert r.returncode == 2
    assert "cam1_%05d.png: frame number(s) 1 missing between 0 and 2" in r.stdout
    assert "videos have different frame counts" in r.stdout


def test_exr_sequences_where_opencv_reads_them(tmp_path):
    import cv2

    f = tmp_path / "p" / "p_0001.exr"
    f.parent.mkdir()
    f.write_bytes(b"\x76\x2f\x31\x01")  # an EXR's magic number
    if cv2.haveImageReader(str(f)):
        pytest.skip("this OpenCV reads EXR (the reading path is the TIFF one's)")
    with pytest.raises(HairlabError, match="EXR files, which the installed OpenCV cannot read"):
        VideoReader(tmp_path / "p" / "p_%04d.exr")


def test_plugin_reads_an_image_sequence_lazily(tmp_path):
    pytest.importorskip("napari_hairlab")
    from hairlab.video import write_image_sequence
    from napari_hairlab._lazy import VideoArray

    frames = _frames(4)
    write_image_sequence(tmp_path / "c" / "c_%03d.png", frames)
    v = VideoArray(tmp_path / "c" / "c_%03d.png", cache=2)
    assert v.shape == (4, 32, 48, 3) and v.dtype == np.uint8
    for i in (2, 0, 3):
        np.testing.assert_array_equal(v[i], frames[i])


def test_a_sixteen_bit_png_capture_reconstructs_as_the_video_does(ran_capture, tmp_path):
    """conftest's small capture, written as 16-bit PNG sequences (no H.264 compression), run end to end."""
    import dataclasses

    import pandas as pd
    from conftest import SMALL

    from hairlab.evaluate import compare_points3d
    from hairlab.pipeline import run
    from hairlab.synth import synthesize

    paths = synthesize(tmp_path / "png", dataclasses.replace(SMALL, format="png16"), progress=False)
    run(paths["session"])
    got = {}
    for name, p in (("mp4", ran_capture), ("png16", paths)):
        est = pd.read_parquet(p["session"] / "output" / "points3d.parquet")
        got[name] = compare_points3d(est, pd.read_parquet(p["truth"] / "points3d.parquet"))
    assert got["png16"]["measured"] >= got["mp4"]["measured"] - 0.02, got
    assert got["png16"]["measured_median_mm"] <= 1.1 * got["mp4"]["measured_median_mm"] + 0.05, got
    assert got["png16"]["within"] >= got["mp4"]["within"] - 0.01, got


def test_dropped_frames_are_gaps_in_the_timestamps(tmp_path):
    """A frame a camera dropped: missing from the video, its index a gap; the frames after keep theirs."""
    path = tmp_path / "gap.mp4"
    kept = [0, 1, 2, 3, 5, 6, 9, 10]
    frames = (np.full((64, 64, 3), 20 * i, np.uint8) for i in kept)
    assert write_video(path, frames, 29.97, indices=kept) == 8
    with VideoReader(path) as v:
        assert v.fps == pytest.approx(30000 / 1001)  # the nominal rate, not frames / duration
        assert list(v.frame_indices()) == kept and v.frame_span == 11 and v.frame_count == 8
        assert np.allclose(v.frame_times(), np.array(kept) * 1001 / 30000)
        got = [(i, int(img[..., 0].mean())) for i, img in v.frames()]
        assert [i for i, _ in got] == kept
        assert all(abs(level - 20 * i) <= 3 for i, level in got)  # each index holds the image written for it
        assert abs(int(v.read(9)[..., 0].mean()) - 180) <= 3
        with pytest.raises(IndexError, match="frame 4 was dropped"):
            v.read(4)
    with pytest.raises(ValueError, match="indices: must increase"):
        write_video(tmp_path / "bad.mp4", (np.zeros((64, 64, 3), np.uint8) for _ in range(3)), 30, indices=[0, 2, 2])
