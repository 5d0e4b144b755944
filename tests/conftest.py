"""Shared test set-up: keep torch and BLAS to one thread so parallel work on 2 cores stays fair."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

FIXTURES = Path(__file__).resolve().parent / "fixtures"


@pytest.fixture(scope="session")
def navsim_micro() -> Path:
    """The navsim-micro dataset (a micro split) with the devkit's official scores."""
    return FIXTURES / "navsim-micro"
