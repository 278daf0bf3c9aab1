"""``membank view``: triplets of a bank in rerun.

Examples::

    membank view BANK --where "category = 'Mug'" --limit 50 --save mugs.rrd
    membank view BANK --neighbours 3f2a… -k 6 --spawn

rerun is imported inside the command, so ``membank --help`` stays fast.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import typer

from membank import rerun_cli
from membank.cli.common import BANK_ARG, WHERE_OPT, fail, open_bank


def register(app: typer.Typer) -> None:
    """Add ``view`` to the ``membank`` app."""
    app.command("view")(view)


@rerun_cli.rerun_options
def view(
    bank_path: Path = BANK_ARG,
    where: str | None = WHERE_OPT,
    limit: int | None = typer.Option(None, "--limit", min=1, help="At most this many triplets."),
    neighbours: str | None = typer.Option(
        None, "--neighbours", help="Show this triplet and its top-K gesture neighbours side by side instead."
    ),
    k: int = typer.Option(5, "-k", "--k", min=1, help="How many neighbours with --neighbours."),
    clips: Path | None = typer.Option(
        None, "--clips", help="HOI4D root holding the clips: adds the source frame with its crop box."
    ),
    rerun_args: argparse.Namespace | None = None,
) -> None:
    """Look at triplets in rerun: crop + mask + contact points, the hand in 3D, its canonical gesture.

    Each triplet is one step of the `triplet` timeline. Where the recording goes: rerun's standard flags
    (--save FILE, --spawn, --serve, --connect [--url URL], --stdout); without any, it is written to
    BANK_NAME.rrd in the current folder (open it with `rerun FILE.rrd`).
    """
    from membank import viz

    bank = open_bank(bank_path)
    if rerun_args is None:
        rerun_args = rerun_cli.save_to(f"{bank.root.name}.rrd")
    loader = _frame_loader(clips) if clips is not None else None
    if neighbours is not None:
        try:
            hits = viz.gesture_neighbours(bank, neighbours, k)
        except ValueError as exc:
            fail(str(exc))
        blueprint = viz.neighbours_blueprint(*viz.neighbour_panels(hits))
    else:
        try:
            total = viz.count_rows(bank, where, limit)
        except ValueError as exc:
            fail(str(exc))
        if total == 0:
            fail(f"no triplets in bank {bank.root} match {where!r}" if where else f"bank {bank.root} is empty")
        blueprint = viz.bank_blueprint(with_source=loader is not None)
    rec = rerun_cli.start(rerun_args, viz.APPLICATION_ID, blueprint)
    if neighbours is not None:
        viz.log_neighbours(rec, bank, neighbours, hits)
        what = f"triplet {neighbours} and {len(hits)} gesture neighbour(s)"
    else:
        logged, found = viz.log_bank(rec, viz.iter_rows(bank, where, limit), loader, total, progress=total > 200)
        what = f"{logged} triplet(s)" + (f", {found} with their source frame" if loader else "")
    if rerun_args.save is not None:
        typer.echo(f"wrote {what} to {rerun_args.save} (open with: rerun {rerun_args.save})")
    elif rerun_args.serve:
        typer.echo(f"serving {what} to the web viewer; Ctrl-C to stop")
    else:  # to stderr: with --stdout, stdout carries the recording
        typer.echo(f"sent {what} to the viewer", err=True)
    rerun_cli.finish(rec, rerun_args)


def _frame_loader(clips_root: Path):
    """Source frame of a row from the HOI4D clips under ``clips_root``, or None when the clip is not there."""
    from membank.viz import clip_frame_loader

    try:
        return clip_frame_loader(clips_root)
    except ValueError as exc:
        fail(str(exc))
