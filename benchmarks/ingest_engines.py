"""Ingest throughput of the engines side by side: clips/s for ``local`` and ``ray`` with 1 and 2 workers.

Generates a set of drawn clips in the real HOI4D layout (default 16 clips of 640×480, 60 frames), then
ingests the same clips into a fresh bank with each engine and prints one line per configuration:

- ``local ×1``: in-process (the serial engine, the baseline);
- ``local ×2``: two worker processes (the process-pool engine);
- ``ray ×1`` / ``ray ×2``: Ray tasks on a fresh local 2-CPU cluster, at most 1 / 2 clips in flight. The
  cluster's startup is its own column; the run columns are the job alone.

Every run must produce the same triplets (checked), so the figures compare like with like. The last
column is the mean time a clip took inside its worker (reading + mining): the rest of a row's seconds is
engine overhead (process start, imports on fresh workers, result transfer) and waiting.

    .venv/bin/python benchmarks/ingest_engines.py [--clips 16] [--width 640] [--frames 60] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from membank.bank import Bank
from membank.ingest import clip_task, engines, jobs
from membank.ingest.hoi4d import Hoi4dRoots, drawn, writer


def make_dataset(root: Path, n: int, width: int, frames: int) -> list[str]:
    clips = []
    for i in range(n):
        clip = f"ZY20210800001/H{1 + i // 50}/C2/N{1 + i % 50:02d}/S100/s01/T1"
        c = drawn.draw_clip(width=width, height=width * 3 // 4, num_frames=frames, contact_frame=frames // 2,
                            seed=i, camera_shift=0.02 * (i % 3))
        writer.write_clip(root, clip, c.frames, c.depth, c.masks, c.hands, c.events, c.intrinsics, c.camera_poses)
        clips.append(clip)
    return clips


def run_once(root: Path, bank: Path, engine: engines.Engine) -> tuple[float, jobs.RunSummary, list[str]]:
    shutil.rmtree(bank, ignore_errors=True)
    roots = Hoi4dRoots.discover(root)
    clips = jobs.select_clips(roots)
    t0 = time.perf_counter()
    options = clip_task.IngestOptions(run_id="bench")
    summary = jobs.run_ingest(bank, roots, clips, options, engine=engine, progress=False)
    seconds = time.perf_counter() - t0
    ids = sorted(Bank.open(bank).read_triplets(["triplet_id"]).column("triplet_id").to_pylist())
    return seconds, summary, ids


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=16)
    ap.add_argument("--width", type=int, default=640, help="frame width (height = 3/4 of it)")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=2, help="runs per configuration (first and best are reported)")
    args = ap.parse_args()
    for key, value in {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_MODE": "disabled"}.items():
        os.environ.setdefault(key, value)

    work = Path(tempfile.mkdtemp(prefix="membank-engines-"))
    try:
        root, bank = work / "hoi4d", work / "bank"
        t0 = time.perf_counter()
        make_dataset(root, args.clips, args.width, args.frames)
        print(f"{args.clips} clips, {args.width}×{args.width * 3 // 4}, {args.frames} frames "
              f"(written in {time.perf_counter() - t0:.1f} s); {os.cpu_count()} CPUs here")

        import ray

        from membank.ingest.ray_engine import RayEngine

        configs = [("local", 1), ("local", 2), ("ray", 1), ("ray", 2)]
        # (first run, best run, summary of the best, cluster startup)
        results: dict[tuple[str, int], tuple[float, float, jobs.RunSummary, float]] = {}
        reference: list[str] | None = None
        for name, workers in configs:
            startup = 0.0
            if name == "ray":  # a fresh cluster per row: its first run starts cold, as a real job does
                t0 = time.perf_counter()
                ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
                startup = time.perf_counter() - t0
            runs = []
            for _ in range(args.repeats):
                engine = RayEngine(workers=workers) if name == "ray" else engines.make_engine(workers)
                seconds, summary, ids = run_once(root, bank, engine)
                reference = reference or ids
                if ids != reference:
                    raise SystemExit(f"{name} ×{workers} produced different triplets than the first run")
                runs.append((seconds, summary))
            if name == "ray":
                ray.shutdown()
            best = min(runs, key=lambda r: r[0])
            results[(name, workers)] = (runs[0][0], best[0], best[1], startup)

        base = results[("local", 1)][0]
        print(f"{'engine':<7} {'workers':>7} {'startup s':>9} {'1st run s':>9} {'clips/s':>8} {'vs local×1':>10} "
              f"{'best s':>7} {'clips/s':>8} {'triplets':>8} {'s/clip in worker':>16}")
        for (name, workers), (first, best, summary, startup) in results.items():
            n = summary.clips_ok
            print(f"{name:<7} {workers:>7} {startup:>9.1f} {first:>9.2f} {n / first:>8.2f} {base / first:>9.2f}× "
                  f"{best:>7.2f} {n / best:>8.2f} {summary.triplets_added:>8} "
                  f"{summary.worker_seconds / max(summary.clips_total, 1):>16.3f}")
        print("startup: starting the local Ray cluster (ray.init), once per job; not in the run columns. 1st run: "
              "fresh worker processes; best: of --repeats runs (Ray keeps its workers warm between runs, the "
              "local pool starts new ones each run).")
        for name in ("local", "ray"):
            f1, f2 = results[(name, 1)][0], results[(name, 2)][0]
            b1, b2 = results[(name, 1)][1], results[(name, 2)][1]
            print(f"{name}: 2 workers vs 1: {f1 / f2:.2f}× (1st run), {b1 / b2:.2f}× (best)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
