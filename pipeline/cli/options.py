"""Command-line options several verbs share, parsed into :class:`pipeline.decide.DecideConfig` fields.

Nothing heavy is imported at module level, so ``membank --help`` stays fast.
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


HIERARCHY_HELP = (
    "Order of the two retrieval stages: image_first (the image's top-K, then the grasp gesture's most similar "
    "of them; the runtime's default, chosen on the evaluation's dev episodes) or gesture_first (the paper's "
    "Alg. 1: the gesture's top-K, then the image's most similar)."
)


def decide_overrides(transfer_radius: str | None = None, hierarchy: str | None = None) -> dict[str, object]:
    """The :class:`pipeline.decide.DecideConfig` fields the shared options set (``{}``: the runtime's defaults).

    Raises:
        typer.BadParameter: an option's value is not one it takes.
    """
    from pipeline.decide import HIERARCHIES

    out: dict[str, object] = dict(transfer_radius_overrides(transfer_radius))
    if hierarchy is not None:
        if hierarchy not in HIERARCHIES:
            raise typer.BadParameter(f"expected one of {', '.join(HIERARCHIES)}, got {hierarchy!r}",
                                     param_hint="--hierarchy")
        out["hierarchy"] = hierarchy
    return out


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
