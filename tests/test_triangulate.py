import numpy as np
import pandas as pd
import pytest

from hairlab.config import HairConfig, TriangulateConfig
from hairlab.evaluate import compare_points3d
from hairlab.session import Session
from hairlab.synth import make_cameras
from hairlab.tables import POINTS3D
from hairlab.triangulate import fill_gaps, triangulate_tracks


def _hair(stripes: int, spacing: float = 0.04) -> HairConfig:
    """One strand "s" of `stripes` stripes."""
    return HairConfig(strands=["s"], stripe_colors={"s": ["red"] * stripes}, stripes_per_strand=stripes,
                      stripe_spacing=spacing)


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
    out = fill_gaps(_series(xs), options=TriangulateConfig(fill="paper", max_interpolated_gap=4))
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
    pts = triangulate_tracks(tracks, group, hair=_hair(2), n_frames=3, options=TriangulateConfig(method="dlt"))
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
    assert set(pts.status) <= {"measured", "interpolated", "pattern", "held", "missing"}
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
    par = triangulate_tracks(tracks, group, hair=_hair(5), n_frames=1,
                             options=TriangulateConfig(method="parallel", stereo_pair=["cam1", "cam2"]))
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


def _truth_points3d(frames=60, seed=5):
    from hairlab.synth import SynthOptions, simulate

    cap = simulate(SynthOptions(frames=frames, size=(320, 180), cameras=2, seed=seed))
    P = cap.stripe_points  # (F, S, J, 3)
    F, S, J, _ = P.shape
    df = pd.DataFrame({
        "frame": np.repeat(np.arange(F), S * J),
        "strand": np.tile(np.repeat(cap.strand_names, J), F),
        "stripe": np.tile(np.arange(J), F * S),
        "x": P[..., 0].ravel(), "y": P[..., 1].ravel(), "z": P[..., 2].ravel(),
        "reprojection_error": 0.2, "n_cameras": 4, "status": "measured", "cameras": "cam0,cam1",
    })
    return df, P, cap.options.spacing


def _knock_out(df, strand, stripes, frames):
    sel = (df.strand == strand) & df.stripe.isin(stripes) & df.frame.isin(frames)
    out = df.copy()
    out.loc[sel, ["x", "y", "z"]] = np.nan
    out.loc[sel, "status"] = "missing"
    out.loc[sel, "n_cameras"] = 0
    return out, sel


def _error_mm(filled, truth, sel):
    xyz = ["x", "y", "z"]
    return 1000 * np.linalg.norm(filled.loc[sel, xyz].to_numpy() - truth.loc[sel, xyz].to_numpy(), axis=1)


def test_spline_fill_beats_linear_on_short_gaps():
    truth, _, spacing = _truth_points3d()
    errs = {}
    for method in ("paper", "spline"):
        e = []
        for strand, start in (("s02", 10), ("s05", 25), ("s09", 40)):
            holed, sel = _knock_out(truth, strand, [3, 4, 5], range(start, start + 4))
            out = fill_gaps(holed, hair=_hair(6, spacing), options=TriangulateConfig(fill=method))
            assert (out.loc[sel, "status"] == "interpolated").all()
            assert (out.loc[~sel, "status"] == "measured").all()
            np.testing.assert_array_equal(out.loc[~sel, "x"], truth.loc[~sel, "x"])  # measured rows untouched
            e.append(_error_mm(out, truth, sel))
        errs[method] = np.concatenate(e)
    assert np.mean(errs["spline"]) < 0.6 * np.mean(errs["paper"]), {k: v.mean() for k, v in errs.items()}


def test_pattern_fill_follows_neighbours_and_holds_spacing():
    truth, P, spacing = _truth_points3d()
    # a whole strand tip lost for 25 frames, and one stripe lost to the end of the capture
    holed, sel1 = _knock_out(truth, "s04", [3, 4, 5], range(15, 40))
    holed, sel2 = _knock_out(holed, "s08", [2], range(35, 60))
    sel = sel1 | sel2
    paper = fill_gaps(holed, options=TriangulateConfig(fill="paper"))
    ours = fill_gaps(holed, hair=_hair(6, spacing), options=TriangulateConfig(fill="spline"))
    assert set(ours.loc[sel, "status"]) == {"pattern"}
    assert set(paper.loc[sel, "status"]) == {"held"}
    e_ours, e_paper = _error_mm(ours, truth, sel), _error_mm(paper, truth, sel)
    assert np.median(e_ours) < 0.5 * np.median(e_paper), (np.median(e_ours), np.median(e_paper))
    # pattern-filled stripes sit from their root-side neighbour at that segment's measured length
    o = ours.set_index(["frame", "strand", "stripe"])[["x", "y", "z"]]
    h = holed[holed.status == "measured"].set_index(["frame", "strand", "stripe"])[["x", "y", "z"]]
    for (f, s, j) in ours.loc[sel, ["frame", "strand", "stripe"]].itertuples(index=False):
        if j > 0:
            a, b = h.xs((s, j), level=(1, 2)), h.xs((s, j - 1), level=(1, 2))
            both = a.index.intersection(b.index)
            measured = np.median(np.linalg.norm(a.loc[both].to_numpy() - b.loc[both].to_numpy(), axis=1))
            assert abs(np.linalg.norm(o.loc[(f, s, j)] - o.loc[(f, s, j - 1)]) - measured) < 1e-9


