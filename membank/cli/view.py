"""``membank view``: triplets of a bank in rerun.

Examples::

    membank view BANK --where "category = 'Mug'" --limit 50 --save mugs.rrd
    membank view BANK --neighbours 3f2a… -k 6 --spawn

rerun is imported inside the command, so ``membank --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path

import typer

from membank.cli.common import BANK_ARG, WHERE_OPT, fail, open_bank


def register(app: typer.Typer) -> None:
    """Add ``view`` to the ``membank`` app."""
    app.command("view")(view)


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

    bank = open_bank(bank_path)
    if sum([save is not None, spawn, serve]) > 1:
        fail("choose one of --save, --spawn, --serve")
    if not (spawn or serve) and save is None:
        save = Path(f"{bank.root.name}.rrd")
    loader = _frame_loader(clips) if clips is not None else None
    rec = viz.new_recording()
    if neighbours is not None:
        try:
            hits = viz.gesture_neighbours(bank, neighbours, k)
        except ValueError as exc:
            fail(str(exc))
        blueprint = viz.neighbours_blueprint(*viz.neighbour_panels(hits))
    else:
        try:
            total = viz.count_rows(bank, where, limit)
        except ValueError as exc:
            fail(str(exc))
        if total == 0:
            fail(f"no triplets in bank {bank.root} match {where!r}" if where else f"bank {bank.root} is empty")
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
        fail(str(exc))
