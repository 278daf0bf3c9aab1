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


def register(app: typer.Typer) -> None:
    """Add ``synth`` (``synth hoi4d``) to the ``membank`` app."""
    app.add_typer(synth_app, name="synth")
