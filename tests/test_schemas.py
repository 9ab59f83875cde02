"""The schemas' enumerations (workflow/schemas/) against the code that serves them: each list a
schema allows is the list the code accepts, so that neither can grow without the other (issue 25
item 3). Where a command takes the same choice, its argparse choices are compared too."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline import kernel, raster, scene, stages
from pipeline.constants import SPECIES, TYPE_NAMES

ROOT = Path(__file__).resolve().parent.parent
CONFIG = yaml.safe_load((ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text())
SCENE = yaml.safe_load((ROOT / "workflow" / "schemas" / "scene.schema.yaml").read_text())


def _config_enum(*keys) -> list:
    node = CONFIG
    for key in keys:
        node = node["properties"][key]
    return node["enum"]


def _choices(command: str, flag: str) -> list:
    """The choices of ``pipeline COMMAND FLAG`` (its argparse parser, as cli.main builds it)."""
    parser = argparse.ArgumentParser()
    stages.command_module(command).add_arguments(parser)
    for action in parser._actions:
        if flag in action.option_strings:
            assert action.choices is not None, f"pipeline {command} {flag} takes any value"
            return list(action.choices)
    raise AssertionError(f"pipeline {command} has no {flag}")


def test_schemas_live_in_workflow_schemas():
    assert not (ROOT / "config" / "schema").exists()
    assert scene.SCHEMA == ROOT / "workflow" / "schemas" / "scene.schema.yaml"
    assert 'validate(config, "workflow/schemas/config.schema.yaml")' in (ROOT / "Snakefile").read_text()


def test_accuracy_presets_are_the_rasters():
    assert sorted(_config_enum("accuracy")) == sorted(raster.PRESETS)
    assert sorted(_choices("raster", "--accuracy")) == sorted(raster.PRESETS)
    assert CONFIG["properties"]["accuracy"]["default"] in raster.PRESETS


def test_kernel_names_are_the_cores():
    names = _config_enum("kernel")
    assert names[0] is None                      # null: the snapshot's own kernel
    assert names[1:] == list(kernel.NAMES)
    for name in kernel.NAMES:                    # each one the raster's kernel_name takes as itself
        assert kernel.kernel_name(name) == name


@pytest.mark.parametrize("keys, command, flag", [
    (("pyramid", "format"), "pyramid", "--format"),
    (("pyramid", "format"), "huge", "--format"),
    (("huge", "balance"), "huge", "--balance"),
    (("synthetic", "format"), "synth", "--format"),
    (("timemachine", "label"), "timemachine", "--label"),
])
def test_config_choices_are_the_commands(keys, command, flag):
    assert sorted(_config_enum(*keys)) == sorted(_choices(command, flag))


def test_remap_shape_kinds_are_the_remaps():
    from pipeline.remap import SHAPES
    kinds = CONFIG["properties"]["remap"]["properties"]["shape"]["properties"]["kind"]["enum"]
    assert sorted(kinds) == sorted(SHAPES)


def test_keep_kinds_are_the_intermediates():
    """config keep names the kinds that the rules make intermediate() and the budget counts."""
    from pipeline.budget import Budget
    kinds = CONFIG["properties"]["keep"]["items"]["enum"]
    rules = "".join(p.read_text() for p in (ROOT / "workflow" / "rules").glob("*.smk"))
    for kind in kinds:
        assert f'"{kind}")' in rules, f"no intermediate(..., {kind!r}) in workflow/rules"
    sizes = Budget(64, 64, 2, 1, 0, particles=10).disk()
    assert set(kinds) <= set(sizes)


# --- scenes ------------------------------------------------------------------------------------

def _layer_schema():
    return SCENE["properties"]["layers"]["items"]


def _sph_props():
    return next(b["then"]["properties"] for b in _layer_schema()["allOf"]
                if b["if"]["properties"]["kind"]["const"] == "sph")


def _load(layer: dict):
    return scene.from_dict({"name": "t", "layers": [layer]})


def test_species_are_the_codes():
    """The schema takes a name (its pattern) or {type: N}; every name the code knows loads as its
    type, a name it does not know is refused, and {type: N} loads as N."""
    import re
    name_schema, type_schema = _layer_schema()["properties"]["species"]["anyOf"]
    for name, ptype in {**SPECIES, **TYPE_NAMES}.items():
        assert re.fullmatch(name_schema["pattern"], name)
        assert _load({"name": "a", "kind": "points", "species": name}).layers[0].species == ptype
    top = type_schema["properties"]["type"]["maximum"]
    assert _load({"name": "a", "kind": "points", "species": {"type": top}}).layers[0].species == top
    with pytest.raises(Exception, match="species"):
        _load({"name": "a", "kind": "points", "species": "neutrinos_of_mars"})


def test_layer_kinds_each_load():
    kinds = _layer_schema()["properties"]["kind"]["enum"]
    assert sorted(kinds) == sorted(b["if"]["properties"]["kind"]["const"] for b in _layer_schema()["allOf"])
    for kind in kinds:
        assert _load({"name": "a", "kind": kind, "species": "gas"}).layers[0].kind == kind
    with pytest.raises(Exception, match="kind"):
        _load({"name": "a", "kind": "voxels", "species": "gas"})


def test_sph_fields_are_fields_the_readers_know():
    """Every field a scene may name is a block the readers read, a derived field, or density."""
    from pipeline.snapshot.blocks import BY_NAME
    from pipeline.synthetic import DERIVED
    known = set(BY_NAME) | set(DERIVED) | {scene.DENSITY, "Temperature"}
    fields = _sph_props()["field"]["enum"]
    assert set(fields) <= known, sorted(set(fields) - known)
    assert scene.DENSITY in fields


def test_limit_methods_and_modes_each_give_limits():
    """Each limits method and each mode of the schema loads and gives finite limits in colormap."""
    from pipeline.limits import compute_limits
    rng = np.random.default_rng(1)
    mass = rng.uniform(1, 10, (8, 8))
    means = {}
    methods = _sph_props()["limits"]["$ref"]
    assert methods == "#/$defs/limits"
    for method in SCENE["$defs"]["limits"]["properties"]["method"]["enum"]:
        for mode in _sph_props()["mode"]["enum"]:
            spec = {"name": "a", "kind": "sph", "species": "gas", "mode": mode,
                    "limits": {"method": method}}
            if method == "fixed":
                spec["limits"] |= {"vmin": 0.5, "vmax": 5.0}
                if mode == "intensity":
                    spec["intensity"] = {"mmin": 1.0, "mmax": 9.0}
            layer = _load(spec).layers[0]
            assert (layer.limits.method, layer.mode) == (method, mode)
            lim = compute_limits(layer, mass, means)
            assert 0 < lim["vmin"] < lim["vmax"] < np.inf, (method, mode, lim)


def test_circle_radius_rules_each_load():
    for by in _layer_schema()["allOf"][2]["then"]["properties"]["radius"]["properties"]["by"]["enum"]:
        assert _load({"name": "a", "kind": "circles", "species": "bh", "radius": {"by": by}}).layers[0].radius_by == by


def test_colour_maps_are_the_codes_not_the_schemas():
    """Colour map names are checked by the code (matplotlib's, gaepsi_gas): the schema takes any
    string, so the list lives in one place."""
    from pipeline.colortable import table
    cmap = SCENE["$defs"]["colormap"]["oneOf"][0]
    assert cmap == {"type": "string"}
    table("gaepsi_gas", where="t")
    with pytest.raises(Exception, match="colormap"):
        _load({"name": "a", "kind": "sph", "species": "gas", "colormap": "no_such_map"})
