"""The evaluation's report: SR, DTM, paired differences, the stage funnel, gesture sensing, target picks.

``OUT/report.md`` (the tables a reader compares with the paper's Tables I and II), ``OUT/report.json``
(the same numbers; per suite and method a ``"funnel"`` of counts) and ``OUT/sr.png``.

- SR intervals: Wilson score intervals; mean DTM and paired SR differences: seeded percentile bootstrap
  (:mod:`pipeline.metrics`). Each paired row states the half-width of its interval.
- **Funnel** (per suite and method, counts over its episodes): ``target_on_object`` (the pointed target,
  or without pointing the object the decision singled out, on the intended object), ``topk_has_part``
  (the gesture top-K holds a triplet of the target's category and part), ``source_matches_part`` (the
  transferred source is of that category and part), ``contact_on_part`` (C^T on the intended part),
  ``executed`` (the arm carried the grasp out: reachable, no collision first), ``success``. A stage the
  method does not have is null.
- **Target picks without pointing**: how often "w/o pointing" singles out the target, against chance
  (the mean of 1 / objects in the scene).
- **Gesture sensing**: the 3-D joint error of the gestures the runtime sensed (one value per episode).
"""

from __future__ import annotations

import json
import math
import os
import statistics
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from pipeline.eval.methods import METHODS, backend_method
from pipeline.eval.record import FUNNEL, EpisodeRecord, RecordStore
from pipeline.eval.scenes import SCENE_KINDS
from pipeline.metrics import Mean, Rate, bootstrap_mean, paired_difference, success_rate

REPORT_MD = "report.md"
REPORT_JSON = "report.json"
REPORT_PNG = "sr.png"


@dataclass
class Row:
    """Aggregated figures of one method over a set of episodes."""

    method: str
    label: str
    sr: Rate
    dtm: Mean
    dtm_crop: Mean
    lifted: Rate
    outcomes: dict[str, int]
    funnel: dict[str, int | None]

    def as_dict(self) -> dict:
        return {
            "method": self.method,
            "label": self.label,
            "sr": self.sr.as_dict(),
            "dtm": self.dtm.as_dict(),
            "dtm_crop": self.dtm_crop.as_dict(),
            "lifted": self.lifted.as_dict(),
            "outcomes": self.outcomes,
            "funnel": self.funnel,
        }


def _label(name: str) -> str:
    if name in METHODS:
        return METHODS[name].label
    if name.startswith("backend:"):
        return backend_method(name.split(":", 1)[1]).label
    return name


def funnel_counts(records: Sequence[EpisodeRecord]) -> dict[str, int | None]:
    """Per stage of :data:`FUNNEL`, how many records reached it (None when no record has the stage)."""
    out: dict[str, int | None] = {}
    for stage in FUNNEL:
        values = [r.funnel.get(stage) for r in records]
        out[stage] = None if all(v is None for v in values) else sum(bool(v) for v in values)
    return out


