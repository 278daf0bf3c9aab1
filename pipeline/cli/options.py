"""Command-line options several verbs share, parsed into :class:`pipeline.decide.DecideConfig` fields.

Nothing heavy is imported here, so ``membank --help`` stays fast.
"""

from __future__ import annotations

import math

import typer

TRANSFER_RADIUS_HELP = (
    "Transfer the retrieved contact only onto the pointed object's points within this many metres of the "
    "pointed point, or 'none': over the whole pointed object, as the paper does. Default: the runtime's 0.02, "
    "chosen for the offline backend on the evaluation's dev episodes (docs/evaluation.md); with model "
    "backends (dift, dinov2) try both."
)


def transfer_radius_overrides(text: str | None) -> dict[str, float | None]:
    """``{}`` when the option is not given (the runtime's default), else ``{"transfer_radius": metres or None}``.

    Raises:
        typer.BadParameter: for anything but a positive finite number of metres or 'none'.
    """
    if text is None:
        return {}
    if text.strip().lower() == "none":
        return {"transfer_radius": None}
    try:
        radius = float(text)
    except ValueError:
        radius = math.nan
    if not math.isfinite(radius) or radius <= 0:
        raise typer.BadParameter(f"expected a positive radius in metres or 'none', got {text!r}",
                                 param_hint="--transfer-radius")
    return {"transfer_radius": radius}