def test_pattern_fill_keeps_uneven_band_spacing():
    # hand-dyed bands: one strand's stripes 4.6 cm apart, not the nominal 4; a lost tip keeps the measured
    # length, not the nominal one
    truth, P, spacing = _truth_points3d()
    t = truth.copy()
    s04 = t.strand == "s04"
    root = t[s04 & (t.stripe == 0)].set_index("frame")[["x", "y", "z"]]
    rel = t.loc[s04, ["x", "y", "z"]].to_numpy() - root.loc[t.loc[s04, "frame"]].to_numpy()
    t.loc[s04, ["x", "y", "z"]] = root.loc[t.loc[s04, "frame"]].to_numpy() + 1.15 * rel
    holed, sel = _knock_out(t, "s04", [5], range(15, 40))
    out = fill_gaps(holed, hair=_hair(6, spacing), options=TriangulateConfig(fill="spline"))
    o = out.set_index(["frame", "strand", "stripe"])[["x", "y", "z"]]
    seg = [np.linalg.norm(o.loc[(f, "s04", 5)] - o.loc[(f, "s04", 4)]) for f in range(15, 40)]
    true = [np.linalg.norm(t.set_index(["frame", "strand", "stripe"]).loc[(f, "s04", 5), ["x", "y", "z"]]
                           - t.set_index(["frame", "strand", "stripe"]).loc[(f, "s04", 4), ["x", "y", "z"]])
            for f in range(15, 40)]
    assert abs(np.median(seg) - np.median(true)) < 0.2e-3, (np.median(seg), np.median(true))
    assert np.median(_error_mm(out, t, sel)) < 5.0  # the tip turns with the segment above it


def test_robust_triangulation_rejects_wrong_views():
    from hairlab.triangulate import triangulate_points

    group = make_cameras(8, (1920, 1080), np.random.default_rng(0))
    rng = np.random.default_rng(4)
    N = 5000
    X = rng.uniform(-0.15, 0.15, (N, 3)) + [0.0, 0.0, 1.47]
    p = group.project(X) + rng.normal(0, 0.3, (8, N, 2))
    p[rng.random((8, N)) < 0.3] = np.nan
    wrong = rng.random((8, N)) < 0.05
    p[wrong] += rng.normal(0, 40, (int(wrong.sum()), 2))
    Xr, used = triangulate_points(group, p)
    Xd = group.triangulate(p)
    er = np.linalg.norm(Xr - X, axis=1) * 1000
    ed = np.linalg.norm(Xd - X, axis=1) * 1000
    ok = np.isfinite(er)
    assert ok.mean() > 0.99
    assert np.median(er[ok]) < 0.2 and np.percentile(er[ok], 99) < 1.0
    assert np.percentile(ed[np.isfinite(ed)], 99) > 5  # plain DLT is pulled away by the wrong views
    seen = np.isfinite(p).all(-1)
    big = np.linalg.norm(p - group.project(X), axis=-1) > 10
    # wrong views with at least 3 good ones left are dropped
    assert not (used & big & (seen & ~big).sum(0)[None] >= 3).any()


