"""Fixtures for the curation/viz/export tests: small generated banks (no ingest, no downloads)."""

import sys
from pathlib import Path

import numpy as np
import pytest

# pytest runs in importlib mode: make this folder's helper module importable.
sys.path.insert(0, str(Path(__file__).parent))

from curate_rows import make_bank, make_row  # noqa: E402

from membank.bank import Bank  # noqa: E402


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


@pytest.fixture
def small_bank(tmp_path, rng) -> Bank:
    rows = [make_row(rng, i, category=i % 3) for i in range(12)]
    return make_bank(tmp_path / "bank", rows)
