"""``membank embed``: precomputed embeddings, resumable, read back by the bank view and the image ranker."""

import json

import numpy as np
import pyarrow as pa
import pytest
from typer.testing import CliRunner

from membank import schema
from membank.bank import Bank
from pipeline.embeddings import embed_bank
from pipeline.features.offline import OfflineBackend
from pipeline.retrieval import ImageRanker, Memory
from pipeline.testing.runtime_data import triplet_rows


@pytest.fixture(scope="module")
def rows():
    return triplet_rows(per_entry=2, size=96)


def _bank(path, rows):
    bank = Bank.create(path)
    bank.append(schema.rows_to_table(rows), run_id="fixture")
    return bank


class Counting(OfflineBackend):
    calls = 0

    def embed(self, images, masks=None):
        Counting.calls += len(images)
        return super().embed(images, masks)


def test_embed_is_resumable_and_read_back(tmp_path, rows):
    bank = _bank(tmp_path / "bank", rows[:5])
    first = embed_bank(bank.root, "offline", chunk_size=2, progress=False, embedder=Counting())
    assert (first.written, first.skipped, first.failed) == (5, 0, 0)
    parts = sorted((tmp_path / "bank" / "embeddings" / "offline").glob("part-*.parquet"))
    assert len(parts) == 3  # chunks of 2: the unit of resumption
    bank.append(schema.rows_to_table(rows[5:]), run_id="more")
    Counting.calls = 0
    second = embed_bank(bank.root, "offline", chunk_size=2, progress=False, embedder=Counting())
    assert (second.written, second.skipped) == (len(rows) - 5, 5) and Counting.calls == len(rows) - 5
    info = json.loads((tmp_path / "bank" / "embeddings" / "offline" / "info.json").read_text())
    assert info["backend"] == "offline" and info["dim"] == first.dim
    con = Bank.open(bank.root).connect()
    n, dim = con.execute("SELECT count(*), max(len(vector)) FROM embeddings_offline").fetchall()[0]
    assert (n, dim) == (len(rows), first.dim)
    # the ranker reads the stored vectors instead of embedding the sources again
    memory = Memory.from_bank(Bank.open(bank.root))
    Counting.calls = 0
    ranker = ImageRanker(Counting(), memory)
    ids, scores = ranker.rank(memory.ids[:4], schema.decode_image(rows[0]["image"]))
    assert Counting.calls == 1 and len(ids) == 4 and scores[0] >= scores[-1]
    direct = OfflineBackend().embed([schema.decode_image(rows[0]["image"])],
                                    [schema.decode_mask(rows[0]["object_mask"])])[0]
    stored = memory.embeddings([rows[0]["triplet_id"]], OfflineBackend())[0]
    np.testing.assert_allclose(stored, direct, atol=1e-6)


def test_a_bad_crop_is_logged_not_fatal(tmp_path, rows):
    table = schema.rows_to_table(rows[:3])
    images = table.column("image").to_pylist()
    images[1] = b"not a png"
    table = table.set_column(table.schema.get_field_index("image"), "image", pa.array(images, pa.binary()))
    bank = _bank(tmp_path / "bank", [])
    bank.append(table, run_id="broken")
    result = embed_bank(bank.root, "offline", progress=False)
    assert (result.written, result.failed) == (2, 1)
    log = (tmp_path / "bank" / "runs" / "embed-offline" / "failures.jsonl").read_text().splitlines()
    assert json.loads(log[0])["triplet_id"] == rows[1]["triplet_id"]


def test_cli(tmp_path, rows):
    from membank.cli import _register_plugins, app

    _register_plugins(app)
    bank = _bank(tmp_path / "bank", rows[:3])
    runner = CliRunner()
    out = runner.invoke(app, ["embed", str(bank.root), "--model", "offline"])
    assert out.exit_code == 0, out.output
    assert "3 embedded" in out.output
    again = runner.invoke(app, ["embed", str(bank.root)])
    assert "0 embedded, 3 already there" in again.output
    missing = runner.invoke(app, ["embed", str(bank.root), "--model", "clip"])
    assert missing.exit_code == 2 and "--weights" in missing.output
    clash = runner.invoke(app, ["embed", str(bank.root), "--model", "clip", "--name", "offline", "--weights", "x"])
    assert clash.exit_code == 2 and "holds 'offline' embeddings" in clash.output
    not_a_bank = runner.invoke(app, ["embed", str(tmp_path / "nope")])
    assert not_a_bank.exit_code == 2 and "not a bank" in not_a_bank.output


def test_a_memory_from_a_bank_reads_the_bank_once(tmp_path, rows, monkeypatch):
    bank = _bank(tmp_path / "bank", rows)
    embed_bank(bank.root, "offline", progress=False)
    memory = Memory.from_bank(Bank.open(bank.root), where="category = 'mug'")
    ranker = ImageRanker(OfflineBackend(), memory)
    ranker.rank(memory.ids[:1], schema.decode_image(rows[0]["image"]))  # the first use reads the embeddings

    def no_disk(*args, **kwargs):
        raise AssertionError("a decision read the bank")

    monkeypatch.setattr(Bank, "connect", no_disk)
    ids, _ = ranker.rank(memory.ids, schema.decode_image(rows[0]["image"]))
    entries = memory.entries(list(ids))
    by_id = {r["triplet_id"]: r for r in rows}
    assert {e.triplet_id for e in entries} == set(memory.ids) and {by_id[i]["category"] for i in ids} == {"mug"}
    for e in entries:
        np.testing.assert_array_equal(e.image, schema.decode_image(by_id[e.triplet_id]["image"]))
        np.testing.assert_array_equal(e.mask, schema.decode_mask(by_id[e.triplet_id]["object_mask"]))
