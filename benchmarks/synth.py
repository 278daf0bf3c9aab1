"""Synthetic clip set: render + write time of `membank synth hoi4d`, against drawing the room every frame.

The clip renderer draws the static room (table, wall) once per clip and z-merges it under each frame of
the moving hand and object (:func:`pipeline.sim.render.composite`); the baseline renders the whole scene
every frame, as a plain PyBullet loop would. Both give the same pictures (the script checks a clip).
Then the set is ingested with `membank ingest hoi4d`'s job runner and the mined contact points are scored
against the ground-truth sidecar as in benchmarks/contact_mining.py (which compares miners over seeds).

Wall time depends on how busy the machine is; CPU time (this process) less so. Both are printed.

Run: .venv/bin/python benchmarks/synth.py [--clips 12] [--size 640x360] [--frames 40] [--baseline-clips 4]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from membank.ingest import clip_task, jobs
from membank.ingest.hoi4d.paths import Hoi4dRoots, read_clip_list
from pipeline.sim.clips import plan_clips, read_truth, render_clip, synth_hoi4d


def _timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def _score(root: Path, bank_dir: Path) -> tuple[int, float, float, float]:
    from contact_mining import full_frame_points, score_points

    from membank.bank import Bank

    table = Bank.open(bank_dir).connect().execute(
        "select clip, crop_box, contact_points, image_width from triplets"
    ).fetchall()
    errors, on_part = [], []
    for clip, box, pts, w in table:
        full = full_frame_points({"crop_box": box, "contact_points": pts, "image_width": w})
        scored = score_points(full, read_truth(root, clip))
        errors += scored["errors"]
        on_part += scored["on_part"]
    return len(table), float(np.median(errors)), float(np.percentile(errors, 90)), float(np.mean(on_part))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", default="640x360")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--baseline-clips", type=int, default=4, help="clips rendered the baseline way (render only)")
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "synth"
        report, wall, cpu = _timed(lambda: synth_hoi4d(root, args.clips, args.seed, size, args.frames))
        print(f"set: {len(report.written)} clips {args.size} × {args.frames} frames, {len(report.failed)} failed")
        print(
            f"  membank synth hoi4d (render + write)  wall {wall:6.1f} s   cpu {cpu:6.1f} s   "
            f"{cpu / max(1, len(report.written)):.2f} cpu-s/clip"
        )

        specs = plan_clips(args.clips, args.seed, size=size, frames=args.frames)[: args.baseline_clips]
        _, fast_wall, fast_cpu = _timed(lambda: [render_clip(s) for s in specs])
        slow, slow_wall, slow_cpu = _timed(lambda: [render_clip(s, merge_backdrop=False) for s in specs])
        same = np.mean(np.abs(render_clip(specs[0]).frames.astype(int) - slow[0].frames).max(axis=-1) <= 2)
        n = len(specs)
        print(
            f"render only, {n} clips (cpu-s/clip)   room z-merged {fast_cpu / n:5.2f}   "
            f"room every frame (baseline) {slow_cpu / n:5.2f}   speed-up {slow_cpu / fast_cpu:4.1f}×   "
            f"(wall {fast_wall / n:.2f} vs {slow_wall / n:.2f}); same pixels: {same:.4f}"
        )

        bank_dir = Path(tmp) / "bank"
        roots = Hoi4dRoots.discover(root)
        clips = read_clip_list(root / "release.txt")
        _, iwall, _ = _timed(
            lambda: jobs.run_ingest(bank_dir, roots, clips, clip_task.IngestOptions(run_id="bench"), progress=False)
        )
        rows, median, p90, on_part = _score(root, bank_dir)
        print(
            f"ingest: {rows} triplets from {len(clips)} clips in {iwall:.1f} s; contact points vs truth: "
            f"median {median:.1f} px, p90 {p90:.1f} px, on the grasped part {on_part:.0%}"
        )


if __name__ == "__main__":
    main()
