"""Gesture top-5 retrieval: GestureIndex vs the numpy mat-vec floor vs DuckDB's array_cosine_similarity.

For N = 10^4, 10^5, 10^6 generated gestures (random hands of both sides, canonicalised as the bank stores
them), timed side by side in one run:

- ``index``: :meth:`pipeline.retrieval.GestureIndex.topk`, the whole query (canonicalise the query hand,
  one float32 mat-vec, argpartition, sort the K);
- ``floor``: only ``M @ q`` over the same (N, 63) float32 matrix: the memory-bandwidth floor of any exact
  search, with no top-K at all;
- ``duckdb``: ``ORDER BY array_cosine_similarity(gesture, q) DESC LIMIT 5`` over the Parquet files
  (``gesture`` is the bank's fixed_size_list<float32>[63] column, read in the bank's own layout).

Each figure is the median of ``--repeats`` queries after a warm-up. The Parquet is written in chunks of
10^5 rows so 10^6 stays memory-sane (the index matrix itself is 252 MB at 10^6). With ``--bank`` a real
bank's triplet Parquet is timed too.

On a machine whose cores are busy with other work, multi-threaded BLAS mat-vecs stall on thread
hand-offs (here 10^5 rows took 23 ms with 2 BLAS threads and 1.3 ms with one); ``OPENBLAS_NUM_THREADS=1``
gives steadier figures there. The setting in force is printed.

    python benchmarks/retrieval.py [--sizes 10000 100000 1000000] [--repeats 7] [--bank BANK]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from membank.hand import canonicalize_batch, mirror
from pipeline.retrieval import GestureIndex
from pipeline.testing.runtime_data import random_hands

CHUNK = 100_000
K = 5


def write_gestures(path: Path, n: int, seed: int = 0) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Write ``n`` gestures to Parquet in chunks; return ids, (n, 63) float32 gestures, sides."""
    schema = pa.schema(
        [("triplet_id", pa.string()), ("hand_side", pa.string()), ("gesture", pa.list_(pa.float32(), 63))]
    )
    ids, gestures, sides = [], [], []
    with pq.ParquetWriter(path, schema) as writer:
        for start in range(0, n, CHUNK):
            m = min(CHUNK, n - start)
            hands = random_hands(m, seed=seed + start)
            side = np.where(np.arange(m) % 3 == 0, "left", "right")
            hands[side == "left"] = mirror(hands[side == "left"])
            g = canonicalize_batch(hands, side).reshape(m, 63)
            chunk_ids = [f"t{start + i:08d}" for i in range(m)]
            writer.write_table(pa.table({
                "triplet_id": chunk_ids, "hand_side": side.tolist(),
                "gesture": pa.FixedSizeListArray.from_arrays(pa.array(g.reshape(-1)), 63),
            }, schema=schema))
            ids += chunk_ids
            gestures.append(g)
            sides.append(side)
    return ids, np.concatenate(gestures), np.concatenate(sides)


def median_time(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def duckdb_topk(con, parquet: str, q: np.ndarray) -> list[str]:
    sql = (
        f"SELECT triplet_id FROM read_parquet('{parquet}') "
        "ORDER BY array_cosine_similarity(gesture::FLOAT[63], ?::FLOAT[63]) DESC LIMIT 5"
    )
    return [r[0] for r in con.execute(sql, [q.tolist()]).fetchall()]


def main() -> None:
    import duckdb

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--bank", default=None, help="also time a real bank's triplets Parquet")
    args = ap.parse_args()
    query = random_hands(1, seed=12345)[0]
    con = duckdb.connect()
    import os

    blas = os.environ.get("OPENBLAS_NUM_THREADS") or os.environ.get("OMP_NUM_THREADS") or "default"
    duck_threads = con.execute("SELECT current_setting('threads')").fetchall()[0][0]
    print(f"top-{K} gesture retrieval, median of {args.repeats} queries (ms); ratios vs the numpy floor; "
          f"BLAS threads: {blas}, DuckDB threads: {duck_threads}")
    print(f"{'N':>9} {'index':>9} {'floor':>9} {'duckdb':>9} {'index/floor':>12} {'duckdb/floor':>13} "
          f"{'duckdb/index':>13} {'build s':>8} same-top5")
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.sizes:
            path = Path(tmp) / f"gestures_{n}.parquet"
            ids, gestures, sides = write_gestures(path, n)
            t0 = time.perf_counter()
            index = GestureIndex(ids, gestures, sides, mirror=True)
            build = time.perf_counter() - t0
            del gestures
            q = index.query_vector(query, "right")
            t_index = median_time(lambda: index.topk(query, "right", K), args.repeats)  # noqa: B023
            t_floor = median_time(lambda: index.vectors @ q, args.repeats)  # noqa: B023
            t_duck = median_time(lambda: duckdb_topk(con, str(path), q), args.repeats)  # noqa: B023
            same = list(index.topk(query, "right", K)[0]) == duckdb_topk(con, str(path), q)
            print(f"{n:>9} {1e3 * t_index:9.2f} {1e3 * t_floor:9.2f} {1e3 * t_duck:9.2f} "
                  f"{t_index / t_floor:12.2f} {t_duck / t_floor:13.1f} {t_duck / t_index:13.1f} {build:8.2f} {same}")
            del index
            path.unlink()
    if args.bank:
        from membank.bank import Bank

        bank = Bank.open(args.bank)
        index = GestureIndex.from_bank(bank)
        glob = str(bank.triplets_dir / "part-*.parquet")
        q = index.query_vector(query, "right")
        t_index = median_time(lambda: index.topk(query, "right", K), args.repeats)
        t_floor = median_time(lambda: index.vectors @ q, args.repeats)
        t_duck = median_time(lambda: duckdb_topk(con, glob, q), args.repeats)
        print(f"bank {args.bank} ({len(index)} gestures): index {1e3 * t_index:.2f} ms, floor {1e3 * t_floor:.2f} ms, "
              f"duckdb {1e3 * t_duck:.2f} ms")


if __name__ == "__main__":
    main()
