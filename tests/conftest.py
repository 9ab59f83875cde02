"""Shared fixtures. Tests that need the real GADGET files of ../shared/data skip, saying why,
where that folder is absent (a user's fresh clone)."""
from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# GAEPSI_SHARED_DATA names the folder where a checkout does not sit beside it (e.g. a worktree)
SHARED_DATA = Path(os.environ.get("GAEPSI_SHARED_DATA", ROOT.parent / "shared" / "data"))
# A real GADGET-4 run of the shared lcdm_gas ICs (bench/gadget4/run.sh makes it, outside the
# repository): GAEPSI_SIM_RUN names its output folder (snapshot_NNN.hdf5)
SIM_RUN = Path(os.environ.get("GAEPSI_SIM_RUN", ROOT.parent / "sim" / "gadget4" / "run" / "output"))


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data with the real GADGET files (see its README)."""
    if not (SHARED_DATA / "README.md").exists():
        pytest.skip(f"{SHARED_DATA} is absent: the real GADGET test files come with the project's "
                    "shared folder, not with a clone")
    return SHARED_DATA


def sim_output(k: int) -> Path:
    """The real GADGET-4 run's output k (SIM_RUN/snapshot_kkk.hdf5), or a skip saying how to make it."""
    path = SIM_RUN / f"snapshot_{k:03d}.hdf5"
    if not path.exists():
        pytest.skip(f"{path} is absent: the GADGET-4 run of the shared ICs lives outside the "
                    "repository (bench/gadget4/run.sh GADGET4_SOURCE makes it; GAEPSI_SIM_RUN names "
                    "another output folder)")
    return path


def gadget4_output(name: str) -> Path:
    """A GADGET-4 output named as in the data README (gadget4_lcdm_gas_NNN.hdf5): the shared
    folder's copy where it has one, else output NNN of the real run (``sim_output``)."""
    if (SHARED_DATA / name).exists():
        return SHARED_DATA / name
    return sim_output(int(re.fullmatch(r"gadget4_lcdm_gas_(\d+)\.hdf5", name)[1]))


def fuzz_tries(n: int) -> int:
    """How many tries a fuzz test makes: n in CI, n × GAEPSI_FUZZ_SCALE under `make fuzz`."""
    return max(1, int(n * float(os.environ.get("GAEPSI_FUZZ_SCALE", "1"))))


def pytest_report_header(config):
    return [f"core library: {os.environ.get('GAEPSI_CORE', 'release')}",
            f"chromium: {shutil.which('chromium')}", f"slurmctld: {shutil.which('slurmctld')}",
            f"fuzz scale: {os.environ.get('GAEPSI_FUZZ_SCALE', '1')}"]
