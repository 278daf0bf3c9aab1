"""Write drawn fixture clips in the HOI4D layout (small: 160×120, 30 frames)."""

from __future__ import annotations

import subprocess
import sys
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


def membank(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    code = "import sys; from membank.cli import main; sys.argv = ['membank', *sys.argv[1:]]; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=timeout)
