import matplotlib
import numpy as np
import pytest

from hairlab.evaluate import point_errors
from hairlab.io import read_parquet
from hairlab.plots import (
    identity_timeline,
    plot_agreement,
    plot_identity_timeline,
    plot_strand_series,
    save_qa,
    strand_colors,
)
from hairlab.tables import POINTS3D, TRACKS2D, TRUTH2D, TRUTH3D

matplotlib.use("Agg")


@pytest.fixture(scope="module")
def tables(ran_capture):
    s, t = ran_capture["session"], ran_capture["truth"]
    return (read_parquet(s / "output" / "tracks2d.parquet", list(TRACKS2D)),
            read_parquet(t / "points2d.parquet", list(TRUTH2D)),
            read_parquet(s / "output" / "points3d.parquet", list(POINTS3D)),
            read_parquet(t / "points3d.parquet", list(TRUTH3D)))


def test_identity_timeline_marks_a_planted_swap(tables):
    tracks, truth2d, _, _ = tables
    base = identity_timeline(tracks, truth2d)
    assert len(base) == 12 * 13 and (base.state == "right").mean() > 0.8
    # swap the names of strands s03 and s04 in cam2 from frame 6 on
    sw = tracks.copy()
    sel = (sw.camera == "cam2") & (sw.frame >= 6) & sw.strand.isin(["s03", "s04"])
    sw.loc[sel, "strand"] = sw.loc[sel, "strand"].map({"s03": "s04", "s04": "s03"})
    tl = identity_timeline(sw, truth2d).set_index(["strand", "frame"]).state
    for s in ("s03", "s04"):
        assert (tl[s].loc[6:] == "swapped").all()
    changed = (tl != base.set_index(["strand", "frame"]).state)
    assert set(changed[changed].index.get_level_values(0)) <= {"s03", "s04"}
    # a point the tracker lost is lost
    lo = tracks.copy()
    lo.loc[(lo.strand == "s07") & (lo.frame == 3), ["x", "y"]] = np.nan
    assert identity_timeline(lo, truth2d).set_index(["strand", "frame"]).state[("s07", 3)] == "lost"
    fig = plot_identity_timeline(identity_timeline(sw, truth2d))
    grid = np.ma.filled(fig.axes[0].images[0].get_array(), np.nan)
    before = np.ma.filled(plot_identity_timeline(base).axes[0].images[0].get_array(), np.nan)
    assert grid.shape == (13, 12)
    # rows s03 and s04 (one camera of eight swapped: about an eighth of their points) from frame 6 on
    assert (grid[3:5, 6:] > np.fmax(before[3:5, 6:], 0) + 0.02).all() and (grid[3:5, 6:] < 0.3).all()
    np.testing.assert_array_equal(np.delete(grid, [3, 4], axis=0), np.delete(before, [3, 4], axis=0))


def test_strand_colours_keep_neighbours_apart():
    names = [f"s{i:02d}" for i in range(13)]
    c = np.array(list(strand_colors(names).values()))
    assert len({tuple(np.round(x, 3)) for x in c}) == 13
    assert min(np.abs(c[1:] - c[:-1]).max(axis=1)) > 0.25


def test_time_series_and_qa_folder(tables, tmp_path):
    _, _, p3, t3 = tables
    fig = plot_strand_series(p3, "s02", fps=30.0, errors=point_errors(p3, t3))
    assert len(fig.axes) == 5 and all(ax.get_ylabel() for ax in fig.axes)
    assert "(m/s)" in fig.axes[1].get_ylabel() and fig.axes[-1].get_xlabel() == "frame"
    assert len(fig.axes[0].lines) == 6  # one line per stripe
    with pytest.raises(ValueError, match="strand"):
        plot_strand_series(p3, "nope")
    import pandas as pd

    a = pd.DataFrame({"camera": ["c0"] * 3 + ["c1"] * 3, "frame": [0, 1, 2] * 2,
                      "inside": [0.9, 0.5, 0.9, 0.8, 0.4, 0.85],
                      "overlap": 0.5})
    paths = save_qa({"series": fig, "agreement": plot_agreement(a)}, tmp_path / "qa")
    assert [p.name for p in paths] == ["series.png", "agreement.png"] and all(p.stat().st_size > 10_000 for p in paths)
    assert sorted(x.name for x in (tmp_path / "qa").iterdir()) == ["agreement.png", "series.png"]  # no temporaries
