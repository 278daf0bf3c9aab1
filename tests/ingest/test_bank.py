import datetime as dt
import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from ingest_rows import triplet_row

from membank import schema
from membank.bank import CURATION_SCHEMA, Bank, BankError


def _table(ids, **kw):
    return schema.rows_to_table([triplet_row(i, **kw) for i in ids])


def test_rows_round_trip_to_numpy():
    table = _table(range(3))
    assert table.schema.field("keypoints_3d").type == pa.list_(pa.float32(), 63)
    kp3 = schema.keypoints_3d(table)
    assert kp3.shape == (3, 21, 3)
    assert np.allclose(kp3[1], triplet_row(1)["keypoints_3d"])
    assert schema.intrinsics_matrices(table).shape == (3, 3, 3)
    assert schema.contact_points(table)[0].tolist() == [[5.0, 6.0], [7.0, 8.0]]
    assert schema.decode_image(table.column("image")[0].as_py()).shape == (16, 16, 3)
    assert schema.decode_mask(table.column("object_mask")[0].as_py()).sum() == 64


def test_triplet_id_is_stable_and_distinguishes():
    a = schema.triplet_id("hoi4d", "ZY20210800001/H1/C2/N01/S1/s01/T1", 10, "right")
    assert a == schema.triplet_id("hoi4d", "ZY20210800001/H1/C2/N01/S1/s01/T1/", 10, "right")
    assert a != schema.triplet_id("hoi4d", "ZY20210800001/H1/C2/N01/S1/s01/T1", 10, "left")
    assert a != schema.triplet_id("hoi4d", "ZY20210800001/H1/C2/N01/S1/s01/T1", 11, "right")


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda r: r.pop("gesture"), "gesture"),
        (lambda r: r.update(hand_side="both"), "hand_side"),
        (lambda r: r.update(gesture=np.zeros(63, np.float32)), "canonicalize"),
        (lambda r: r.update(keypoints_2d=np.full(42, np.nan, np.float32)), "finite"),
    ],
)
def test_validation_rejects_bad_rows(mutate, message):
    row = triplet_row(0)
    mutate(row)
    with pytest.raises(ValueError, match=message):
        schema.rows_to_table([row])


