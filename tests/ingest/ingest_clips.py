"""Write drawn fixture clips in the HOI4D layout (small: 160×120, 30 frames)."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from membank.ingest.hoi4d import drawn, writer

CLIP = "ZY20210800001/H1/C2/N01/S100/s01/T1"


def write_drawn(root: Path, clip: str = CLIP, seed: int = 0, draw: dict | None = None,
                objposes=None, **options) -> drawn.DrawnClip:
    """Draw a clip (``draw`` = kwargs of :func:`drawn.draw_clip`) and write it under ``root``."""
    c = drawn.draw_clip(seed=seed, **(draw or {}))
    writer.write_clip(root, clip, c.frames, c.depth, c.masks, c.hands, c.events, c.intrinsics, c.camera_poses,
                      objposes=objposes, options=writer.WriterOptions(**options))
    return c


@dataclass
class CliResult:
    returncode: int
    stdout: str
    stderr: str


def membank(*args: str, timeout: float = 120, subprocess_run: bool = False) -> CliResult:
    """Run ``membank ARGS`` in this process (fast) or, with ``subprocess_run``, as a real process."""
    if subprocess_run:
        code = "import sys; from membank.cli import main; sys.argv = ['membank', *sys.argv[1:]]; main()"
        out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout)
        return CliResult(out.returncode, out.stdout, out.stderr)
    from typer.testing import CliRunner

    from membank.cli import app

    res = CliRunner().invoke(app, list(args))
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        raise res.exception
    return CliResult(res.exit_code, res.stdout, res.stderr)


def die_on_item(item):
    """For pool tests: the worker process dies on item 'die', sleeps a little otherwise."""
    import os
    import time

    if item == "die":
        os._exit(3)
    time.sleep(0.05)
    return item
