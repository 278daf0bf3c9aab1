"""Shared fixtures of the synthetic-world tests: one PyBullet client per test, one rendered clip set."""

from __future__ import annotations

import subprocess
import sys

import pybullet as p
import pytest


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)


def membank(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    code = "import sys; from membank.cli import main; sys.argv = ['membank', *sys.argv[1:]]; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="session")
def synth_set(tmp_path_factory):
    """Four clips at 640×360 (24 frames) rendered through the API: (root, SynthReport)."""
    from pipeline.sim.clips import synth_hoi4d

    root = tmp_path_factory.mktemp("synth")
    report = synth_hoi4d(root, 4, seed=3, size=(640, 360), frames=24)
    return root, report