def test_views_a_few_pixels_off_count_for_less_among_four_or_more():
    """``scale``: a point of four views or more solved again with each view weighted by its residual (Cauchy).
    Views 1.5 to 2.5 px off (under the 3 px outlier threshold) pull the plain solution; reweighted, the point
    follows the views that agree. With three views it keeps its solution."""
    from hairlab.triangulate import triangulate_points

    group = make_cameras(8, (1920, 1080), np.random.default_rng(0))
    rng = np.random.default_rng(7)
    N = 3000
    X = rng.uniform(-0.15, 0.15, (N, 3)) + [0.0, 0.0, 1.47]
    p = group.project(X) + rng.normal(0, 0.2, (8, N, 2))
    p[rng.random((8, N)) < 0.3] = np.nan
    off = rng.random((8, N)) < 0.15  # fibres, a highlight: a view a little off its band's centre
    ang = rng.uniform(0, 2 * np.pi, int(off.sum()))
    p[off] += rng.uniform(1.5, 2.5, len(ang))[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    plain, used = triangulate_points(group, p)
    weighted, used_w = triangulate_points(group, p, scale=0.5)
    ep, ew = (1000 * np.linalg.norm(Y - X, axis=1) for Y in (plain, weighted))
    many = (used.sum(0) >= 4) & (off & used).any(0)
    assert (used_w == used).all()  # the same views, weighted: none rejected again
    assert np.sqrt(np.mean(ew[many] ** 2)) < 0.75 * np.sqrt(np.mean(ep[many] ** 2)), (ew[many].mean(), ep[many].mean())
    three = used.sum(0) == 3
    assert three.any() and np.array_equal(weighted[three], plain[three])
    with pytest.raises(ValueError, match="scale"):
        triangulate_points(group, p[:, :5], scale=-1.0)


def test_identities_right_accuracy_small_capture(small_capture, tmp_path):
    """Detector + oracle identities + robust triangulation: the error budget of the 3D stage at 640x360."""
    import shutil

    from hairlab.evaluate import oracle_tracks, point_errors
    from hairlab.io import read_parquet
    from hairlab.pipeline import run_detect
    from hairlab.tables import DETECTIONS, TRUTH2D, TRUTH3D

    s = Session(shutil.copytree(small_capture["session"], tmp_path / "s"))
    run_detect(s)
    det = read_parquet(s.output("detections"), list(DETECTIONS))
    truth2d = read_parquet(small_capture["truth"] / "points2d.parquet", list(TRUTH2D))
    truth3d = read_parquet(small_capture["truth"] / "points3d.parquet", list(TRUTH3D))
    cfg = s.config
    tracks = oracle_tracks(det, truth2d, stripe_colors=cfg.hair.stripe_colors)
    pts = triangulate_tracks(tracks, s.calibration, hair=cfg.hair, n_frames=s.n_frames,
                             options=TriangulateConfig(method="robust"))
    m = point_errors(fill_gaps(pts, hair=cfg.hair, options=TriangulateConfig(fill="spline")), truth3d)
    meas = m.status == "measured"
    e = m.error_mm[meas]
    assert meas.mean() > 0.85
    assert m.error_mm.notna().all()  # 100 % coverage after filling
    # 1080p: 0.11 / 0.36 mm measured against targets of 0.5 / 1 mm (benchmarks/accuracy3d.py);
    # pixels are 3x larger here (measured 0.66 / 1.7 mm)
    assert np.median(e) < 1.0 and np.sqrt(np.mean(e ** 2)) < 3.0, (np.median(e), np.sqrt(np.mean(e ** 2)))


def test_a_view_counts_by_its_weight_and_light_views_alone_measure_nothing():
    from hairlab.triangulate import triangulate_points

    group = make_cameras(4, (640, 360), np.random.default_rng(0))
    truth = np.array([[0.0, 0.0, 1.5], [0.02, 0.01, 1.52]])
    obs = group.project(truth)
    obs[0, :] += [2.0, 0.0]  # off by 2 px: under the outlier threshold, so only its weight limits it
    full, _ = triangulate_points(group, obs)
    w = np.ones((4, 2))
    w[0] = 0.05
    light, _ = triangulate_points(group, obs, weights=w)
    e_full, e_light = (1000 * np.linalg.norm(X - truth, axis=1).max() for X in (full, light))
    assert e_light < 0.2 * e_full and e_full > 0.1  # mm
    # two views weighing 0.2 each: below min_weight, not a measurement
    two = np.full_like(obs, np.nan)
    two[:2] = obs[:2]
    X, used = triangulate_points(group, two, weights=np.full((4, 2), 0.2), min_weight=0.5)
    assert np.isnan(X).all() and not used.any()
    X, _ = triangulate_points(group, two, weights=np.full((4, 2), 0.3), min_weight=0.5)
    assert np.isfinite(X).all()


def test_a_point_off_its_strand_is_rejected_and_filled():
    from hairlab.triangulate import reject_chain_outliers

    F, J = 10, 6
    rows = []
    for f in range(F):
        for j in range(J):  # a strand hanging down, its segments 3.7 cm (not the 4 cm nominal spacing)
            rows.append((f, "s", j, 0.001 * f, 0.0, 1.6 - 0.037 * j, 0.2, 3, "measured", "cam0,cam1,cam2"))
    pts = pd.DataFrame(rows, columns=list(POINTS3D))
    pts.loc[(pts.frame == 4) & (pts.stripe == 2), "x"] += 0.03   # two wrong views that agreed: 3 cm off
    pts.loc[(pts.frame == 6) & (pts.stripe == 5), "x"] += 0.03   # the tip: its one segment is off
    pts.loc[(pts.frame == 8) & (pts.stripe == 3), "x"] += 0.004  # 4 mm: bends like that happen
    out = reject_chain_outliers(pts, tolerance=0.2)
    gone = out[out.status == "missing"][["frame", "stripe"]].values.tolist()
    assert gone == [[4, 2], [6, 5]]
    filled = fill_gaps(out, hair=_hair(J, spacing=0.037))
    bad = filled.set_index(["frame", "stripe"]).loc[[(4, 2), (6, 5)]]
    truth = np.array([[0.004, 0.0, 1.6 - 0.037 * 2], [0.006, 0.0, 1.6 - 0.037 * 5]])
    assert (bad.status == "interpolated").all()
    assert np.abs(bad[["x", "y", "z"]].to_numpy() - truth).max() < 1e-3
    # off: nothing rejected
    assert (reject_chain_outliers(pts, tolerance=0.0).status == "measured").all()


def test_a_stripe_on_the_wrong_strand_for_most_of_the_take_is_rejected_by_the_spacing():
    from hairlab.triangulate import reject_chain_outliers

    rows = [(f, "s", j, 0.0, 0.0, 1.6 - 0.04 * j, 0.2, 3, "measured", "") for f in range(10) for j in range(4)]
    pts = pd.DataFrame(rows, columns=list(POINTS3D))
    wrong = (pts.frame < 7) & (pts.stripe == 3)
    pts.loc[wrong, "x"] += 0.05  # the tip tracked on a neighbour 5 cm away in 7 frames of 10
    # the median segment is the wrong one: only the spacing says that 6.4 cm between stripes is no hair
    assert (reject_chain_outliers(pts, tolerance=0.2).status == "measured").sum() >= 37
    out = reject_chain_outliers(pts, tolerance=0.2, spacing=0.04)
    assert ((out.status == "missing") == wrong).all()


def test_a_point_beyond_its_hairs_reach_is_rejected_next_to_a_gap():
    """Three views that agree on another strand's band, beside a stripe nobody measured: no segment check sees
    it, but no hair reaches that far from the stripes above (issue 23: 150 mm off on a clean windy capture)."""
    from hairlab.triangulate import reject_chain_outliers

    F, J = 8, 6
    rows = [(f, "s", j, 0.002 * f, 0.0, 1.6 - 0.04 * j, 0.2, 5, "measured", "") for f in range(F) for j in range(J)]
    pts = pd.DataFrame(rows, columns=list(POINTS3D))
    at = (pts.frame == 1)
    pts.loc[at & (pts.stripe == 4), ["x", "y", "z", "status", "n_cameras"]] = [np.nan, np.nan, np.nan, "missing", 0]
    tip = at & (pts.stripe == 5)
    pts.loc[tip, "n_cameras"] = 3
    pts.loc[tip, "x"] += 0.15  # 15 cm: out of reach of stripes 0 to 3 (stripe 3: 8 cm of hair, allowed 9.6 cm)
    near = (pts.frame == 6) & (pts.stripe == 5)
    hole = (pts.frame == 6) & (pts.stripe == 4)
    pts.loc[hole, ["x", "y", "z", "status", "n_cameras"]] = [np.nan] * 3 + ["missing", 0]
    pts.loc[near, "x"] += 0.02  # 2 cm: a bend that long hair can make; within reach, kept
    out = reject_chain_outliers(pts, tolerance=0.2, spacing=0.04)
    gone = out[(out.status == "missing") & pts.status.eq("measured")][["frame", "stripe"]].values.tolist()
    assert gone == [[1, 5]]
    filled = fill_gaps(out, hair=_hair(J))
    assert abs(filled.set_index(["frame", "stripe"]).loc[(1, 5), "x"] - 0.002) < 2e-3
    # a lone pair out of reach: the point fewer cameras measured goes, the other stays
    pair = pd.DataFrame([(0, "s", j, 0.0, 0.0, 1.6 - 0.04 * j, 0.2, 4, "measured", "") for j in range(4)]
                        + [(1, "s", j, 0.0, 0.0, 1.6 - 0.04 * j, 0.2, 4, "measured", "") for j in range(4)],
                        columns=list(POINTS3D))
    lone = pair.frame.eq(1) & pair.stripe.isin([1, 2])
    pair.loc[lone, ["x", "y", "z", "status", "n_cameras"]] = [np.nan] * 3 + ["missing", 0]
    pair.loc[pair.frame.eq(1) & pair.stripe.eq(3), ["x", "n_cameras"]] = [0.2, 2]
    out = reject_chain_outliers(pair, tolerance=0.2, spacing=0.04)
    assert out[out.frame.eq(1)].status.tolist() == ["measured", "missing", "missing", "missing"]


def test_a_two_view_point_is_kept_only_where_the_others_put_it():
    from hairlab.triangulate import gate_two_view

    rows = [(f, "s", j, 0.002 * f, 0.0, 1.6 - 0.04 * j, 0.2, 4, "measured", "") for f in range(8) for j in range(3)]
    pts = pd.DataFrame(rows, columns=list(POINTS3D))
    right = (pts.frame == 3) & (pts.stripe == 1)
    wrong = (pts.frame == 5) & (pts.stripe == 2)
    pts.loc[right | wrong, "n_cameras"] = 2
    pts.loc[right, "x"] += 0.001   # 1 mm: a two-view measurement as good as they get
    pts.loc[wrong, "x"] += 0.02    # two wrong views that agree: 2 cm off
    out = gate_two_view(pts, hair=_hair(3), options=TriangulateConfig(two_view_gate=0.005))
    assert out[out.status == "missing"][["frame", "stripe"]].values.tolist() == [[5, 2]]
    filled = fill_gaps(out, hair=_hair(3))
    assert abs(filled.set_index(["frame", "stripe"]).loc[(5, 2), "x"] - 0.01) < 1e-3
    assert (gate_two_view(pts, options=TriangulateConfig(two_view_gate=0.0)).status == "measured").all()


def test_triangulation_in_blocks_is_the_whole_takes():
    """Issue 21: the tracks triangulated a block at a time (blocks of 1, 4 and 7 frames), then checked over time
    and filled over the whole take, give the whole take's points: gaps across boundaries, short (interpolated)
    and long (the pattern, at either end), a wrong view, two-view points and a point off its strand."""
    from conftest import exact_tracks

    from hairlab.synth import SynthOptions, simulate
    from hairlab.triangulate import triangulate, triangulate_blocks

    cap = simulate(SynthOptions(frames=16, size=(640, 360), cameras=4, seed=2))
    F, _, J, _ = cap.stripe_points.shape
    tracks = exact_tracks(cap).assign(confidence=1.0)
    tracks[["x", "y"]] += np.random.default_rng(1).normal(0, 0.5, (len(tracks), 2))
    s0, s1, s2 = cap.strand_names[:3]
    gone = ((tracks.strand == s0) & (tracks.stripe == 2) & tracks.frame.between(3, 5)   # short, across 4
            | (tracks.strand == s1) & (tracks.stripe == 1) & tracks.frame.between(6, 15)  # long, to the end
            | (tracks.strand == s2) & (tracks.stripe == 0) & (tracks.frame <= 8)          # long, from the start
            | (tracks.strand == s2) & (tracks.stripe == 3) & tracks.frame.between(2, 12)
            & tracks.camera.isin(["cam0", "cam1"]))                                       # two views left
    tracks = tracks[~gone]
    wrong = (tracks.camera == "cam2") & (tracks.strand == s0) & (tracks.stripe == 4) & (tracks.frame == 7)
    tracks.loc[wrong, "x"] += 40.0
    off = (tracks.strand == s1) & (tracks.stripe == 4) & (tracks.frame == 8)  # every view: off its strand
    tracks.loc[off, "y"] += 30.0
    hair = HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors, stripes_per_strand=J,
                      stripe_spacing=0.04)
    options = TriangulateConfig(two_view_gate=0.002)
    whole = triangulate(tracks, cap.cameras, hair=hair, n_frames=F, options=options)
    assert {"interpolated", "pattern"} <= set(whole.status) and (whole.status == "pattern").sum() >= 19
    assert whole.query("frame == 8 and strand == @s1 and stripe == 4").status.item() != "measured"
    for size in (1, 4, 7):
        blocks = ((a, min(a + size, F), tracks[(tracks.frame >= a) & (tracks.frame < a + size)])
                  for a in range(0, F, size))
        got = triangulate_blocks(blocks, cap.cameras, hair=hair, n_frames=F, options=options)
        pd.testing.assert_frame_equal(got.reset_index(drop=True), whole.reset_index(drop=True))
