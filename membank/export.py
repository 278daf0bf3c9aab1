"""Exports of the curated ``bank`` view: Robo-ABC's memory layout (and its import back), and a filtered bank.

Robo-ABC layout (what its evaluation code reads, see ``Correspondence/eval.py``)::

    OUT/<Category>/<Category>_<triplet_id>.png    the object crop
    OUT/<Category>/<Category>_<triplet_id>.txt    contact points, one ``x,y`` pair per line (crop pixels)
    OUT/membank_triplets.parquet                  sidecar: every other column, keyed by ``robo_abc_file``

Robo-ABC takes the object name from the file-name prefix before the first '_', so category names are
written without '_' (or any other character outside ``[A-Za-z0-9-]``). Robo-ABC memories carry no hand,
which a triplet needs; the sidecar keeps it, so ``import_robo_abc`` rebuilds the triplets exactly, while
the image and the contact points are read back from the .png/.txt files (edits made there are kept).
"""

from __future__ import annotations

import datetime as dt
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from membank import schema
from membank.bank import EMBEDDINGS_DIR, Bank, BankError

ROBO_ABC_IMAGE = "{folder}/{name}.png"
ROBO_ABC_POINTS = "{folder}/{name}.txt"
ROBO_ABC_SIDECAR = "membank_triplets.parquet"
ROBO_ABC_KEY = "robo_abc_file"
UNKNOWN_CATEGORY = "Unknown"
# Robo-ABC's reader keeps the lines matching this (one "x,y" pair each).
ROBO_ABC_LINE = re.compile(r"^\d+.\d+,.*\d+.\d+$")

_SIDECAR_DROPS = ("image", "contact_points", "image_width", "image_height", "split")


def robo_abc_name(category: str | None) -> str:
    """Category → folder name and file prefix: only ``[A-Za-z0-9-]`` (Robo-ABC splits names on '_')."""
    cleaned = re.sub(r"[^A-Za-z0-9-]+", "", (category or "").replace(" ", ""))
    return cleaned or UNKNOWN_CATEGORY


def format_points(points: np.ndarray) -> str:
    """``(k, 2)`` float32 (u, v) → ``x,y`` lines; the shortest decimals that give the same float32 back."""
    lines = []
    for u, v in np.asarray(points, np.float32).reshape(-1, 2):
        lines.append(
            f"{np.format_float_positional(u, unique=True, trim='0')},"
            f"{np.format_float_positional(v, unique=True, trim='0')}"
        )
    return "".join(line + "\n" for line in lines)


def parse_points(text: str, where: str = "") -> np.ndarray:
    """``x,y`` lines → ``(k, 2)`` float32. Blank lines are skipped; anything else unparsable is an error."""
    pts = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        parts = line.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            pts.append((float(parts[0]), float(parts[1])))
        except ValueError:
            raise ValueError(f"{where}:{n}: expected 'x,y', got {line!r}") from None
    return np.asarray(pts, np.float32).reshape(-1, 2)


def _ensure_empty(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out} exists and is not an empty folder; refusing to write into it")
    out.mkdir(parents=True, exist_ok=True)


# Rows per batch when streaming the bank view out (crops make rows ~100 KB each).
BATCH_ROWS = 256


