import numpy as np
import pandas as pd
import pytest

from hairlab.config import HairConfig, StrandsConfig
from hairlab.strands import (
    build_cards,
    build_strands,
    card_faces,
    clean_points,
    densify,
    head_center,
    neighbour_order,
    resample_strands,
    segment_angles,
    strand_roots,
)
from hairlab.synth import SynthOptions, simulate
from hairlab.tables import CARDS, STRANDS


def _capture(frames=40, seed=5, wind=1.0, head_motion=0.0):
    cap = simulate(SynthOptions(frames=frames, size=(320, 180), cameras=2, seed=seed, wind=wind,
                                head_motion=head_motion))
    P = cap.stripe_points
    F, S, J, _ = P.shape
    df = pd.DataFrame({
        "frame": np.repeat(np.arange(F), S * J), "strand": np.tile(np.repeat(cap.strand_names, J), F),
        "stripe": np.tile(np.arange(J), F * S),
        "x": P[..., 0].ravel(), "y": P[..., 1].ravel(), "z": P[..., 2].ravel(),
        "reprojection_error": 0.3, "n_cameras": 4, "status": "measured", "cameras": "cam0,cam1",
    })
    root_offset = float(np.mean(np.linalg.norm(P[:, :, 0] - cap.nodes[:, :, 0], axis=-1)))
    return cap, df, root_offset


def _xyz(df, F, S, J):
    return df.sort_values(["frame", "strand", "stripe"])[["x", "y", "z"]].to_numpy().reshape(F, S, J, 3)


def test_angle_test_rejects_a_kinked_stripe_and_refills_it():
    cap, df, _ = _capture()
    truth = cap.stripe_points
    F, S, J, _ = truth.shape
    bad = (df.strand == "s03") & (df.stripe == 4) & df.frame.isin([10, 11, 12])
    kinked = df.copy()
    kinked.loc[bad, "x"] += 0.05  # a 5 cm wrong point (a swapped identity)
    assert np.nanmax(segment_angles(_xyz(kinked, F, S, J))) > 60
    ours = clean_points(kinked, spacing=0.04)
    paper = clean_points(kinked, method="paper")
    assert ours.rejected.sum() == 3 and set(ours.loc[ours.rejected, "stripe"]) == {4}
    err = lambda d: 1000 * np.linalg.norm(_xyz(d, F, S, J) - truth, axis=-1)  # noqa: E731
    e_ours, e_paper, e_raw = err(ours)[10:13, 3, 4], err(paper)[10:13, 3, 4], err(kinked)[10:13, 3, 4]
    assert e_raw.min() > 49
    assert e_ours.max() < 8, e_ours       # refilled from its track and neighbours
    # the paper blames the outer point of a bent pair: the spike stays, its good neighbour is held
    assert e_paper.min() > 49
    assert set(paper.loc[paper.rejected, "stripe"]) == {5}
    assert set(ours.loc[ours.rejected, "status"]) <= {"interpolated", "pattern"}
    assert set(paper.loc[paper.rejected, "status"]) == {"held"}
    # untouched points are untouched
    np.testing.assert_array_equal(ours.loc[~ours.rejected, "x"].to_numpy(),
                                  kinked.sort_values(["frame", "strand", "stripe"]).loc[~ours.rejected.to_numpy(), "x"])


def test_smoothing_never_moves_a_measured_point_beyond_its_error():
    cap, df, _ = _capture()
    rng = np.random.default_rng(0)
    noisy = df.copy()
    noisy[["x", "y", "z"]] += rng.normal(0, 0.001, (len(df), 3))
    px = 0.0015  # metres per pixel
    out = clean_points(noisy, smoothing=1.5, pixel_size=px)
    shift = np.linalg.norm(out[["x", "y", "z"]].to_numpy() - noisy.sort_values(["frame", "strand", "stripe"])[
        ["x", "y", "z"]].to_numpy(), axis=1)
    assert shift.max() <= 0.5 * px + 1e-12  # reprojection_error 0.3 px -> the half-pixel floor
    assert shift.mean() > 0.1 * px          # it did smooth
    with pytest.raises(ValueError, match="pixel_size"):
        clean_points(noisy, smoothing=1.0)


