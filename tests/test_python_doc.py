"""docs/python.md is true (issue 26 item 3): its ``>>>`` examples run, with ``doctest``, on the
synthetic snapshot the page names (``pipeline synth --out demo ...``); its section beside
swiftsimio and pynbody runs, with ``doctest`` too, on the real SWIFT Evrard snapshot of
../shared/data where those packages are installed (the ``[test]`` extra), and the same lines
are checked again here with their tolerances."""
from __future__ import annotations

import doctest
import os
from pathlib import Path

import numpy as np
import pytest

from pipeline import cli

DOC = Path(__file__).resolve().parent.parent / "docs" / "python.md"
BESIDE = "## Beside swiftsimio, pynbody and yt"


def run_doctest(text: str, name: str):
    parser = doctest.DocTestParser()
    test = parser.get_doctest(text, {}, name, str(DOC), 0)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    return len(test.examples), runner.summarize(verbose=False)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    base = tmp_path_factory.mktemp("pydoc")
    assert cli.main(["synth", "--out", str(base / "demo"), "--species", "gas,stars", "--fields",
                     "gas:InternalEnergy,gas:StarFormationRate", "--n", "16", "--snapshots", "1",
                     "--workers", "1"]) == 0
    return base


def test_python_doc_examples_run(demo_dir, monkeypatch):
    monkeypatch.chdir(demo_dir)
    text = DOC.read_text().split(BESIDE)[0]
    count, result = run_doctest(text, "docs/python.md")
    assert count >= 15, "the page lost its examples"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of docs/python.md failed"


def test_python_doc_beside_swiftsimio_and_pynbody_runs(shared_data, tmp_path, monkeypatch):
    """The page's section beside swiftsimio and pynbody, as a user pastes it, on the real SWIFT
    Evrard snapshot (linked into the working directory under the name the page uses)."""
    pytest.importorskip("swiftsimio", reason="swiftsimio is not installed (pip install -e '.[test]')")
    pytest.importorskip("pynbody", reason="pynbody is not installed (pip install -e '.[test]')")
    import warnings
    (tmp_path / "swift_evrard_0008.hdf5").symlink_to(shared_data / "swift_evrard_0008.hdf5")
    monkeypatch.chdir(tmp_path)
    section = DOC.read_text().split(BESIDE)[1].split("\n## ")[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        count, result = run_doctest(section, "docs/python.md (beside swiftsimio and pynbody)")
    assert count >= 12, "the section lost its examples"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed"


def test_swiftsimio_one_liner_gives_our_map(shared_data):
    """docs/python.md's swiftsimio line and ours on a real SWIFT snapshot (the Evrard collapse,
    its dense core): the same surface density, pixel by pixel (swiftsimio's image is indexed
    [x, y], ours [y, x]), to 1% in the median and a correlation of 0.999."""
    sw = pytest.importorskip("swiftsimio", reason="swiftsimio is not installed "
                             "(pip install -e '.[test]')")
    import warnings
    from swiftsimio.visualisation.projection import project_gas

    import pipeline
    path = shared_data / "swift_evrard_0008.hdf5"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = sw.load(str(path))
        L = data.metadata.boxsize
        region = [0.49 * L[0], 0.51 * L[0], 0.49 * L[1], 0.51 * L[1]]
        theirs = project_gas(data, resolution=128, project="masses", region=region,
                             parallel=False)
    ours = pipeline.project(path, field="surface_density", shape=(128, 128),
                            center=[50, 50, 50], size=[2, 2, 100])
    a = ours.map.to("g/cm**2").value
    b = theirs.to("g/cm**2").value.T
    both = (a > 0) & (b > 0)
    assert both.sum() > 0.5 * a.size
    assert np.median(a[both] / b[both]) == pytest.approx(1.0, abs=0.01)
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.999
    assert a.sum() == pytest.approx(b.sum(), rel=0.01)


def test_pynbody_one_liner_gives_our_map(shared_data):
    """docs/python.md's pynbody line and ours on the same real SWIFT snapshot (the Evrard core,
    2 × 2, 128²): pynbody images the plane around its origin, so the line centres the particles
    first; with pynbody's own smoothing (SWIFT's h, support 2h, where the file's is 1.83h) the
    maps agree pixel by pixel to a correlation of 0.9999 and 3% in the median, and ours keeps
    the snapshot's mass (pynbody's sum is within 2% of it)."""
    pynbody = pytest.importorskip("pynbody", reason="pynbody is not installed "
                                  "(pip install -e '.[test]')")
    import warnings

    import pipeline
    path = shared_data / "swift_evrard_0008.hdf5"
    ours = pipeline.project(path, field="surface_density", shape=(128, 128),
                            center=[50, 50, 50], size=[2, 2, 100])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = pynbody.load(str(path))
        s["pos"] -= [50, 50, 50]
        theirs = pynbody.plot.sph.image(s.g, qty="rho", width=2, resolution=128,
                                        units="Msol kpc^-2", log=False, noplot=True)
    a = ours.map.to("Msun/kpc**2").value
    b = np.asarray(theirs, dtype=float)
    assert a.shape == b.shape
    both = (a > 0) & (b > 0)
    assert both.sum() > 0.5 * a.size
    assert np.median(a[both] / b[both]) == pytest.approx(1.0, abs=0.03)
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] > 0.9999
    snap = pipeline.open(path)
    _, mass_unit = pipeline.project.physical_units(snap)
    total = float((snap.read(0, "Masses").astype(float).sum() * mass_unit).to("Msun").value)
    pixel = float(((ours.extent[1] - ours.extent[0]) * (ours.extent[3] - ours.extent[2])
                   / a.size).to("kpc**2").value)
    assert a.sum() * pixel == pytest.approx(total, rel=1e-3)       # the sphere is in view
    assert b.sum() * pixel == pytest.approx(total, rel=0.02)