@contextmanager
def _bank_reader(bank: Bank, where: str | None) -> Iterator[pa.RecordBatchReader]:
    """A reader over the ``bank`` view's rows (``where`` filters), ``BATCH_ROWS`` at a time, by triplet id.
    A bad ``where`` is a ``ValueError`` here, before anything is written."""
    con = bank.connect()
    try:
        sql = "select * from bank" + (f" where {where}" if where else "") + " order by triplet_id"
        try:
            reader = con.sql(sql).to_arrow_reader(BATCH_ROWS)
        except Exception as exc:  # duckdb's parser/binder errors: a bad --where
            raise ValueError(f"bad --where for bank {bank.root}: {exc}") from exc
        yield reader
    finally:
        con.close()


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def export_robo_abc(bank: Bank, out: str | os.PathLike, where: str | None = None) -> int:
    """Write the ``bank`` view's rows (``where`` filters) in Robo-ABC's memory layout; returns the count."""
    out = Path(out)
    with _bank_reader(bank, where) as reader:
        _ensure_empty(out)
        drops = [c for c in _SIDECAR_DROPS if c in reader.schema.names]
        sidecar_schema = pa.schema([f for f in reader.schema if f.name not in drops]).append(
            pa.field(ROBO_ABC_KEY, pa.string())
        )
        tmp = out / f".{ROBO_ABC_SIDECAR}.tmp"
        n = 0
        with pq.ParquetWriter(tmp, sidecar_schema, compression="zstd") as sidecar:
            for batch in reader:
                table = pa.Table.from_batches([batch])
                keys = []
                points = schema.contact_points(table)
                columns = (table.column(c).to_pylist() for c in ("triplet_id", "category", "image"))
                for i, (tid, category, image) in enumerate(zip(*columns, strict=True)):
                    folder = robo_abc_name(category)
                    name = f"{folder}_{tid}"
                    (out / folder).mkdir(exist_ok=True)
                    _write_atomic(out / ROBO_ABC_IMAGE.format(folder=folder, name=name), image)
                    _write_atomic(out / ROBO_ABC_POINTS.format(folder=folder, name=name),
                                  format_points(points[i]).encode())
                    keys.append(f"{folder}/{name}")
                rows = table.drop_columns(drops).append_column(ROBO_ABC_KEY, pa.array(keys, pa.string()))
                sidecar.write_table(rows.cast(sidecar_schema))
                n += table.num_rows
    os.replace(tmp, out / ROBO_ABC_SIDECAR)
    return n


@dataclass
class ImportResult:
    appended: int
    skipped: int
    problems: list[str] = field(default_factory=list)


@dataclass
class RoboAbcFolder:
    """A Robo-ABC memory folder with its sidecar, checked: entry keys ('<Category>/<name>') and the
    sidecar's rows (no images: small) by key."""

    root: Path
    entries: list[str]
    meta: dict[str, dict]

    @classmethod
    def open(cls, folder: str | os.PathLike) -> RoboAbcFolder:
        """Check the folder and read its sidecar; ``ValueError`` naming what is wrong."""
        root = Path(folder)
        if not root.is_dir():
            raise ValueError(f"{root} is not a folder")
        entries = sorted(p.relative_to(root).with_suffix("").as_posix() for p in root.glob("*/*.png"))
        if not entries:
            raise ValueError(f"{root} holds no <category>/<name>.png entries: not a Robo-ABC memory folder")
        sidecar_path = root / ROBO_ABC_SIDECAR
        if not sidecar_path.is_file():
            raise ValueError(
                f"{root} has no {ROBO_ABC_SIDECAR}: Robo-ABC memories carry no hand, and a triplet needs one "
                "(grasp gesture); only folders written by `membank export robo-abc` can be imported"
            )
        try:
            sidecar = pq.read_table(sidecar_path)
        except (pa.ArrowInvalid, OSError) as exc:
            raise ValueError(f"{sidecar_path} is not a readable Parquet file: {exc}") from exc
        if ROBO_ABC_KEY not in sidecar.column_names:
            raise ValueError(f"{sidecar_path} has no '{ROBO_ABC_KEY}' column")
        keys = sidecar.column(ROBO_ABC_KEY).to_pylist()
        return cls(root, entries, dict(zip(keys, sidecar.drop_columns([ROBO_ABC_KEY]).to_pylist(), strict=True)))

    def batches(self, problems: list[str], batch_rows: int | None = None) -> Iterator[pa.Table]:
        """Triplet tables of up to ``batch_rows`` (default :data:`BATCH_ROWS`) rebuilt entries.

        Entries that cannot be rebuilt are appended to ``problems`` (file and reason each) and skipped; they
        never stop the others.
        """
        size = batch_rows or BATCH_ROWS
        rows = []
        for key in self.entries:
            png, txt = self.root / f"{key}.png", self.root / f"{key}.txt"
            if key not in self.meta:
                problems.append(f"{png}: not in {ROBO_ABC_SIDECAR} (no hand for it)")
                continue
            try:
                rows.append(_entry_row(png, txt, self.meta[key]))
            except ValueError as exc:
                problems.append(str(exc))
                continue
            if len(rows) == size:
                yield schema.rows_to_table(rows)
                rows = []
        if rows:
            yield schema.rows_to_table(rows)
        missing = sorted(set(self.meta) - set(self.entries))
        problems += [f"{self.root / key}.png: listed in {ROBO_ABC_SIDECAR} but missing" for key in missing]


