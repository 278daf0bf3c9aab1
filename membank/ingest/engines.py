"""Engines: how the job runner (:mod:`membank.ingest.jobs`) runs a unit of work over many items.

:class:`SerialEngine` (in-process), :class:`ProcessPoolEngine` (local processes, the default) and the Ray
engine (:mod:`membank.ingest.ray_engine`) all implement :class:`Engine`; :func:`make_engine` picks one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, Protocol, TypeVar

from membank.ingest.results import worker_crash_result

T = TypeVar("T")
R = TypeVar("R")


class Engine(Protocol):
    """Runs ``fn`` over ``items`` and yields results as they finish (any order)."""

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]: ...

    def close(self) -> None: ...


class SerialEngine:
    """In this process, one item after another (debugging, tests, ``--workers 1``)."""

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        for item in items:
            yield fn(item)

    def close(self) -> None:
        """Nothing to release: no workers were started."""


class ProcessPoolEngine:
    """Local worker processes (forkserver: workers start clean, without the parent's threads).

    A worker that dies (OOM killer, a segfault in a decoder) breaks the whole pool; the pool is then
    rebuilt and each clip that was in flight is rerun alone in a pool of its own (up to ``retries`` times),
    so only the clip that kills its worker becomes ``on_crash``'s record (default: a failure record with
    stage ``worker``, not marked done, so a resumed run retries it).
    """

    def __init__(
        self,
        workers: int,
        retries: int = 1,
        on_crash: Callable[[Any, BaseException, int], Any] = worker_crash_result,
    ) -> None:
        self.workers = max(1, workers)
        self.retries = retries
        self.on_crash = on_crash
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        import multiprocessing as mp

        return ProcessPoolExecutor(self.workers, mp_context=mp.get_context("forkserver"))

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        from concurrent.futures.process import BrokenProcessPool

        pending: dict[Future, T] = {}
        queue = iter(items)

        def refill() -> None:
            # a bounded number in flight, so results stream back and memory stays flat
            while len(pending) < 2 * self.workers:
                nxt = next(queue, None)
                if nxt is None:
                    return
                pending[self._pool.submit(fn, nxt)] = nxt

        refill()
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            broken = False
            for fut in done:
                item = pending.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    broken = True
                    pending[fut] = item
                    continue
                yield result
            if broken:
                # every future of a broken pool fails: rebuild it, and rerun each clip that was in flight
                # alone, so only the one that kills its worker is charged
                in_flight = list(pending.items())
                pending.clear()
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()
                for fut, item in in_flight:
                    if fut.done() and not fut.cancelled() and fut.exception() is None:
                        yield fut.result()
                    else:
                        yield self._run_alone(fn, item)
            refill()

    def _run_alone(self, fn: Callable[[T], R], item: T) -> R:
        """``fn(item)`` in a one-worker pool of its own, up to ``retries`` times; then ``on_crash``'s record."""
        import multiprocessing as mp
        from concurrent.futures.process import BrokenProcessPool

        error: BaseException = BrokenProcessPool("worker died")
        for _ in range(self.retries):
            with ProcessPoolExecutor(1, mp_context=mp.get_context("forkserver")) as solo:
                try:
                    return solo.submit(fn, item).result()
                except BrokenProcessPool as exc:
                    error = exc
        return self.on_crash(item, error, self.retries + 1)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


ENGINES = ("local", "ray")


def make_engine(workers: int, engine: str = "local", address: str | None = None, retries: int = 3) -> Engine:
    """``local``: in this process for 1 worker, else a process pool. ``ray``: Ray tasks on the cluster at
    ``address`` (None: a local one with ``workers`` CPUs), rerunning a clip whose worker died ``retries`` times
    (:mod:`membank.ingest.ray_engine`)."""
    if engine == "ray":
        from membank.ingest.ray_engine import RayEngine

        return RayEngine(workers=workers if workers >= 1 else None, address=address, retries=retries)
    if engine != "local":
        raise ValueError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    return SerialEngine() if workers <= 1 else ProcessPoolEngine(workers, retries=retries)
