"""``membank curate …``: flag, unflag, relabel, dedupe, split, stats, log; every decision goes to the bank's
append-only curation log.

Examples::

    membank curate flag BANK 3f2a… 9b1c… --reason "hand occludes the handle"
    membank curate flag BANK --where "image_width < 32" --reason "tiny crop"
    membank curate dedupe BANK --dry-run
    membank curate split BANK --by instance --ratios 0.8,0.1,0.1
    membank curate stats BANK --outlier contacts-off-mask --flag
    membank curate log BANK

Heavy imports (duckdb, numpy …) happen inside the commands, so ``membank --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from membank.cli.common import BANK_ARG, WHERE_OPT, fail, open_bank

if TYPE_CHECKING:
    from membank.bank import Bank
    from membank.storage import Location

curate_app = typer.Typer(
    name="curate",
    help="Flag, relabel, dedupe and split triplets; every decision goes to the bank's append-only curation log.",
    no_args_is_help=True,
)

AUTHOR_OPT = typer.Option(None, "--author", help="Who decides (default: $MEMBANK_AUTHOR or the login name).")


def register(app: typer.Typer) -> None:
    """Add ``curate`` to the ``membank`` app."""
    app.add_typer(curate_app)


def _shown(path: Location, bank: Bank) -> str:
    """A log file's path relative to the bank."""
    return path.path.removeprefix(bank.root.path + "/")


