import pytest

from hairlab.config import config_from_dict, config_to_dict, load_config, save_config
from hairlab.errors import HairlabError


def minimal():
    return {
        "capture": {"fps": 29.97, "videos": {"cam0": "videos/cam0.mp4", "cam1": "videos/cam1.mp4"}},
        "hair": {"strands": ["s00", "s01"], "stripe_colors": {
            "s00": ["red", "green", "blue", "red", "green", "blue"],
            "s01": ["green", "blue", "red", "green", "blue", "red"]}},
    }


def test_defaults_follow_the_paper():
    cfg = config_from_dict(minimal())
    assert cfg.hair.stripes_per_strand == 6
    assert cfg.hair.stripe_spacing == 0.04
    assert cfg.capture.calibration == "calibration.toml"
    assert cfg.labels.first_frame == "labels/first_frame.csv"
    assert cfg.triangulate.max_interpolated_gap == 4  # "under 5 frames"
    assert cfg.cameras == ["cam0", "cam1"]


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["capture"].update(fsp=30), "unknown key 'fsp' in [capture]"),
    (lambda d: d.update(extra={}), "unknown section [extra]"),
    (lambda d: d["capture"].pop("fps"), "missing required key 'fps' in [capture]"),
    (lambda d: d["capture"].update(fps="fast"), "capture.fps must be a number"),
    (lambda d: d["hair"]["stripe_colors"].pop("s01"), "lacks strand 's01'"),
    (lambda d: d["hair"]["stripe_colors"]["s00"].__setitem__(0, "purple"), "unknown colour 'purple'"),
    (lambda d: d["hair"].update(stripes_per_strand=5), "has 6 colours, expected stripes_per_strand = 5"),
    (lambda d: d.update(track={"method": "magic"}), "track.method = 'magic' is not one of"),
    (lambda d: d.update(detect={"coarse_area": -1.0}),
     "detect.coarse_area = -1.0 is outside its valid range [0, 1e+09]"),
    (lambda d: d.update(labels={"snap_tolerance": -1.0}),
     "labels.snap_tolerance = -1.0 is outside its valid range [0, 1000] (px)"),
    (lambda d: d.update(detect={"color_distance": 0.0}),
     "detect.color_distance = 0.0 is outside its valid range (0, 100]"),
    (lambda d: d.update(detect={"morph_kernel": 0}), "detect.morph_kernel = 0 is outside its valid range [1, 51]"),
    (lambda d: d.update(strands={"nodes": 100000000}), "strands.nodes = 100000000 is outside its valid range [2, 256]"),
    (lambda d: d.update(track={"gate": float("nan")}), "track.gate = nan is outside its valid range"),
])
def test_bad_config_names_the_key(mutate, message):
    d = minimal()
    mutate(d)
    with pytest.raises(HairlabError) as e:
        config_from_dict(d, "hairlab.toml")
    assert message in str(e.value)
    assert str(e.value).startswith("hairlab.toml: ")
    assert "\n" not in str(e.value)


def test_stripe_colors_follow_the_order_of_the_strands():
    d = minimal()
    d["hair"]["stripe_colors"] = dict(reversed(list(d["hair"]["stripe_colors"].items())))
    cfg = config_from_dict(d)
    assert list(cfg.hair.stripe_colors) == cfg.hair.strands == ["s00", "s01"]


def test_round_trip(tmp_path):
    cfg = config_from_dict(minimal())
    save_config(cfg, tmp_path / "hairlab.toml")
    assert load_config(tmp_path / "hairlab.toml") == cfg
    assert config_to_dict(cfg)["hair"]["strands"] == ["s00", "s01"]


def test_corrupt_toml(tmp_path):
    p = tmp_path / "hairlab.toml"
    p.write_text("[capture\nfps = ")
    with pytest.raises(HairlabError, match="not valid TOML"):
        load_config(p)


def test_every_problem_is_listed_one_line_each():
    from hairlab.errors import HairlabErrors

    d = minimal()
    d["labels"] = {"snap_tolerance": -1.0, "snapp": 2}
    d["detect"] = {"color_distance": 0.0, "morph_kernel": "3"}
    d["strands"] = {"nodes": 100000000}
    with pytest.raises(HairlabErrors) as e:
        config_from_dict(d, "hairlab.toml")
    lines = e.value.lines
    assert len(lines) == 5 and all(ln.startswith("hairlab.toml: ") and "\n" not in ln for ln in lines)
    assert str(e.value) == lines[0]
    for key in ("'snapp'", "snap_tolerance = -1", "color_distance = 0", "morph_kernel must be", "nodes = 1"):
        assert sum(key in ln for ln in lines) == 1, key
