"""Editing the user's names and corrections one click at a time (hairlab.labels)."""

import numpy as np
import pandas as pd
import pytest

from hairlab.labels import add_correction, name_point, next_unnamed, propose_strand, snap_click, unname_point, unnamed
from hairlab.tables import CORRECTIONS, LABELS, empty

COLORS = {"s00": ["red", "green", "blue"], "s01": ["green", "red", "blue"]}


def _det(rows):
    return pd.DataFrame(rows, columns=["camera", "frame", "x", "y", "area", "color"])


def test_snap_takes_the_nearest_stripe_of_the_right_dye():
    det = _det([("c", 0, 10.0, 10.0, 50, "green"), ("c", 0, 14.0, 10.0, 50, "red"), ("c", 0, 30.0, 10.0, 50, "red")])
    assert snap_click(12.5, 10.0, det, color="red") == (14.0, 10.0, True)  # the green one is nearer, wrong dye
    assert snap_click(12.5, 10.0, det, color="green") == (10.0, 10.0, True)
    assert snap_click(60.0, 10.0, det, color="red", tolerance=12) == (60.0, 10.0, False)  # too far: kept
    assert snap_click(1.0, 2.0, det.iloc[:0], color="red") == (1.0, 2.0, False)
    with pytest.raises(ValueError, match="tolerance"):
        snap_click(0, 0, det, color="red", tolerance=-1)


def test_naming_replaces_and_lists_what_is_left():
    lab = name_point(empty(LABELS), camera="cam0", frame=0, strand="s00", stripe=1, x=1.0, y=2.0)
    lab = name_point(lab, camera="cam1", frame=0, strand="s00", stripe=1, x=5.0, y=6.0)
    lab = name_point(lab, camera="cam0", frame=0, strand="s00", stripe=1, x=3.0, y=4.0)  # moved, not doubled
    assert list(lab.columns) == list(LABELS) and len(lab) == 2
    assert lab[lab.camera == "cam0"][["x", "y"]].values.tolist() == [[3.0, 4.0]]
    assert unnamed(lab, COLORS, "cam0") == [("s00", 0), ("s00", 2), ("s01", 0), ("s01", 1), ("s01", 2)]
    assert next_unnamed(lab, COLORS, "cam0", after=("s00", 0)) == ("s00", 2)
    assert next_unnamed(lab, COLORS, "cam0", after=("s01", 2)) == ("s00", 0)  # wraps round
    lab = unname_point(lab, camera="cam0", strand="s00", stripe=1)
    assert len(lab) == 1 and len(unnamed(lab, COLORS, "cam0")) == 6
    full = empty(LABELS)
    for s, dyes in COLORS.items():
        for j in range(len(dyes)):
            full = name_point(full, camera="cam2", frame=0, strand=s, stripe=j, x=0, y=0)
    assert next_unnamed(full, COLORS, "cam2") is None and unnamed(empty(LABELS), COLORS, "x")[0] == ("s00", 0)


def test_corrections_are_kept_and_the_latest_of_one_point_wins():
    c = add_correction(empty(CORRECTIONS), camera="cam0", frame=3, strand="s00", stripe=1, x=1.0, y=2.0)
    c = add_correction(c, camera="cam1", frame=3, strand="s00", stripe=1, lost=True)
    c = add_correction(c, camera="cam0", frame=3, strand="s00", stripe=1, x=7.0, y=8.0)
    assert list(c.columns) == list(CORRECTIONS) and len(c) == 2
    assert c[c.camera == "cam0"][["x", "y"]].values.tolist() == [[7.0, 8.0]]
    lost = c[c.camera == "cam1"].iloc[0]
    assert lost.lost and np.isnan(lost.x)
    with pytest.raises(ValueError, match="needs a position"):
        add_correction(c, camera="cam0", frame=1, strand="s00", stripe=0)


# -- propose_strand: one click names a whole strand in every camera ---------------------------------------

@pytest.fixture(scope="module")
def clicked_capture(tmp_path_factory):
    """A windy 640x360 capture, frame 0 detected (no colour models yet, as when naming starts), and its truth."""
    from hairlab.detect import background_plate, detect_video
    from hairlab.session import Session
    from hairlab.synth import SynthOptions, synthesize

    out = synthesize(tmp_path_factory.mktemp("propose"), SynthOptions(frames=2, size=(640, 360), cameras=8, seed=4,
                                                                       wind=1.0), progress=False)
    s = Session(out["session"])
    cfg = s.config
    det = pd.concat([detect_video(s.video_path(c), camera=c, options=cfg.detect, stop=1,
                                  background=background_plate(s.path(cfg.capture.background[c])))
                     for c in cfg.cameras], ignore_index=True)
    truth = pd.read_parquet(out["truth"] / "points2d.parquet")
    return {"det": det, "cameras": s.calibration, "cfg": cfg, "truth": truth[truth.frame == 0]}


def _propose(cc, strand, stripe, x, y, **kw):
    cfg = cc["cfg"]
    return propose_strand(cc["det"], cc["cameras"], stripe_colors=cfg.hair.stripe_colors, strand=strand,
                          stripe=stripe, camera="cam0", x=x, y=y, spacing=cfg.hair.stripe_spacing, **kw)