def test_roots_follow_the_head():
    cap, df, ro = _capture(head_motion=1.0, wind=1.0)
    F, S = cap.nodes.shape[:2]
    true = cap.nodes[:, :, 0]
    moving = strand_roots(df, root_offset=ro)
    still = strand_roots(df, root_offset=ro, follow_head=False)
    arr = lambda r: r.sort_values(["frame", "strand"])[["x", "y", "z"]].to_numpy().reshape(F, S, 3)  # noqa: E731
    # the motion of the roots: displacement from frame 0, estimated against true
    d_true = true - true[0]
    e_moving = 1000 * np.linalg.norm((arr(moving) - arr(moving)[0]) - d_true, axis=-1)
    e_still = 1000 * np.linalg.norm((arr(still) - arr(still)[0]) - d_true, axis=-1)
    assert np.linalg.norm(d_true, axis=-1).max() > 0.03  # the head moved
    assert np.median(e_moving) < 0.5 * np.median(e_still), (np.median(e_moving), np.median(e_still))
    # the fitted head centre is near the true one
    c = head_center(moving)
    assert np.median(np.linalg.norm(c - cap.head[:, :3], axis=1)) < 0.02


def test_resampled_strands_are_even_and_pass_through_the_stripes():
    cap, df, ro = _capture()
    F, S, J = 40, 13, 6
    roots = strand_roots(df, root_offset=ro)
    st = resample_strands(df, roots, spacing=0.04, root_offset=ro, nodes=21)
    assert list(st.columns) == list(STRANDS) and len(st) == F * S * 21 and set(st.kind) == {"captured"}
    xyz = st.sort_values(["frame", "strand", "node"])[["x", "y", "z"]].to_numpy().reshape(F, S, 21, 3)
    seg = np.linalg.norm(np.diff(xyz, axis=2), axis=-1)
    assert seg.max() / seg.min() < 1.01  # evenly spaced in arc length
    r = roots.sort_values(["frame", "strand"])[["x", "y", "z"]].to_numpy().reshape(F, S, 3)
    np.testing.assert_allclose(xyz[:, :, 0], r, atol=1e-9)  # node 0 is the root
    # spacing-fixed stripes lie on the strand: distance to the dense polyline
    dense = resample_strands(df, roots, spacing=0.04, root_offset=ro, nodes=400)
    d = dense.sort_values(["frame", "strand", "node"])[["x", "y", "z"]].to_numpy().reshape(F, S, 400, 3)
    stripes = _xyz(df, F, S, J)
    gap = np.linalg.norm(d[:, :, None] - stripes[:, :, :, None], axis=-1).min(axis=-1)
    # the stripes were moved by at most the spacing fix; the curve interpolates them (< 1 mm off the polyline)
    fixed_dist = gap
    assert np.median(fixed_dist) < 0.004


def test_neighbour_order_comes_from_positions_not_names():
    cap, df, ro = _capture(frames=10)
    roots = strand_roots(df, root_offset=ro)
    order, pairs = neighbour_order(roots)
    assert order == [f"s{i:02d}" for i in range(13)] and len(pairs) == 12  # the synth lays roots by azimuth
    rng = np.random.default_rng(1)
    new = dict(zip(order, [f"h{k}" for k in rng.permutation(13)]))
    order2, pairs2 = neighbour_order(roots.assign(strand=roots.strand.map(new)))
    assert order2 == [new[s] for s in order]


def test_densify_follows_equations_6_and_7():
    cap, df, ro = _capture()
    roots = strand_roots(df, root_offset=ro, follow_head=False)  # the head frame is the world's
    cap_st = resample_strands(df, roots, spacing=0.04, root_offset=ro, nodes=12)
    out = densify(cap_st, roots, count=3, layers=2, layer_depth=0.01)
    kinds = out.drop_duplicates("strand").kind.value_counts()
    assert kinds["captured"] == 13 and kinds["densified"] == 12 * 3 and kinds["interior"] == 2 * (13 + 36)
    g = out.set_index(["strand", "frame", "node"])[["x", "y", "z"]]
    a, b = g.loc["s04"].to_numpy(), g.loc["s05"].to_numpy()
    for n in (1, 2, 3):  # eq. 6 with d = 3: ((d + 1 - n) a + n b) / (d + 1)
        np.testing.assert_allclose(g.loc[f"s04~s05.{n}"].to_numpy(), ((4 - n) * a + n * b) / 4, atol=1e-12)
    # eq. 7: layer r of m moves r / (m + 1) as much as its surface strand
    surf = g.loc["s06"].to_numpy().reshape(40, 12, 3)
    for r in (1, 2):
        lay = g.loc[f"s06/L{r}"].to_numpy().reshape(40, 12, 3)
        ratio = np.std(lay, axis=0)[1:].mean() / np.std(surf, axis=0)[1:].mean()
        assert abs(ratio - r / 3) < 1e-6
        # and lies under the surface, toward the head
        c = head_center(roots)[0]
        assert np.linalg.norm(lay.mean(0)[-1] - c) < np.linalg.norm(surf.mean(0)[-1] - c)


