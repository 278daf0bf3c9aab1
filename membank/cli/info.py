"""``membank info`` and ``membank sql``: what is in a bank, and DuckDB SQL over its views.

duckdb is imported inside the commands so ``membank --help`` stays fast.
"""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add ``info`` and ``sql`` to the ``membank`` app."""
    app.command("info")(info)
    app.command("sql")(sql)


def info(bank: str = typer.Argument(..., help="Bank folder or URI.")) -> None:
    """Summarise a bank: schema version, triplets per source, category, hand and event; ingest runs."""
    from membank.bank import Bank, BankError

    try:
        b = Bank.open(bank)
    except BankError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    m = b.manifest
    con = b.connect()
    total = con.execute("select count(*) from triplets").fetchall()[0][0]
    kept = con.execute("select count(*) from bank").fetchall()[0][0]
    typer.echo(f"bank {b.root}")
    typer.echo(f"  schema version {m.get('schema_version')}, created {m.get('created')}, updated {m.get('updated')}")
    typer.echo(f"  triplets {total} in {len(b.shards())} shards; {kept} after curation")
    for title, col in (("source", "source"), ("category", "category"), ("hand", "hand_side"), ("event", "event")):
        rows = con.execute(
            f"select coalesce({col}, '∅'), count(*) from triplets group by 1 order by 2 desc, 1"
        ).fetchall()
        typer.echo(f"  by {title}: " + (", ".join(f"{k} {n}" for k, n in rows) or "-"))
    models = b.embedding_models()
    typer.echo("  embeddings: " + (", ".join(models) or "-"))
    typer.echo(f"  curation log rows: {con.execute('select count(*) from curation').fetchall()[0][0]}")
    typer.echo(f"  runs ({len(m.get('runs', []))}):")
    for run in m.get("runs", []):
        last = run.get("last_summary", {})
        extra = (f", last: {last.get('clips_ok', 0)} ok / {last.get('clips_failed', 0)} failed / "
                 f"{last.get('clips_skipped', 0)} skipped") if last else ""
        typer.echo(f"    {run['run_id']}: +{run.get('appended', 0)} triplets, {run.get('skipped', 0)} duplicates "
                   f"skipped{extra} (updated {run.get('updated')})")


def sql(
    bank: str = typer.Argument(..., help="Bank folder or URI."),
    query: str = typer.Argument(..., help="SQL over the views triplets, bank, curation, embeddings_<model>."),
    fmt: str = typer.Option("table", "--format", "-f", help="table | csv | json"),
    max_rows: int = typer.Option(100, "--max-rows", help="Rows shown in table format (csv/json print all)."),
) -> None:
    """Run a DuckDB query on a bank, e.g. ``membank sql BANK "select category, count(*) from triplets group by 1"``.

    Binary columns print as ``<N bytes>`` in the table and base64 in csv/json.
    """
    import duckdb

    from membank.bank import Bank, BankError

    if fmt not in ("table", "csv", "json"):
        typer.echo(f"error: --format must be table, csv or json, not {fmt!r}", err=True)
        raise typer.Exit(2)
    try:
        con = Bank.open(bank).connect()
        cur = con.execute(query)
    except BankError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    except duckdb.Error as exc:
        typer.echo(f"SQL error: {exc}", err=True)
        raise typer.Exit(2) from None
    columns = [d[0] for d in cur.description] if cur.description else []
    rows = cur.fetchall()
    typer.echo(format_rows(columns, rows, fmt, max_rows), nl=False)


def format_rows(columns: list[str], rows: list[tuple], fmt: str, max_rows: int = 100) -> str:
    """Render query results as an aligned text table, CSV, or a JSON array of objects."""
    import base64
    import csv
    import io
    import json

    if fmt == "json":
        def conv(v):
            if isinstance(v, bytes | bytearray):
                return base64.b64encode(v).decode()
            if isinstance(v, list | tuple):
                return [conv(x) for x in v]
            if isinstance(v, dict):
                return {k: conv(x) for k, x in v.items()}
            if isinstance(v, int | float | str | bool) or v is None:
                return v
            return str(v)

        return json.dumps([dict(zip(columns, map(conv, r), strict=True)) for r in rows], indent=1) + "\n"
    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([base64.b64encode(v).decode() if isinstance(v, bytes | bytearray) else v for v in r])
        return buf.getvalue()

    def cell(v) -> str:
        if isinstance(v, bytes | bytearray):
            return f"<{len(v)} bytes>"
        if isinstance(v, float):
            return f"{v:.6g}"
        s = "NULL" if v is None else str(v)
        return s if len(s) <= 60 else s[:57] + "..."

    shown = [[cell(v) for v in r] for r in rows[:max_rows]]
    widths = [max([len(c)] + [len(r[i]) for r in shown]) for i, c in enumerate(columns)]
    lines = [" | ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)),
             "-+-".join("-" * w for w in widths)]
    lines += [" | ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)) for r in shown]
    more = f"({len(rows)} rows, first {max_rows} shown)" if len(rows) > max_rows else f"({len(rows)} rows)"
    return "\n".join([*lines, more]) + "\n"
