import hashlib
import subprocess
import sys
from importlib.resources import files
from pathlib import Path

import pytest

from membank.ingest.hoi4d import definitions
from membank.ingest.hoi4d.paths import ClipId, read_clip_list

# SHA-256 of the official tables, definitions/ of github.com/leolyliu/HOI4D-Instructions at commit 15478666
# (the package ships them unchanged: membank/ingest/hoi4d/tables/README.md).
OFFICIAL_SHA256 = {
    "motion_segmentation_label.csv": "852a6b3cfd2b0241d7d69715fc1a5926c4ae1bb6dcd8c769315d7469d47af185",
    "task_definitions.csv": "8e01b3977f68306897b56f0912639119e79516ce6efcb41695edbdfa19c4f159",
}


@pytest.mark.parametrize("name", sorted(OFFICIAL_SHA256))
def test_shipped_tables_are_the_official_files(name):
    shipped = (files(definitions.TABLES_PACKAGE) / name).read_bytes()
    assert hashlib.sha256(shipped).hexdigest() == OFFICIAL_SHA256[name]


def test_categories_and_labels():
    cats = definitions.categories()
    assert sum(c.public for c in cats.values()) == 16
    assert cats["C1"].name == "ToyCar" and cats["C2"].display_name == "Mug"
    assert {cid: c.left_hand_index for cid, c in cats.items() if c.left_hand_index} == {"C8": 6, "C17": 6, "C20": 3}
    assert cats["C8"].object_indices == (1, 3, 4, 5)
    assert cats["C8"].part_label(3) == "Handle"
    assert cats["C4"].task_name("T2") == "Open and close the door"
    assert cats["C3"].task_name("T3") == ""
    assert not cats["C10"].public and cats["C10"].name == "C10"
    assert 2 not in cats["C10"].object_indices
    assert cats["C3"].articulated and cats["C2"].articulated is False
    assert definitions.category_ids_for(["mug", "Toy Car", "C13", "trashcan"]) == {"C2", "C1", "C13", "C14"}
    with pytest.raises(ValueError, match="unknown HOI4D category"):
        definitions.category_ids_for(["Spoon"])


def test_installed_package_finds_its_tables(tmp_path):
    code = "from membank.ingest.hoi4d import definitions as d; print(len(d.categories()), d.category('C20').name)"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["20", "Chair"]


def test_clip_lists_with_crlf_and_duplicates(tmp_path):
    """The official release.txt ends its lines with CRLF, and testset.txt lists some clips twice."""
    clips = ["ZY20210800001/H1/C1/N19/S100/s02/T1", "ZY20210800004/H4/C13/N62/S394/s05/T4"]
    listing = tmp_path / "testset.txt"
    listing.write_bytes("\r\n".join([clips[0], clips[1], clips[0], ""]).encode())
    assert [str(c) for c in read_clip_list(listing)] == clips


def test_clip_id_parsing(tmp_path):
    c = ClipId.parse(" ZY20210800004/H4/C13/N62/S394/s05/T4/\r")
    assert (c.camera, c.human, c.category_id, c.instance, c.room, c.layout, c.task_id) == (
        "ZY20210800004", "H4", "C13", "N62", "S394", "s05", "T4")
    assert str(c) == "ZY20210800004/H4/C13/N62/S394/s05/T4"
    with pytest.raises(ValueError, match="not a HOI4D clip id"):
        ClipId.parse("ZY20210800001/H1/C1/N19")
    bad = tmp_path / "list.txt"
    bad.write_bytes(b"ZY20210800001/H1/C1/N19/S100/s02/T1\r\nnonsense\r\n")
    with pytest.raises(ValueError, match=r"list.txt:2"):
        read_clip_list(bad)


def test_a_built_wheel_carries_the_tables(tmp_path):
    import shutil
    import zipfile

    repo = Path(__file__).resolve().parents[2]
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("membank", "pipeline"):
        shutil.copytree(repo / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(repo / name, src / name)
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-q",
                          "-w", str(tmp_path / "dist")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    wheel = next((tmp_path / "dist").glob("membank-*.whl"))
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)  # a pure-Python wheel installs by unpacking
    code = ("import membank.ingest.hoi4d.definitions as d; print(d.__file__); "
            "print(len(d.categories()), d.category('C8').left_hand_index); "
            "import pipeline.sim.catalog as c, pipeline.eval.tasks as t; print(c.__file__); "
            "print(len(c.categories()), len(t.load_tasks()))")
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60,
                         env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, run.stderr
    where, counts, sim_where, sim_counts = run.stdout.splitlines()
    assert where.startswith(str(site)) and counts == "20 6"
    # the synthetic world's tables (categories, tasks) ship as pipeline.sim.tables package data
    assert sim_where.startswith(str(site)) and sim_counts == "10 13"
