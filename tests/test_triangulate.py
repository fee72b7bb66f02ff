import numpy as np
import pandas as pd

from hairlab.evaluate import compare_points3d
from hairlab.session import Session
from hairlab.synth import make_cameras
from hairlab.tables import POINTS3D
from hairlab.triangulate import fill_gaps, triangulate_tracks


def _series(xs):
    n = len(xs)
    ok = ~np.isnan(xs)
    return pd.DataFrame({"frame": np.arange(n), "strand": "s", "stripe": 0, "x": xs, "y": 0.0, "z": 0.0,
                         "reprojection_error": 0.1, "n_cameras": np.where(ok, 2, 0),
                         "status": np.where(ok, "measured", "missing")})


def test_paper_fill_rules():
    nan = np.nan
    # gap of 4 (interpolated), gap of 5 (held), a leading gap and a trailing gap (held)
    xs = np.array([nan, 0.0, nan, nan, nan, nan, 5.0, nan, nan, nan, nan, nan, 6.0, nan])
    out = fill_gaps(_series(xs), max_interpolated_gap=4)
    assert out.status.tolist() == (["held", "measured"] + ["interpolated"] * 4 + ["measured"]
                                   + ["held"] * 5 + ["measured", "held"])
    np.testing.assert_allclose(out.x, [0, 0, 1, 2, 3, 4, 5, 5, 5, 5, 5, 5, 6, 6])


def test_never_measured_stays_missing_and_empty_is_typed():
    out = fill_gaps(_series(np.full(4, np.nan)))
    assert (out.status == "missing").all() and out.x.isna().all()
    empty = fill_gaps(pd.DataFrame({c: [] for c in POINTS3D}))
    assert len(empty) == 0 and list(empty.columns) == list(POINTS3D)


def test_triangulate_tracks_exact_projections():
    group = make_cameras(4, (640, 360), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    X = rng.uniform(-0.1, 0.1, (3, 2, 3)) + [0, 0, 1.5]  # 3 frames x 2 stripes
    rows = []
    for cam in group.cameras:
        p = cam.project(X.reshape(-1, 3)).reshape(3, 2, 2)
        for f in range(3):
            for j in range(2):
                if cam.name == "cam3" and f == 1:
                    continue  # a missing view
                rows.append((cam.name, f, "s", j, *p[f, j], "tracked"))
    tracks = pd.DataFrame(rows, columns=["camera", "frame", "strand", "stripe", "x", "y", "status"])
    tracks.loc[(tracks.camera != "cam0") & (tracks.frame == 2) & (tracks.stripe == 1), ["x", "y"]] = np.nan
    pts = triangulate_tracks(tracks, group, strands=["s"], stripes_per_strand=2, n_frames=3)
    assert list(pts.columns) == list(POINTS3D) and len(pts) == 6
    got = pts.set_index(["frame", "stripe"])
    assert got.loc[(1, 0), "n_cameras"] == 3 and got.loc[(0, 0), "n_cameras"] == 4
    assert got.loc[(2, 1), "status"] == "missing" and got.loc[(2, 1), "n_cameras"] == 1
    ok = pts.status == "measured"
    err = np.linalg.norm(pts.loc[ok, ["x", "y", "z"]].to_numpy() - X.reshape(-1, 3)[ok.to_numpy()], axis=1)
    assert err.max() < 1e-9 and pts.reprojection_error[ok].max() < 1e-6


def test_pipeline_covers_every_point(ran_capture):
    s = Session(ran_capture["session"])
    pts = pd.read_parquet(s.output("points3d"))
    assert len(pts) == 12 * 13 * 6
    assert set(pts.status) <= {"measured", "interpolated", "held", "missing"}
    assert (pts.status == "measured").mean() > 0.9
    truth = pd.read_parquet(ran_capture["truth"] / "points3d.parquet")
    r = compare_points3d(pts, truth)
    assert r["covered"] == 1.0
    # the paper pipeline on frame 0 (labelled everywhere) is accurate
    f0 = compare_points3d(pts[pts.frame == 0], truth[truth.frame == 0])
    assert f0["median_mm"] < 2.0, f0


def test_parallel_stereo_method_matches_dlt_on_exact_projections():
    group = make_cameras(8, (960, 540), np.random.default_rng(3))
    X = np.random.default_rng(4).uniform(-0.1, 0.1, (5, 3)) + [0, 0, 1.47]
    rows = []
    for cam in group.cameras[:3]:
        for j, p in enumerate(cam.project(X)):
            rows.append((cam.name, 0, "s", j, *p, "tracked"))
    tracks = pd.DataFrame(rows, columns=["camera", "frame", "strand", "stripe", "x", "y", "status"])
    par = triangulate_tracks(tracks, group, strands=["s"], stripes_per_strand=5, n_frames=1, method="parallel",
                             stereo_pair=("cam1", "cam2"))
    assert (par.n_cameras == 2).all()
    np.testing.assert_allclose(par[["x", "y", "z"]].to_numpy(), X, atol=1e-6)


def test_robust_rejects_wrong_views_and_refines():
    from hairlab.triangulate import triangulate_points

    group = make_cameras(8, (1920, 1080), np.random.default_rng(0))
    rng = np.random.default_rng(7)
    X = rng.uniform(-0.15, 0.15, (2000, 3)) + [0, 0, 1.47]
    p = group.project(X) + rng.normal(0, 0.3, (8, 2000, 2))
    swapped = rng.random((8, 2000)) < 0.05  # a view that took another point's detection
    p[swapped] = group.project(X[rng.permutation(2000)])[swapped]
    p[:, :10][:, :, :] = np.nan  # ten points nobody saw
    Y, used = triangulate_points(group, p, threshold=3.0)
    e = np.linalg.norm(Y - X, axis=1) * 1000
    ok = np.isfinite(e)
    assert not ok[:10].any()
    assert ok.mean() > 0.98
    assert np.median(e[ok]) < 0.2 and np.sqrt(np.mean(e[ok] ** 2)) < 1.0  # mm
    # the rejected views are the swapped ones
    far = np.linalg.norm(group.project(X) - p, axis=-1) > 10
    assert not (used & far).any()
    dlt = np.linalg.norm(group.triangulate(p) - X, axis=1) * 1000
    assert np.sqrt(np.nanmean(dlt**2)) > 5 * np.sqrt(np.mean(e[ok] ** 2))  # plain DLT is poisoned