def test_cards_face_away_from_the_head_with_width_and_uvs():
    cap, df, ro = _capture(frames=10)
    hair = HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors, stripe_spacing=0.04)
    options = StrandsConfig(root_offset=ro, nodes=10, densify=1, card_width=0.02, card_taper=0.5)
    st, _, roots = build_strands(df, hair=hair, options=options, return_parts=True)
    c = head_center(roots)
    cards = build_cards(st, c, options=options)
    assert list(cards.columns) == list(CARDS)
    S = st.strand.nunique()
    assert len(cards) == 10 * S * 20
    v = cards.sort_values(["frame", "strand", "vertex"])[["x", "y", "z"]].to_numpy().reshape(10, S, 10, 2, 3)
    width = np.linalg.norm(v[..., 1, :] - v[..., 0, :], axis=-1)
    np.testing.assert_allclose(width[..., 0], 0.02)
    np.testing.assert_allclose(width[..., -1], 0.01)
    faces = card_faces(10)
    quad = v.reshape(10, S, 20, 3)[:, :, faces]  # (F, S, 9, 4, 3)
    normal = np.cross(quad[..., 1, :] - quad[..., 0, :], quad[..., 3, :] - quad[..., 0, :])
    centre = quad.mean(axis=-2)
    out = ((centre - c[:, None, None]) * normal).sum(-1)
    assert (out > 0).mean() > 0.99  # counter-clockwise seen from outside
    assert cards.u.isin([0.0, 1.0]).all() and cards.v.min() == 0 and cards.v.max() == 1


def test_empty_inputs_give_typed_empty_tables():
    from hairlab.tables import POINTS3D, empty

    assert list(clean_points(empty(POINTS3D)).columns)[:len(POINTS3D)] == list(POINTS3D)
    assert len(strand_roots(empty(POINTS3D), root_offset=0.03)) == 0
    assert list(densify(empty(STRANDS), strand_roots(empty(POINTS3D), root_offset=0.03)).columns) == list(STRANDS)
    assert list(build_cards(empty(STRANDS), np.empty((0, 3))).columns) == list(CARDS)


@pytest.mark.parametrize("block_frames", [1, 7])
@pytest.mark.parametrize("layers", [0, 1])
def test_strands_and_cards_in_blocks_are_the_whole_takes(block_frames, layers):
    """Blocks of 1 and 7 of 20 frames (a kinked point refilled across a boundary) give the whole take's tables."""
    from hairlab.strands import build_strands_blocks

    cap, df, root_offset = _capture(frames=20, head_motion=1.0)
    kinked = df.copy()
    kinked.loc[(df.strand == "s03") & (df.stripe == 4) & df.frame.isin([6, 7, 8]), "x"] += 0.05
    hair = HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors, stripe_spacing=0.04)
    options = StrandsConfig(root_offset=root_offset, densify=2, layers=layers)
    strands, cleaned, roots = build_strands(kinked, hair=hair, options=options, return_parts=True)
    cards = build_cards(strands, head_center(roots), options=options)
    assert cleaned.rejected.sum() == 3
    got_roots, blocks = build_strands_blocks(kinked, hair=hair, options=options, block_frames=block_frames)
    parts = list(blocks)
    assert len(parts) == (1 if layers else -(-20 // block_frames))
    pd.testing.assert_frame_equal(got_roots, roots)
    pd.testing.assert_frame_equal(pd.concat([p[0] for p in parts], ignore_index=True), strands)
    pd.testing.assert_frame_equal(pd.concat([p[1] for p in parts], ignore_index=True), cards)
    assert (strands.frame.diff().fillna(0) >= 0).all()  # frame by frame: a block reads its own row groups