def summarise(records: Sequence[EpisodeRecord], method: str, seed: int = 0) -> Row:
    outcomes: dict[str, int] = defaultdict(int)
    for r in records:
        outcomes[r.outcome] += 1
    return Row(
        method,
        _label(method),
        success_rate([r.success for r in records]),
        bootstrap_mean([r.dtm for r in records], seed=seed),
        bootstrap_mean([r.dtm_crop for r in records], seed=seed),
        success_rate([r.lifted for r in records]),
        dict(sorted(outcomes.items())),
        funnel_counts(records),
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


def target_picks(records: Sequence[EpisodeRecord], method: str = "no_pointing") -> dict | None:
    """How often ``method`` singled out the target, against chance (mean 1 / objects), or None."""
    rs = [r for r in records if r.method == method and r.objects > 0]
    if not rs:
        return None
    return {"method": method, "picks": success_rate([bool(r.funnel.get("target_on_object")) for r in rs]).as_dict(),
            "chance": sum(1.0 / r.objects for r in rs) / len(rs)}


def gesture_sensing(records: Sequence[EpisodeRecord]) -> dict:
    """3-D joint error of the sensed gestures, one value per episode: n, sensed, median and mean (mm)."""
    per_episode = {r.episode: r.gesture_error_mm for r in records if r.gesture_error_mm}
    out = {}
    for gesture in ("pointing", "grasp"):
        values = [e.get(gesture) for e in per_episode.values()]
        sensed = [v for v in values if v is not None]
        out[gesture] = {"episodes": len(values), "sensed": len(sensed),
                        "median_mm": statistics.median(sensed) if sensed else None,
                        "mean_mm": statistics.fmean(sensed) if sensed else None}
    return out


SUITES = {
    "clutter/seen": {"scene": "clutter", "split": "seen"},
    "clutter/unseen": {"scene": "clutter", "split": "unseen"},
    "single/seen": {"scene": "single", "split": "seen"},
    "single/unseen": {"scene": "single", "split": "unseen"},
}


def build_report(records: Sequence[EpisodeRecord], method_order: Sequence[str], meta: dict | None = None) -> dict:
    """Every number of the report, as plain data (this is ``report.json``)."""
    report: dict = {"meta": meta or {}, "suites": {}, "per_task": {}, "paired": {}, "target_picks": {},
                    "gesture_sensing": {}}
    for suite, where in SUITES.items():
        suite_records = [r for r in records if all(getattr(r, k) == v for k, v in where.items())]
        groups = _group(suite_records)
        if not groups:
            continue
        report["suites"][suite] = [summarise(groups[m], m).as_dict() for m in _ordered(groups, method_order)]
        report["gesture_sensing"][suite] = gesture_sensing(suite_records)
        picks = target_picks(suite_records)
        if picks is not None:
            report["target_picks"][suite] = picks
        if "full" in groups:
            report["paired"][suite] = {m: paired_vs(suite_records, "full", m).as_dict()
                                       for m in _ordered(set(groups) - {"full"}, method_order)}
    for scene in SCENE_KINDS:
        groups = _group(records, scene=scene)
        table: dict[str, dict[str, dict]] = {}
        for m in _ordered(groups, method_order):
            by_task: dict[str, list[EpisodeRecord]] = defaultdict(list)
            for r in groups[m]:
                by_task[r.task].append(r)
            table[m] = {t: success_rate([r.success for r in rs]).as_dict() for t, rs in sorted(by_task.items())}
        if table:
            report["per_task"][scene] = table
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


def _count(value: int | None, n: int) -> str:
    return "–" if value is None else f"{value}/{n}"


TITLES = {
    "clutter/seen": "Cluttered scenes, seen categories — ablations and baselines (cf. paper Table II / Table I AVG)",
    "clutter/unseen": "Cluttered scenes, unseen categories (not in the bank)",
    "single/seen": "Single object, seen categories",
    "single/unseen": "Single object, unseen categories (not in the bank)",
}


def render_markdown(report: dict) -> str:
    """``report.md``: the tables a reader compares with the paper's Tables I and II, and the funnel."""
    lines: list[str] = []
    meta = report.get("meta", {})
    if meta:
        lines.append("Run: " + ", ".join(f"{k} = {v}" for k, v in meta.items()))
        lines.append("")
    for suite, rows in report["suites"].items():
        lines += [f"### {TITLES.get(suite, suite)}", "",
                  "| method | SR [95% Wilson] | n | DTM image [95% bootstrap] | DTM crop | lifted | outcomes |",
                  "|---|---|---|---|---|---|---|"]
        for row in rows:
            outcomes = ", ".join(f"{k} {v}" for k, v in row["outcomes"].items())
            lines.append(
                f"| {row['label']} | {_pct(row['sr'])} | {row['sr']['n']} | {_dtm(row['dtm'])} | "
                f"{_dtm(row['dtm_crop'])} | {_frac(row['lifted'])} | {outcomes} |"
            )
        lines += ["", f"Stage funnel ({suite}; counts of episodes; – = the method has no such stage):", "",
                  "| method | " + " | ".join(FUNNEL) + " |", "|---|" + "---|" * len(FUNNEL)]
        for row in rows:
            n = row["sr"]["n"]
            lines.append(f"| {row['label']} | " + " | ".join(_count(row["funnel"][k], n) for k in FUNNEL) + " |")
        lines.append("")
        if suite in report["paired"]:
            lines += [f"Full pipeline minus each method, paired by episode ({suite}):", "",
                      "| method | ΔSR [95% paired bootstrap] | ± half-width | pairs |", "|---|---|---|---|"]
            for m, d in report["paired"][suite].items():
                if d["n"] == 0:
                    lines.append(f"| {_label(m)} | – | – | 0 |")
                    continue
                half = 100 * (d["high"] - d["low"]) / 2
                lines.append(f"| {_label(m)} | {100 * d['mean']:+.1f} pts [{100 * d['low']:+.1f}, "
                             f"{100 * d['high']:+.1f}] | ±{half:.1f} | {d['n']} |")
            lines.append("")
        picks = report["target_picks"].get(suite)
        if picks:
            lines += [f"Without pointing, the decision singled out the target in {_pct(picks['picks'])} of "
                      f"{picks['picks']['n']} episodes; chance (1 / objects) is {100 * picks['chance']:.0f}%.", ""]
        sensing = report["gesture_sensing"].get(suite)
        if sensing:
            parts = []
            for g, v in sensing.items():
                err = "–" if v["median_mm"] is None else f"median {v['median_mm']:.1f} mm, mean {v['mean_mm']:.1f} mm"
                parts.append(f"{g} sensed in {v['sensed']}/{v['episodes']} episodes, 3-D joint error {err}")
            lines += ["Gestures: " + "; ".join(parts) + ".", ""]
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
