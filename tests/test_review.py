import numpy as np
import pandas as pd

from hairlab.config import HairConfig, TriangulateConfig
from hairlab.review import review_list
from hairlab.synth import SynthOptions, simulate
from hairlab.tables import REVIEW
from hairlab.triangulate import triangulate_tracks


def _exact_tracks(cap):
    P = cap.stripe_points
    F, S, J, _ = P.shape
    rows = []
    for cam in cap.cameras.cameras:
        uv = cam.project(P.reshape(-1, 3)).reshape(F, S, J, 2)
        rows.append(pd.DataFrame({
            "camera": cam.name, "frame": np.repeat(np.arange(F), S * J),
            "strand": np.tile(np.repeat(cap.strand_names, J), F), "stripe": np.tile(np.arange(J), F * S),
            "x": uv[..., 0].ravel(), "y": uv[..., 1].ravel(), "status": "tracked"}))
    return pd.concat(rows, ignore_index=True)


def test_a_swap_in_one_camera_tops_the_list():
    cap = simulate(SynthOptions(frames=20, size=(960, 540), cameras=6, seed=4))
    tracks = _exact_tracks(cap)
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
    exact = _exact_tracks(cap)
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
