"""Synthetic clip sets shared by the mining benchmarks (contact_mining.py, gesture_retrieval.py): the same
command-line options and the same rendered sets, one per seed, kept under ``--work`` so a re-run (or the
other benchmark) skips the rendering."""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from membank.ingest.hoi4d.paths import read_clip_list


def add_set_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--clips", type=int, default=12)
    ap.add_argument("--size", default="640x360")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--work", type=Path, default=None, help="keep the rendered sets here (default: a temp dir)")
    ap.add_argument("-j", "--workers", type=int, default=2)


def render_sets(args: argparse.Namespace, work: Path) -> dict[int, Path]:
    """``{seed: root}`` of the sets ``args`` asks for, rendered under ``work`` where missing."""
    from pipeline.sim.clips import synth_hoi4d

    size = tuple(int(v) for v in args.size.split("x"))
    roots = {}
    for seed in (int(s) for s in args.seeds.split(",")):
        roots[seed] = work / f"seed{seed}"
        synth_hoi4d(roots[seed], args.clips, seed, size, args.frames, workers=args.workers)
    return roots


@contextmanager
def rendered_sets(description: str) -> Iterator[tuple[argparse.Namespace, dict[int, Path]]]:
    """Parse the set options from the command line and yield ``(args, {seed: root})``, the sets rendered under
    ``--work`` (kept) or a temporary directory (removed on exit)."""
    ap = argparse.ArgumentParser(description=description)
    add_set_arguments(ap)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        yield args, render_sets(args, args.work or Path(tmp))


def clip_ids(root: Path) -> list[str]:
    """The clip paths of one rendered set, in its ``release.txt`` order."""
    return [c.path for c in read_clip_list(root / "release.txt")]
