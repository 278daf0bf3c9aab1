"""Ingest speed on a full-size HOI4D clip: clips/s and the share of time in decode versus mining.

Generates one 1920×1080, 300-frame clip in the real layout (H.264 mp4, FFV1 16-bit depth, 300 palette
PNG masks, hand pickles), then times the per-clip job function (:func:`membank.ingest.clip_task.process_clip`,
which decodes only the frames it needs) next to a baseline reader that decodes every frame of the RGB
video, the depth video and all masks before mining (what a decode-everything-first loader does).

    .venv/bin/python benchmarks/ingest.py [--repeats 3] [--frames 300] [--keep DIR]

Writing the clip takes a minute or two (300 full-size PNG masks and two videos); ``--keep`` reuses it.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from membank.ingest import clip_task
from membank.ingest.contact import MiningOptions
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots, drawn, writer

CLIP = "ZY20210800001/H1/C2/N01/S100/s01/T1"


def make_clip(root: Path, frames: int) -> float:
    """Write the benchmark clip; returns seconds spent writing."""
    contact = frames // 2
    events = [writer.Event("Reachout", 0, contact - 10), writer.Event("Grasp", contact - 10, contact + 30),
              writer.Event("Pickup", contact + 30, contact + 60), writer.Event("putdown", contact + 60, frames)]
    t0 = time.perf_counter()
    c = drawn.draw_clip(width=1920, height=1080, num_frames=frames, contact_frame=contact, lazy=True, events=events)
    writer.write_clip(root, CLIP, c.frames, c.depth, c.masks, c.hands, c.events, c.intrinsics, c.camera_poses)
    return time.perf_counter() - t0


def decode_everything(roots: Hoi4dRoots) -> float:
    """Baseline decode: every RGB frame, every depth frame, every mask, as a decode-first loader would."""
    clip = Hoi4dClip(roots, CLIP)
    n = clip.num_frames
    t0 = time.perf_counter()
    clip.rgb(range(n))
    clip.depth(range(n))
    for t in range(n):
        clip.mask(t)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--keep", type=Path, help="write the clip here and keep it (reused when already there)")
    args = ap.parse_args()

    root = args.keep or Path(tempfile.mkdtemp(prefix="membank-bench-"))
    try:
        reuse = args.keep is not None and (root / CLIP / "action/color.json").is_file()
        write_s = 0.0 if reuse else make_clip(root, args.frames)
        roots = Hoi4dRoots.discover(root)
        spec = clip_task.ClipSpec(CLIP, roots)
        options = clip_task.IngestOptions("bench", MiningOptions())
        runs = []
        for _ in range(args.repeats):
            res = clip_task.process_clip(spec, options)
            if res.failure:
                raise SystemExit(f"benchmark clip failed: {res.failure}")
            runs.append(res)
        best = min(runs, key=lambda r: r.seconds)
        mining_s = best.seconds - best.io_seconds
        full_decode_s = min(decode_everything(roots) for _ in range(max(1, args.repeats // 2)))
        baseline_s = full_decode_s + mining_s

        written = "reused" if reuse else f"written in {write_s:.1f} s"
        print(f"clip: 1920x1080, {args.frames} frames ({written}); "
              f"{best.table.num_rows} triplet(s) per run; best of {args.repeats}")
        print(f"{'':28} {'s/clip':>8} {'clips/s':>8} {'decode':>8} {'mining':>8}")
        print(f"{'membank (needed frames)':28} {best.seconds:8.3f} {1 / best.seconds:8.2f} "
              f"{best.io_seconds / best.seconds:8.0%} {mining_s / best.seconds:8.0%}")
        print(f"{'baseline (decode all first)':28} {baseline_s:8.3f} {1 / baseline_s:8.2f} "
              f"{full_decode_s / baseline_s:8.0%} {mining_s / baseline_s:8.0%}")
        print(f"speed-up {baseline_s / best.seconds:.1f}x; per clip decode {best.io_seconds:.3f} s "
              f"(baseline {full_decode_s:.3f} s), mining {mining_s:.3f} s; single process, no parallelism")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
