"""``membank synth hoi4d``: render a set of synthetic clips in the real HOI4D layout.

Registered on the ``membank`` app by :func:`pipeline.cli.register`. Imports nothing heavy at import time
(PyBullet loads inside the command), so ``membank --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path

import typer

synth_app = typer.Typer(
    name="synth",
    help="Render synthetic data sets from the part-labelled PyBullet world.",
    no_args_is_help=True,
)


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"size must look like 640x360, got {text!r}") from None
    if w < 64 or h < 64:
        raise typer.BadParameter(f"size must be at least 64x64, got {text!r}")
    return w, h


@synth_app.command("hoi4d")
def synth_hoi4d_command(
    out: Path = typer.Argument(..., help="Output dataset root (merged HOI4D layout; created when missing)."),
    clips: int = typer.Option(12, "--clips", "-n", min=1, help="Number of clips in the set."),
    seed: int = typer.Option(0, "--seed", "-s", help="Seed of the set: same seed and options, same clips."),
    size: str = typer.Option("640x360", "--size", help="Frame size WxH (intrinsics: Kinect2 scaled to it)."),
    frames: int = typer.Option(40, "--frames", "-f", min=12, help="Frames per clip (15 fps)."),
    categories: list[str] | None = typer.Option(
        None,
        "--category",
        "-c",
        help="Categories to show, repeatable (default: every 'seen' category of pipeline/sim/tables/categories.csv).",
    ),
    workers: int = typer.Option(1, "--workers", "-j", min=1, help="Render in this many processes (same clips)."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show the progress bar."),
) -> None:
    """Render CLIPS synthetic clips into OUT: a hand reaches out, grasps a part, lifts it and puts it down.

    Writes the real HOI4D tree (mp4, FFV1 depth, palette masks, hand pickles, color.json, objpose, intrin.npy).

    `membank ingest hoi4d OUT` reads it like downloaded clips; the ground truth goes to OUT/_truth/.

    Re-running skips finished clips; a failing clip is logged in OUT/_truth/failures.jsonl, the set goes on.
    """
    from pipeline.sim.clips import FAILURES_FILE, synth_hoi4d

    width, height = _parse_size(size)
    try:
        report = synth_hoi4d(
            out, clips, seed, (width, height), frames, categories or None, progress=progress, workers=workers
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    typer.echo(
        f"{out}: {len(report.written)} clips written, {len(report.skipped)} already there, "
        f"{len(report.failed)} failed ({report.seconds:.1f} s)"
    )
    if report.failed:
        typer.echo(f"failures: {out / FAILURES_FILE}", err=True)
        raise typer.Exit(1)


@synth_app.command("label-parts")
def label_parts_command(
    bank: Path = typer.Argument(..., help="A bank ingested from synthetic clips (`membank ingest hoi4d CLIPS`)."),
    clips: Path = typer.Option(..., "--clips", help="The synthetic set the bank was ingested from (its _truth/)."),
) -> None:
    """Label each triplet mined from a synthetic clip with the part the clip's hand truly grasped.

    HOI4D names parts by palette label, and one label may cover two parts (a mug's body and handle); the
    evaluation's stage funnel needs the parts themselves. Writes curation 'relabel' rows of the field
    `part` (undo with `membank curate`); the runtime's decisions never read the field. Triplets of clips
    without a sidecar are left as they are. Prints the bank's composition (category × part × grasp type ×
    hand, from the sidecars).
    """
    from collections import defaultdict

    from membank.bank import Bank
    from membank.curate import relabel
    from pipeline.sim.clips import read_truth

    try:
        b = Bank.open(bank)
    except (FileNotFoundError, ValueError) as exc:
        raise typer.BadParameter(str(exc), param_hint="BANK") from None
    table = b.select(("triplet_id", "clip", "part"))
    rows = zip(*(table.column(c).to_pylist() for c in ("triplet_id", "clip", "part")), strict=True)
    by_part: dict[str, list[str]] = defaultdict(list)
    composition: dict[tuple[str, str, str, str], int] = defaultdict(int)
    missing = 0
    for triplet_id, clip, part in rows:
        try:
            truth = read_truth(clips, clip)
        except FileNotFoundError:
            missing += 1
            continue
        composition[(truth["category"], truth["grasped_part"], truth["grasp_type"], truth["hand_side"])] += 1
        if truth["grasped_part"] != part:
            by_part[truth["grasped_part"]].append(triplet_id)
    for part, ids in sorted(by_part.items()):
        relabel(b, ids, "part", part, reason=f"synthetic truth of {clips}")
    typer.echo("| category | part | grasp type | hand | triplets |\n|---|---|---|---|---|")
    for (cat, part, grasp, hand), n in sorted(composition.items()):
        typer.echo(f"| {cat} | {part} | {grasp} | {hand} | {n} |")
    typer.echo(f"{bank}: {sum(map(len, by_part.values()))} triplets relabelled "
               f"({', '.join(f'{p} {len(i)}' for p, i in sorted(by_part.items())) or 'none'}); "
               f"{missing} without a sidecar under {clips}")


def register(app: typer.Typer) -> None:
    """Add ``synth`` (``synth hoi4d``, ``synth label-parts``) to the ``membank`` app."""
    app.add_typer(synth_app, name="synth")
