import pyarrow.fs as pafs
import pytest
from distributed_clips import BAD_CLIP, CLIPS, RUN_ID, assert_same_bank, failures

from membank.ingest import clip_task, engines, jobs
from membank.ingest.hoi4d import Hoi4dRoots
from membank.ingest.remote import RemoteRoots, discover_roots
from membank.storage import Location


def test_local_paths_and_file_uris_are_read_in_place(dataset):
    for where in (dataset, str(dataset), dataset.as_uri()):
        roots = discover_roots(where)
        assert isinstance(roots, Hoi4dRoots) and roots.rgb == (dataset,)
    with pytest.raises(FileNotFoundError, match="nothere"):
        discover_roots(dataset / "nothere")


@pytest.mark.parametrize(("engine", "workers", "storage"),
                         [("local", 2, "subtree"), ("ray", 2, "subtree"), ("local", 1, "fsspec-memory")])
def test_a_dataset_on_a_non_local_filesystem_gives_the_same_bank(engine, workers, storage, request, dataset,
                                                                 reference_bank, tmp_path):
    if engine == "ray":
        request.getfixturevalue("ray_cluster")
    # Not local filesystems: clips are listed through pyarrow.fs and fetched one by one to scratch. A subtree
    # pickles to other processes; fsspec's in-memory filesystem (no real folders, like S3) lives in this one.
    if storage == "subtree":
        remote = Location(pafs.SubTreeFileSystem(str(dataset.parent), pafs.LocalFileSystem()), dataset.name)
    else:
        memory = pytest.importorskip("fsspec").filesystem("memory")
        memory.store.clear()
        remote = Location(pafs.PyFileSystem(pafs.FSSpecHandler(memory)), "/bucket/hoi4d")
        pafs.copy_files(str(dataset), remote.path, pafs.LocalFileSystem(), remote.fs)
    roots = RemoteRoots.discover(remote)
    clips = jobs.select_clips(roots)
    assert sorted(str(c) for c in clips) == sorted([c for c, _ in CLIPS] + [BAD_CLIP])
    bank = tmp_path / "bank"
    summary = jobs.run_ingest(bank, roots, clips, clip_task.IngestOptions(run_id=RUN_ID),
                              engine=engines.make_engine(workers, engine=engine), progress=False)
    assert summary.clips_ok == len(CLIPS) and summary.io_seconds > 0
    assert_same_bank(bank, reference_bank)
    [(clip, stage, error)] = failures(bank)
    assert (clip, stage) == failures(reference_bank)[0][:2]
    assert "membank-clip-" not in error and str(remote) in error  # names the remote file, not the scratch copy


def test_scratch_copies_of_dead_workers_are_swept(tmp_path):
    import os
    import subprocess
    import sys

    from membank.ingest.remote import SCRATCH_PREFIX, sweep_orphans

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    orphan = tmp_path / f"{SCRATCH_PREFIX}{dead.stdout.strip()}-abc"
    (orphan / "ZY1").mkdir(parents=True)
    mine = tmp_path / f"{SCRATCH_PREFIX}{os.getpid()}-def"
    alive = tmp_path / f"{SCRATCH_PREFIX}1-ghi"  # pid 1 is always alive
    mine.mkdir()
    alive.mkdir()
    assert sweep_orphans(str(tmp_path)) == [orphan]
    assert not orphan.exists() and mine.exists() and alive.exists()
