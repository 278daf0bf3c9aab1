import pytest
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from membank import curate
from membank.bank import Bank
from membank.cli import app

runner = CliRunner()


def _run(*args: str, code: int = 0):
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == code, result.output
    return result.output


def _ids(bank: Bank) -> list[str]:
    return sorted(bank.read_triplets(["triplet_id"]).column("triplet_id").to_pylist())


def test_flag_unflag_log_round_trip(small_bank):
    ids = _ids(small_bank)
    _run("curate", "flag", small_bank.root, ids[0], ids[1], "--reason", "hand hides the handle", "--author", "ana")
    _run("curate", "unflag", small_bank.root, ids[1], "--reason", "fine after all", "--author", "ana")
    out = _run("curate", "log", small_bank.root)
    actions = [line.split()[3] for line in out.splitlines()]
    assert actions == ["flag", "flag", "unflag"] and "hand hides the handle" in out
    con = small_bank.connect()
    try:
        kept = {r[0] for r in con.execute("select triplet_id from bank").fetchall()}
    finally:
        con.close()
    assert kept == set(ids) - {ids[0]}


def test_flag_by_where_and_relabel(small_bank):
    _run("curate", "flag", small_bank.root, "--where", "category = 'Kettle'", "--reason", "not our task")
    _run("curate", "relabel", small_bank.root, "--where", "category = 'Mug'", "--field", "category", "--value", "Cup")
    out = _run("curate", "stats", small_bank.root)
    assert "Cup" in out and "Kettle" not in out.split("outliers:")[0].split("event:")[0]
    assert "rejected" in out


def test_errors_are_clear(small_bank, tmp_path):
    out = _run("curate", "flag", tmp_path, "abc", "--reason", "x", code=2)
    assert "is not a bank" in out
    out = _run("curate", "flag", small_bank.root, "deadbeef", "--reason", "x", code=2)
    assert "not in bank" in out and curate.read_log(small_bank).num_rows == 0
    out = _run("view", small_bank.root, "--where", "no_such_column = 1", "--save", tmp_path / "x.rrd", code=2)
    assert "bad --where" in out


def test_dedupe_split_stats_verbs(small_bank):
    out = _run("curate", "dedupe", small_bank.root, "--dry-run")
    assert "0 duplicate group(s)" in out and "thumbnail16" in out
    out = _run("curate", "split", small_bank.root, "--by", "instance", "--ratios", "0.5,0.5", "--names", "a,b")
    assert "a: " in out and "recorded" in out
    out = _run("curate", "stats", small_bank.root, "--outlier", "tiny-crop", "--ids")
    assert out.strip() == ""
    _run("curate", "stats", small_bank.root, "--outlier", "nonsense", code=2)


def test_view_save_and_neighbours(small_bank, tmp_path):
    out = _run("view", small_bank.root, "--limit", "4", "--save", tmp_path / "v.rrd")
    assert "wrote 4 triplet(s)" in out
    paths = {c.entity_path.lstrip("/") for c in RrdReader(str(tmp_path / "v.rrd")).stream()}
    assert {"crop/image", "hand/canonical", "metadata"} <= paths
    query = _ids(small_bank)[3]
    out = _run("view", small_bank.root, "--neighbours", query, "-k", "3", "--save", tmp_path / "nb.rrd")
    assert "3 gesture neighbour(s)" in out
    paths = {c.entity_path.lstrip("/") for c in RrdReader(str(tmp_path / "nb.rrd")).stream()}
    assert {"neighbours/query/crop/image", "neighbours/3/hand/canonical"} <= paths
    _run("view", small_bank.root, "--neighbours", "nope", "--save", tmp_path / "bad.rrd", code=2)
    assert not (tmp_path / "bad.rrd").exists()


@pytest.mark.parametrize("fmt", ["robo-abc", "parquet"])
def test_export_import_verbs(small_bank, tmp_path, fmt):
    out = _run("export", fmt, small_bank.root, tmp_path / "out", "--where", "category <> 'Mug'")
    assert "wrote" in out
    if fmt == "robo-abc":
        out = _run("import", "robo-abc", tmp_path / "out", tmp_path / "back")
        assert "imported 8 triplet(s)" in out
        assert Bank.open(tmp_path / "back").manifest["counts"]["triplets"] == 8
    else:
        assert Bank.open(tmp_path / "out").manifest["counts"]["triplets"] == 8


def test_import_reports_bad_entries_and_exits_1(small_bank, tmp_path):
    _run("export", "robo-abc", small_bank.root, tmp_path / "out")
    txt = sorted((tmp_path / "out").glob("*/*.txt"))[0]
    txt.write_text("1.0;2.0\n")
    out = _run("import", "robo-abc", tmp_path / "out", tmp_path / "back", code=1)
    assert f"skipped: {txt}:1: expected 'x,y'" in out and "imported 11 triplet(s)" in out
