import numpy as np
import pandas as pd
from conftest import exact_tracks

from hairlab.config import HairConfig, TriangulateConfig
from hairlab.review import review_list
from hairlab.synth import SynthOptions, simulate
from hairlab.tables import REVIEW
from hairlab.triangulate import triangulate_tracks


def test_a_swap_in_one_camera_tops_the_list():
    cap = simulate(SynthOptions(frames=20, size=(960, 540), cameras=6, seed=4))
    tracks = exact_tracks(cap)
    # cam2 swaps s03:2 and s07:2 from frame 12 on (a crossing the tracker got wrong)
    a = (tracks.camera == "cam2") & (tracks.strand == "s03") & (tracks.stripe == 2) & (tracks.frame >= 12)
    b = (tracks.camera == "cam2") & (tracks.strand == "s07") & (tracks.stripe == 2) & (tracks.frame >= 12)
    xa, xb = tracks.loc[a, ["x", "y"]].to_numpy(), tracks.loc[b, ["x", "y"]].to_numpy()
    tracks.loc[a, ["x", "y"]], tracks.loc[b, ["x", "y"]] = xb, xa
    tracks.loc[(tracks.camera == "cam5") & (tracks.strand == "s01") & (tracks.frame == 4), "status"] = "lost"
    tracks.loc[(tracks.camera == "cam5") & (tracks.strand == "s01") & (tracks.frame == 4), ["x", "y"]] = np.nan
    hair = HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors, stripe_spacing=0.04)
    pts = triangulate_tracks(tracks, cap.cameras, hair=hair, n_frames=20, options=TriangulateConfig(method="robust"))
    # the detections: every true point, so the lost one in cam5 was visible and missed
    det = tracks.assign(area=50, color=[cap.stripe_colors[s][j] for s, j in zip(tracks.strand, tracks.stripe)])
    exact = exact_tracks(cap)
    det[["x", "y"]] = exact[["x", "y"]].to_numpy()
    det = det[["camera", "frame", "x", "y", "area", "color"]]
    rev = review_list(tracks, pts, cap.cameras, hair=hair, detections=det)
    assert len(review_list(tracks, pts, cap.cameras, hair=hair).query("reason == 'lost'")) == 0  # no detections
    assert list(rev.columns) == list(REVIEW)
    top = rev.head(16)
    assert set(top.camera) == {"cam2"} and set(top.strand) == {"s03", "s07"} and set(top.frame) <= set(range(12, 20))
    assert (top.reason == "reprojection").all() and top.score.min() > 3
    lost = rev[rev.reason == "lost"]
    assert len(lost) == 6 and set(lost.camera) == {"cam5"}
    # nothing else is flagged on exact data
    rest = rev[~((rev.camera == "cam2") & rev.strand.isin(["s03", "s07"])) & (rev.reason != "lost")]
    assert len(rest) == 0, rest.head()


def test_empty_tracks_give_a_typed_empty_list():
    cap = simulate(SynthOptions(frames=2, size=(320, 180), cameras=2, seed=1))
    out = review_list(pd.DataFrame(columns=["camera", "frame", "strand", "stripe", "x", "y", "status"]),
                      pd.DataFrame(), cap.cameras,
                      hair=HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors))
    assert len(out) == 0 and list(out.columns) == list(REVIEW)


def test_the_list_in_blocks_is_the_whole_takes_list():
    """Blocks of 1 and 3 frames (every boundary inside a track) rank the same rows with the same scores."""
    from hairlab.review import HALO, review_blocks

    cap = simulate(SynthOptions(frames=12, size=(640, 360), cameras=4, seed=5))
    tracks = exact_tracks(cap)
    rng = np.random.default_rng(0)
    tracks[["x", "y"]] += rng.normal(0, 0.8, (len(tracks), 2))
    swap = (tracks.camera == "cam1") & (tracks.strand == "s02") & (tracks.frame >= 5)
    tracks.loc[swap, "x"] += 25.0  # a jump at frame 5, inside a block of 3 and at the start of one of 1
    hair = HairConfig(strands=list(cap.strand_names), stripe_colors=cap.stripe_colors, stripe_spacing=0.04)
    pts = triangulate_tracks(tracks, cap.cameras, hair=hair, n_frames=12, options=TriangulateConfig(method="robust"))
    det = tracks.assign(area=50, color=[cap.stripe_colors[s][j] for s, j in zip(tracks.strand, tracks.stripe)])
    det = det[["camera", "frame", "x", "y", "area", "color"]]
    whole = review_list(tracks, pts, cap.cameras, hair=hair, detections=det)
    # the jump of frames 5 and 6 needs the two frames before them (the halo of a block starting there)
    assert len(whole) > 10 and (whole[whole.frame.isin([5, 6])].jump > 20).sum() >= 2
    for size in (1, 3):
        def blocks(size=size):
            for a in range(0, 12, size):
                b = min(a + size, 12)
                yield (a, b, tracks[(tracks.frame >= a - HALO) & (tracks.frame < b)],
                       pts[(pts.frame >= a - HALO) & (pts.frame < b)], det[(det.frame >= a) & (det.frame < b)])

        got = review_blocks(blocks, cap.cameras, hair=hair)
        pd.testing.assert_frame_equal(got.reset_index(drop=True), whole.reset_index(drop=True))
