"""The evaluation's runner: the suite of paired episodes, every method on each, resumable and parallel.

- **Suite**: each task × scene kind (``single``, ``clutter``) × ``episodes`` seeds. An episode is fixed by
  (task, scene, seed): the same scene, person, gestures and noise for every method, so methods are
  compared on paired episodes.
- **Seed splits** (:data:`SEED_SPLITS`): ``dev`` episodes (seeds from 0) are for choosing thresholds and
  designs; ``test`` episodes (seeds from 1000) are the reported ones. ``membank eval --split`` picks one;
  ``--seed`` counts from the split's first seed.
- **Records**: one JSON line per (method, episode) in ``OUT/episodes.jsonl``, appended as each episode
  finishes; a rerun skips what is there (resumable). A crashed write leaves at most one torn last line,
  which is ignored. Records do not depend on the worker count or the order episodes finish in.
- **Report**: :mod:`pipeline.eval.report` (``report.md``, ``report.json``, ``sr.png``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.eval.methods import DEFAULT_METHODS, Method, resolve_methods
from pipeline.eval.record import EpisodeRecord, RecordStore
from pipeline.eval.report import write_report
from pipeline.eval.scenes import SCENE_KINDS

# First seed of each split; a split holds SPLIT_SIZE seeds.
SEED_SPLITS = {"dev": 0, "test": 1000}
SPLIT_SIZE = 1000
@dataclass(frozen=True)
class EpisodeSpec:
    """One episode of the suite."""

    task: str
    scene: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.task}/{self.scene}/{self.seed}"


def build_suite(tasks: Sequence[str], scenes: Sequence[str], episodes: int, seed: int = 0) -> list[EpisodeSpec]:
    """Every (task, scene) with ``episodes`` seeds ``seed … seed + episodes − 1``, interleaved by seed so an
    interrupted run has covered every task evenly."""
    for s in scenes:
        if s not in SCENE_KINDS:
            raise ValueError(f"unknown scene kind {s!r}; expected one of {SCENE_KINDS}")
    if episodes < 1:
        raise ValueError(f"episodes must be ≥ 1, got {episodes}")
    return [EpisodeSpec(t, s, seed + i) for i in range(episodes) for s in scenes for t in tasks]


# A unit of work: one episode with the methods still missing for it → their records.
EpisodeRunner = Callable[[EpisodeSpec, Sequence[Method]], list[EpisodeRecord]]


@dataclass
class EvalPlan:
    """What is left to run: episode → methods missing for it."""

    todo: list[tuple[EpisodeSpec, list[Method]]] = field(default_factory=list)
    skipped: int = 0

    @property
    def runs(self) -> int:
        return sum(len(ms) for _, ms in self.todo)


def plan(suite: Sequence[EpisodeSpec], methods: Sequence[Method], done: set[tuple[str, str]]) -> EvalPlan:
    p = EvalPlan()
    for spec in suite:
        missing = [m for m in methods if (m.name, spec.key) not in done]
        p.skipped += len(methods) - len(missing)
        if missing:
            p.todo.append((spec, missing))
    return p


_worker_runner: EpisodeRunner | None = None


def _init_worker(factory: Callable[[], EpisodeRunner]) -> None:
    global _worker_runner
    _worker_runner = factory()


def _run_in_worker(item: tuple[EpisodeSpec, list[Method]]) -> list[EpisodeRecord]:
    assert _worker_runner is not None
    return _worker_runner(*item)


def _failure_records(spec: EpisodeSpec, methods: Sequence[Method], error: BaseException) -> list[EpisodeRecord]:
    msg = f"{type(error).__name__}: {error}"
    return [EpisodeRecord(spec.task, spec.scene, spec.seed, m.name, outcome="error", error=msg) for m in methods]


def run_plan(
    work: EvalPlan,
    runner_factory: Callable[[], EpisodeRunner],
    store: RecordStore,
    workers: int = 1,
    progress: bool = True,
) -> int:
    """Run every missing (episode, methods) unit, appending records as units finish; returns records written.

    ``runner_factory`` is called once per worker process (it opens the bank, builds indices); with
    ``workers == 1`` everything runs in this process. A unit that raises is recorded as 'error' for its
    methods and the run goes on. Results do not depend on ``workers`` or on the order units finish in:
    each episode draws its randomness from its own (task, scene, seed).
    """
    from tqdm.auto import tqdm

    written = 0
    bar = tqdm(total=work.runs, desc="episodes", unit="run", disable=not progress)
    try:
        if workers <= 1 or len(work.todo) <= 1:
            runner = runner_factory()
            for spec, methods in work.todo:
                try:
                    records = runner(spec, methods)
                except Exception as e:  # one bad episode never ends the run
                    records = _failure_records(spec, methods, e)
                store.append(records)
                written += len(records)
                bar.update(len(methods))
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            # Workers start clean (forkserver): no threads or native-library state inherited from the parent.
            ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
            with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                     initargs=(runner_factory,)) as pool:
                futures = {pool.submit(_run_in_worker, item): item for item in work.todo}
                for fut in as_completed(futures):
                    spec, methods = futures[fut]
                    try:
                        records = fut.result()
                    except Exception as e:
                        records = _failure_records(spec, methods, e)
                    store.append(records)
                    written += len(records)
                    bar.update(len(methods))
    finally:
        bar.close()
    return written


@dataclass
class EvalOptions:
    """The arguments of ``membank eval`` (see its ``--help``)."""

    bank: Path
    out: Path
    episodes: int = 10
    seed: int = 0
    split: str = "dev"
    tasks: list[str] | None = None
    scenes: list[str] | None = None
    methods: list[str] | None = None
    backend: str | None = None
    embedder: str | None = None
    weights: dict[str, str] = field(default_factory=dict)
    workers: int = 1
    progress: bool = True
    tasks_csv: Path | None = None
    bank_where: str | None = None
    # DecideConfig fields every row decides with (``--transfer-radius``); a method's own settings win.
    decide_overrides: dict[str, object] = field(default_factory=dict)

    @property
    def first_seed(self) -> int:
        """The suite's first episode seed: the split's first plus ``seed``."""
        if self.split not in SEED_SPLITS:
            raise ValueError(f"unknown seed split {self.split!r}; expected one of {tuple(SEED_SPLITS)}")
        if self.seed < 0 or self.seed + self.episodes > SPLIT_SIZE:
            raise ValueError(f"seeds {self.seed}…{self.seed + self.episodes - 1} leave the {self.split} split "
                             f"(0…{SPLIT_SIZE - 1})")
        return SEED_SPLITS[self.split] + self.seed


def _episode_runner(bank: str, backend: str | None, weights: dict[str, str], tasks_csv: str | None,
                    bank_where: str | None = None, embedder: str | None = None,
                    decide_overrides: dict | None = None) -> EpisodeRunner:
    """Per worker: open the bank once, then prepare each episode and run its methods on it."""
    from pipeline.eval.episode import prepare_episode
    from pipeline.eval.methods import Runtime, run_methods
    from pipeline.eval.tasks import TASKS_CSV, load_tasks

    table = load_tasks(tasks_csv or TASKS_CSV)
    runtime = Runtime(bank, backend, weights, where=bank_where, embedder=embedder, decide_overrides=decide_overrides)

    def run(spec: EpisodeSpec, methods: Sequence[Method]) -> list[EpisodeRecord]:
        prep = prepare_episode(table[spec.task], spec.scene, spec.seed)
        try:
            return run_methods(prep, list(methods), runtime)
        finally:
            prep.close()

    return run


def _previous_meta(out: Path) -> dict:
    """The ``meta`` of the report an earlier call wrote into ``out`` (empty when there is none)."""
    import json

    previous = Path(out) / "report.json"
    return json.loads(previous.read_text()).get("meta", {}) if previous.exists() else {}


def _settings(options: EvalOptions) -> dict[str, str]:
    """The run's settings that change every row's decisions, as its report's ``meta`` names them."""
    overrides = ", ".join(f"{k}={v}" for k, v in sorted(options.decide_overrides.items()))
    return {"bank filter": options.bank_where or "none", "decide overrides": overrides or "none"}


