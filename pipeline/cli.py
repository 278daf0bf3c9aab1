"""The runtime's verbs on the ``membank`` command line (registered through the ``membank.commands`` entry point)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the runtime's verbs to ``app``."""
    from pipeline import grasp_cli

    grasp_cli.register(app)
    from pipeline import eval_cli

    eval_cli.register(app)
    from pipeline.robot import cli as robot_cli

    robot_cli.register(app)
    from pipeline.sim import synth_cli

    synth_cli.register(app)
    from pipeline import embed_cli

    embed_cli.register(app)
