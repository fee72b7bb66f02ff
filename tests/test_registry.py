"""The registry of stages and methods: choices, registration, the worked example of docs/extending.md."""

import re
from pathlib import Path

import pytest

from hairlab import pipeline, registry
from hairlab.config import DetectConfig, config_from_dict, export_formats
from hairlab.errors import HairlabError
from hairlab.io import read_csv, read_parquet

DOCS = Path(__file__).resolve().parent.parent / "docs"
BASE = {"capture": {"fps": 30.0, "videos": {"cam0": "v.mp4", "cam1": "w.mp4"}},
        "hair": {"strands": ["s00"], "stripe_colors": {"s00": ["red"] * 6}}}


def test_config_choices_are_the_registered_methods():
    for kind, (section, key) in registry.KINDS.items():
        if kind == "exporter":  # a list of them, checked item by item
            continue
        assert registry.choices(section, key) == registry.names(kind)
        for name in registry.names(kind):
            config_from_dict({**BASE, section: {key: name}})  # every registered name is valid
        known = ", ".join(registry.names(kind))
        with pytest.raises(HairlabError, match=f"{section}.{key} = 'magic' is not one of {known}"):
            config_from_dict({**BASE, section: {key: "magic"}})
    assert registry.names("detector") == ("default", "paper")
    assert registry.names("triangulator") == ("robust", "dlt", "parallel")


def test_export_formats_are_the_registered_exporters():
    assert export_formats() == registry.names("exporter") == ("usd", "gltf", "abc", "csv")
    assert config_from_dict({**BASE, "export": {"formats": list(export_formats())}}).export.formats == \
        ["usd", "gltf", "abc", "csv"]
    with pytest.raises(HairlabError, match="export.formats: unknown format 'fbx' \\(use usd, gltf, abc, csv\\)"):
        config_from_dict({**BASE, "export": {"formats": ["usd", "fbx"]}})
    for name in registry.names("exporter"):  # each writes a file the session names
        assert name in registry.OUTPUTS and name in registry.stage("export").writes


def test_a_registered_exporter_is_run_by_the_export_stage(ran_capture, tmp_path):
    """One registration: `[export] formats` accepts it, run_export calls it with its convention and file."""
    import shutil

    from hairlab.io import write_csv
    from hairlab.session import Session

    seen = {}

    def roots_csv(path, strands, *, roots, cards, fps, card_width, card_taper, options):
        seen.update(fps=fps, cards=cards, taper=card_taper)
        write_csv(roots, path)
        return path

    shutil.copytree(ran_capture["session"], tmp_path / "s")
    registry.register("exporter", "roots-csv", roots_csv, needs_roots=True, file="roots.csv")
    try:
        s = Session(tmp_path / "s")
        out = pipeline.run_export(s, ["roots-csv", "csv"])
        assert set(out) == {"roots-csv", "csv"} and out["roots-csv"] == s.output_dir / "roots.csv"
        assert len(read_csv(out["roots-csv"])) == len(read_parquet(s.output("roots")))
        assert seen == {"fps": s.config.capture.fps, "cards": None, "taper": s.config.strands.card_taper}
        config_from_dict({**BASE, "export": {"formats": ["roots-csv"]}})
    finally:
        registry.unregister("exporter", "roots-csv")
    with pytest.raises(ValueError, match="formats: unknown exporter 'roots-csv' \\(known: usd, gltf, abc, csv\\)"):
        pipeline.run_export(s, ["roots-csv"])


def test_every_built_in_method_loads_and_is_documented():
    for kind in registry.KINDS:
        for m in registry.methods(kind).values():
            assert callable(m.load()) and m.summary, m


def test_a_registered_method_is_a_valid_choice_until_unregistered():
    def hold(points3d, *, max_interpolated_gap, spacing):
        return points3d

    registry.register("fill", "hold-everything", hold)
    try:
        with pytest.raises(ValueError, match="registered already"):
            registry.register("fill", "hold-everything", hold)
        cfg = config_from_dict({**BASE, "triangulate": {"fill": "hold-everything"}})
        assert registry.method("fill", cfg.triangulate.fill).load() is hold
    finally:
        registry.unregister("fill", "hold-everything")
    with pytest.raises(HairlabError, match="is not one of"):
        config_from_dict({**BASE, "triangulate": {"fill": "hold-everything"}})
    with pytest.raises(ValueError, match="kind: unknown method kind 'filler'"):
        registry.register("filler", "x", hold)
    with pytest.raises(ValueError, match="method: unknown detector 'nope' \\(known: default, paper\\)"):
        registry.method("detector", "nope")


def test_stages_run_in_order_and_each_has_its_pipeline_function():
    names = [s.name for s in registry.STAGES]
    assert names == ["detect", "track", "triangulate", "strands", "agreement", "review", "export"]
    for s in registry.STAGES:
        assert callable(getattr(pipeline, f"run_{s.name}"))
        # what it reads was written by an earlier stage, or is an input of the session
        earlier = {w for t in registry.STAGES[:names.index(s.name)] for w in t.writes}
        assert set(s.reads) <= earlier | {"videos", "background", "calibration", "labels", "corrections"}, s
    with pytest.raises(ValueError, match="stage: unknown stage 'mesh'"):
        registry.stage("mesh")


def test_a_pair_triangulator_needs_two_cameras():
    one = {**BASE, "capture": {"fps": 30.0, "videos": {"cam0": "v.mp4"}}}
    with pytest.raises(HairlabError, match="triangulate.method = 'parallel' needs two cameras"):
        config_from_dict({**one, "triangulate": {"method": "parallel"}})


def test_the_worked_example_of_extending_md_runs():
    """docs/extending.md: its code blocks, in order, register a detector and detect with it."""
    text = (DOCS / "extending.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 2
    namespace: dict = {}
    try:
        for code in blocks:
            exec(compile(code, str(DOCS / "extending.md"), "exec"), namespace)  # the blocks assert what they show
        assert namespace["cfg"].detect == DetectConfig(method="hue") and namespace["share"] > 0.5
    finally:
        registry.unregister("detector", "hue")
