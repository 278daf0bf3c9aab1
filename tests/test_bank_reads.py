"""What the runtime reads from a bank through :class:`membank.bank.Bank`: view columns by SQL predicate,
stored embeddings by model, and a state key that changes with shards, curation and embeddings."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from membank import curate, schema
from membank.bank import Bank, BankError
from membank.testing import make_bank, make_row


@pytest.fixture
def bank(tmp_path) -> Bank:
    rng = np.random.default_rng(11)
    return make_bank(tmp_path / "bank", [make_row(rng, i, category=i % 3) for i in range(6)])


def _ids(bank: Bank) -> list[str]:
    return sorted(bank.select(["triplet_id"]).column("triplet_id").to_pylist())


def _write_embeddings(bank: Bank, model: str, ids: list[str], dim: int = 4, part: int = 0) -> np.ndarray:
    vectors = np.arange(len(ids) * dim, dtype=np.float32).reshape(len(ids), dim)
    folder = bank.root.local_path() / "embeddings" / model
    folder.mkdir(parents=True, exist_ok=True)
    column = pa.FixedSizeListArray.from_arrays(pa.array(vectors.reshape(-1)), dim)
    pq.write_table(pa.table({"triplet_id": ids, "vector": column}), folder / f"part-{part:05d}.parquet")
    return vectors


def test_select_filters_the_curated_view(bank):
    ids = _ids(bank)
    mugs = bank.select(["triplet_id", "category"], where="category = 'Mug'")
    assert isinstance(mugs, pa.Table) and set(mugs.column("category").to_pylist()) == {"Mug"}
    assert mugs.num_rows == 2
    curate.flag(bank, [ids[0]], reason="test")
    assert ids[0] not in _ids(bank)
    everything = bank.select(["triplet_id"], curated=False).column("triplet_id").to_pylist()
    assert sorted(everything) == ids
    chosen = bank.select(["triplet_id"], ids=ids[1:3], curated=False).column("triplet_id").to_pylist()
    assert sorted(chosen) == ids[1:3]


def test_select_names_the_bank_for_a_bad_predicate(bank):
    with pytest.raises(ValueError, match=r"bank .*bank.*not a valid SQL predicate"):
        bank.select(["triplet_id"], where="no_such_column = 1")


def test_embeddings_by_model(bank):
    ids = _ids(bank)
    vectors = _write_embeddings(bank, "clip-b32", ids)
    got_ids, got = bank.embeddings("clip-b32")
    order = np.argsort(got_ids)
    assert got.dtype == np.float32 and np.array_equal(got[order], vectors)
    some, part = bank.embeddings("clip-b32", ids=ids[:2])
    assert sorted(some) == ids[:2] and part.shape == (2, 4)
    none, empty = bank.embeddings("clip-b32", ids=[])
    assert none == [] and empty.shape == (0, 0)
    with pytest.raises(BankError, match="no embeddings/dinov2"):
        bank.embeddings("dinov2")


def test_state_key_changes_with_shards_curation_and_embeddings(bank, tmp_path):
    keys = [bank.state_key()]
    assert Bank.open(bank.root).state_key() == keys[0]  # a key of the files, not of the object
    rng = np.random.default_rng(12)
    bank.append(schema.rows_to_table([make_row(rng, 99)]), run_id="more")
    keys.append(bank.state_key())
    curate.flag(bank, [_ids(bank)[0]], reason="test")
    keys.append(bank.state_key())
    _write_embeddings(bank, "offline", _ids(bank))
    keys.append(bank.state_key())
    assert len(set(keys)) == len(keys)
    (bank.root.local_path() / "runs").mkdir(exist_ok=True)
    (bank.root.local_path() / "runs" / "notes.txt").write_text("not read by any view")
    assert bank.state_key() == keys[-1]
