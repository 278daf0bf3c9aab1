"""The reads :class:`membank.bank.Bank` offers its users, so that none of them writes SQL against its views
or names its files: columns of a view by SQL predicate, stored embeddings, and a key of the bank's state.

Each function takes what the bank hands it (a DuckDB connection with the bank's views, or its location),
so this module does not depend on :mod:`membank.bank`.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import pyarrow.fs as pafs

from membank import schema
from membank.storage import Location

VIEWS = ("bank", "triplets")  # curated (flags and relabels applied), every stored row


def embeddings_view(model: str) -> str:
    """The name of the view of ``BANK/embeddings/<model>/`` (non-identifier characters → ``_``)."""
    return "embeddings_" + re.sub(r"\W", "_", model)


def select(con, columns: Sequence[str], where: str | None, ids: Sequence[str] | None, view: str) -> pa.Table:
    """``columns`` of ``view`` as Arrow, filtered by the SQL predicate ``where`` and/or to the rows whose
    ``triplet_id`` is in ``ids``. Raises ``ValueError`` for a predicate DuckDB rejects."""
    import duckdb

    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; choose one of {', '.join(VIEWS)}")
    source, params = _restricted(view, ids)
    sql = f"SELECT {', '.join(columns)} FROM {source}" + (f" WHERE ({where})" if where else "")
    try:
        return con.sql(sql, params=params).to_arrow_table()
    except duckdb.Error as exc:
        if where:
            raise ValueError(f"{where!r} is not a valid SQL predicate on the {view} view: {exc}") from exc
        raise


def embeddings(con, model: str, ids: Sequence[str] | None) -> tuple[list[str], np.ndarray]:
    """The triplet ids and ``(n, D)`` float32 vectors stored for ``model`` (only those of ``ids`` if given)."""
    source, params = _restricted(f'"{embeddings_view(model)}"', ids)
    table = con.sql(f"SELECT triplet_id, vector FROM {source}", params=params).to_arrow_table()
    if table.num_rows == 0:
        return [], np.zeros((0, 0), np.float32)
    # DuckDB may hand the column back as a variable-size list; every row has the same length.
    flat = schema.numeric_values(table.column("vector").combine_chunks().flatten())
    return table.column("triplet_id").to_pylist(), flat.astype(np.float32).reshape(table.num_rows, -1)


def _restricted(view: str, ids: Sequence[str] | None) -> tuple[str, list]:
    if ids is None:
        return view, []
    # A hash join on the id list, not a per-row list lookup: the list may hold the whole bank.
    return f"{view} SEMI JOIN (SELECT unnest(?::VARCHAR[]) AS _id) AS _ids ON {view}.triplet_id = _ids._id", [list(ids)]


def state_key(root: Location, folders: Sequence[str]) -> str:
    """A digest of every Parquet file under ``root``'s ``folders`` (name, size, modification time), from one
    listing per folder: any file added, removed or rewritten changes it, also where a bank is deleted and
    built again at the same place with the same shard names."""
    digest = hashlib.sha256(str(root).encode())
    for folder in folders:
        base = root / folder
        selector = pafs.FileSelector(base.path, allow_not_found=True, recursive=True)
        files = [i for i in root.fs.get_file_info(selector)
                 if i.type == pafs.FileType.File and i.base_name.endswith(".parquet")
                 and not i.base_name.startswith(".")]  # temp files of writes in progress
        for info in sorted(files, key=lambda i: i.path):
            digest.update(f"{folder}/{info.path[len(base.path):]}\0{info.size}\0{info.mtime_ns}\n".encode())
    return digest.hexdigest()[:16]
