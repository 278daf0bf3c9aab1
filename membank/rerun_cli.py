"""rerun's standard script flags on typer commands: ``--save / --spawn / --serve / --connect [--url] / --stdout``.

rerun's scripts take these through ``rr.script_add_args`` (argparse) and act on them with ``rr.script_setup`` /
``rr.script_teardown``. typer builds its options from a function's signature, so :func:`rerun_options` adds
typer options with the same names and help to a command and hands the command the argparse namespace
``rr.script_setup`` expects (tests/test_rerun_cli.py checks the names and help against ``rr.script_add_args``).

Two differences from rerun's scripts, both because a ``membank`` verb may be run where no display is:

- with none of the flags the command gets ``None`` and picks its own default (``view`` writes a file,
  ``grasp`` and ``episode`` record nothing) instead of spawning a viewer;
- so spawning a viewer is asked for with ``--spawn``, and rerun's ``--headless`` is the default.

rerun is imported when a recording starts, so ``membank --help`` stays fast.
"""

from __future__ import annotations

import argparse
import functools
import inspect
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

PARAMETER = "rerun_args"  # the keyword a decorated command receives the namespace as

# name → (takes a value, help): rerun's own, as rr.script_add_args defines them
RERUN_FLAGS: dict[str, tuple[bool, str]] = {
    "connect": (False, "Connect to an external viewer"),
    "serve": (False, "Host a GRPC & web server and open a web viewer connecting to it."),
    "url": (True, "Connect to this Rerun URL"),
    "save": (True, "Save data to a .rrd file at this path"),
    "stdout": (False, "Log data to standard output, to be piped into a Rerun Viewer"),
}
SPAWN_HELP = "Spawn a local rerun viewer and send the data to it"
SINKS = ("save", "spawn", "serve", "connect", "stdout")


def rerun_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add rerun's flags to the typer ``command``, which takes them as ``rerun_args: argparse.Namespace | None``
    (None when no flag was given). Two sinks at once, or ``--url`` without ``--connect``, exit with code 2."""
    signature = inspect.signature(command, eval_str=True)
    own = [p for p in signature.parameters.values() if p.name != PARAMETER]
    added = [_parameter("spawn", False, SPAWN_HELP)] + [_parameter(n, v, h) for n, (v, h) in RERUN_FLAGS.items()]

    @functools.wraps(command)
    def wrapper(**kwargs: Any) -> Any:
        flags = {p.name: kwargs.pop(p.name) for p in added}
        return command(**kwargs, **{PARAMETER: namespace(**flags)})

    wrapper.__signature__ = signature.replace(parameters=[*own, *added])  # type: ignore[attr-defined]
    wrapper.__annotations__ = {p.name: p.annotation for p in [*own, *added]}
    return wrapper


def _parameter(name: str, takes_value: bool, help: str) -> inspect.Parameter:
    option = typer.Option(None if takes_value else False, f"--{name}", help=help, show_default=False)
    annotation = str | None if takes_value else bool
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=option, annotation=annotation)


def namespace(save: str | Path | None = None, spawn: bool = False, serve: bool = False, connect: bool = False,
              url: str | None = None, stdout: bool = False) -> argparse.Namespace | None:
    """The namespace ``rr.script_setup`` takes for these flags; None when none is given."""
    chosen = [f"--{name}" for name, on in zip(SINKS, (save is not None, spawn, serve, connect, stdout), strict=True)
              if on]
    if len(chosen) > 1:
        _fail(f"choose one of {', '.join(chosen)}")
    if url is not None and not connect:
        _fail("--url needs --connect")
    if not chosen:
        return None
    return argparse.Namespace(save=None if save is None else str(save), headless=not spawn, serve=serve,
                              connect=connect, url=url, stdout=stdout)


RRD_HELP = "Save the rerun recording to this .rrd file: the same as --save."


def with_rrd(args: argparse.Namespace | None, rrd: str | Path | None) -> argparse.Namespace | None:
    """Fold a command's ``--rrd PATH`` (an alias of ``--save PATH``) into rerun's flags ``args``."""
    if rrd is None:
        return args
    if args is not None:
        _fail("--rrd is --save: give one of --rrd, --save, --spawn, --serve, --connect, --stdout")
    return save_to(rrd)


def save_to(path: str | Path) -> argparse.Namespace:
    """The namespace that writes the recording to ``path``."""
    args = namespace(save=path)
    assert args is not None
    return args


def start(args: argparse.Namespace, application_id: str,
          blueprint: rrb.BlueprintLike | None = None) -> rr.RecordingStream:
    """A recording sent where ``args`` say, with ``blueprint`` as its default layout (``rr.script_setup``). Each
    gets a fresh recording id: rerun's default id is shared by every recording of one process."""
    import rerun as rr

    if args.save is not None:
        Path(args.save).parent.mkdir(parents=True, exist_ok=True)
    return rr.script_setup(args, application_id, recording_id=uuid.uuid4(), default_blueprint=blueprint)


def finish(rec: rr.RecordingStream, args: argparse.Namespace) -> None:
    """Flush ``rec``, close its file, and with ``--serve`` keep serving until Ctrl-C (``rr.script_teardown``)."""
    import rerun as rr

    rec.flush()
    if args.save is not None:
        rec.disconnect()
    rr.script_teardown(args)


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)
