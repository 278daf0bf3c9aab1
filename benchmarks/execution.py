"""Cost and outcomes of executing grasps in the evaluation (``pipeline.eval.episode.execute``), next to a
reference implementation.

Grasps: cluttered evaluation episodes (``prepare_episode(task, 'clutter', seed)``, tasks in turn, seeds
0, 1, …), each contributing the oracle's grasp (the true target point and intended orientation, the
evaluation's ``oracle`` row: the same candidate generator and selection) and ``--extra`` further candidates
of the same generator drawn at random, so that refusals, collisions, misses and slips are among them, not
only successes. They are made once by this process (saved to ``--grasps-file``, reused when present) and
handed to the workers as plain arrays, so both implementations execute exactly the same grasps.

Each implementation runs in fresh worker processes on one core, taking turns over ``--chunks`` slices of
the episodes: a worker prepares each episode (not timed), executes its grasps, and reports per execution
the CPU seconds, the outcome and the scoring facts. The
reference is the evaluation at ``--reference`` (default: main before the execution speed-ups), vendored into
a temporary folder with ``git archive`` and imported from there, so the two are timed in the same run on
the same noisy machine. ``--repeat 2`` executes every grasp twice in a row in the new implementation (a
grasp executed again in the same process must give the same facts), and a second fresh new-implementation
process checks the same across processes.

    .venv/bin/python benchmarks/execution.py [--episodes 25] [--extra 2] [--reference 7c72b35]
        [--grasps-file /tmp/execution-grasps.pkl] [--repeat 2] [--chunks 4] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = "7c72b35"  # main before the execution speed-ups
SCENE = "clutter"
FACTS = ("outcome", "lifted", "part_contact")


def make_grasps(episodes: int, extra: int, path: Path) -> None:
    """``episodes`` cluttered episodes' grasps pickled as ``[(task, seed, [grasp fields, ...]), ...]``."""
    from dataclasses import replace

    from pipeline.candidates import CandidateConfig, generate_candidates
    from pipeline.eval.episode import prepare_episode
    from pipeline.eval.methods import ATTENTION_SIGMA, ORACLE_LAMBDA
    from pipeline.eval.tasks import load_tasks
    from pipeline.grasp import select_grasp

    tasks = load_tasks()
    names = sorted(tasks)
    out = []
    for i in range(episodes):
        task, seed = names[i % len(names)], i // len(names)
        prep = prepare_episode(tasks[task], SCENE, seed)
        try:
            # The runtime's sampler budget, seeded per episode (methods.Runtime.candidates_config).
            cfg = replace(CandidateConfig(), seed=prep.candidate_seed)
            cands = generate_candidates(prep.observation, cfg, attention_center=prep.target_cam,
                                        attention_sigma=ATTENTION_SIGMA)
            if not cands:
                continue
            _, oracle = select_grasp(cands, prep.R_intended_cam, ORACLE_LAMBDA, attention_center=prep.target_cam,
                                     attention_sigma=ATTENTION_SIGMA)
            rng = np.random.default_rng(seed)
            picks = [oracle] + [cands[int(j)] for j in rng.choice(len(cands), min(extra, len(cands)), replace=False)]
            out.append((task, seed, [_fields(g) for g in picks]))
        finally:
            prep.close()
    path.write_bytes(pickle.dumps(out))


def _fields(g) -> dict:
    return {"t": np.asarray(g.t, float), "R": np.asarray(g.R, float), "width": float(g.width),
            "depth": float(g.depth), "height": float(g.height)}


def worker(args: argparse.Namespace) -> None:
    """Prepare each episode, execute its grasps (``--repeat`` times each); JSON rows to stdout."""
    import pybullet

    from pipeline.eval.episode import execute, prepare_episode
    from pipeline.eval.tasks import load_tasks
    from pipeline.grasp import Grasp

    # The physics' share: every step counted and its CPU time summed (a microsecond a step, in both).
    stepping = {"cpu": 0.0, "steps": 0}
    step = pybullet.stepSimulation

    def counted_step(*a, **kw):
        t = time.thread_time()
        step(*a, **kw)
        stepping["cpu"] += time.thread_time() - t
        stepping["steps"] += 1

    pybullet.stepSimulation = counted_step
    tasks = load_tasks()
    rows = []
    for task, seed, grasps in pickle.loads(Path(args.grasps_file).read_bytes()):
        prep = prepare_episode(tasks[task], SCENE, seed)
        try:
            for k, fields in enumerate(grasps):
                grasp = Grasp(**fields)
                for rep in range(args.repeat):
                    stepping.update(cpu=0.0, steps=0)
                    c, w = time.process_time(), time.perf_counter()
                    facts = execute(prep, grasp)
                    rows.append({"grasp": f"{task}/{SCENE}/{seed}#{k}", "rep": rep, "cpu": time.process_time() - c,
                                 "wall": time.perf_counter() - w, "step_cpu": stepping["cpu"],
                                 "steps": stepping["steps"], **{f: facts[f] for f in FACTS},
                                 "message": facts["message"]})
        finally:
            prep.close()
    json.dump(rows, sys.stdout)


