"""The ``membank`` command line: one verb per job.

membank's own verbs are registered here; the runtime (``pipeline``) adds its verbs through the
``membank.commands`` entry point group, so this package never imports it.
"""

from __future__ import annotations

from importlib.metadata import entry_points

import typer

from membank import __version__, cli_curate
from membank.ingest import cli as ingest_cli

app = typer.Typer(
    name="membank",
    help="Mine HOI video into a gesture → affordance memory bank, curate it, and run GAT-Grasp on it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"membank {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Gesture-conditioned affordance memory banks and the GAT-Grasp runtime."""


cli_curate.register(app)
ingest_cli.register(app)


def _register_plugins(target: typer.Typer) -> None:
    for ep in entry_points(group="membank.commands"):
        ep.load()(target)


def main() -> None:
    _register_plugins(app)
    app()
