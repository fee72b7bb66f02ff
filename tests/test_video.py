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
