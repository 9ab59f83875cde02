"""Scenes by particle type (docs/scenes.md, "Species"): ``species: {type: N}`` or a code's own
type name, for points and SPH layers; a type without smoothing lengths gets them from its own
neighbours (as GADGET defines h for dark matter); the workflow skips optional layers as render
does."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from pipeline import plan, scene, snapshot
from pipeline.formats import image as images
from pipeline.errors import InputError
from pipeline.snapshot import derived
from test_render import pipeline


def layer(species):
    return {"name": "t", "layers": [{"name": "l", "kind": "points", "species": species}]}


@pytest.mark.parametrize("species, ptype", [({"type": 2}, 2), ({"type": 0}, 0), ("disk", 2), ("Bulge", 3),
                                            ("halo", 1), ("bndry", 5), ("DMBackground", 2), ("Neutrino", 6),
                                            ("Sink", 3), ("stars", 4), ({"type": 63}, 63)])
def test_species_by_type_number_or_the_codes_names(species, ptype):
    assert scene.from_dict(layer(species), "s.yaml").layers[0].species == ptype


@pytest.mark.parametrize("species, match", [("photons", r"s\.yaml: layers\[0\]\.species: unknown species"),
                                            ({"type": 64}, r"layers\[0\]\.species"),
                                            ({"type": -1}, r"layers\[0\]\.species"),
                                            ({"kind": 2}, r"layers\[0\]\.species")])
def test_unknown_species_named_by_key(species, match):
    with pytest.raises(InputError, match=match):
        scene.from_dict(layer(species), "s.yaml")


@pytest.fixture(scope="module")
def auriga(shared_data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield snapshot.open(shared_data / "arepo_auriga_cosmo.hdf5")


def test_types_without_h_get_it_from_their_neighbours(auriga):
    """The auriga piece's coarse dark matter (types 2 and 3) stores no h: the reader derives it
    from each type's own neighbours, GADGET's definition (4π/3) h³ ρ = N_ngb m."""
    for t in (2, 3):
        assert "SmoothingLength" not in auriga.readers[0].describe(t)
        assert "SmoothingLength" in auriga.fields(t)
        box = auriga.header["BoxSize"]
        expected = derived.smoothing_length(auriga.read(t, "Coordinates"), auriga.read(t, "Masses"), box)
        assert np.array_equal(auriga.read(t, "SmoothingLength"), expected)


def test_render_types_2_and_3_as_sph_and_points(shared_data, tmp_path):
    """An SPH map of type 2 and points of type 3 render: the map holds the mass of type 2."""
    path = tmp_path / "types.yaml"
    path.write_text("name: types\nlayers:\n"
                    "  - {name: coarse, kind: sph, species: {type: 2}, field: density}\n"
                    "  - {name: coarser, kind: points, species: bulge, color: white}\n")
    out = tmp_path / "types.png"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert pipeline("render", shared_data / "arepo_auriga_cosmo.hdf5", "--scene", path, "--shape", "96x96",
                        "--quiet", "--out", out) == 0
    img = images.read_image(out)
    assert img.shape == (96, 96, 3) and (img.max(axis=2) > 0).mean() > 0.2
    assert (img == 255).all(axis=2).sum() > 0           # white points of type 3 over the map


def test_workflow_plan_skips_optional_layers_as_render_does(shared_data, capsys):
    """massiveblack's sfr layer is optional: the plan's scene check no longer refuses a file
    without StarFormationRate (the README's scene through the workflow on SWIFT outputs)."""
    path = str(shared_data / "swift_cosmo_uniform_0119.hdf5")
    mb = scene.load("massiveblack")
    assert plan.common_box({"s": path}, mb) == 64.0
    assert "optional layer 'sfr' skipped" in capsys.readouterr().err
    required = scene.from_dict({"name": "r", "layers": [{"name": "sfr", "kind": "sph", "species": "gas",
                                                         "field": "StarFormationRate"}]}, "r.yaml")
    with pytest.raises(InputError, match="no field 'StarFormationRate'"):
        plan.common_box({"s": path}, required)