def test_create_open_errors(tmp_path):
    with pytest.raises(BankError, match="no such folder"):
        Bank.open(tmp_path / "nope")
    with pytest.raises(BankError, match="manifest.json is missing"):
        Bank.open(tmp_path)
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(BankError, match="not an empty folder"):
        Bank.create(tmp_path)
    (tmp_path / "manifest.json").write_text("{nope")
    with pytest.raises(BankError, match="not valid JSON"):
        Bank.open(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format": "other"}')
    with pytest.raises(BankError, match="not a membank manifest"):
        Bank.open(tmp_path)


def test_append_dedupes_and_keeps_history(tmp_path):
    bank = Bank.create(tmp_path / "b")
    first = bank.append(_table(range(4)), "run-1")
    assert (first.appended, first.skipped) == (4, 0)
    again = Bank.open(tmp_path / "b").append(_table(range(2, 6)), "run-2")
    assert (again.appended, again.skipped) == (2, 2)
    bank = Bank.open(tmp_path / "b")
    assert bank.manifest["counts"] == {"triplets": 6, "shards": 2}
    assert bank.manifest["sources"] == {"hoi4d": 6}
    assert [r["run_id"] for r in bank.manifest["runs"]] == ["run-1", "run-2"]
    assert bank.manifest["runs"][1]["skipped"] == 2
    ids = bank.read_triplets(["triplet_id"]).column("triplet_id").to_pylist()
    assert len(ids) == len(set(ids)) == 6
    assert bank.append(_table(range(6)), "run-3").shard is None
    assert len(bank.shards()) == 2


def test_bad_table_writes_nothing(tmp_path):
    bank = Bank.create(tmp_path / "b")
    bad = _table(range(2)).drop_columns(["gesture"])
    with pytest.raises(ValueError, match="gesture"):
        bank.append(bad, "r")
    assert bank.shards() == []
    with pytest.raises(BankError, match="run id"):
        bank.append(_table([0]), "../escape")


def test_stale_manifest_is_repaired_from_shards(tmp_path):
    bank = Bank.create(tmp_path / "b")
    bank.append(_table(range(3)), "r1")
    # A crash after the shard rename but before the manifest write: a shard the manifest does not count.
    pq.write_table(_table(range(10, 12)), bank.triplets_dir.local_path() / "part-crashed-00000.parquet")
    (bank.triplets_dir.local_path() / ".tmp-deadbeef.parquet").write_bytes(b"half a file")
    bank = Bank.open(tmp_path / "b")
    assert bank.append(_table(range(10, 14)), "r2").appended == 2
    assert bank.manifest["counts"] == {"triplets": 7, "shards": 3}
    con = bank.connect()
    assert con.execute("select count(*), count(distinct triplet_id) from triplets").fetchall() == [(7, 7)]


def test_views_on_empty_bank(tmp_path):
    con = Bank.create(tmp_path / "b").connect()
    assert con.execute("select count(*) from triplets").fetchall() == [(0,)]
    assert con.execute("select count(*) from bank").fetchall() == [(0,)]
    cols = [r[0] for r in con.execute("describe curation").fetchall()]
    assert cols == CURATION_SCHEMA.names


def _curation(rows, minute=0):
    t0 = dt.datetime(2026, 12, 1, 0, minute, tzinfo=dt.UTC)
    cols = {name: [] for name in CURATION_SCHEMA.names}
    for k, (tid, action, field, value) in enumerate(rows):
        for name, v in zip(CURATION_SCHEMA.names, (tid, action, field, value, "test", t0 + dt.timedelta(seconds=k),
                                                    "pytest"), strict=True):
            cols[name].append(v)
    return pa.table(cols, schema=CURATION_SCHEMA)


def test_bank_view_applies_flags_and_relabels(tmp_path):
    bank = Bank.create(tmp_path / "b")
    table = _table(range(4))
    bank.append(table, "r")
    ids = table.column("triplet_id").to_pylist()
    log = bank.root.local_path() / "curation"
    log.mkdir()
    pq.write_table(_curation([(ids[0], "flag", None, None), (ids[1], "flag", None, None),
                              (ids[2], "relabel", "category", "Cup")]), log / "a.parquet")
    pq.write_table(_curation([(ids[1], "unflag", None, None), (ids[2], "relabel", "category", "Bowl")], minute=1),
                   log / "b.parquet")
    pq.write_table(_curation([(None, "flag", None, None)], minute=2), log / "c.parquet")
    con = bank.connect()
    rows = dict(con.execute("select triplet_id, category from bank").fetchall())
    assert set(rows) == set(ids[1:])
    assert rows[ids[2]] == "Bowl" and rows[ids[1]] == "Mug"
    assert con.execute("select count(*) from triplets").fetchall() == [(4,)]
    assert con.execute("select count(*) from curation").fetchall() == [(6,)]


def test_embedding_views(tmp_path):
    bank = Bank.create(tmp_path / "b")
    table = _table(range(3))
    bank.append(table, "r")
    folder = bank.root.local_path() / "embeddings" / "clip-b32"
    folder.mkdir(parents=True)
    vec = pa.FixedSizeListArray.from_arrays(pa.array(np.ones(12, np.float32)), 4)
    pq.write_table(pa.table({"triplet_id": table.column("triplet_id"), "vector": vec}), folder / "part-0.parquet")
    con = bank.connect()
    got = con.execute("select count(*) from embeddings_clip_b32 e join bank b using (triplet_id)").fetchall()
    assert got == [(3,)]


def test_manifest_is_valid_json_after_each_append(tmp_path):
    bank = Bank.create(tmp_path / "b")
    for k in range(3):
        bank.append(_table([k]), f"r{k}")
        manifest = json.loads((bank.root.local_path() / "manifest.json").read_text())
        assert manifest["counts"]["triplets"] == k + 1
        assert manifest["schema_version"] == schema.SCHEMA_VERSION