def _ids_from(bank, ids: list[str], where: str | None, ids_file: Path | None, view: str = "bank") -> list[str]:
    """Ids given on the command line, in a file (or stdin), and matching ``where`` in ``view``."""
    out = list(ids)
    if ids_file is not None:
        text = sys.stdin.read() if str(ids_file) == "-" else ids_file.read_text()
        out += [line.split()[0] for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if where:
        con = bank.connect()
        try:
            out += [r[0] for r in con.execute(f"select triplet_id from {view} where {where}").fetchall()]
        except Exception as exc:  # duckdb's parser, binder and conversion errors alike
            fail(f"bad --where for bank {bank.root}: {exc}")
        finally:
            con.close()
    if not out:
        fail("no triplet ids: give IDs, --ids-from FILE (or - for stdin), or --where SQL")
    return list(dict.fromkeys(out))


@curate_app.command("flag")
def flag_cmd(
    bank_path: Path = BANK_ARG,
    ids: list[str] = typer.Argument(None, help="Triplet ids.", show_default=False),
    reason: str = typer.Option(..., "--reason", "-r", help="Why (kept in the log)."),
    where: str | None = WHERE_OPT,
    ids_from: Path | None = typer.Option(None, "--ids-from", help="File with one id per line ('-' = stdin)."),
    author: str | None = AUTHOR_OPT,
) -> None:
    """Reject triplets: the `bank` view drops them (nothing is deleted; `unflag` brings them back)."""
    from membank import curate

    bank = open_bank(bank_path)
    chosen = _ids_from(bank, ids or [], where, ids_from)
    try:
        path = curate.flag(bank, chosen, reason, author)
    except ValueError as exc:
        fail(str(exc))
    typer.echo(f"flagged {len(chosen)} triplet(s) → {_shown(path, bank)}")


@curate_app.command("unflag")
def unflag_cmd(
    bank_path: Path = BANK_ARG,
    ids: list[str] = typer.Argument(None, help="Triplet ids.", show_default=False),
    reason: str = typer.Option("", "--reason", "-r", help="Why (kept in the log)."),
    where: str | None = typer.Option(None, "--where", help="DuckDB SQL condition over the `triplets` view."),
    ids_from: Path | None = typer.Option(None, "--ids-from", help="File with one id per line ('-' = stdin)."),
    author: str | None = AUTHOR_OPT,
) -> None:
    """Undo flags: the triplets return to the `bank` view."""
    from membank import curate

    bank = open_bank(bank_path)
    chosen = _ids_from(bank, ids or [], where, ids_from, view="triplets")
    try:
        path = curate.unflag(bank, chosen, reason, author)
    except ValueError as exc:
        fail(str(exc))
    typer.echo(f"unflagged {len(chosen)} triplet(s) → {_shown(path, bank)}")


@curate_app.command("relabel")
def relabel_cmd(
    bank_path: Path = BANK_ARG,
    ids: list[str] = typer.Argument(None, help="Triplet ids.", show_default=False),
    field: str = typer.Option(..., "--field", help="category, category_id, task, task_id, event, part or split."),
    value: str = typer.Option(..., "--value", help="The new value."),
    reason: str = typer.Option("", "--reason", "-r", help="Why (kept in the log)."),
    where: str | None = WHERE_OPT,
    ids_from: Path | None = typer.Option(None, "--ids-from", help="File with one id per line ('-' = stdin)."),
    author: str | None = AUTHOR_OPT,
) -> None:
    """Overwrite a label of triplets in the `bank` view (the stored rows stay as ingested)."""
    from membank import curate

    bank = open_bank(bank_path)
    chosen = _ids_from(bank, ids or [], where, ids_from)
    try:
        path = curate.relabel(bank, chosen, field, value, reason, author)
    except ValueError as exc:
        fail(str(exc))
    typer.echo(f"relabelled {field} = {value!r} on {len(chosen)} triplet(s) → {_shown(path, bank)}")


@curate_app.command("dedupe")
def dedupe_cmd(
    bank_path: Path = BANK_ARG,
    gesture_threshold: float = typer.Option(
        0.05, "--gesture-threshold", min=0.0, help="Max RMS joint distance of canonical gestures (index-MCP lengths)."
    ),
    image_threshold: float = typer.Option(
        0.95, "--image-threshold", min=-1.0, max=1.0, help="Min cosine similarity of the image descriptors."
    ),
    embedding: str | None = typer.Option(
        None, "--embedding", help="Use BANK/embeddings/<MODEL>/ (default: the only model there, else a thumbnail)."
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Report the groups, record nothing."),
    author: str | None = AUTHOR_OPT,
) -> None:
    """Flag near-duplicates (same gesture AND same-looking crop), keeping the best of each group.

    Best = most contact points on its object mask, then the largest crop. Each flag's reason is
    'duplicate of <kept id>'.
    """
    from membank import curate

    bank = open_bank(bank_path)
    try:
        groups, model, path = curate.dedupe(bank, gesture_threshold, image_threshold, embedding, dry_run, author)
    except ValueError as exc:
        fail(str(exc))
    for g in groups:
        typer.echo(f"keep {g.keep}  drop {' '.join(g.drop)}")
    n = sum(len(g.drop) for g in groups)
    verb = "would flag" if dry_run else "flagged"
    where = f" → {_shown(path, bank)}" if path is not None else ""
    typer.echo(f"{len(groups)} duplicate group(s), {verb} {n} triplet(s) (image descriptor: {model}){where}")


@curate_app.command("split")
def split_cmd(
    bank_path: Path = BANK_ARG,
    by: str = typer.Option("instance", "--by", help="Keep each clip | instance | category in one split."),
    ratios: str = typer.Option("0.8,0.1,0.1", "--ratios", help="Comma-separated shares (by triplet count)."),
    names: str = typer.Option("train,val,test", "--names", help="Comma-separated split names."),
    seed: int = typer.Option(0, "--seed", help="Seed for the group order."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Report the split sizes, record nothing."),
    author: str | None = AUTHOR_OPT,
) -> None:
    """Assign every triplet in the `bank` view to a split (the view's `split` column), no group in two."""
    from membank import curate

    bank = open_bank(bank_path)
    try:
        shares = [float(x) for x in ratios.split(",")]
        assignment, path = curate.split(bank, by, shares, names.split(","), seed, dry_run, author)
    except ValueError as exc:
        fail(str(exc))
    for name in names.split(","):
        typer.echo(f"{name}: {sum(1 for s in assignment.values() if s == name)}")
    if path is not None:
        typer.echo(f"recorded → {_shown(path, bank)}")


@curate_app.command("stats")
def stats_cmd(
    bank_path: Path = BANK_ARG,
    outlier: list[str] = typer.Option(
        None, "--outlier", help="Run only these checks: tiny-crop, no-contacts, contacts-outside-crop, "
        "contacts-off-mask, bone-lengths (default: all)."
    ),
    ids_only: bool = typer.Option(False, "--ids", help="Print only the outliers' ids (one per line, for piping)."),
    flag: bool = typer.Option(False, "--flag", help="Flag the outliers found (reason: 'outlier: <check>: …')."),
    author: str | None = AUTHOR_OPT,
) -> None:
    """Counts per category / event / hand / split, and outliers (each check is a query; see --outlier)."""
    from membank import curate

    bank = open_bank(bank_path)
    try:
        found = curate.find_outliers(bank, outlier or curate.OUTLIERS)
    except ValueError as exc:
        fail(str(exc))
    if ids_only:
        for tid in dict.fromkeys(o.triplet_id for o in found):
            typer.echo(tid)
        return
    for key, rows in curate.stats(bank).items():
        typer.echo(f"{key}:")
        for name, n in rows:
            typer.echo(f"  {name:<28} {n}")
    typer.echo("outliers:")
    checks = outlier or curate.OUTLIERS
    for check in checks:
        hits = [o for o in found if o.check == check]
        typer.echo(f"  {check:<28} {len(hits)}")
        for o in hits[:10]:
            typer.echo(f"    {o.triplet_id}  {o.detail}")
        if len(hits) > 10:
            typer.echo(f"    … {len(hits) - 10} more (--outlier {check} --ids lists them all)")
    if flag and found:
        decisions = {}
        for o in found:
            decisions.setdefault(o.triplet_id, f"outlier: {o.check}: {o.detail}")
        path = curate.record(
            bank, [curate.Decision(t, "flag", r) for t, r in decisions.items()], "outliers", author, check_ids=False
        )
        typer.echo(f"flagged {len(decisions)} outlier(s) → {_shown(path, bank)}")


@curate_app.command("log")
def log_cmd(
    bank_path: Path = BANK_ARG,
    triplet: str | None = typer.Option(None, "--id", help="Only this triplet's history."),
    limit: int | None = typer.Option(None, "--limit", min=1, help="Only the latest N decisions."),
) -> None:
    """Show the curation history, oldest first."""
    from membank import curate

    bank = open_bank(bank_path)
    rows = curate.read_log(bank, triplet).to_pylist()
    if limit is not None:
        rows = rows[-limit:]
    if not rows:
        typer.echo("no curation decisions yet")
    for r in rows:
        change = f" {r['field']}={r['value']!r}" if r["action"] == "relabel" else ""
        stamp = r["time"].strftime("%Y-%m-%d %H:%M:%S")
        typer.echo(f"{stamp}  {r['author'] or '-':<10} {r['action']:<7} {r['triplet_id']}{change}  {r['reason'] or ''}")