def run_worker(impl_root: Path | None, grasps_file: Path, repeat: int) -> list[dict]:
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if impl_root is not None:
        env["PYTHONPATH"] = str(impl_root)
    core = sorted(os.sched_getaffinity(0))[:1]
    cmd = [sys.executable, __file__, "--worker", "--grasps-file", str(grasps_file), "--repeat", str(repeat)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=impl_root or ROOT,
                         preexec_fn=lambda: os.sched_setaffinity(0, core))
    if out.returncode:
        raise SystemExit(f"worker {impl_root or 'new'} failed:\n{out.stderr}")
    return json.loads(out.stdout)


def vendor(commit: str, dest: Path) -> Path:
    """The packages at ``commit`` extracted under ``dest`` (an import root)."""
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "pipeline", "membank", "datasets"],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def _facts(rows: list[dict], rep: int = 0) -> dict[str, tuple]:
    return {r["grasp"]: tuple(r[f] for f in FACTS) for r in rows if r["rep"] == rep}


def _summary(name: str, rows: list[dict]) -> str:
    first = [r for r in rows if r["rep"] == 0]
    cpu = np.array([r["cpu"] for r in first])
    sr = np.mean([r["outcome"] == "success" for r in first])
    counts = {}
    for r in first:
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
    step_cpu = np.array([r["step_cpu"] for r in first])
    steps = np.array([r["steps"] for r in first])
    return (f"{name:<12} {cpu.mean():8.3f} {np.percentile(cpu, 50):8.3f} {np.percentile(cpu, 95):8.3f} "
            f"{step_cpu.mean():9.3f} {steps.mean():7.0f} {cpu.mean() - step_cpu.mean():8.3f} {100 * sr:6.1f}%  "
            f"{dict(sorted(counts.items()))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=25)
    ap.add_argument("--extra", type=int, default=2, help="random candidates per episode besides the oracle's")
    ap.add_argument("--reference", default=REFERENCE)
    ap.add_argument("--grasps-file", type=Path, default=Path(tempfile.gettempdir()) / "execution-grasps.pkl")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--chunks", type=int, default=4, help="turns the implementations take")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args)
    if not args.grasps_file.exists():
        make_grasps(args.episodes, args.extra, args.grasps_file)
    episodes = pickle.loads(args.grasps_file.read_bytes())
    print(f"{sum(len(g) for _, _, g in episodes)} grasps of {len(episodes)} episodes from {args.grasps_file}")
    ref, new, again = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        ref_root = vendor(args.reference, Path(tmp) / "ref")
        # The implementations take turns chunk by chunk, so a change in the machine's load during the run
        # falls on both alike.
        for i in range(args.chunks):
            chunk = Path(tmp) / f"chunk{i}.pkl"
            chunk.write_bytes(pickle.dumps(episodes[i :: args.chunks]))
            ref += run_worker(ref_root, chunk, 1)
            new += run_worker(None, chunk, args.repeat)
            again += run_worker(None, chunk, 1)
    print("CPU seconds per execution (first execution of each grasp); 'physics' = inside stepSimulation")
    print(f"{'impl':<12} {'mean':>8} {'p50':>8} {'p95':>8} {'physics':>9} {'steps':>7} {'rest':>8} {'SR':>7}  outcomes")
    print(_summary(f"ref {args.reference}", ref))
    print(_summary("new", new))
    a, b = _facts(ref), _facts(new)
    same = [k for k in a if a[k] == b.get(k)]
    print(f"identical facts (outcome, lifted, part contact) ref vs new: {len(same)}/{len(a)}")
    for k in a:
        if a[k] != b.get(k):
            print(f"  {k}: ref {a[k]}  new {b.get(k)}")
    reps = [_facts(new, r) for r in range(1, args.repeat)] + [_facts(again)]
    stable = sum(all(r.get(k) == b[k] for r in reps) for k in b)
    print(f"deterministic (same facts executed again in-process x{args.repeat - 1} and in a fresh process): "
          f"{stable}/{len(b)}")
    if args.json:
        args.json.write_text(json.dumps({"reference": ref, "new": new, "again": again}, indent=1))


if __name__ == "__main__":
    main()
