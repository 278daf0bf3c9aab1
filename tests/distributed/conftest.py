"""Fixtures of the distributed tests: one local Ray cluster (2 CPUs) per session, and a small generated
HOI4D dataset (written with membank's own HOI4D-layout writer) with a reference bank from the local engine."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# pytest runs in importlib mode: make this folder's helper modules importable (here and, by value, on workers).
sys.path.insert(0, str(Path(__file__).parent))

for _key, _value in {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}.items():
    os.environ.setdefault(_key, _value)


@pytest.fixture(scope="session")
def ray_cluster():
    """A local 2-CPU Ray cluster shared by every test of the session (startup is 2–4 s)."""
    ray = pytest.importorskip("ray")
    import ray_faults
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(ray_faults)  # workers cannot import the tests folder
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def dataset(tmp_path_factory) -> Path:
    from distributed_clips import write_dataset

    return write_dataset(tmp_path_factory.mktemp("hoi4d"))


@pytest.fixture(scope="session")
def reference_bank(dataset, tmp_path_factory) -> Path:
    """The bank ``--engine local`` (2 worker processes) makes of :func:`dataset`."""
    from distributed_clips import ingest

    bank = tmp_path_factory.mktemp("reference") / "bank"
    summary = ingest(dataset, bank, engine="local", workers=2)
    assert summary.clips_ok >= 5 and summary.clips_failed == 1, summary.line()
    return bank

