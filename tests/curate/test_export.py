import numpy as np
import pyarrow.parquet as pq
import pytest

from membank import curate, export, schema
from membank.bank import Bank
from membank.testing import make_bank, make_row


def _sorted_rows(table):
    cols = [c for c in schema.TRIPLET_SCHEMA.names if c != "run_id"]
    return sorted(table.select(cols).to_pylist(), key=lambda r: r["triplet_id"])


def test_robo_abc_layout_is_what_robo_abc_reads(small_bank, tmp_path):
    out = tmp_path / "memory"
    n = export.export_robo_abc(small_bank, out)
    assert n == 12
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["Bottle", "Kettle", "Mug"]
    for png in out.glob("*/*.png"):
        # Robo-ABC names the source object by the file-name prefix before the first '_'
        assert png.name.split("_")[0] == png.parent.name
        lines = png.with_suffix(".txt").read_text().splitlines()
        assert len(lines) == 5 and all(export.ROBO_ABC_LINE.match(line) for line in lines)


def test_robo_abc_export_round_trips_through_import(small_bank, tmp_path):
    ids = sorted(small_bank.read_triplets(["triplet_id"]).column("triplet_id").to_pylist())
    curate.flag(small_bank, ids[:1], reason="bad")
    curate.relabel(small_bank, ids[1:2], "category", "Toy Car")
    out = tmp_path / "memory"
    export.export_robo_abc(small_bank, out)
    assert (out / "ToyCar").is_dir()  # no space or '_' in Robo-ABC names
    result = export.import_robo_abc(out, tmp_path / "imported")
    assert (result.appended, result.skipped, result.problems) == (11, 0, [])
    imported = Bank.open(tmp_path / "imported").read_triplets()
    con = small_bank.connect()
    try:
        expected = con.sql("select * from bank").to_arrow_table()
    finally:
        con.close()
    assert _sorted_rows(imported) == _sorted_rows(schema.validate_table(expected.drop_columns(["split"])))
    # exporting the imported bank gives byte-identical files
    again = tmp_path / "memory2"
    export.export_robo_abc(Bank.open(tmp_path / "imported"), again)
    for f in out.glob("*/*"):
        assert (again / f.relative_to(out)).read_bytes() == f.read_bytes()


def test_import_keeps_edited_contact_points_and_reports_bad_entries(small_bank, tmp_path):
    out = tmp_path / "memory"
    export.export_robo_abc(small_bank, out)
    txts = sorted(out.glob("*/*.txt"))
    txts[0].write_text("10.5,20.25\n")
    txts[1].write_text("not a point\n")
    txts[2].unlink()
    result = export.import_robo_abc(out, tmp_path / "imported")
    assert result.appended == 10 and len(result.problems) == 2
    assert any(str(txts[1]) in p and "expected 'x,y'" in p for p in result.problems)
    assert any(str(txts[2]) in p and "missing" in p for p in result.problems)
    table = Bank.open(tmp_path / "imported").read_triplets()
    tid = txts[0].stem.split("_", 1)[1]
    row = [r for r in table.to_pylist() if r["triplet_id"] == tid][0]
    np.testing.assert_allclose(row["contact_points"], [[10.5, 20.25]])


def test_import_without_sidecar_is_a_clear_error(tmp_path, small_bank):
    out = tmp_path / "memory"
    export.export_robo_abc(small_bank, out)
    (out / export.ROBO_ABC_SIDECAR).unlink()
    with pytest.raises(ValueError, match="carry no hand"):
        export.import_robo_abc(out, tmp_path / "imported")
    assert not (tmp_path / "imported").exists()


def test_export_refuses_a_non_empty_folder(small_bank, tmp_path):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("keep me")
    with pytest.raises(ValueError, match="not an empty folder"):
        export.export_robo_abc(small_bank, tmp_path / "busy")
    with pytest.raises(ValueError, match="not an empty folder"):
        export.export_parquet(small_bank, tmp_path / "busy")
    assert (tmp_path / "busy" / "x").read_text() == "keep me"


def test_parquet_export_is_a_filtered_self_contained_bank(tmp_path, rng):
    import pyarrow as pa

    rows = [make_row(rng, i, category=i % 3) for i in range(9)]
    bank = make_bank(tmp_path / "bank", rows)
    ids = [r["triplet_id"] for r in rows]
    folder = bank.root.local_path() / "embeddings" / "clip-b32"
    folder.mkdir(parents=True)
    vecs = rng.normal(size=(9, 4)).astype(np.float32)
    pq.write_table(pa.table({"triplet_id": ids, "vector": pa.FixedSizeListArray.from_arrays(vecs.ravel(), 4)}),
                   folder / "part-0.parquet")
    mugs = [r["triplet_id"] for r in rows if r["category"] == "Mug"]
    curate.flag(bank, mugs[:1], reason="bad")
    curate.split(bank, by="clip", ratios=(0.5, 0.5), names=("a", "b"))
    n = export.export_parquet(bank, tmp_path / "mugs", where="category = 'Mug'")
    assert n == len(mugs) - 1
    new = Bank.open(tmp_path / "mugs")
    con_new, con_old = new.connect(), bank.connect()
    try:
        got = con_new.execute("select triplet_id, split from bank order by 1").fetchall()
        want = con_old.execute("select triplet_id, split from bank where category = 'Mug' order by 1").fetchall()
        emb = con_new.execute("select triplet_id, vector from embeddings_clip_b32 order by 1").fetchall()
    finally:
        con_new.close()
        con_old.close()
    assert got == want and all(s is not None for _, s in got)
    assert [e[0] for e in emb] == [g[0] for g in got]
    np.testing.assert_allclose(emb[0][1], vecs[ids.index(emb[0][0])])


def test_exports_stream_in_batches(small_bank, tmp_path, monkeypatch):
    monkeypatch.setattr(export, "BATCH_ROWS", 5)  # 12 rows → batches of 5, 5, 2
    assert export.export_robo_abc(small_bank, tmp_path / "abc") == 12
    assert pq.read_table(tmp_path / "abc" / export.ROBO_ABC_SIDECAR).num_rows == 12
    assert export.import_robo_abc(tmp_path / "abc", tmp_path / "back").appended == 12
    assert len(Bank.open(tmp_path / "back").shards()) == 3
    assert export.export_parquet(small_bank, tmp_path / "copy") == 12
    copy = Bank.open(tmp_path / "copy")
    assert len(copy.shards()) == 3 and copy.manifest["counts"]["triplets"] == 12
