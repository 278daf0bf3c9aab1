"""Clip → triplets job runner: parallel, resumable, with a progress bar, a failure log and a summary.

The unit of work is a pure, picklable function that returns a :class:`~membank.ingest.results.ClipResult`
(a triplet table or a failure record, never an exception): for HOI4D clips
:func:`membank.ingest.clip_task.clip_processor`'s, for capture folders
:func:`membank.ingest.captures.process_capture`. Any engine of :mod:`membank.ingest.engines` runs it.

Run state lives in ``BANK/runs/<run-id>/``::

    config.json      what the run was started with
    done.jsonl       one line per finished clip (ok | failed | empty), written after its rows are in the bank
    failures.jsonl   {clip, stage, error, time} per failed clip
    warnings.jsonl   {clip, warning} (skipped malformed pickles, windows without contact, …)
    summary.json     counts and seconds of the last invocation

Crash safety: rows reach the bank before their clips are marked done, and a bank append is atomic and
skips triplet ids it already has. Killing the job at any point and running it again therefore yields
exactly the triplets of an uninterrupted run (the clips that were not marked done are redone, their rows
deduplicated). Re-running a finished run skips every clip already done.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TypeVar

import pyarrow as pa

from membank import storage
from membank.bank import Bank
from membank.ingest.clip_task import ClipSpec, IngestOptions, clip_processor
from membank.ingest.engines import Engine, make_engine
from membank.ingest.hoi4d import Hoi4dRoots
from membank.ingest.hoi4d.paths import ClipId
from membank.ingest.remote import RemoteRoots
from membank.ingest.results import WORKER_STAGE, ClipResult
from membank.storage import Location

CONFIG_FILE = "config.json"
DONE_FILE = "done.jsonl"
FAILURES_FILE = "failures.jsonl"
WARNINGS_FILE = "warnings.jsonl"
SUMMARY_FILE = "summary.json"

T = TypeVar("T")


@dataclass
class RunSummary:
    run_id: str
    clips_total: int = 0
    clips_ok: int = 0
    clips_empty: int = 0
    clips_failed: int = 0
    clips_skipped: int = 0
    triplets_added: int = 0
    triplets_duplicate: int = 0
    seconds: float = 0.0
    io_seconds: float = 0.0
    worker_seconds: float = 0.0
    warnings: int = 0
    interrupted: bool = False

    def line(self) -> str:
        return (
            f"run {self.run_id}: {self.clips_ok} ok, {self.clips_empty} without triplets, {self.clips_failed} failed, "
            f"{self.clips_skipped} skipped (done before); {self.triplets_added} triplets added "
            f"({self.triplets_duplicate} already in the bank); {self.warnings} warnings; {self.seconds:.1f} s"
            + (" — INTERRUPTED, run again to resume" if self.interrupted else "")
        )


def select_clips(
    roots: Hoi4dRoots | RemoteRoots,
    clips_file: str | os.PathLike | None = None,
    categories: Iterable[str] | None = None,
    limit: int | None = None,
) -> list[ClipId]:
    """Clips to process: those listed in ``clips_file`` (a release.txt-style list) or found under the roots,
    filtered by category names/ids, first ``limit``."""
    from membank.ingest.hoi4d.definitions import category_ids_for
    from membank.ingest.hoi4d.paths import read_clip_list

    clips = read_clip_list(clips_file) if clips_file else roots.find_clips()
    if categories:
        wanted = category_ids_for(list(categories))
        clips = [c for c in clips if c.category_id in wanted]
    if limit is not None:
        clips = clips[: max(limit, 0)]
    return clips


def run_ingest(
    bank_path: str | os.PathLike,
    roots: Hoi4dRoots | RemoteRoots,
    clips: Sequence[ClipId],
    options: IngestOptions,
    workers: int = 1,
    engine: Engine | None = None,
    source: str = "hoi4d",
    flush_rows: int = 256,
    progress: bool = True,
    config: dict | None = None,
) -> RunSummary:
    """Process ``clips`` into the bank at ``bank_path`` (created if missing), resuming ``options.run_id``."""
    return run_jobs(
        bank_path, options.run_id, [ClipSpec(str(c), roots, source) for c in clips],
        clip_processor(roots, options), lambda spec: spec.clip,
        config={"roots": roots.describe(), "mining": _jsonable(asdict(options.mining)), **(config or {})},
        workers=workers, engine=engine, flush_rows=flush_rows, progress=progress,
    )


def run_jobs(
    bank_path: str | os.PathLike,
    run_id: str,
    items: Sequence[T],
    process: Callable[[T], ClipResult],
    name: Callable[[T], str],
    config: dict | None = None,
    workers: int = 1,
    engine: Engine | None = None,
    flush_rows: int = 256,
    progress: bool = True,
    unit: str = "clip",
) -> RunSummary:
    """Run ``process`` (picklable; never raises, see :mod:`membank.ingest.clip_task`) over ``items`` into the bank at
    ``bank_path`` (created if missing) as run ``run_id``: items whose ``name`` that run already finished are
    skipped, rows are appended in shards of ``flush_rows``, failures and warnings logged (module docstring).
    Any unit of work (an HOI4D clip, a capture folder) runs through here."""
    from tqdm import tqdm

    t_start = time.perf_counter()
    bank = Bank.create(bank_path, exist_ok=True)
    run_dir = bank.run_dir(run_id)
    done = _read_done(run_dir / DONE_FILE)
    config_path = run_dir / CONFIG_FILE
    if not config_path.exists():
        _write_json(config_path, {"run_id": run_id, "started": _now(), **(config or {})})
    summary = RunSummary(run_id, clips_total=len(items))
    todo = [item for item in items if name(item) not in done]
    summary.clips_skipped = len(items) - len(todo)
    engine = engine or make_engine(workers)
    buffer: list[ClipResult] = []
    buffered_rows = 0
    bar = tqdm(total=len(todo), unit=unit, desc="ingest", disable=not progress, dynamic_ncols=True)

    def flush() -> None:
        nonlocal buffered_rows
        tables = [r.table for r in buffer if r.table is not None and r.table.num_rows]
        if tables:
            result = bank.append(pa.concat_tables(tables, promote_options="permissive"), run_id)
            summary.triplets_added += result.appended
            summary.triplets_duplicate += result.skipped
        # only now, with the rows in the bank, are these clips done
        # a clip whose worker died (failure stage 'worker') is not done: a resumed run retries it
        _append_jsonl(run_dir / DONE_FILE, [
            {"clip": r.clip, "status": r.status, "triplets": r.table.num_rows if r.table is not None else 0}
            for r in buffer if r.failure is None or r.failure.get("stage") != WORKER_STAGE
        ])
        buffer.clear()
        buffered_rows = 0

    try:
        for result in engine.map_unordered(process, todo):
            summary.worker_seconds += result.seconds
            summary.io_seconds += result.io_seconds
            summary.warnings += len(result.warnings)
            if result.warnings:
                _append_jsonl(run_dir / WARNINGS_FILE, [{"clip": result.clip, "warning": w} for w in result.warnings])
            if result.failure is not None:
                summary.clips_failed += 1
                _append_jsonl(run_dir / FAILURES_FILE, [{**result.failure, "time": _now()}])
                bar.write(f"FAILED {result.clip} [{result.failure['stage']}]: {result.failure['error']}")
            elif result.status == "ok":
                summary.clips_ok += 1
            else:
                summary.clips_empty += 1
            buffer.append(result)
            buffered_rows += result.table.num_rows if result.table is not None else 0
            if buffered_rows >= flush_rows:
                flush()
            bar.update(1)
            bar.set_postfix(triplets=summary.triplets_added + buffered_rows, failed=summary.clips_failed)
        flush()
    except KeyboardInterrupt:
        summary.interrupted = True
        flush()
    finally:
        bar.close()
        engine.close()
        summary.seconds = time.perf_counter() - t_start
        _write_json(run_dir / SUMMARY_FILE, {**asdict(summary), "finished": _now()})
        bank.record_run(run_id, last_summary={k: v for k, v in asdict(summary).items() if k != "run_id"})
    return summary


def _read_done(path: Path | Location) -> set[str]:
    done = set()
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                done.add(json.loads(line)["clip"])
            except (json.JSONDecodeError, KeyError, TypeError):
                continue  # a line cut short by a crash: that clip is simply redone
    return done


# Run files sit in the bank, which may be on any pyarrow filesystem (membank.storage): a Path locally.
def _append_jsonl(path: Path | Location, records: list[dict]) -> None:
    if not records:
        return
    storage.resolve(path).append_text("".join(json.dumps(r) + "\n" for r in records))


def _write_json(path: Path | Location, obj: dict) -> None:
    storage.resolve(path).write_text(json.dumps(obj, indent=2) + "\n")


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
