"""One HOI4D clip → its triplets: the pure, picklable unit of work every engine runs.

:func:`process_clip` mines a clip under local :class:`~membank.ingest.hoi4d.Hoi4dRoots`;
:func:`process_remote_clip` fetches a clip under :class:`~membank.ingest.remote.RemoteRoots` to local
scratch and runs :func:`process_clip` on the copy. :func:`clip_processor` picks between them once, by the
roots' type, so the engines only ever see one function.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial

from membank import schema
from membank.ingest.contact import MiningOptions, StageError, mine_clip
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots
from membank.ingest.hoi4d.paths import ClipId
from membank.ingest.remote import RemoteRoots
from membank.ingest.results import ClipResult


@dataclass(frozen=True)
class ClipSpec:
    """Where one clip is: its id and the dataset roots (local, or on remote storage: :mod:`membank.ingest.remote`)."""

    clip: str
    roots: Hoi4dRoots | RemoteRoots
    source: str = "hoi4d"


@dataclass(frozen=True)
class IngestOptions:
    """Options of one ingest run (picklable; shipped to workers)."""

    run_id: str
    mining: MiningOptions = field(default_factory=MiningOptions)
    shift_raw_masks: bool = True


def clip_processor(roots: Hoi4dRoots | RemoteRoots, options: IngestOptions) -> Callable[[ClipSpec], ClipResult]:
    """The per-clip function for clips under ``roots``: fetch-then-mine for remote roots, mine in place else."""
    process = process_remote_clip if isinstance(roots, RemoteRoots) else process_clip
    return partial(process, options=options)


def process_clip(spec: ClipSpec, options: IngestOptions) -> ClipResult:
    """Mine one clip under local roots; every error becomes ``failure = {clip, stage, error}``. Pure: reads
    files, writes none."""
    t0 = time.perf_counter()
    clip = None
    try:
        try:
            clip = Hoi4dClip(spec.roots, ClipId.parse(spec.clip), shift_raw_masks=options.shift_raw_masks)
        except ValueError as exc:
            raise StageError("open", str(exc)) from exc
        mined = mine_clip(clip, options.mining, source=spec.source, run_id=options.run_id)
        try:
            table = schema.rows_to_table(mined.rows) if mined.rows else None
        except ValueError as exc:
            raise StageError("validate", str(exc)) from exc
        return ClipResult(spec.clip, table, None, mined.warnings, time.perf_counter() - t0,
                          clip.io_seconds)
    except StageError as exc:
        failure = {"clip": spec.clip, "stage": exc.stage, "error": exc.message}
    except Exception as exc:  # a bug or an unforeseen file problem must not stop the job
        failure = {"clip": spec.clip, "stage": "internal", "error": f"{type(exc).__name__}: {exc}",
                   "traceback": traceback.format_exc(limit=8)}
    return ClipResult(spec.clip, None, failure, [], time.perf_counter() - t0, clip.io_seconds if clip else 0.0)


def process_remote_clip(spec: ClipSpec, options: IngestOptions) -> ClipResult:
    """:func:`process_clip` for a clip under :class:`RemoteRoots`: fetch, process, delete.

    A clip that cannot be fetched is a failure record with stage ``fetch``; messages of other failures name
    the remote files, not the scratch copy."""
    t0 = time.perf_counter()
    try:
        with spec.roots.fetched(ClipId.parse(spec.clip)) as (local_roots, names):
            fetch_seconds = time.perf_counter() - t0
            result = process_clip(replace(spec, roots=local_roots), options)
    except (OSError, ValueError) as exc:
        failure = {"clip": spec.clip, "stage": "fetch", "error": f"{type(exc).__name__}: {exc}"}
        return ClipResult(spec.clip, None, failure, [], time.perf_counter() - t0, time.perf_counter() - t0)
    if result.failure is not None:
        result.failure = {**result.failure, "error": _rename(result.failure.get("error", ""), names)}
    result.warnings = [_rename(w, names) for w in result.warnings]
    result.seconds = time.perf_counter() - t0
    result.io_seconds += fetch_seconds
    return result


def _rename(text: str, names: dict[str, str]) -> str:
    for local_prefix, remote in names.items():
        text = text.replace(local_prefix, remote)
    return text
