"""The evaluation: a task suite of grasp episodes, every method on every episode, scored like the paper.

- **Suite**: each task of the task table × scene kind (``single``, ``clutter``) × ``episodes`` seeds
  (``seed, seed + 1, …``). An episode is fixed by (task, scene, seed): the same scene, objects, gestures
  and noise for every method, so methods are compared on paired episodes.
- **Methods** (:data:`METHODS`): the full pipeline, the paper's Table II ablations (w/o pointing, w/o
  affordance transfer, w/o rotation mapping, w/o grasp gesture, w/o grasp generator), one row per
  extra feature backend, and the Table I baselines that can be made honest offline: Robo-ABC-style
  (image retrieval only, no gesture), RAM-style (category filter from the task's phrase, then image
  retrieval), and a random point in the pointed region.
- **Records**: one JSON line per (method, episode) in ``OUT/episodes.jsonl``, appended as each episode
  finishes; a rerun skips what is there (resumable). A crashed write leaves at most one torn last line,
  which is ignored.
- **Report**: ``OUT/report.md`` (per-task SR table, ablation table, seen vs unseen, paired differences),
  ``OUT/report.json`` (the same numbers) and ``OUT/sr.png`` (SR with 95% Wilson intervals).

SR intervals are Wilson score intervals; DTM means and paired SR differences use a seeded percentile
bootstrap (see :mod:`pipeline.metrics`).
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.metrics import Mean, Rate, bootstrap_mean, paired_difference, success_rate
from pipeline.sim.episode_record import EpisodeRecord

RECORDS_FILE = "episodes.jsonl"
REPORT_MD = "report.md"
REPORT_JSON = "report.json"
REPORT_PNG = "sr.png"
SCENES = ("single", "clutter")


@dataclass(frozen=True)
class Method:
    """One evaluated variant: which stages of :func:`pipeline.decide.decide` run, or which baseline.

    Attributes:
        name: id used in records and on the command line.
        label: row label in the report.
        group: 'ablation' (the paper's Table II rows incl. the full pipeline), 'backend', 'baseline', or
            'reference' (the oracle: what execution allows when the decision is perfect).
        pointing, grasp_gesture, transfer, rotation, generator: stage switches.
        retrieval: 'gesture' (hierarchical: gesture top-K then image), 'image' (image only, Robo-ABC),
            'category' (category filter then image, RAM), 'random' (random point in the pointed region), or
            'oracle' (the true target point and intended orientation).
        backend: feature backend; None = the run's default.
        tta, fuse: transfer options (Robo-ABC: 8-way test-time augmentation, points averaged).
    """

    name: str
    label: str
    group: str
    pointing: bool = True
    grasp_gesture: bool = True
    transfer: bool = True
    rotation: bool = True
    generator: bool = True
    retrieval: str = "gesture"
    backend: str | None = None
    tta: bool = False
    fuse: str | None = None


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("full", "Full pipeline", "ablation"),
        Method("no_pointing", "w/o pointing gesture", "ablation", pointing=False),
        Method("no_transfer", "w/o affordance transfer", "ablation", transfer=False),
        Method("no_rotation", "w/o rotation mapping", "ablation", rotation=False),
        Method("no_grasp_gesture", "w/o grasp gesture", "ablation", grasp_gesture=False, rotation=False),
        Method("no_generator", "w/o grasp generator", "ablation", generator=False),
        Method("robo_abc", "Robo-ABC-style (image retrieval only)", "baseline", grasp_gesture=False,
               rotation=False, retrieval="image", tta=True, fuse="mean"),
        Method("ram", "RAM-style (category filter + image retrieval)", "baseline", grasp_gesture=False,
               rotation=False, retrieval="category"),
        Method("random_point", "Random point in the pointed region", "baseline", grasp_gesture=False,
               rotation=False, transfer=False, retrieval="random"),
        Method("oracle", "Reference: true target point + intended orientation", "reference", retrieval="oracle"),
    )
}
# The oracle is a ceiling, not a method; ask for it by name.
DEFAULT_METHODS: tuple[str, ...] = tuple(m for m in METHODS if m != "oracle")
# The comparison the issue asks to show on the cluttered suite.
HEADLINE = ("no_pointing", "no_grasp_gesture", "robo_abc")


def backend_method(backend: str) -> Method:
    """A full-pipeline row with another feature backend (the paper's SD → SD-DINOv2 → CLIP rows)."""
    return Method(f"backend:{backend}", f"Full pipeline, {backend} features", "backend", backend=backend)


def resolve_methods(names: Iterable[str], backends: Iterable[str] = ()) -> list[Method]:
    """Methods by name, plus one backend row per extra backend; an unknown name is a clear error."""
    out = []
    for name in names:
        if name.startswith("backend:"):
            out.append(backend_method(name.split(":", 1)[1]))
        elif name in METHODS:
            out.append(METHODS[name])
        else:
            raise ValueError(f"unknown method {name!r}; known: {', '.join(METHODS)} or backend:<name>")
    out.extend(backend_method(b) for b in backends)
    seen = set()
    return [m for m in out if not (m.name in seen or seen.add(m.name))]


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
        if s not in SCENES:
            raise ValueError(f"unknown scene kind {s!r}; expected one of {SCENES}")
    if episodes < 1:
        raise ValueError(f"episodes must be ≥ 1, got {episodes}")
    return [EpisodeSpec(t, s, seed + i) for i in range(episodes) for s in scenes for t in tasks]


class RecordStore:
    """Append-only JSONL of :class:`EpisodeRecord` under ``OUT/episodes.jsonl``; the resume state."""

    def __init__(self, out: str | os.PathLike) -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.path = self.out / RECORDS_FILE

    def load(self) -> list[EpisodeRecord]:
        """Every readable record; a torn or foreign line is skipped (the latest record of a key wins)."""
        if not self.path.exists():
            return []
        by_key: dict[tuple[str, str], EpisodeRecord] = {}
        with self.path.open() as f:
            for line in f:
                try:
                    rec = EpisodeRecord.from_json(json.loads(line))
                except (json.JSONDecodeError, TypeError, ValueError):
                    continue
                by_key[rec.key] = rec
        return list(by_key.values())

    def done(self) -> set[tuple[str, str]]:
        return {r.key for r in self.load()}

    def append(self, records: Iterable[EpisodeRecord]) -> None:
        lines = "".join(json.dumps(r.to_json(), sort_keys=True) + "\n" for r in records)
        if not lines:
            return
        with self.path.open("a") as f:
            # A previous crash may have left a torn line without its newline; start on a fresh line.
            if f.tell() > 0:
                with self.path.open("rb") as r:
                    r.seek(-1, os.SEEK_END)
                    if r.read(1) != b"\n":
                        f.write("\n")
            f.write(lines)
            f.flush()
            os.fsync(f.fileno())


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
    tasks: list[str] | None = None
    scenes: list[str] | None = None
    methods: list[str] | None = None
    backend: str | None = None
    weights: dict[str, str] = field(default_factory=dict)
    workers: int = 1
    progress: bool = True
    tasks_csv: Path | None = None


def _episode_runner(bank: str, backend: str | None, weights: dict[str, str], tasks_csv: str | None) -> EpisodeRunner:
    """Per worker: open the bank once, then prepare each episode and run its methods on it."""
    from pipeline.sim.episode import Runtime, prepare_episode, run_methods
    from pipeline.sim.tasks import TASKS_CSV, load_tasks

    table = load_tasks(tasks_csv or TASKS_CSV)
    runtime = Runtime(bank, backend, weights)

    def run(spec: EpisodeSpec, methods: Sequence[Method]) -> list[EpisodeRecord]:
        prep = prepare_episode(table[spec.task], spec.scene, spec.seed)
        try:
            return run_methods(prep, list(methods), runtime)
        finally:
            prep.close()

    return run


def run_eval(options: EvalOptions) -> dict:
    """``membank eval``: run what is missing of the suite, then write and return the report."""
    from functools import partial

    from membank.bank import Bank
    from pipeline.sim.tasks import TASKS_CSV, load_tasks

    Bank.open(options.bank)  # a clear error before any worker starts
    table = load_tasks(options.tasks_csv or TASKS_CSV)
    tasks = options.tasks or list(table)
    unknown = [t for t in tasks if t not in table]
    if unknown:
        raise ValueError(f"unknown tasks {unknown}; known: {', '.join(table)}")
    methods = resolve_methods(options.methods or DEFAULT_METHODS, [b for b in options.weights if b != options.backend])
    suite = build_suite(tasks, options.scenes or SCENES, options.episodes, options.seed)
    store = RecordStore(options.out)
    work = plan(suite, methods, store.done())
    factory = partial(_episode_runner, str(options.bank), options.backend, dict(options.weights),
                      str(options.tasks_csv) if options.tasks_csv else None)
    run_plan(work, factory, store, options.workers, options.progress)
    meta = {
        "bank": str(options.bank),
        "episodes per (task, scene)": options.episodes,
        "seeds": f"{options.seed}…{options.seed + options.episodes - 1}",
        "tasks": len(tasks),
        "scenes": ",".join(options.scenes or SCENES),
        "backend": options.backend or "default",
    }
    return write_report(options.out, [m.name for m in methods], meta)


# ------------------------------------------------------------------------------------------------ report


@dataclass
class Row:
    """Aggregated figures of one method over a set of episodes."""

    method: str
    label: str
    sr: Rate
    dtm: Mean
    lifted: Rate
    outcomes: dict[str, int]

    def as_dict(self) -> dict:
        return {
            "method": self.method,
            "label": self.label,
            "sr": self.sr.as_dict(),
            "dtm": self.dtm.as_dict(),
            "lifted": self.lifted.as_dict(),
            "outcomes": self.outcomes,
        }


def _label(name: str) -> str:
    if name in METHODS:
        return METHODS[name].label
    if name.startswith("backend:"):
        return backend_method(name.split(":", 1)[1]).label
    return name


def summarise(records: Sequence[EpisodeRecord], method: str, seed: int = 0) -> Row:
    outcomes: dict[str, int] = defaultdict(int)
    for r in records:
        outcomes[r.outcome] += 1
    return Row(
        method,
        _label(method),
        success_rate([r.success for r in records]),
        bootstrap_mean([r.dtm for r in records], seed=seed),
        success_rate([r.lifted for r in records]),
        dict(sorted(outcomes.items())),
    )


def _group(records: Iterable[EpisodeRecord], **where: str) -> dict[str, list[EpisodeRecord]]:
    by_method: dict[str, list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        if all(getattr(r, k) == v for k, v in where.items()):
            by_method[r.method].append(r)
    return by_method


def _ordered(methods: Iterable[str], order: Sequence[str]) -> list[str]:
    rank = {m: i for i, m in enumerate(order)}
    return sorted(methods, key=lambda m: (rank.get(m, len(rank)), m))


def paired_vs(records: Sequence[EpisodeRecord], reference: str, other: str, seed: int = 0) -> Mean:
    """SR(reference) − SR(other) over the episodes both were run on, with a paired bootstrap interval."""
    ref = {r.episode: r.success for r in records if r.method == reference}
    oth = {r.episode: r.success for r in records if r.method == other}
    common = sorted(set(ref) & set(oth))
    return paired_difference([float(ref[e]) for e in common], [float(oth[e]) for e in common], seed=seed)


def build_report(records: Sequence[EpisodeRecord], method_order: Sequence[str], meta: dict | None = None) -> dict:
    """Every number of the report, as plain data (this is ``report.json``)."""
    report: dict = {"meta": meta or {}, "suites": {}, "per_task": {}, "paired": {}}
    suites = {
        "clutter": {"scene": "clutter"},
        "single/seen": {"scene": "single", "split": "seen"},
        "single/unseen": {"scene": "single", "split": "unseen"},
        "clutter/unseen": {"scene": "clutter", "split": "unseen"},
    }
    for suite, where in suites.items():
        groups = _group(records, **where)
        if groups:
            report["suites"][suite] = [summarise(groups[m], m).as_dict() for m in _ordered(groups, method_order)]
    for scene in SCENES:
        groups = _group(records, scene=scene)
        table: dict[str, dict[str, dict]] = {}
        for m in _ordered(groups, method_order):
            by_task: dict[str, list[EpisodeRecord]] = defaultdict(list)
            for r in groups[m]:
                by_task[r.task].append(r)
            table[m] = {t: success_rate([r.success for r in rs]).as_dict() for t, rs in sorted(by_task.items())}
        if table:
            report["per_task"][scene] = table
    for scene in SCENES:
        scene_records = [r for r in records if r.scene == scene]
        methods = {r.method for r in scene_records}
        if "full" not in methods:
            continue
        report["paired"][scene] = {
            m: paired_vs(scene_records, "full", m).as_dict() for m in _ordered(methods - {"full"}, method_order)
        }
    return report


def _pct(rate: dict) -> str:
    if rate["n"] == 0:
        return "–"
    return f"{100 * rate['rate']:.0f}% [{100 * rate['low']:.0f}, {100 * rate['high']:.0f}]"


def _dtm(mean: dict) -> str:
    if mean["n"] == 0 or mean["mean"] is None or math.isnan(mean["mean"]):
        return "–"
    return f"{mean['mean']:.3f} [{mean['low']:.3f}, {mean['high']:.3f}]"


def _frac(rate: dict) -> str:
    return f"{rate['successes']}/{rate['n']}"


def render_markdown(report: dict) -> str:
    """``report.md``: the tables a reader compares with the paper's Tables I and II."""
    lines: list[str] = []
    meta = report.get("meta", {})
    if meta:
        lines.append("Run: " + ", ".join(f"{k} = {v}" for k, v in meta.items()))
        lines.append("")
    titles = {
        "clutter": "Cluttered scenes (all tasks) — ablations and baselines (cf. paper Table II / Table I AVG)",
        "single/seen": "Single object, seen categories",
        "single/unseen": "Single object, unseen categories (not in the bank)",
        "clutter/unseen": "Cluttered scenes, unseen categories",
    }
    for suite, rows in report["suites"].items():
        lines += [f"### {titles.get(suite, suite)}", "",
                  "| method | SR [95% Wilson] | n | DTM [95% bootstrap] | lifted | outcomes |",
                  "|---|---|---|---|---|---|"]
        for row in rows:
            outcomes = ", ".join(f"{k} {v}" for k, v in row["outcomes"].items())
            lines.append(
                f"| {row['label']} | {_pct(row['sr'])} | {row['sr']['n']} | {_dtm(row['dtm'])} | "
                f"{_frac(row['lifted'])} | {outcomes} |"
            )
        lines.append("")
    for scene, paired in report["paired"].items():
        lines += [f"### Full pipeline minus each method, paired by episode ({scene})", "",
                  "| method | ΔSR [95% paired bootstrap] | pairs |", "|---|---|---|"]
        for m, d in paired.items():
            delta = "–" if d["n"] == 0 else (
                f"{100 * d['mean']:+.0f} pts [{100 * d['low']:+.0f}, {100 * d['high']:+.0f}]"
            )
            lines.append(f"| {_label(m)} | {delta} | {d['n']} |")
        lines.append("")
    for scene, table in report["per_task"].items():
        tasks = sorted({t for per in table.values() for t in per})
        lines += [f"### Per-task successes ({scene} scenes; cf. paper Table I)", "",
                  "| method | " + " | ".join(tasks) + " |", "|---|" + "---|" * len(tasks)]
        for m, per in table.items():
            cells = [_frac(per[t]) if t in per else "–" for t in tasks]
            lines.append(f"| {_label(m)} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def render_plot(report: dict, path: Path) -> None:
    """``sr.png``: SR per method with Wilson intervals, one panel per suite."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suites = list(report["suites"].items())
    if not suites:
        return
    fig, axes = plt.subplots(1, len(suites), figsize=(4.5 * len(suites), 4.2), squeeze=False)
    for ax, (suite, rows) in zip(axes[0], suites, strict=True):
        rates = [r["sr"]["rate"] if r["sr"]["n"] else 0.0 for r in rows]
        err = [[max(0.0, v - r["sr"]["low"]) for v, r in zip(rates, rows, strict=True)],
               [max(0.0, r["sr"]["high"] - v) for v, r in zip(rates, rows, strict=True)]]
        colors = ["tab:green" if r["method"] == "full" else "tab:gray" for r in rows]
        ax.bar(range(len(rows)), rates, yerr=err, color=colors, capsize=3)
        ax.set_xticks(range(len(rows)), [r["method"] for r in rows], rotation=60, ha="right", fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_title(f"{suite} (n/row ≈ {rows[0]['sr']['n']})", fontsize=9)
        ax.set_ylabel("success rate (95% Wilson)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(out: str | os.PathLike, method_order: Sequence[str], meta: dict | None = None) -> dict:
    """Read ``OUT/episodes.jsonl`` and write ``report.md``, ``report.json``, ``sr.png``; returns the report."""
    out = Path(out)
    records = RecordStore(out).load()
    report = build_report(records, method_order or list(METHODS), meta)
    (out / REPORT_JSON).write_text(json.dumps(_finite(report), indent=2, allow_nan=False))
    (out / REPORT_MD).write_text(render_markdown(report) + "\n")
    render_plot(report, out / REPORT_PNG)
    return report


def _finite(o: object) -> object:
    """NaN (no data) becomes null, so report.json is strict JSON."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    return o
