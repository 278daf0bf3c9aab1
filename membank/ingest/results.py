"""What one unit of ingest work (an HOI4D clip, a capture folder) hands back to the job runner.

Every engine (:mod:`membank.ingest.engines`, :mod:`membank.ingest.ray_engine`) yields these, and the runner
(:mod:`membank.ingest.jobs`) commits them; a unit of work never raises, so a failure is a record too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pyarrow as pa

WORKER_STAGE = "worker"  # failure stage of a unit whose worker process died on every attempt


@dataclass
class ClipResult:
    """What processing one clip gave: a table of triplets (maybe empty) or a failure."""

    clip: str
    table: pa.Table | None
    failure: dict | None
    warnings: list[str]
    seconds: float
    io_seconds: float

    @property
    def status(self) -> str:
        if self.failure is not None:
            return "failed"
        return "ok" if self.table is not None and self.table.num_rows else "empty"


def worker_crash_result(item: Any, error: BaseException, attempts: int) -> ClipResult:
    """The failure record for a unit whose worker died on every attempt (same shape as a unit's own)."""
    name = getattr(item, "clip", None)  # every unit of work names itself so (a clip's or a capture's spec)
    if not isinstance(name, str):
        raise error
    message = f"worker died on all {attempts} attempt(s): {type(error).__name__}: {str(error).splitlines()[0]}"
    return ClipResult(name, None, {"clip": name, "stage": WORKER_STAGE, "error": message}, [], 0.0, 0.0)