def _clicks(truth, strands, seed=0):
    """A user's clicks in cam0, 2-3 px off: per strand on stripe 0, or its first stripe visible there."""
    rng = np.random.default_rng(seed)
    t = truth[(truth.camera == "cam0") & truth.in_frame & (truth.visible >= 0.5)].sort_values("stripe")
    out = []
    for s in strands:
        r = t[t.strand == s]
        if len(r):
            a, d = rng.uniform(0, 2 * np.pi), rng.uniform(2.0, 3.0)
            out.append((s, int(r.stripe.iloc[0]), float(r.x.iloc[0] + d * np.cos(a)),
                        float(r.y.iloc[0] + d * np.sin(a))))
    return out


def test_one_click_names_the_strand_in_every_camera(clicked_capture):
    cc = clicked_capture
    rows = []
    for strand, stripe, x, y in _clicks(cc["truth"], cc["cfg"].hair.strands):
        p = _propose(cc, strand, stripe, x, y)
        assert list(p.columns) == [*LABELS, "support"] and len(p) == 8 * 6
        assert p[["camera", "stripe"]].values.tolist() == sorted(p[["camera", "stripe"]].values.tolist())
        rows.append(p[~((p.camera == "cam0") & (p.stripe == stripe))])  # the click itself is the user's
    assert len(rows) >= 11
    m = pd.concat(rows).merge(cc["truth"], on=["camera", "frame", "strand", "stripe"], suffixes=("", "_t"))
    m = m[m.camera.isin(["cam0", "cam1"])]
    named = np.isfinite(m.x)
    seen = m.in_frame & (m.visible >= 0.5)
    colors = cc["cfg"].hair.stripe_colors
    # right: on the stripe, i.e. near the truth or on the detection a click at the truth snaps to
    snapped = [snap_click(r.x_t, r.y_t, cc["det"][cc["det"].camera == r.camera], color=colors[r.strand][r.stripe],
                          tolerance=4.0)[:2] for r in m.itertuples()]
    on_det = np.array([np.hypot(r.x - sx, r.y - sy) < 0.5 for r, (sx, sy) in zip(m.itertuples(), snapped)])
    right = named & ((np.hypot(m.x - m.x_t, m.y - m.y_t) < 2.0) | on_det)  # a partly hidden stripe too
    assert named.sum() > 50
    assert right.sum() / named.sum() >= 0.95  # the names proposed are right (98.6 % when written)
    assert (~named & ~seen).sum() / (~named).sum() >= 0.8  # "not visible" mostly is hidden (88 %)
    assert (~named & seen).sum() / seen.sum() <= 0.16  # most visible stripes are named (12 % missed)
    assert (m.support[named] >= 2).all()


def test_names_given_are_kept_and_other_points_names_not_proposed_again(clicked_capture):
    cc = clicked_capture
    truth = cc["truth"]
    (a, ja, xa, ya), (b, jb, xb, yb) = _clicks(truth, cc["cfg"].hair.strands)[:2]
    first = _propose(cc, a, ja, xa, ya)
    lab = first[np.isfinite(first.x)][list(LABELS)]
    # the user also named stripe 3 of strand b in cam2 (where it is visible), off its detection
    t = truth[(truth.strand == b) & (truth.stripe == 3) & (truth.camera == "cam2")].iloc[0]
    lab = name_point(lab, camera="cam2", frame=0, strand=b, stripe=3, x=t.x + 0.3, y=t.y)
    second = _propose(cc, b, jb, xb, yb, labels=lab)
    kept = second[(second.camera == "cam2") & (second.stripe == 3)]
    assert kept[["x", "y"]].values.tolist() == [[t.x + 0.3, t.y]]
    named = second[np.isfinite(second.x)]
    for cam, g in named.groupby("camera"):
        other = lab[(lab.camera == cam) & (lab.strand == a)][["x", "y"]].to_numpy()
        if len(other):
            d = np.hypot(g.x.to_numpy()[:, None] - other[None, :, 0], g.y.to_numpy()[:, None] - other[None, :, 1])
            assert d.min() > 3.0  # no detection of strand a's names proposed for b


def test_proposals_from_nothing_are_typed_and_empty(clicked_capture):
    cc = clicked_capture
    none = cc["det"].iloc[:0]
    p = _propose({**cc, "det": none}, "s00", 0, 100.0, 100.0)
    assert len(p) == 48 and p.x.isna().all() and (p.support == 0).all()
    assert p.dtypes.to_dict() == _propose(cc, "s00", 0, 100.0, 100.0).dtypes.to_dict()
    far = _propose(cc, "s00", 0, -500.0, -500.0)  # no detection within the tolerance: nothing proposed
    assert far.x.isna().all() and sorted(far.camera.unique()) == sorted(cc["cameras"].names)
    other_frame = _propose(cc, "s00", 0, 100.0, 100.0, frame=1)  # the detections are of frame 0
    assert other_frame.x.isna().all() and (other_frame.frame == 1).all()


def test_proposals_reject_bad_arguments(clicked_capture):
    cc = clicked_capture
    with pytest.raises(ValueError, match="strand"):
        _propose(cc, "nope", 0, 1.0, 1.0)
    with pytest.raises(ValueError, match="stripe"):
        _propose(cc, "s00", 6, 1.0, 1.0)
    with pytest.raises(ValueError, match="camera"):
        propose_strand(cc["det"], cc["cameras"], stripe_colors=cc["cfg"].hair.stripe_colors, strand="s00",
                       stripe=0, camera="camX", x=1.0, y=1.0, spacing=0.04)
    with pytest.raises(ValueError, match="spacing"):
        propose_strand(cc["det"], cc["cameras"], stripe_colors=cc["cfg"].hair.stripe_colors, strand="s00",
                       stripe=0, camera="cam0", x=1.0, y=1.0, spacing=0.0)
