"""A tiny bank built the real way (synthetic clips → ``membank ingest hoi4d``), once per test session."""

import subprocess
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_bank(tmp_path_factory) -> Path:
    pytest.importorskip("pybullet")
    from pipeline.sim.clips import synth_hoi4d

    root = tmp_path_factory.mktemp("episodes")
    report = synth_hoi4d(root / "hoi4d", clips=4, seed=1, size=(320, 180), frames=16, categories=["mug", "hammer"])
    assert report.written, report
    membank = Path(sys.executable).with_name("membank")
    subprocess.run([str(membank), "ingest", "hoi4d", str(root / "hoi4d"), "--out", str(root / "bank"),
                    "--workers", "1", "--no-progress"], check=True, capture_output=True)
    return root / "bank"
