"""The bank on disk: create/open, atomic shard appends, the manifest, and the DuckDB views.

Layout (path templates below)::

    BANK/
      manifest.json                  written last on every append: schema version, counts, run history
      triplets/part-<run>-<n>.parquet  one shard per append (temp file, fsync, rename: never half-written)
      embeddings/<model>/*.parquet   triplet_id + vector, one folder per feature model (view embeddings_<model>)
      curation/*.parquet             append-only curation log (view curation)
      runs/<run-id>/                 ingest job state (membank.ingest.jobs)

The Parquet shards are the truth; ``manifest.json`` is a summary rewritten after each shard is in place.
A crash between the two leaves a complete shard and a stale manifest, which the next append repairs
(counts are recomputed from the shards). There is one writer at a time (an advisory lock file).

A bank may live in a local folder or at any URI pyarrow's filesystem layer resolves (``file:///…``,
``s3://bucket/bank``): every file access goes through :mod:`membank.storage`. On object stores there are
no locks and no renames (an object PUT is atomic by itself), so a remote bank has a single writer, the
ingest driver. Every path a bank hands out (``bank.root``, its shards, run folders) is a
:class:`membank.storage.Location`, local or remote alike; ``Location.local_path()`` gives the ``Path`` of a
local one.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from membank import bank_reads, schema, storage
from membank.storage import Location

MANIFEST_FILE = "manifest.json"
TRIPLETS_DIR = "triplets"
SHARD_TEMPLATE = "part-{run_id}-{index:05d}.parquet"
SHARD_GLOB = "part-*.parquet"
EMBEDDINGS_DIR = "embeddings"
CURATION_DIR = "curation"
RUNS_DIR = "runs"
LOCK_FILE = ".lock"
BANK_FORMAT = "membank"

CURATION_SCHEMA = pa.schema(
    [
        pa.field("triplet_id", pa.string()),
        pa.field("action", pa.string()),
        pa.field("field", pa.string()),
        pa.field("value", pa.string()),
        pa.field("reason", pa.string()),
        pa.field("time", pa.timestamp("us", tz="UTC")),
        pa.field("author", pa.string()),
    ]
)

_SAFE_RUN_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


class BankError(ValueError):
    """A path that is not a bank, or a bank that cannot be written as asked."""


@dataclass(frozen=True)
class AppendResult:
    """What one :meth:`Bank.append` did."""

    appended: int
    skipped: int
    shard: Location | None


class Bank:
    """An affordance memory bank folder. Use :meth:`create` or :meth:`open`."""

    def __init__(self, root: str | os.PathLike | Location, manifest: dict) -> None:
        self.location = storage.resolve(root)
        self.manifest = manifest
        self._ids: set[str] = set()
        self._read_shards: set[str] = set()  # shard names whose ids are in _ids (shards never change)

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(cls, path: str | os.PathLike, exist_ok: bool = False) -> Bank:
        """Create an empty bank at ``path`` (an empty or missing folder, or a URI); ``exist_ok`` opens an
        existing bank."""
        root = _resolve(path)
        if (root / MANIFEST_FILE).exists():
            if exist_ok:
                return cls.open(root)
            raise BankError(f"{root} is already a bank")
        if root.exists() and (not root.is_dir() or root.iterdir()):
            raise BankError(f"{root} exists and is not an empty folder; refusing to create a bank there")
        (root / TRIPLETS_DIR).mkdir()
        now = _now()
        manifest = {
            "format": BANK_FORMAT,
            "schema_version": schema.SCHEMA_VERSION,
            "created": now,
            "updated": now,
            "counts": {"triplets": 0, "shards": 0},
            "sources": {},
            "runs": [],
        }
        _write_json_atomic(root / MANIFEST_FILE, manifest)
        return cls(root, manifest)

    @classmethod
    def open(cls, path: str | os.PathLike) -> Bank:
        """Open an existing bank (a folder or a URI), or raise :class:`BankError` naming what is wrong."""
        root = _resolve(path)
        manifest_path = root / MANIFEST_FILE
        if not manifest_path.is_file():
            if not root.is_dir():
                raise BankError(f"{root} is not a bank: no such folder")
            raise BankError(f"{root} is not a bank: {MANIFEST_FILE} is missing")
        try:
            manifest = json.loads(manifest_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BankError(f"{manifest_path} is not valid JSON: {exc}") from exc
        if not isinstance(manifest, dict) or manifest.get("format") != BANK_FORMAT:
            raise BankError(f"{manifest_path} is not a membank manifest (format != '{BANK_FORMAT}')")
        major = str(manifest.get("schema_version", "")).split(".")[0]
        if major != schema.SCHEMA_VERSION.split(".")[0]:
            raise BankError(
                f"{root} has schema version {manifest.get('schema_version')}, this membank reads "
                f"{schema.SCHEMA_VERSION}"
            )
        return cls(root, manifest)

    # ------------------------------------------------------------------ paths
    @property
    def root(self) -> Location:
        """The bank's folder (the same as ``location``)."""
        return self.location

    @property
    def triplets_dir(self) -> Location:
        return self.location / TRIPLETS_DIR

    @property
    def runs_dir(self) -> Location:
        return self.location / RUNS_DIR

    def shards(self) -> list[Location]:
        """Committed triplet shards, sorted by name (temp files never match)."""
        return self._shard_locations()

    def run_dir(self, run_id: str) -> Location:
        """``BANK/runs/<run_id>/`` (created)."""
        _check_run_id(run_id)
        loc = self.location / RUNS_DIR / run_id
        loc.mkdir()
        return loc

    def _shard_locations(self) -> list[Location]:
        return (self.location / TRIPLETS_DIR).glob(SHARD_GLOB)

    # ------------------------------------------------------------------ writing
    def triplet_ids(self) -> set[str]:
        """Every triplet_id in the bank. Shards are immutable, so only shards not seen before are read
        (another writer's new shards included)."""
        for shard in self._shard_locations():
            if shard.name not in self._read_shards:
                self._ids.update(_read_parquet(shard, columns=["triplet_id"]).column("triplet_id").to_pylist())
                self._read_shards.add(shard.name)
        return self._ids

    def append(self, table: pa.Table, run_id: str) -> AppendResult:
        """Append the rows of ``table`` whose triplet_id is new, as one atomic shard, then update the manifest.

        ``table`` is validated against :data:`membank.schema.TRIPLET_SCHEMA` first (``ValueError`` names
        the problem; nothing is written then). Rows already in the bank are skipped, so re-running the
        same clips adds nothing.
        """
        _check_run_id(run_id)
        table = schema.validate_table(table)
        with self._locked():
            existing = self.triplet_ids()
            ids = table.column("triplet_id").to_pylist()
            keep = [tid not in existing for tid in ids]
            new = table.filter(pa.array(keep, pa.bool_())) if not all(keep) else table
            skipped = table.num_rows - new.num_rows
            shard = None
            if new.num_rows:
                shard = self._write_shard(new, run_id)
                existing.update(new.column("triplet_id").to_pylist())
                self._read_shards.add(shard.name)
            self._record(run_id, appended=new, skipped=skipped, shard=shard)
        return AppendResult(new.num_rows, skipped, shard)

    def record_run(self, run_id: str, **info: object) -> None:
        """Merge ``info`` (JSON-able) into the manifest's history entry of ``run_id`` and rewrite the manifest."""
        _check_run_id(run_id)
        with self._locked():
            self._record(run_id, info=info)

    def _write_shard(self, table: pa.Table, run_id: str) -> Location:
        folder = self.location / TRIPLETS_DIR
        folder.mkdir()
        taken = {s.name for s in folder.iterdir()}  # one listing, not one request per candidate name
        index = 0
        while SHARD_TEMPLATE.format(run_id=run_id, index=index) in taken:
            index += 1
        final = folder / SHARD_TEMPLATE.format(run_id=run_id, index=index)
        # temp file + fsync + rename locally; one whole-object PUT on object stores (membank.storage)
        final.write_atomic(lambda out: pq.write_table(table, out, compression="zstd"))
        return final

    def _record(
        self, run_id: str, appended: pa.Table | None = None, skipped: int = 0, shard: Location | None = None,
        info: dict | None = None,
    ) -> None:
        manifest = self._reread_manifest()
        runs = manifest.setdefault("runs", [])
        entry = next((r for r in runs if r.get("run_id") == run_id), None)
        if entry is None:
            entry = {"run_id": run_id, "started": _now(), "appended": 0, "skipped": 0, "shards": []}
            runs.append(entry)
        n_new = appended.num_rows if appended is not None else 0
        entry["appended"] = int(entry.get("appended", 0)) + n_new
        entry["skipped"] = int(entry.get("skipped", 0)) + skipped
        if shard is not None:
            entry.setdefault("shards", []).append(shard.name)
        entry["updated"] = _now()
        entry.update(info or {})
        counts = manifest.get("counts", {})
        n_shards = len(self.shards())
        if counts.get("shards", -1) + (shard is not None) == n_shards and appended is not None:
            # The manifest was current before this shard: count the new rows only.
            sources = dict(manifest.get("sources", {}))
            for value, n in zip(*_value_counts(appended.column("source")), strict=True):
                sources[value] = sources.get(value, 0) + n
            counts = {"triplets": int(counts.get("triplets", 0)) + n_new, "shards": n_shards}
        elif counts.get("shards", -1) == n_shards:
            sources = dict(manifest.get("sources", {}))
        else:
            # A crash left a shard the manifest never heard of: recount from the shards, the truth.
            counts, sources = self._count()
        manifest["counts"] = counts
        manifest["sources"] = sources
        manifest["updated"] = _now()
        _write_json_atomic(self.location / MANIFEST_FILE, manifest)
        self.manifest = manifest

    def _reread_manifest(self) -> dict:
        try:
            return json.loads((self.location / MANIFEST_FILE).read_text())
        except (OSError, json.JSONDecodeError):
            return dict(self.manifest)

    def _count(self) -> tuple[dict, dict]:
        shards = self._shard_locations()
        sources: dict[str, int] = {}
        total = 0
        for shard in shards:
            col = _read_parquet(shard, columns=["source"]).column("source")
            total += len(col)
            for value, n in zip(*_value_counts(col), strict=True):
                sources[value] = sources.get(value, 0) + n
        return {"triplets": total, "shards": len(shards)}, sources

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        with (self.location / LOCK_FILE).lock():
            yield

    # ------------------------------------------------------------------ reading
    def read_triplets(self, columns: list[str] | None = None) -> pa.Table:
        """All triplet rows (no curation applied) as one Arrow table."""
        shards = self._shard_locations()
        if not shards:
            table = schema.empty_table()
            return table.select(columns) if columns else table
        return pa.concat_tables(
            [_read_parquet(s, columns=columns) for s in shards], promote_options="permissive"
        )

    def embedding_models(self) -> list[str]:
        """Names of the folders under ``BANK/embeddings/`` that hold at least one Parquet file."""
        base = self.location / EMBEDDINGS_DIR
        return sorted(p.name for p in base.iterdir() if p.is_dir() and p.glob("*.parquet"))

    def connect(self, database: str = ":memory:"):
        """A DuckDB connection with the views ``triplets``, ``curation``, ``bank`` and ``embeddings_<model>``.

        - ``triplets``: every stored row.
        - ``curation``: the curation log (empty, with its columns, when there is none).
        - ``bank``: triplets minus rejected (latest flag/unflag action is 'flag'), with the latest relabel
          of each field in :data:`membank.schema.RELABEL_FIELDS` applied, plus a ``split`` column (the
          latest relabel of field 'split', null when unassigned).
        - ``embeddings_<model>``: one per folder under ``BANK/embeddings/`` (non-identifier characters → ``_``).
        """
        import duckdb

        con = duckdb.connect(database)
        if self._shard_locations():
            source = _parquet_source(con, "triplets", self.location / TRIPLETS_DIR, SHARD_GLOB)
            con.execute(f"CREATE VIEW triplets AS SELECT * FROM {source}")
        else:
            con.register("_empty_triplets", schema.empty_table())
            con.execute("CREATE VIEW triplets AS SELECT * FROM _empty_triplets")
        curation_dir = self.location / CURATION_DIR
        if curation_dir.glob("*.parquet"):
            cols = ", ".join(f"CAST({f.name} AS {_duck_type(f.type)}) AS {f.name}" for f in CURATION_SCHEMA)
            source = _parquet_source(con, "curation", curation_dir, "*.parquet")
            con.execute(f"CREATE VIEW curation AS SELECT {cols} FROM {source}")
        else:
            cols = ", ".join(f"CAST(NULL AS {_duck_type(f.type)}) AS {f.name}" for f in CURATION_SCHEMA)
            con.execute(f"CREATE VIEW curation AS SELECT {cols} WHERE false")
        con.execute(BANK_VIEW_SQL)
        for model in self.embedding_models():
            name = bank_reads.embeddings_view(model)
            source = _parquet_source(con, name, self.location / EMBEDDINGS_DIR / model, "*.parquet")
            con.execute(f'CREATE VIEW "{name}" AS SELECT * FROM {source}')
        return con

    # ------------------------------------------------------------------ what the runtime reads
    def select(self, columns: Sequence[str], where: str | None = None, ids: Sequence[str] | None = None,
               curated: bool = True) -> pa.Table:
        """``columns`` of the curated ``bank`` view (``curated=False``: the ``triplets`` view, every stored row)
        as Arrow, filtered by a DuckDB SQL predicate over the view's columns and/or to the rows whose
        ``triplet_id`` is in ``ids``. Raises ``ValueError`` naming the bank for a predicate DuckDB rejects."""
        con = self.connect()
        try:
            return bank_reads.select(con, columns, where, ids, "bank" if curated else "triplets")
        except ValueError as exc:
            raise ValueError(f"bank {self.root}: {exc}") from exc
        finally:
            con.close()

    def embeddings(self, model: str, ids: Sequence[str] | None = None) -> tuple[list[str], np.ndarray]:
        """The triplet ids and ``(n, D)`` float32 vectors stored under ``BANK/embeddings/<model>/`` (only those
        of ``ids`` if given; in no particular order). Raises :class:`BankError` when there are none for it."""
        models = self.embedding_models()
        if model not in models:
            raise BankError(f"bank {self.root} has no embeddings/{model}/ (has: {', '.join(models) or 'none'})")
        con = self.connect()
        try:
            return bank_reads.embeddings(con, model, ids)
        finally:
            con.close()

    def state_key(self) -> str:
        """A short digest that changes whenever what the views read changes: a shard appended, a curation
        decision recorded, embeddings written (a key for caches of what was read from this bank)."""
        return bank_reads.state_key(self.location, (TRIPLETS_DIR, CURATION_DIR, EMBEDDINGS_DIR))

    def __repr__(self) -> str:
        return f"Bank({str(self.root)!r}, triplets={self.manifest.get('counts', {}).get('triplets')})"