def _entry_row(png: Path, txt: Path, meta: dict) -> dict:
    """One triplet row from an entry's files and its sidecar fields; ``ValueError`` naming the bad file."""
    if not txt.is_file():
        raise ValueError(f"{txt}: missing (every .png needs its contact points)")
    points = parse_points(txt.read_text(), str(txt))
    image = png.read_bytes()
    try:
        rgb = schema.decode_image(image)
    except ValueError as exc:
        raise ValueError(f"{png}: {exc}") from None
    mask = schema.decode_mask(meta["object_mask"])
    if mask.shape != rgb.shape[:2]:
        h, w = rgb.shape[:2]
        raise ValueError(f"{png}: image is {w}×{h} px but its mask {mask.shape[1]}×{mask.shape[0]}")
    return {**meta, "image": image, "image_width": rgb.shape[1], "image_height": rgb.shape[0], "contact_points": points}


def import_robo_abc(folder: str | os.PathLike, bank_path: str | os.PathLike) -> ImportResult:
    """Add the entries of a Robo-ABC folder (with sidecar) to the bank at ``bank_path`` (created if missing),
    one shard per batch of entries."""
    memory = RoboAbcFolder.open(folder)
    path = Path(bank_path)
    bank = Bank.open(path) if (path / "manifest.json").exists() else Bank.create(path)
    run_id = "import-robo-abc-" + dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%f")
    problems: list[str] = []
    appended = skipped = 0
    for table in memory.batches(problems):
        result = bank.append(table, run_id)
        appended, skipped = appended + result.appended, skipped + result.skipped
    bank.record_run(run_id, imported_from=str(memory.root.resolve()), problems=problems)
    return ImportResult(appended, skipped, problems)


def export_parquet(bank: Bank, out: str | os.PathLike, where: str | None = None) -> int:
    """A new, self-contained bank at ``out`` with the ``bank`` view's rows (curation applied, ``where``
    filters), their embeddings, and their split assignments; returns the row count."""
    from membank import curate

    out = Path(out)
    run_id = "export-" + dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%f")
    ids: list[str] = []
    splits: list[str | None] = []
    with _bank_reader(bank, where) as reader:
        if out.exists() and any(out.iterdir()):
            raise ValueError(f"{out} exists and is not an empty folder; refusing to write a bank there")
        try:
            new = Bank.create(out)
        except BankError as exc:
            raise ValueError(str(exc)) from exc
        for batch in reader:
            table = pa.Table.from_batches([batch])
            if "split" in table.column_names:
                splits += table.column("split").to_pylist()
                table = table.drop_columns(["split"])
            ids += table.column("triplet_id").to_pylist()
            new.append(table, run_id)  # one shard per batch
    new.record_run(run_id, exported_from=str(bank.root), where=where)
    carried = [curate.Decision(t, "relabel", f"carried over from {bank.root}", curate.SPLIT_FIELD, s)
               for t, s in zip(ids, splits, strict=False) if s is not None]
    curate.record(new, carried, "export-splits", author="membank export", check_ids=False)
    con = bank.connect()
    try:
        con.register("_wanted", pa.table({"triplet_id": pa.array(ids, pa.string())}))
        for model in bank.embedding_models():
            view = "embeddings_" + re.sub(r"\W", "_", model)
            emb = con.sql(f'select e.* from "{view}" e join _wanted using (triplet_id) order by triplet_id')
            folder = out / EMBEDDINGS_DIR / model
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / ".part-00000.parquet.tmp"
            reader = emb.to_arrow_reader(4096)
            with pq.ParquetWriter(tmp, reader.schema) as writer:
                for batch in reader:
                    writer.write_batch(batch)
            os.replace(tmp, folder / "part-00000.parquet")
    finally:
        con.close()
    return len(ids)
