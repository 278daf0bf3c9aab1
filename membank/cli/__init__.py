"""The ``membank`` command line: one verb per job, a module per verb group.

- :mod:`membank.cli.view`: ``view``
- :mod:`membank.cli.curate`: ``curate …``
- :mod:`membank.cli.export`: ``export …``, ``import …``
- :mod:`membank.cli.ingest`: ``ingest …``, ``capture-template``
- :mod:`membank.cli.info`: ``info``, ``sql``

The runtime (``pipeline``) adds its verbs (:mod:`pipeline.cli`) through the ``membank.commands`` entry point
group, so this package never imports it.
"""

from __future__ import annotations

from importlib.metadata import entry_points

import typer

from membank import __version__
from membank.cli import curate, export, info, ingest, view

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


# in this order, the order `membank --help` lists them in
for verbs in (view, curate, export, ingest, info):
    verbs.register(app)


def _register_plugins(target: typer.Typer) -> None:
    for ep in entry_points(group="membank.commands"):
        ep.load()(target)


def main() -> None:
    _register_plugins(app)
    app()
