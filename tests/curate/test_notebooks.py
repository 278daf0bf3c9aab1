"""The walkthrough notebooks run clean, top to bottom (their cells assert what they show)."""

import json
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    # Both notebooks share one folder: 02 reuses the clips and bank that 01 built.
    return tmp_path_factory.mktemp("notebooks")


def _execute(name: str, workdir: Path, monkeypatch) -> nbformat.NotebookNode:
    monkeypatch.setenv("MEMBANK_NOTEBOOK_DIR", str(workdir))
    monkeypatch.setenv("MEMBANK_NOTEBOOK_CLIPS", "4")
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, timeout=240, kernel_name="python3", resources={"metadata": {"path": str(workdir)}}).execute()
    return nb


@pytest.mark.parametrize("name", ["01_build_and_inspect_bank.ipynb", "02_grasp_episode.ipynb"])
def test_notebook_is_stored_without_outputs(name):
    nb = json.loads((NOTEBOOKS / name).read_text())
    for cell in nb["cells"]:
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None


def test_notebook_01_builds_and_inspects_a_bank(workdir, monkeypatch):
    nb = _execute("01_build_and_inspect_bank.ipynb", workdir, monkeypatch)
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 2  # the distributions and the gallery
    assert (workdir / "bank.rrd").is_file()


def test_notebook_02_runs_one_decision(workdir, monkeypatch):
    nb = _execute("02_grasp_episode.ipynb", workdir, monkeypatch)
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 6  # observation, pointing, retrieval, transfer, grasp, before/after
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "outcome:" in text and "C^T =" in text
