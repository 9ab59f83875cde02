"""Shared fixtures. Tests that need the real GADGET files of ../shared/data skip, saying why,
where that folder is absent (a user's fresh clone)."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# GAEPSI_SHARED_DATA names the folder where a checkout does not sit beside it (e.g. a worktree)
SHARED_DATA = Path(os.environ.get("GAEPSI_SHARED_DATA", ROOT.parent / "shared" / "data"))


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


def fuzz_tries(n: int) -> int:
    """How many tries a fuzz test makes: n in CI, n × GAEPSI_FUZZ_SCALE under `make fuzz`."""
    return max(1, int(n * float(os.environ.get("GAEPSI_FUZZ_SCALE", "1"))))


def pytest_report_header(config):
    return [f"core library: {os.environ.get('GAEPSI_CORE', 'release')}",
            f"chromium: {shutil.which('chromium')}", f"slurmctld: {shutil.which('slurmctld')}",
            f"fuzz scale: {os.environ.get('GAEPSI_FUZZ_SCALE', '1')}"]
