"""``make demo``: the project's main job, end to end on generated data, through the real command line.

1. ``membank synth hoi4d``  — render a small set of synthetic clips in the real HOI4D layout;
2. ``membank ingest hoi4d`` — mine them into an affordance memory bank;
3. ``membank eval``         — a slice of the benchmark suite (docs/evaluation.md): the first test seeds of the
   cluttered seen-category tasks, the full pipeline against "w/o pointing", "w/o grasp gesture" and the
   Robo-ABC-style baseline, n, 95% intervals and the stage funnel per row (prints the table;
   OUT/eval/report.md, report.json, sr.png). A 16-triplet bank is far too small to separate methods;
   the benchmark's bank has 560;
4. ``membank episode --rrd`` — rerun recordings of a few episodes (OUT/episodes/*.rrd).

Each step is resumable (re-running the demo finishes an interrupted one). Timings go to OUT/demo.json.

    python -m pipeline.demo --out demo-out [--clips 16] [--episodes 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

DEMO_METHODS = ("full", "no_pointing", "no_grasp_gesture", "robo_abc")
RRD_EPISODES = (("mug.handle", 0), ("hammer.handle", 0))


def _membank() -> list[str]:
    exe = Path(sys.executable).with_name("membank")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("membank")
    return [found] if found else [sys.executable, "-c", "from membank.cli import main; main()"]


def _run(step: str, args: list[str], timings: dict[str, float], ok_codes: tuple[int, ...] = (0,)) -> None:
    print(f"\n=== {step}: membank {' '.join(args)}", flush=True)
    t = time.perf_counter()
    code = subprocess.call([*_membank(), *args])
    timings[step] = round(time.perf_counter() - t, 1)
    if code not in ok_codes:
        raise SystemExit(f"demo: step '{step}' failed with exit code {code}")
    print(f"=== {step}: {timings[step]:.1f} s", flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m pipeline.demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("demo-out"), help="Output folder (default demo-out).")
    parser.add_argument("--clips", type=int, default=16, help="Synthetic clips to render and ingest (default 16).")
    parser.add_argument("--episodes", type=int, default=3, help="Seeds per task in the evaluation (default 3).")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="Worker processes.")
    parser.add_argument("--seed", type=int, default=0, help="Seed of the synthetic set.")
    args = parser.parse_args(argv)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    clips, bank, results, rrd = out / "hoi4d", out / "bank", out / "eval", out / "episodes"
    timings: dict[str, float] = {}
    start = time.perf_counter()
    _run("synth", ["synth", "hoi4d", str(clips), "--clips", str(args.clips), "--seed", str(args.seed),
                   "--size", "640x360"], timings)
    # Exit code 1 = some clip failed to ingest (recorded in the bank's failure log); the bank is still usable.
    _run("ingest", ["ingest", "hoi4d", str(clips), "--out", str(bank), "--workers", str(args.workers)], timings,
         ok_codes=(0, 1))
    _run("eval", ["eval", "--bank", str(bank), "--out", str(results), "--episodes", str(args.episodes),
                  "--split", "test", "--scenes", "clutter", "--tasks", ",".join(_seen_tasks()),
                  "--methods", ",".join(DEMO_METHODS), "--workers", str(args.workers)], timings)
    from pipeline.eval.runner import SEED_SPLITS

    for task, seed in RRD_EPISODES:
        _run(f"episode {task}", ["episode", "--bank", str(bank), "--task", task, "--scene", "clutter",
                                 "--seed", str(SEED_SPLITS["test"] + seed), "--method", "full,robo_abc",
                                 "--rrd", str(rrd / f"{task}.clutter.{seed}.rrd")], timings)
    timings["total"] = round(time.perf_counter() - start, 1)
    (out / "demo.json").write_text(json.dumps({"timings_s": timings, "args": {k: str(v) for k, v in
                                                                             vars(args).items()}}, indent=2))
    print(f"\nDemo done in {timings['total']:.0f} s: {json.dumps(timings)}")
    print(f"Report: {results / 'report.md'} (+ report.json, sr.png); recordings: {rrd}/*.rrd "
          "(open with `rerun FILE`).")


def _seen_tasks() -> list[str]:
    from pipeline.eval.tasks import load_tasks

    return [name for name, t in load_tasks().items() if t.split == "seen"]


if __name__ == "__main__":
    main()
