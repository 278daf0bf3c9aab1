"""CLI verbs for looking at and curating a bank: ``view``, ``curate …``, ``export …``, ``import …``.

Examples::

    membank view BANK --where "category = 'Mug'" --limit 50 --save mugs.rrd
    membank view BANK --neighbours 3f2a… -k 6 --spawn
    membank curate flag BANK 3f2a… 9b1c… --reason "hand occludes the handle"
    membank curate flag BANK --where "image_width < 32" --reason "tiny crop"
    membank curate dedupe BANK --dry-run
    membank curate split BANK --by instance --ratios 0.8,0.1,0.1
    membank curate stats BANK --outlier contacts-off-mask --flag
    membank curate log BANK
    membank export robo-abc BANK memory/
    membank export parquet BANK mugs-bank/ --where "category = 'Mug'"
    membank import robo-abc memory/ NEW_BANK

Heavy imports (rerun, duckdb, numpy …) happen inside the commands, so ``membank --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

curate_app = typer.Typer(
    name="curate",
    help="Flag, relabel, dedupe and split triplets; every decision goes to the bank's append-only curation log.",
    no_args_is_help=True,
)
export_app = typer.Typer(name="export", help="Write (part of) a bank in another layout.", no_args_is_help=True)
import_app = typer.Typer(name="import", help="Build a bank from another layout.", no_args_is_help=True)

BANK_ARG = typer.Argument(..., help="Bank folder (made by `membank ingest …`).", show_default=False)
WHERE_OPT = typer.Option(None, "--where", help="DuckDB SQL condition over the `bank` view's columns.")
AUTHOR_OPT = typer.Option(None, "--author", help="Who decides (default: $MEMBANK_AUTHOR or the login name).")


def register(app: typer.Typer) -> None:
    """Add this module's verbs to the ``membank`` app."""
    app.command("view")(view)
    app.add_typer(curate_app)
    app.add_typer(export_app)
    app.add_typer(import_app)


def _open(path: Path):
    from membank.bank import Bank, BankError

    try:
        return Bank.open(path)
    except BankError as exc:
        _fail(str(exc))


def _shown(path, bank) -> str:
    """A log file's path relative to the bank (local banks) or its URI."""
    return str(path.relative_to(bank.root)) if isinstance(path, Path) and isinstance(bank.root, Path) else str(path)


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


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
            _fail(f"bad --where for bank {bank.root}: {exc}")
        finally:
            con.close()
    if not out:
        _fail("no triplet ids: give IDs, --ids-from FILE (or - for stdin), or --where SQL")
    return list(dict.fromkeys(out))


# ------------------------------------------------------------------------------------------------- view


def view(
    bank_path: Path = BANK_ARG,
    where: str | None = WHERE_OPT,
    limit: int | None = typer.Option(None, "--limit", min=1, help="At most this many triplets."),
    neighbours: str | None = typer.Option(
        None, "--neighbours", help="Show this triplet and its top-K gesture neighbours side by side instead."
    ),
    k: int = typer.Option(5, "-k", "--k", min=1, help="How many neighbours with --neighbours."),
    clips: Path | None = typer.Option(
        None, "--clips", help="HOI4D root holding the clips: adds the source frame with its crop box."
    ),
    save: Path | None = typer.Option(None, "--save", help="Write the recording to this .rrd file."),
    spawn: bool = typer.Option(False, "--spawn", help="Open a local rerun viewer."),
    serve: bool = typer.Option(False, "--serve", help="Serve it to a web viewer (gRPC + http) until Ctrl-C."),
    web_port: int = typer.Option(9090, "--web-port", help="Web viewer port with --serve."),
) -> None:
    """Look at triplets in rerun: crop + mask + contact points, the hand in 3D, its canonical gesture.

    Each triplet is one step of the `triplet` timeline. Without --save/--spawn/--serve the recording is
    written to BANK_NAME.rrd in the current folder (open it with `rerun FILE.rrd`).
    """
    from membank import viz

    bank = _open(bank_path)
    if sum([save is not None, spawn, serve]) > 1:
        _fail("choose one of --save, --spawn, --serve")
    if not (spawn or serve) and save is None:
        save = Path(f"{bank.root.name}.rrd")
    loader = _frame_loader(clips) if clips is not None else None
    rec = viz.new_recording()
    if neighbours is not None:
        try:
            hits = viz.gesture_neighbours(bank, neighbours, k)
        except ValueError as exc:
            _fail(str(exc))
        blueprint = viz.neighbours_blueprint(*viz.neighbour_panels(hits))
    else:
        try:
            total = viz.count_rows(bank, where, limit)
        except ValueError as exc:
            _fail(str(exc))
        if total == 0:
            _fail(f"no triplets in bank {bank.root} match {where!r}" if where else f"bank {bank.root} is empty")
        blueprint = viz.bank_blueprint(with_source=loader is not None)
    if save is not None:
        rec.save(str(save), default_blueprint=blueprint)
    elif spawn:
        rec.spawn(default_blueprint=blueprint)
    else:
        import rerun as rr

        uri = rec.serve_grpc(default_blueprint=blueprint)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
    if neighbours is not None:
        viz.log_neighbours(rec, bank, neighbours, hits)
        what = f"triplet {neighbours} and {len(hits)} gesture neighbour(s)"
    else:
        logged, found = viz.log_bank(rec, viz.iter_rows(bank, where, limit), loader, total, progress=total > 200)
        what = f"{logged} triplet(s)" + (f", {found} with their source frame" if loader else "")
    rec.flush()
    if save is not None:
        rec.disconnect()
        typer.echo(f"wrote {what} to {save} (open with: rerun {save})")
    elif serve:
        typer.echo(f"serving {what}: open http://localhost:{web_port}/?url={uri} ; Ctrl-C to stop")
        try:
            import time

            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    else:
        typer.echo(f"sent {what} to the viewer")


