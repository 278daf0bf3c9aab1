"""``membank episode`` (one simulated grasp episode) and ``membank eval`` (the task suite, scored like the paper).

The simulator, the runtime and the bank are imported inside the commands, so ``membank --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import typer

from membank import rerun_cli
from pipeline.cli.options import TRANSFER_RADIUS_HELP, transfer_radius_overrides


def register(app: typer.Typer) -> None:
    """Add ``episode`` and ``eval`` to ``app``."""
    app.command("episode", no_args_is_help=True)(episode)
    app.command("eval", no_args_is_help=True)(evaluate)


def _split(values: list[str] | None) -> list[str]:
    return [v.strip() for item in (values or []) for v in item.split(",") if v.strip()]


def _weights(items: list[str] | None) -> dict[str, str]:
    out = {}
    for item in _split(items):
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise typer.BadParameter(f"expected NAME=PATH, got {item!r}", param_hint="--backend-weights")
        out[name] = path
    return out


SPLIT_HELP = ("Episode seeds: 'dev' (seeds from 0; choose thresholds and designs here) or 'test' (seeds from 1000; "
              "report these).")


@rerun_cli.rerun_options
def episode(
    bank: Path = typer.Option(..., "--bank", help="Affordance memory bank (a folder made by `membank ingest`)."),
    task: str = typer.Option(..., "--task", help="Task name from pipeline/eval/tasks.csv, e.g. mug.handle."),
    scene: str = typer.Option("clutter", "--scene", help="'single' (the object alone) or 'clutter' (3–6 objects)."),
    seed: int = typer.Option(0, "--seed", help="Episode seed (dev 0–999, test 1000–1999): same task, scene and "
                                               "seed → the same episode."),
    methods: list[str] | None = typer.Option(
        None, "--method", "-m",
        help="Method(s) to run on the episode (repeat or comma-separate): full, no_pointing, no_transfer, "
        "no_rotation, paper_rotation, no_grasp_gesture, no_generator, robo_abc, robo_abc_object, ram, random_point, "
        "oracle (reference: the true target point and intended orientation), backend:<name>. Default: full.",
    ),
    backend: str | None = typer.Option(None, "--backend", help="Default feature backend (default: the runtime's)."),
    backend_weights: list[str] | None = typer.Option(
        None, "--backend-weights", help="NAME=PATH of local model weights for a backend (repeatable)."),
    transfer_radius: str | None = typer.Option(None, "--transfer-radius", help=TRANSFER_RADIUS_HELP),
    rrd: Path | None = typer.Option(None, "--rrd", help=rerun_cli.RRD_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print the records as JSON lines instead of a summary."),
    rerun_args: argparse.Namespace | None = None,
) -> None:
    """Run one grasp episode on the simulated SR3: scene → observation → pointing and grasp gestures →
    pipeline.decide → execution → score (success = lifted and held with both fingers on the intended part;
    DTM of the contact point against the part's mask).

    A rerun recording per method goes where rerun's standard flags say (--save FILE or --rrd FILE, --spawn,
    --serve, --connect [--url URL], --stdout); saved with several methods, one file per method, suffixed
    with its name. Without the flags, none is made."""
    from pipeline.eval.methods import resolve_methods, run_episode

    sink = rerun_cli.with_rrd(rerun_args, rrd)
    with tempfile.TemporaryDirectory(prefix="membank-episode-") as scratch:
        # the episode runner writes recordings to files; a live viewer gets them once they are written
        files = None
        if sink is not None:
            files = Path(sink.save) if sink.save is not None else Path(scratch) / "episode.rrd"
        try:
            chosen = resolve_methods(_split(methods) or ["full"])
            records = run_episode(bank, task, scene, seed, chosen, backend=backend,
                                  weights=_weights(backend_weights), rrd=files,
                                  decide_overrides=transfer_radius_overrides(transfer_radius))
        except (FileNotFoundError, ValueError, KeyError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        to_stderr = sink is not None and sink.stdout  # stdout carries the recording then
        for r in records:
            if as_json:
                typer.echo(json.dumps(r.to_json(), sort_keys=True), err=to_stderr)
            else:
                dtm = "–" if r.dtm != r.dtm else f"{r.dtm:.3f}"
                typer.echo(f"{r.method:18s} {r.episode}  {r.outcome:15s} success={r.success} lifted={r.lifted} "
                           f"part_contact={r.part_contact} DTM={dtm}" + (f"  ({r.error})" if r.error else ""),
                           err=to_stderr)
        if sink is not None and sink.save is None:
            _send_recordings(sorted(Path(scratch).glob("*.rrd")), sink)


def _send_recordings(files: list[Path], sink: argparse.Namespace) -> None:
    """Forward the recordings in ``files`` (each keeps its own recording id) to the viewer ``sink`` names."""
    rec = rerun_cli.start(sink, "membank_episode")
    for path in files:
        rec.log_file_from_path(path)
    rerun_cli.finish(rec, sink)


def evaluate(
    bank: Path = typer.Option(..., "--bank", help="Affordance memory bank (a folder made by `membank ingest`)."),
    out: Path = typer.Option(..., "--out", "-o", help="Results folder: episodes.jsonl (resume state), report.md, "
                                                      "report.json, sr.png."),
    episodes: int = typer.Option(10, "--episodes", "-n", help="Seeds per (task, scene)."),
    split: str = typer.Option("dev", "--split", help=SPLIT_HELP),
    seed: int = typer.Option(0, "--seed", help="First seed within the split; episodes use seed … seed + n − 1."),
    tasks: list[str] | None = typer.Option(None, "--tasks", "-t", help="Tasks (default: every task of the table)."),
    scenes: list[str] | None = typer.Option(None, "--scenes", help="Scene kinds (default: single,clutter)."),
    methods: list[str] | None = typer.Option(
        None, "--methods", "-m",
        help="Methods (default: every ablation and baseline; see `membank episode --help` for the names).",
    ),
    backend: str | None = typer.Option(None, "--backend", help="Default feature backend (default: the runtime's)."),
    backend_weights: list[str] | None = typer.Option(
        None, "--backend-weights",
        help="NAME=PATH of local model weights; each named backend also gets a full-pipeline row "
        "(the paper's SD → SD-DINOv2 → CLIP rows), e.g. clip=/models/clip-vit-base-patch32.",
    ),
    embedder: str | None = typer.Option(
        None, "--embedder",
        help="Image-ranking backend of every row (e.g. clip, as the paper ranks with CLIP whatever transfers; "
        "its weights come from --backend-weights). Default: each row's own backend if it embeds, else offline.",
    ),
    bank_where: str | None = typer.Option(
        None, "--bank-where",
        help="Retrieve only from the triplets passing this SQL predicate on the bank's `bank` view, e.g. a "
        "bank-size sweep: --bank-where \"hash(triplet_id) % 5 = 0\" (a fifth of the bank).",
    ),
    transfer_radius: str | None = typer.Option(None, "--transfer-radius", help=TRANSFER_RADIUS_HELP),
    workers: int = typer.Option(min(2, os.cpu_count() or 1), "--workers", "-j", help="Worker processes."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
    report_only: bool = typer.Option(False, "--report-only", help="Only rewrite the report from episodes.jsonl."),
) -> None:
    """Evaluate GAT-Grasp in simulation: every task × scene × seed, every method on the same episodes;
    prints and writes the per-task SR table, the ablation/baseline table with 95% intervals (Wilson for SR,
    bootstrap for DTM, in the full image and in the target crop), seen vs unseen, paired differences to the
    full pipeline with their interval widths, and each method's stage funnel. Resumable: re-run the same
    command to finish an interrupted run."""
    from pipeline.eval.record import RecordStore
    from pipeline.eval.report import write_report
    from pipeline.eval.runner import EvalOptions, run_eval

    try:
        if report_only:
            previous = out / "report.json"
            meta = json.loads(previous.read_text()).get("meta", {}) if previous.exists() else {}
            write_report(out, [], meta)
        else:
            options = EvalOptions(
                bank=bank, out=out, episodes=episodes, seed=seed, split=split, tasks=_split(tasks) or None,
                scenes=_split(scenes) or None, methods=_split(methods) or None, backend=backend,
                weights=_weights(backend_weights), workers=workers, progress=progress, bank_where=bank_where,
                embedder=embedder, decide_overrides=transfer_radius_overrides(transfer_radius),
            )
            run_eval(options)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo((out / "report.md").read_text())
    errors = sum(r.outcome == "error" for r in RecordStore(out).load())
    if errors:
        typer.echo(f"note: {errors} runs ended in an error; see 'error' in {out / 'episodes.jsonl'}", err=True)
