import json
from pathlib import Path

import pyarrow.fs as pafs
import pytest
from distributed_clips import CLIPS, RUN_ID, assert_same_bank, bank_rows, failures
from typer.testing import CliRunner

from membank.bank import Bank
from membank.cli import app
from membank.ingest import jobs
from membank.storage import Location


@pytest.fixture(params=["subtree", "fsspec-memory"])
def remote_place(request, tmp_path) -> tuple[Location, Path | None]:
    """A non-local filesystem (the object-store code paths: whole-object writes, no rename, no lock, DuckDB
    views over pyarrow datasets): a subtree of a local folder (files inspectable), or fsspec's in-memory
    filesystem, which like S3 has no real folders."""
    if request.param == "subtree":
        return Location(pafs.SubTreeFileSystem(str(tmp_path), pafs.LocalFileSystem()), "remote-bank"), tmp_path
    fsspec = pytest.importorskip("fsspec")
    memory = fsspec.filesystem("memory")
    memory.store.clear()
    return Location(pafs.PyFileSystem(pafs.FSSpecHandler(memory)), f"/bucket/{tmp_path.name}"), None


def test_bank_on_a_non_local_filesystem(reference_bank, remote_place):
    rows = Bank.open(reference_bank).read_triplets()
    where, disk = remote_place
    bank = Bank.create(where)
    assert not bank.location.is_local and isinstance(bank.root, Location)
    first = bank.append(rows.slice(0, 2), "r1")
    assert (first.appended, first.skipped) == (2, 0)
    second = bank.append(rows, "r1")
    assert (second.appended, second.skipped) == (rows.num_rows - 2, 2)

    again = Bank.open(where)
    assert again.manifest["counts"] == {"triplets": rows.num_rows, "shards": 2}
    assert again.read_triplets().sort_by("triplet_id").equals(bank_rows(reference_bank))
    con = again.connect()
    assert con.execute("select count(*), count(distinct triplet_id) from triplets").fetchall() == [
        (rows.num_rows, rows.num_rows)]
    assert con.execute("select count(*) from bank").fetchall()[0][0] == rows.num_rows
    names = sorted(x.name for x in (where / "triplets").iterdir())
    assert names == ["part-r1-00000.parquet", "part-r1-00001.parquet"]  # no temp files left behind
    if disk is not None:
        assert sorted(p.name for p in (disk / "remote-bank" / "triplets").iterdir()) == names


def test_ingest_into_a_bank_on_a_non_local_filesystem(dataset, reference_bank, remote_place):
    """Run state (config, done, failures, summary) goes through membank.storage too; resume works there."""
    from distributed_clips import ingest

    where, _ = remote_place
    summary = ingest(dataset, where, engine="local", workers=1)
    assert (summary.clips_ok, summary.clips_failed) == (len(CLIPS), 1)
    assert_same_bank(where, reference_bank)
    assert failures(where) == failures(reference_bank)
    run = where / "runs" / RUN_ID
    assert json.loads((run / jobs.SUMMARY_FILE).read_text())["clips_ok"] == len(CLIPS)
    again = ingest(dataset, where, engine="local", workers=1)
    assert again.clips_skipped == len(CLIPS) + 1 and again.triplets_added == 0


def test_cli_ray_engine_with_file_uris(ray_cluster, dataset, reference_bank, tmp_path):
    bank = tmp_path / "bank"
    args = ["ingest", "hoi4d", dataset.as_uri(), "--out", bank.as_uri(), "--engine", "ray", "--workers", "2",
            "--run-id", RUN_ID, "--no-progress"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 1, result.output  # the bad clip failed; the others landed
    assert f"{len(CLIPS)} ok, 0 without triplets, 1 failed" in result.output
    assert_same_bank(bank, reference_bank)
    summary = json.loads((bank / "runs" / RUN_ID / jobs.SUMMARY_FILE).read_text())
    assert summary["clips_failed"] == 1

    # The same command resumes: nothing is redone, nothing added. A plain path names the same bank.
    result = CliRunner().invoke(app, [*args[:4], str(bank), *args[5:]])
    assert "0 ok, 0 without triplets, 0 failed, 7 skipped" in result.output, result.output
    assert_same_bank(bank, reference_bank)
    out = CliRunner().invoke(app, ["sql", bank.as_uri(), "select count(distinct clip) from triplets", "-f", "csv"])
    assert out.exit_code == 0 and out.output.splitlines()[1] == str(len(CLIPS))


def test_cli_engine_option_errors(dataset, tmp_path):
    runner = CliRunner()
    bad = runner.invoke(app, ["ingest", "hoi4d", str(dataset), "--out", str(tmp_path / "b"), "--engine", "spark"])
    assert bad.exit_code == 2 and "--engine must be one of local, ray" in bad.output
    bad = runner.invoke(app, ["ingest", "hoi4d", str(dataset), "--out", str(tmp_path / "b"), "--address", "auto"])
    assert bad.exit_code == 2 and "--address needs --engine ray" in bad.output
    bad = runner.invoke(app, ["ingest", "hoi4d", "nosuch://x", "--out", str(tmp_path / "b")])
    assert bad.exit_code == 2 and "nosuch://x" in bad.output


def test_cli_on_an_existing_cluster(ray_cluster, dataset, reference_bank, tmp_path):
    """``--address``: a second driver process joins the session's cluster, and leaves it running."""
    import subprocess
    import sys

    address = ray_cluster.get_runtime_context().gcs_address
    bank = tmp_path / "bank"
    code = "import sys; from membank.cli import main; sys.argv = ['membank', *sys.argv[1:]]; main()"
    args = ["ingest", "hoi4d", str(dataset), "--out", str(bank), "--engine", "ray", "--address", address,
            "--run-id", RUN_ID, "--no-progress"]
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1, done.stderr[-2000:]
    assert "ray engine, 2 workers" in done.stderr and f"{len(CLIPS)} ok" in done.stdout
    assert_same_bank(bank, reference_bank)
    assert ray_cluster.cluster_resources().get("CPU") == 2  # the cluster outlives the job that joined it
