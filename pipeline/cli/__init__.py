"""The runtime's verbs on the ``membank`` command line (registered through the ``membank.commands`` entry
point), a module per verb group as in :mod:`membank.cli`.

- :mod:`pipeline.cli.grasp`: ``grasp``, ``calibrate …``
- :mod:`pipeline.cli.eval`: ``episode``, ``eval``
- :mod:`pipeline.cli.robot`: ``robot …``
- :mod:`pipeline.cli.synth`: ``synth …``
- :mod:`pipeline.cli.embed`: ``embed``
"""

from __future__ import annotations

import typer

from pipeline.cli import embed, grasp, robot, synth
from pipeline.cli import eval as eval_verbs  # named so as not to shadow the builtin


def register(app: typer.Typer) -> None:
    """Add the runtime's verbs to ``app``, in the order ``membank --help`` lists them."""
    for verbs in (grasp, eval_verbs, robot, synth, embed):
        verbs.register(app)
