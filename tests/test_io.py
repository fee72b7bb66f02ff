"""Atomic, bounded-memory table output (hairlab.io)."""

import numpy as np
import pandas as pd
import pytest

from hairlab import io


def _table(n: int) -> pd.DataFrame:
    return pd.DataFrame({"camera": pd.array(np.where(np.arange(n) % 2, "cam0", "cam1"), dtype="str"),
                         "frame": np.arange(n), "x": np.linspace(0, 1, n)})


def test_a_long_table_is_written_a_row_group_at_a_time(tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    monkeypatch.setattr(io, "ROW_GROUP", 1000)
    df = _table(3500)
    path = io.write_parquet(df, tmp_path / "t.parquet")
    assert pq.ParquetFile(path).metadata.num_row_groups == 4
    got = io.read_parquet(path, ["camera", "frame", "x"])
    pd.testing.assert_frame_equal(got, df)


def test_appended_parts_make_one_table_and_a_failure_writes_nothing(tmp_path):
    path = tmp_path / "t.parquet"
    df = _table(30)
    with io.ParquetAppender(path) as out:
        for a in range(0, 30, 7):
            out.write(df.iloc[a:a + 7])
    assert out.rows == 30
    pd.testing.assert_frame_equal(io.read_parquet(path), df)
    with pytest.raises(RuntimeError, match="stop"), io.ParquetAppender(path) as out:
        out.write(df.iloc[:5])
        raise RuntimeError("stop")
    pd.testing.assert_frame_equal(io.read_parquet(path), df)  # the previous table is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["t.parquet"]  # and no temporary file is left



def test_read_frames_reads_a_block_of_frames_from_its_row_groups(tmp_path):
    from hairlab.errors import HairlabError
    from hairlab.io import ParquetAppender, frame_blocks, frame_span, read_frames

    path = tmp_path / "t.parquet"
    with ParquetAppender(path) as out:  # one row group per 10 frames, as a blocked stage writes
        for a in range(0, 40, 10):
            f = np.repeat(np.arange(a, a + 10), 3)
            out.write(pd.DataFrame({"frame": f, "x": f * 0.5, "name": np.tile(["a", "b", "c"], 10)}))
    assert frame_span(path) == (0, 40)
    got = read_frames(path, 15, 22, ["frame", "x"])
    assert got.frame.tolist() == list(np.repeat(np.arange(15, 22), 3)) and got.name.tolist()[:3] == ["a", "b", "c"]
    whole = pd.concat([read_frames(path, a, b) for a, b in frame_blocks(*frame_span(path), 7)], ignore_index=True)
    pd.testing.assert_frame_equal(whole, pd.read_parquet(path))
    assert list(frame_blocks(0, 10, 4)) == [(0, 4), (4, 8), (8, 10)]
    assert len(read_frames(path, 50, 60)) == 0
    with pytest.raises(HairlabError, match="missing column"):
        read_frames(path, 0, 5, ["y"])
    with pytest.raises(HairlabError, match="file not found"):
        frame_span(tmp_path / "none.parquet")
    with pytest.raises(ValueError, match="block_frames"):
        list(frame_blocks(0, 10, 0))
