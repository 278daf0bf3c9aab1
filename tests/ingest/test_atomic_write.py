"""A local atomic write is never visible to a ``*.parquet`` glob (DuckDB's, or Python's) while it is written."""

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq

from membank.storage import resolve


def test_half_written_shard_is_invisible_to_parquet_globs(tmp_path):
    folder = tmp_path / "triplets"
    folder.mkdir()
    pq.write_table(pa.table({"x": [1]}), folder / "part-0.parquet")
    seen = {}

    def write(out):
        out.write(b"PAR1 half a file")  # not a readable Parquet file yet
        con = duckdb.connect()
        seen["duckdb"] = [r[0] for r in con.execute(f"select file from glob('{folder}/*.parquet')").fetchall()]
        seen["rows"] = con.execute(f"select count(*) from read_parquet('{folder}/*.parquet')").fetchall()[0][0]
        seen["python"] = sorted(p.name for p in folder.glob("*.parquet"))
        seen["all"] = sorted(p.name for p in folder.iterdir())

    resolve(folder / "part-1.parquet").write_atomic(write)
    assert [n.rsplit("/", 1)[-1] for n in seen["duckdb"]] == ["part-0.parquet"]
    assert seen["rows"] == 1 and seen["python"] == ["part-0.parquet"]
    assert len(seen["all"]) == 2 and any(n.endswith(".partial") for n in seen["all"])  # the temp file was there
    assert sorted(p.name for p in folder.iterdir()) == ["part-0.parquet", "part-1.parquet"]
