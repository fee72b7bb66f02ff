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
    (lambda d: d.update(detect={"coarse_area": -1.0}), "detect.coarse_area must be >= 0"),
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
