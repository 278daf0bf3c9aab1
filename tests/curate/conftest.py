"""Fixtures for the curation/viz/export tests: small generated banks (no ingest, no downloads)."""

import numpy as np
import pytest

from membank.bank import Bank
from membank.testing import make_bank, make_row


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


@pytest.fixture
def small_bank(tmp_path, rng) -> Bank:
    rows = [make_row(rng, i, category=i % 3) for i in range(12)]
    return make_bank(tmp_path / "bank", rows)