def _relabel_join(field: str) -> str:
    return (
        f"LEFT JOIN (SELECT triplet_id, arg_max(value, time) AS value FROM curation "
        f"WHERE action = 'relabel' AND field = '{field}' GROUP BY triplet_id) AS r_{field} "
        f"ON r_{field}.triplet_id = t.triplet_id"
    )


BANK_VIEW_SQL = (
    "CREATE VIEW bank AS SELECT t.* REPLACE ("
    + ", ".join(f"coalesce(r_{f}.value, t.{f}) AS {f}" for f in schema.RELABEL_FIELDS)
    # 'split' is not a triplet column: curation's split assignments (relabels of field 'split') add it.
    + "), r_split.value AS split FROM triplets AS t "
    + " ".join(_relabel_join(f) for f in (*schema.RELABEL_FIELDS, "split"))
    + " WHERE t.triplet_id NOT IN (SELECT triplet_id FROM (SELECT triplet_id, arg_max(action, time) AS last "
    "FROM curation WHERE action IN ('flag', 'unflag') GROUP BY triplet_id) WHERE last = 'flag' "
    # NOT IN over a set holding NULL is never true: a stray null id must not empty the bank
    "AND triplet_id IS NOT NULL)"
)


def _duck_type(t: pa.DataType) -> str:
    if pa.types.is_timestamp(t):
        return "TIMESTAMPTZ"
    return "VARCHAR"