def _frame_loader(clips_root: Path):
    """Source frame of a row from the HOI4D clips under ``clips_root``, or None when the clip is not there."""
    from membank.viz import clip_frame_loader

    try:
        return clip_frame_loader(clips_root)
    except ValueError as exc:
        _fail(str(exc))


# ------------------------------------------------------------------------------------------------ curate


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

    bank = _open(bank_path)
    chosen = _ids_from(bank, ids or [], where, ids_from)
    try:
        path = curate.flag(bank, chosen, reason, author)
    except ValueError as exc:
        _fail(str(exc))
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

    bank = _open(bank_path)
    chosen = _ids_from(bank, ids or [], where, ids_from, view="triplets")
    try:
        path = curate.unflag(bank, chosen, reason, author)
    except ValueError as exc:
        _fail(str(exc))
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

    bank = _open(bank_path)
    chosen = _ids_from(bank, ids or [], where, ids_from)
    try:
        path = curate.relabel(bank, chosen, field, value, reason, author)
    except ValueError as exc:
        _fail(str(exc))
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

    bank = _open(bank_path)
    try:
        groups, model, path = curate.dedupe(bank, gesture_threshold, image_threshold, embedding, dry_run, author)
    except ValueError as exc:
        _fail(str(exc))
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

    bank = _open(bank_path)
    try:
        shares = [float(x) for x in ratios.split(",")]
        assignment, path = curate.split(bank, by, shares, names.split(","), seed, dry_run, author)
    except ValueError as exc:
        _fail(str(exc))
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

    bank = _open(bank_path)
    try:
        found = curate.find_outliers(bank, outlier or curate.OUTLIERS)
    except ValueError as exc:
        _fail(str(exc))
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

    bank = _open(bank_path)
    rows = curate.read_log(bank, triplet).to_pylist()
    if limit is not None:
        rows = rows[-limit:]
    if not rows:
        typer.echo("no curation decisions yet")
    for r in rows:
        change = f" {r['field']}={r['value']!r}" if r["action"] == "relabel" else ""
        stamp = r["time"].strftime("%Y-%m-%d %H:%M:%S")
        typer.echo(f"{stamp}  {r['author'] or '-':<10} {r['action']:<7} {r['triplet_id']}{change}  {r['reason'] or ''}")


# ------------------------------------------------------------------------------------------------ export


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

    bank = _open(bank_path)
    try:
        n = export.export_robo_abc(bank, out, where)
    except ValueError as exc:
        _fail(str(exc))
    typer.echo(f"wrote {n} triplet(s) to {out}")


@export_app.command("parquet")
def export_parquet_cmd(
    bank_path: Path = BANK_ARG,
    out: Path = typer.Argument(..., help="New bank folder (created; must be empty).", show_default=False),
    where: str | None = WHERE_OPT,
) -> None:
    """A filtered, self-contained bank: the `bank` view's rows (curation applied) plus their embeddings."""
    from membank import export

    bank = _open(bank_path)
    try:
        n = export.export_parquet(bank, out, where)
    except ValueError as exc:
        _fail(str(exc))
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
        _fail(str(exc))
    for problem in result.problems:
        typer.echo(f"skipped: {problem}", err=True)
    typer.echo(f"imported {result.appended} triplet(s) into {bank_path} ({result.skipped} already there, "
               f"{len(result.problems)} skipped)")
    if result.problems:
        raise typer.Exit(code=1)
