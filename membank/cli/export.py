"""``membank export …`` and ``membank import …``: a bank in another layout and back.

Examples::

    membank export robo-abc BANK memory/
    membank export parquet BANK mugs-bank/ --where "category = 'Mug'"
    membank import robo-abc memory/ NEW_BANK

Heavy imports happen inside the commands, so ``membank --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path

import typer

from membank.cli.common import BANK_ARG, WHERE_OPT, fail, open_bank

export_app = typer.Typer(name="export", help="Write (part of) a bank in another layout.", no_args_is_help=True)
import_app = typer.Typer(name="import", help="Build a bank from another layout.", no_args_is_help=True)


def register(app: typer.Typer) -> None:
    """Add ``export`` and ``import`` to the ``membank`` app."""
    app.add_typer(export_app)
    app.add_typer(import_app)


@export_app.command("robo-abc")
def export_robo_abc_cmd(
    bank_path: Path = BANK_ARG,
    out: Path = typer.Argument(..., help="Output folder (created; must be empty).", show_default=False),
    where: str | None = WHERE_OPT,
) -> None:
    """Robo-ABC memory layout: OUT/<category>/<name>.png + <name>.txt (one `x,y` contact point per line).

    A sidecar OUT/membank_triplets.parquet keeps the hand and the rest, so `membank import robo-abc` restores
    the triplets exactly.
    """
    from membank import export

    bank = open_bank(bank_path)
    try:
        n = export.export_robo_abc(bank, out, where)
    except ValueError as exc:
        fail(str(exc))
    typer.echo(f"wrote {n} triplet(s) to {out}")


@export_app.command("parquet")
def export_parquet_cmd(
    bank_path: Path = BANK_ARG,
    out: Path = typer.Argument(..., help="New bank folder (created; must be empty).", show_default=False),
    where: str | None = WHERE_OPT,
) -> None:
    """A filtered, self-contained bank: the `bank` view's rows (curation applied) plus their embeddings."""
    from membank import export

    bank = open_bank(bank_path)
    try:
        n = export.export_parquet(bank, out, where)
    except ValueError as exc:
        fail(str(exc))
    typer.echo(f"wrote a bank of {n} triplet(s) to {out}")


@import_app.command("robo-abc")
def import_robo_abc_cmd(
    folder: Path = typer.Argument(..., help="A Robo-ABC memory folder (<category>/<name>.png + .txt).",
                                  show_default=False),
    bank_path: Path = typer.Argument(..., help="Bank to add to (created when missing).", show_default=False),
) -> None:
    """Add a Robo-ABC memory folder to a bank (triplets need hands: from the sidecar of `membank export`).

    A bad entry (unreadable image, malformed or missing .txt, no hand in the sidecar) is reported and
    skipped; the exit code is then 1.
    """
    from membank import export
    from membank.bank import BankError

    try:
        result = export.import_robo_abc(folder, bank_path)
    except (ValueError, BankError) as exc:
        fail(str(exc))
    for problem in result.problems:
        typer.echo(f"skipped: {problem}", err=True)
    typer.echo(f"imported {result.appended} triplet(s) into {bank_path} ({result.skipped} already there, "
               f"{len(result.problems)} skipped)")
    if result.problems:
        raise typer.Exit(code=1)