def _resolve(path: str | os.PathLike | Location) -> Location:
    try:
        return storage.resolve(path)
    except ValueError as exc:
        raise BankError(str(exc)) from exc


def _read_parquet(loc: Location, columns: list[str] | None = None) -> pa.Table:
    return pq.read_table(loc.path, columns=columns, filesystem=loc.fs)


def _parquet_source(con, name: str, folder: Location, pattern: str) -> str:
    """A FROM-clause source for the Parquet files ``folder/pattern``, columns unified by name.

    Local folders: DuckDB's own ``read_parquet`` glob (lazy, parallel). Other filesystems (DuckDB would
    need its httpfs extension and credentials of its own): a pyarrow dataset over the same files, read
    through pyarrow's filesystem, registered on the connection under ``_src_<name>``.
    """
    if folder.is_local:
        return f"read_parquet({_sql_str(folder.local_path() / pattern)}, union_by_name = true)"
    import pyarrow.dataset as ds

    files = [f.path for f in folder.glob(pattern)]
    unified = pa.unify_schemas([pq.read_schema(f, filesystem=folder.fs) for f in files],
                               promote_options="permissive")
    registered = "_src_" + re.sub(r"\W", "_", name)
    con.register(registered, ds.dataset(files, schema=unified, filesystem=folder.fs, format="parquet"))
    return f'"{registered}"'


def _sql_str(path: Path | str) -> str:
    return "'" + str(path).replace("'", "''") + "'"


def _value_counts(col: pa.ChunkedArray) -> tuple[list, list]:
    vc = col.value_counts()
    return [str(v) for v in vc.field("values").to_pylist()], vc.field("counts").to_pylist()


def _check_run_id(run_id: str) -> None:
    if not isinstance(run_id, str) or not _SAFE_RUN_ID.match(run_id):
        raise BankError(f"run id must be letters, digits, '.', '_' or '-' (got {run_id!r})")


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def _write_json_atomic(loc: Location, obj: object) -> None:
    loc.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")
