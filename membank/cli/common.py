"""What the ``membank`` verbs that read a bank share: its argument, the ``--where`` option, opening it."""

from __future__ import annotations

from pathlib import Path

import typer

BANK_ARG = typer.Argument(..., help="Bank folder (made by `membank ingest …`).", show_default=False)
WHERE_OPT = typer.Option(None, "--where", help="DuckDB SQL condition over the `bank` view's columns.")


def open_bank(path: Path):
    """The bank at ``path``; exits with code 2 and the reason when there is none."""
    from membank.bank import Bank, BankError

    try:
        return Bank.open(path)
    except BankError as exc:
        fail(str(exc))


def fail(message: str) -> None:
    """Print ``error: message`` and exit with code 2 (a usage error)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)
