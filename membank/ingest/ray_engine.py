"""The ``ray`` ingest engine: the same per-clip function as the local pool, as Ray tasks on a cluster.

:class:`RayEngine` implements :class:`membank.ingest.engines.Engine`. Each clip is one Ray task running
the per-clip function of :mod:`membank.ingest.clip_task` (pure: it reads the dataset, writes nothing); its result (the
clip's triplet table or failure record) comes back through Ray's object store and the driver — the
process that runs ``membank ingest`` — commits it with the same code as the local engine: bank append
(atomic shard, dedupe by triplet_id), then ``done.jsonl``. So the bank, the failure records, the summary
and resuming are those of the local engine.

Failures:

- a clip whose files are bad is a failure record, as locally (``process_clip`` never raises);
- a worker process that dies mid-clip (OOM killer, segfault in a decoder, a node lost) loses only that
  clip: Ray reruns the task on another worker up to ``retries`` times. Nothing of the dead attempt reached
  the bank, because only the driver writes; a retry that produces rows the bank already has (it cannot,
  but a resumed run can) is deduplicated by triplet_id;
- after ``retries`` more deaths the clip becomes a failure record with stage ``worker``
  (:data:`membank.ingest.results.WORKER_STAGE`) and the job goes on; such a clip is not marked done, so
  resuming the run retries it.

Why a worker hands back a result object instead of writing a shard file for the driver to commit: the
driver must read the rows anyway to skip triplet ids the bank already has, so a file would add one write and
one read-back per clip and would need write access to the bank on every node. A clip's result is small
(its triplets' PNG crops, tens to hundreds of KB), and a dead worker loses only its own clip either way.

Ray is an optional extra (``pip install 'membank[distributed]'``); it is imported when an engine is made.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from membank.ingest.results import worker_crash_result

T = TypeVar("T")
R = TypeVar("R")

DEFAULT_RETRIES = 3
INSTALL_HINT = "the ray engine needs Ray: pip install 'membank[distributed]' (ray[data]>=2.9)"

# Quiet, private defaults for a local cluster this engine starts (an existing cluster keeps its own auth);
# a user's own settings win.
_LOCAL_CLUSTER_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise ImportError(INSTALL_HINT) from exc
    return ray


def _run_item(fn: Callable[[Any], Any], item: Any) -> Any:
    """The body of one Ray task (module level, so workers import it instead of unpickling a closure)."""
    return fn(item)


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a ``host:port`` (or ``ray://host:port``) nobody listens on: ``ray.init`` would retry for
    minutes. ``'auto'`` and other forms are left to Ray."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise ConnectionError(f"cannot reach the Ray cluster at {address!r}: {exc}") from exc


class RayEngine:
    """Clip tasks on a Ray cluster.

    Args:
        workers: most clips in flight at once (one CPU each). Starting a local cluster, also its CPU count.
            Default: every CPU of the cluster.
        address: an existing cluster (``'auto'``, ``'ray://head:10001'``, ``'10.0.0.5:6379'``); None starts a
            local one for the length of the job. If this process is already connected (``ray.init`` was
            called), that connection is used and left open.
        retries: times a clip is rerun after its worker process died.
        on_crash: ``(item, error, attempts) -> result`` for an item whose worker died on every attempt;
            default :func:`worker_crash_result` (a failure record).
    """

    name = "ray"

    def __init__(
        self,
        workers: int | None = None,
        address: str | None = None,
        retries: int = DEFAULT_RETRIES,
        on_crash: Callable[[Any, BaseException, int], Any] = worker_crash_result,
    ) -> None:
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        ray = _import_ray()
        self._ray = ray
        self.retries = retries
        self.on_crash = on_crash
        self._pending: dict[Any, Any] = {}
        self._owns_connection = not ray.is_initialized()
        if self._owns_connection:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
            if address is None:
                for key, value in _LOCAL_CLUSTER_ENV.items():
                    os.environ.setdefault(key, value)
                kwargs["num_cpus"] = workers or os.cpu_count() or 1
            else:
                _check_reachable(address)
                kwargs["address"] = address
            try:
                ray.init(**kwargs)
            except ConnectionError as exc:
                where = f"the Ray cluster at {address!r}" if address else "the local Ray cluster it started"
                raise ConnectionError(f"cannot reach {where}: {exc}") from exc
        cluster_cpus = int(ray.cluster_resources().get("CPU", 1))
        self.workers = workers or max(1, cluster_cpus)
        self._remote = ray.remote(_run_item).options(
            num_cpus=1, max_retries=retries, retry_exceptions=False, name="membank-clip"
        )

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        """Run ``fn`` on every item as a Ray task; yield results as they finish.

        At most ``workers`` tasks are in flight, so results stream back to the driver as they are made
        (bounded memory, and a Ctrl-C leaves little work to cancel).
        """
        ray = self._ray
        fn_ref = ray.put(fn)  # shipped once, not once per clip
        queue = iter(items)

        def submit() -> bool:
            for item in queue:
                self._pending[self._remote.remote(fn_ref, item)] = item
                return True
            return False

        while len(self._pending) < self.workers and submit():
            pass
        while self._pending:
            done, _ = ray.wait(list(self._pending), num_returns=1)
            ref = done[0]
            item = self._pending.pop(ref)
            submit()
            try:
                result = ray.get(ref)
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                    ray.exceptions.OutOfMemoryError, ray.exceptions.LocalRayletDiedError,
                    ray.exceptions.ObjectLostError) as exc:  # the result died with its node, beyond recovery
                result = self.on_crash(item, exc, self.retries + 1)
            yield result

    def close(self) -> None:
        """Cancel clips still in flight; disconnect (and stop the local cluster) if this engine started it."""
        ray = self._ray
        for ref in list(self._pending):
            with contextlib.suppress(Exception):  # best effort: the task may have finished meanwhile
                ray.cancel(ref, force=True)
        self._pending.clear()
        if self._owns_connection and ray.is_initialized():
            ray.shutdown()
