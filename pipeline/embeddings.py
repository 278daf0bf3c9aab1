"""Precomputed image embeddings of a bank's source crops: the job behind ``membank embed``.

Layout (read back by the bank's ``embeddings_<name>`` DuckDB view and by :class:`pipeline.retrieval.Memory`)::

    BANK/embeddings/<name>/
      info.json              backend, weights, dimension, options: a later run must match it
      part-00000.parquet     triplet_id string, vector fixed_size_list<float32>[D]; one file per chunk,
      part-00001.parquet     each published atomically (temp file + rename)
    BANK/runs/embed-<name>/failures.jsonl   triplets whose image could not be embedded, with the reason

Resumable: a run embeds only the triplets that no part file holds yet, so an interrupted run loses at most
the chunk in flight. One writer at a time (a lock file in the folder).
"""

from __future__ import annotations

import datetime as dt
import json
import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from membank import schema

PART_TEMPLATE = "part-{index:05d}.parquet"
PART_GLOB = "part-*.parquet"
INFO_FILE = "info.json"
LOCK_FILE = ".lock"
FAILURES_FILE = "failures.jsonl"
_SAFE_NAME = re.compile(r"^[A-Za-z0-9_]+$")


@dataclass
class EmbedResult:
    """What one run did: rows ``written``, ``skipped`` (already there), ``failed``, and the folder."""

    written: int
    skipped: int
    failed: int
    folder: str
    dim: int | None


def embeddings_schema(dim: int) -> pa.Schema:
    return pa.schema([pa.field("triplet_id", pa.string(), nullable=False),
                      pa.field("vector", pa.list_(pa.float32(), dim), nullable=False)])


def embed_bank(
    bank_path,
    model: str = "offline",
    weights: str | None = None,
    device: str = "cpu",
    name: str | None = None,
    batch_size: int = 32,
    chunk_size: int = 512,
    progress: bool = True,
    embedder=None,
) -> EmbedResult:
    """Embed every triplet's source crop with the ``model`` backend into ``BANK/embeddings/<name>/``.

    Args:
        bank_path: the bank (folder or URI).
        model: embedding backend ('offline', 'clip', 'dinov2').
        weights: local weights directory of a model backend.
        device: torch device.
        name: folder / view name (default ``model``); letters, digits and '_' only.
        batch_size: images per forward pass of a model backend.
        chunk_size: rows per part file (the unit of resumption).
        progress: show a progress bar.
        embedder: an already built embedder (tests); overrides ``model``/``weights``.

    Raises:
        ValueError: the folder holds embeddings of another backend or dimension.
    """
    from tqdm import tqdm

    from membank.bank import EMBEDDINGS_DIR, RUNS_DIR, Bank
    from pipeline.features import load_embedder

    name = name or model
    if not _SAFE_NAME.match(name):
        raise ValueError(f"embedding name {name!r} must be letters, digits and '_' (it becomes a SQL view name)")
    bank = Bank.open(bank_path)
    folder = bank.location / EMBEDDINGS_DIR / name
    folder.mkdir()
    info_loc = folder / INFO_FILE
    info = json.loads(info_loc.read_text()) if info_loc.exists() else None
    if info is not None and info.get("backend") != model:
        raise ValueError(f"{folder} holds {info.get('backend')!r} embeddings; pass --name to use another folder")
    with (folder / LOCK_FILE).lock():
        parts = folder.glob(PART_GLOB)
        done = _ids_in(parts)
        all_ids = sorted(bank.select(("triplet_id",), curated=False).column("triplet_id").to_pylist())
        todo = [i for i in all_ids if i not in done]
        result = EmbedResult(0, len(all_ids) - len(todo), 0, str(folder), info.get("dim") if info else None)
        if not todo:
            return result
        if embedder is None:
            options = {"batch_size": batch_size} if model != "offline" else {}
            embedder = load_embedder(model, weights, device, **options)
        index = 1 + max((int(p.name[5:10]) for p in parts), default=-1)
        failures = bank.location / RUNS_DIR / f"embed-{name}" / FAILURES_FILE
        bar = tqdm(total=len(todo), desc=f"embed {name}", unit="crop", disable=not progress)
        for start in range(0, len(todo), chunk_size):
            chunk = todo[start : start + chunk_size]
            ids, vectors = _embed_chunk(bank, chunk, embedder, failures.append_text)
            result.failed += len(chunk) - len(ids)
            bar.update(len(chunk))
            if not ids:
                continue
            dim = vectors.shape[1]
            if result.dim is not None and dim != result.dim:
                raise ValueError(f"{folder} holds {result.dim}-d vectors but {model} gives {dim}-d ones")
            if info is None:
                info = {"backend": model, "weights": str(weights) if weights else None, "dim": dim,
                        "created": _now()}
                info_loc.write_text(json.dumps(info, indent=1))
            result.dim = dim
            table = pa.table({"triplet_id": ids, "vector": pa.FixedSizeListArray.from_arrays(
                pa.array(vectors.reshape(-1), pa.float32()), dim)}, schema=embeddings_schema(dim))
            _write_parquet(folder / PART_TEMPLATE.format(index=index), table)
            index += 1
            result.written += len(ids)
        bar.close()
    return result


def _ids_in(parts) -> set[str]:
    import pyarrow.parquet as pq

    done: set[str] = set()
    for p in parts:
        with p.open_input_file() as fh:
            done.update(pq.read_table(fh, columns=["triplet_id"]).column("triplet_id").to_pylist())
    return done


def _embed_chunk(bank, ids: list[str], embedder, log: Callable[[str], None]) -> tuple[list[str], np.ndarray]:
    """Decode and embed one chunk; an undecodable row is logged and skipped, never fatal."""
    table = bank.select(("triplet_id", "image", "object_mask"), ids=ids, curated=False)
    kept, images, masks = [], [], []
    for tid, img, mask in zip(*(table.column(c).to_pylist() for c in ("triplet_id", "image", "object_mask")),
                              strict=True):
        try:
            image = schema.decode_image(img)
            m = schema.decode_mask(mask)
            if m.shape != image.shape[:2]:
                raise ValueError(f"object_mask is {m.shape[::-1]} but the image is {image.shape[1::-1]}")
        except ValueError as exc:
            log(json.dumps({"triplet_id": tid, "error": str(exc), "time": _now()}) + "\n")
            continue
        kept.append(tid)
        images.append(image)
        masks.append(m)
    if not kept:
        return [], np.zeros((0, 0), np.float32)
    return kept, np.asarray(embedder.embed(images, masks), dtype=np.float32)


def _write_parquet(loc, table: pa.Table) -> None:
    import pyarrow.parquet as pq

    loc.write_atomic(lambda out: pq.write_table(table, out))


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
