"""``membank embed``: precompute the image embeddings of a bank's source crops.

Heavy imports (torch, transformers) happen inside the command so ``membank --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add ``embed`` to ``app``."""
    app.command("embed", no_args_is_help=True)(embed)


def embed(
    bank: Path = typer.Argument(..., help="The bank folder (made by `membank ingest`)."),
    model: str = typer.Option(
        "offline", "--model", help="Embedding backend: offline (no weights), clip or dinov2."
    ),
    weights: Path | None = typer.Option(
        None, "--weights",
        help="Local weights directory of a model backend (clip: openai/clip-vit-base-patch32 layout; "
        "dinov2: facebook/dinov2-base layout). Nothing is downloaded.",
    ),
    name: str | None = typer.Option(
        None, "--name", help="Folder under BANK/embeddings/ and DuckDB view embeddings_<name> (default: --model)."
    ),
    device: str = typer.Option("cpu", help="Torch device for model backends (cpu, cuda, cuda:1, mps)."),
    batch_size: int = typer.Option(32, min=1, help="Images per forward pass."),
    chunk_size: int = typer.Option(512, min=1, help="Rows per output part file (the unit of resumption)."),
) -> None:
    """Embed every triplet's source crop into BANK/embeddings/<name>/ (resumable).

    The runtime's image-ranking stage reads these instead of embedding the retrieved crops at every
    decision. Rerunning embeds only the triplets not yet stored; crops that cannot be decoded are logged
    to BANK/runs/embed-<name>/failures.jsonl and skipped.
    """
    from membank.bank import BankError
    from pipeline.embeddings import embed_bank
    from pipeline.features import WeightsNotFoundError

    try:
        result = embed_bank(bank, model, str(weights) if weights else None, device, name, batch_size, chunk_size)
    except (WeightsNotFoundError, BankError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from exc
    typer.echo(
        f"{result.written} embedded, {result.skipped} already there, {result.failed} failed"
        + (f" ({result.dim}-d)" if result.dim else "") + f" → {result.folder}"
    )
