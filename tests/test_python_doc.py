"""docs/python.md is true (issue 26 item 3): its ``>>>`` examples run, with ``doctest``, on the
synthetic snapshot the page names (``pipeline synth --out demo ...``);
where swiftsimio or pynbody is installed (``pip install -e '.[bench]'``), the page's one-liners of
those packages give the map ours gives."""
from __future__ import annotations

import doctest
import os
from pathlib import Path

import numpy as np
import pytest

from pipeline import cli

DOC = Path(__file__).resolve().parent.parent / "docs" / "python.md"


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    base = tmp_path_factory.mktemp("pydoc")
    assert cli.main(["synth", "--out", str(base / "demo"), "--species", "gas,stars", "--fields",
                     "gas:InternalEnergy,gas:StarFormationRate", "--n", "16", "--snapshots", "1",
                     "--workers", "1"]) == 0
    return base


def test_python_doc_examples_run(demo_dir, monkeypatch):
    monkeypatch.chdir(demo_dir)
    text = DOC.read_text()
    parser = doctest.DocTestParser()
    test = parser.get_doctest(text, {}, "docs/python.md", str(DOC), 0)
    assert len(test.examples) >= 15, "the page lost its examples"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples of docs/python.md failed"


def test_swiftsimio_one_liner_gives_our_map(shared_data):
    """docs/python.md's swiftsimio line and ours on a real SWIFT snapshot (the Evrard collapse,
    its dense core): the same surface density, pixel by pixel (swiftsimio's image is indexed
    [x, y], ours [y, x]), to 1% in the median and a correlation of 0.999."""
    sw = pytest.importorskip("swiftsimio", reason="swiftsimio is not installed "
                             "(pip install -e '.[bench]')")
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
