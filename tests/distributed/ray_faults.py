"""Fault injection for the Ray engine tests (shipped to workers by value)."""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from pathlib import Path

from membank.ingest.ray_engine import RayEngine


@dataclass(frozen=True)
class KillMidClip:
    """Wraps the per-clip function: the worker processing ``clip`` SIGKILLs itself after mining it and before
    returning (the worst moment: all the work is done, nothing is handed back), ``times`` times in all.

    Attempts are counted in files under ``marks`` (shared by the worker processes of a local cluster)."""

    fn: object
    clip: str
    marks: str
    times: int = 1

    def __call__(self, spec):
        result = self.fn(spec)
        if spec.clip == self.clip:
            marks = Path(self.marks)
            n = len(list(marks.glob("kill-*")))
            if n < self.times:
                (marks / f"kill-{n}-pid{os.getpid()}").touch()
                os.kill(os.getpid(), signal.SIGKILL)
        return result


class FaultyRayEngine(RayEngine):
    """A :class:`RayEngine` whose workers die as :class:`KillMidClip` says."""

    def __init__(self, clip: str, marks: Path, times: int = 1, **kwargs) -> None:
        super().__init__(**kwargs)
        self.fault = (clip, str(marks), times)

    def map_unordered(self, fn, items):
        return super().map_unordered(KillMidClip(fn, *self.fault), items)