def _check_same_settings(options: EvalOptions) -> None:
    """Records of one results folder come from one slice of the bank and one decision setting: resuming with
    others is refused."""
    meta = _previous_meta(options.out)
    if not meta:
        return
    for name, now in _settings(options).items():
        before = meta.get(name, "none")
        if before != now:
            raise ValueError(f"{options.out} holds episodes run with the {name} {before!r}, not {now!r}: "
                             "use another --out")


def run_eval(options: EvalOptions) -> dict:
    """``membank eval``: run what is missing of the suite, then write and return the report."""
    from functools import partial

    from membank.bank import Bank
    from pipeline.eval.tasks import TASKS_CSV, load_tasks

    Bank.open(options.bank)  # a clear error before any worker starts
    table = load_tasks(options.tasks_csv or TASKS_CSV)
    tasks = options.tasks or list(table)
    unknown = [t for t in tasks if t not in table]
    if unknown:
        raise ValueError(f"unknown tasks {unknown}; known: {', '.join(table)}")
    methods = resolve_methods(options.methods or DEFAULT_METHODS, [b for b in options.weights if b != options.backend])
    first = options.first_seed
    suite = build_suite(tasks, options.scenes or SCENE_KINDS, options.episodes, first)
    _check_same_settings(options)
    store = RecordStore(options.out)
    work = plan(suite, methods, store.done())
    factory = partial(_episode_runner, str(options.bank), options.backend, dict(options.weights),
                      str(options.tasks_csv) if options.tasks_csv else None, options.bank_where, options.embedder,
                      dict(options.decide_overrides))
    # A resumed run's wall time is the sum over its calls (only the calls that ran something count).
    earlier = _previous_meta(options.out)
    earlier_wall = float(earlier.get("wall s, all calls", earlier.get("wall s this call", 0.0)))
    started = time.perf_counter()
    run_plan(work, factory, store, options.workers, options.progress)
    wall = time.perf_counter() - started
    meta = {
        "bank": str(options.bank),
        **_settings(options),
        "split": options.split,
        "episodes per (task, scene)": options.episodes,
        "seeds": f"{first}…{first + options.episodes - 1}",
        "tasks": len(tasks),
        "scenes": ",".join(options.scenes or SCENE_KINDS),
        "backend": options.backend or "default",
        "ranking embedder": options.embedder or "each row's own",
        "workers": options.workers,
        "runs this call": work.runs,
        "wall s this call": round(wall, 1),
        "wall s, all calls": round(earlier_wall + (wall if work.runs else 0.0), 1),
    }
    return write_report(options.out, [m.name for m in methods], meta)
