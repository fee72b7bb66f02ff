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

