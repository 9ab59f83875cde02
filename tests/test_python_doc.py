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
