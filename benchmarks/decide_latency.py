"""Latency of one decision (``pipeline.decide.decide``): pointing → ROI and mask → gesture retrieval → image
ranking → transfer → R_h → candidates → selection, on one CPU thread and on two, next to a reference.

Observations: cluttered 640×480 episodes of the synthetic world with their pointing and grasp gestures, as
the evaluation makes them (``prepare_episode(task, 'clutter', seed)`` over every task), rendered once by
this process and handed to the workers. The bank: ``--bank`` or, without it, one built here (``membank
synth hoi4d`` + ``membank ingest hoi4d`` of ``--clips`` clips, replicated under new triplet ids up to
``--min-triplets`` so that every per-bank cost is that of a bank of that size — what is retrieved is then
not that of a real bank of that size), with offline embeddings precomputed (``membank embed``). The
decision is the evaluation's full pipeline: offline backend, attention σ 3 cm, the runtime's **default**
``CandidateConfig`` (seeded per episode).

Each implementation × thread count runs in a fresh worker process pinned to that many cores with the
BLAS/OpenMP pools of that size: its first decision is the cold start (process start → first decision done,
imports and bank load included, the loading of the observations excluded), the next ``--observations`` are
warm. ``--impl reference`` is the runtime at ``--reference`` (default: the commit before this benchmark's
speed-ups), vendored into a temporary folder with ``git archive`` and imported from there, so the ratio of
the two holds on a noisy machine; it is slow, so it runs the first ``--reference-observations`` only.

    .venv/bin/python benchmarks/decide_latency.py [--bank BANK] [--observations 50] [--threads 1,2]
        [--impl both|new|reference] [--reference a700a20] [--reference-observations 12]
        [--candidates '{"num_seeds": 24}'] [--json timings.json]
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
REFERENCE = "a700a20"  # main before the issue-19 speed-ups
STAGES = ("pointing", "gesture_retrieval", "image_retrieval", "transfer", "rotation", "grasp")
TARGETS = {"p50": 0.150, "p95": 0.300, "cold": 2.0}  # seconds, one core
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def prepare_observations(n: int, path: Path) -> None:
    """``n`` cluttered episodes (tasks in turn, seeds 0, 1, …; those where a gesture was not sensed skipped)
    pickled as (name, observation, pointing hand, grasp hand, candidate seed), runtime types only."""
    try:
        from pipeline.eval.episode import prepare_episode
        from pipeline.eval.tasks import load_tasks
    except ImportError:  # the evaluation's pre-move layout
        from pipeline.sim.episode import prepare_episode
        from pipeline.sim.tasks import load_tasks

    tasks = load_tasks()
    names = sorted(tasks)
    out, i = [], 0
    while len(out) < n:
        task, seed = names[i % len(names)], i // len(names)
        i += 1
        prep = prepare_episode(tasks[task], "clutter", seed)
        try:
            # The evaluation hands decide what was sensed of each gesture (``.pose``; None: no hand found).
            pointing, grasp = (getattr(h, "pose", h) for h in (prep.pointing, prep.grasp))
            if pointing is not None and grasp is not None:
                out.append((f"{task}/clutter/{seed}", prep.observation, pointing, grasp, prep.candidate_seed))
        finally:
            prep.scene.close()
    path.write_bytes(pickle.dumps(out))


def build_bank(work: Path, clips: int, min_triplets: int) -> Path:
    """A bank of at least ``min_triplets`` triplets under ``work`` (built once; reused when present)."""
    bank_path = work / f"bank-{clips}x{min_triplets}"
    if (bank_path / "manifest.json").exists():
        return bank_path
    membank = [str(Path(sys.executable).with_name("membank"))]
    clip_dir, mined = work / f"clips-{clips}", work / f"mined-{clips}"
    subprocess.run([*membank, "synth", "hoi4d", str(clip_dir), "--clips", str(clips), "--no-progress"], check=True)
    # Exit code 1 = some clip failed (logged in the bank); the others are there.
    subprocess.run([*membank, "ingest", "hoi4d", str(clip_dir), "--out", str(mined)], check=False)
    return replicate(mined, bank_path, min_triplets)


def replicate(mined: Path, bank_path: Path, min_triplets: int) -> Path:
    """The triplets of the bank ``mined`` copied under new ids (``<id>~<k>``) into a new bank of at least
    ``min_triplets``, with offline embeddings."""
    import pyarrow as pa

    from membank.bank import Bank
    from pipeline.embeddings import embed_bank

    table = Bank.open(mined).read_triplets()
    if table.num_rows == 0:
        raise SystemExit(f"{mined} holds no triplets")
    copies = -(-min_triplets // table.num_rows)
    parts = []
    for k in range(copies):
        ids = [f"{t}~{k}" for t in table.column("triplet_id").to_pylist()]
        parts.append(table.set_column(table.schema.get_field_index("triplet_id"), "triplet_id", pa.array(ids)))
    bank = Bank.create(bank_path)
    bank.append(pa.concat_tables(parts), "replicated")
    embed_bank(bank_path, "offline", progress=False)
    return bank_path


def vendor(commit: str, dest: Path) -> Path:
    """The runtime packages at ``commit`` extracted under ``dest`` (an import root)."""
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "pipeline", "membank", "datasets"],
                             check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def worker(args: argparse.Namespace) -> None:
    """One process: the cold start, then every observation warm; JSON to stdout."""
    spawned = args.spawned
    t0 = time.time()
    observations = pickle.loads(Path(args.observations_file).read_bytes())[: args.count]
    loading = time.time() - t0

    from membank.bank import Bank
    from pipeline.candidates import CandidateConfig
    from pipeline.decide import DecideConfig, decide

    bank = Bank.open(args.bank)
    overrides = json.loads(args.candidates)
    if "depths" in overrides:
        overrides["depths"] = tuple(overrides["depths"])

    def run(item):
        _, obs, pointing, grasp, seed = item
        cfg = DecideConfig(attention_sigma=0.03, candidate_config=CandidateConfig(seed=seed, **overrides))
        t = time.perf_counter()
        try:
            d = decide(obs, pointing, grasp, bank, cfg)
        except ValueError as exc:  # PointingError included: the ray hits nothing
            return {"total": time.perf_counter() - t, "error": f"{type(exc).__name__}: {exc}"}
        total = time.perf_counter() - t
        return {"total": total, **{s: d.timings.get(s, 0.0) for s in STAGES},
                "candidates": len(d.candidates), "grasp_t": None if d.grasp is None else d.grasp.t.tolist()}

    # Cold: until the first decision that gets through (an observation whose pointing ray hits nothing
    # fails within milliseconds, before most of the runtime has run).
    next(r for r in map(run, observations) if "error" not in r)
    cold = time.time() - spawned - loading
    warm = [run(item) for item in observations]
    json.dump({"cold": cold, "warm": warm}, sys.stdout)


def run_worker(impl_root: Path | None, threads: int, count: int, bank: Path, observations: Path,
               candidates: str) -> dict:
    env = dict(os.environ, **{v: str(threads) for v in THREAD_VARS})
    if impl_root is not None:
        env["PYTHONPATH"] = str(impl_root)
    cores = sorted(os.sched_getaffinity(0))[:threads]
    cmd = [sys.executable, __file__, "--worker", "--bank", str(bank), "--observations-file", str(observations),
           "--count", str(count), "--candidates", candidates, "--spawned", repr(time.time())]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True,
                         preexec_fn=lambda: os.sched_setaffinity(0, cores))
    if out.returncode:
        raise SystemExit(f"worker {impl_root or 'new'} failed:\n{out.stderr}")
    return json.loads(out.stdout)


def percentiles(result: dict, n: int | None = None) -> dict[str, tuple[float, float]]:
    rows = [r for r in result["warm"][:n] if "error" not in r]
    return {k: (float(np.percentile([r[k] for r in rows], 50)), float(np.percentile([r[k] for r in rows], 95)))
            for k in (*STAGES, "total")}


def _same_decision(a: dict, b: dict) -> bool:
    if "error" in a or "error" in b:
        return a.get("error") == b.get("error")
    return a["grasp_t"] == b["grasp_t"] and a["candidates"] == b["candidates"]


def report(results: dict, ref_n: int) -> str:
    """One table: per stage p50 / p95 (ms) per implementation and thread count, cold start, and ratios."""
    cols = sorted(results)
    names = [f"{impl} {t}T (n={len(results[impl, t]['warm'])})" for impl, t in cols]
    errors = {c: sum("error" in r for r in results[c]["warm"]) for c in cols}
    head = f"{'stage':<18}" + "".join(f"{n:>26}" for n in names)
    lines = [head, f"{'':<18}" + "".join(f"{'p50 / p95 ms':>26}" for _ in cols)]
    stats = {c: percentiles(results[c]) for c in cols}
    for k in (*STAGES, "total"):
        lines.append(f"{k:<18}" + "".join(f"{stats[c][k][0] * 1e3:>15.0f} / {stats[c][k][1] * 1e3:>6.0f}"
                                            for c in cols))
    lines.append(f"{'cold start s':<18}" + "".join(f"{results[c]['cold']:>26.2f}" for c in cols))
    lines.append(f"{'failed (excluded)':<18}" + "".join(f"{errors[c]:>26d}" for c in cols))
    for t in sorted({t for _, t in cols}):
        if ("reference", t) in results and ("new", t) in results:
            ref, new = percentiles(results["reference", t]), percentiles(results["new", t], ref_n)
            pairs = zip(results["reference", t]["warm"], results["new", t]["warm"][:ref_n], strict=True)
            same = sum(_same_decision(a, b) for a, b in pairs)
            lines.append(f"same decision as the reference ({t}T: chosen grasp centre and number of candidates, or "
                         f"the same failure): {same}/{len(results['reference', t]['warm'])}")
            lines.append(f"speed-up {t}T on the same {ref_n} observations: p50 total "
                         f"{ref['total'][0] / new['total'][0]:.1f}x, grasp {ref['grasp'][0] / new['grasp'][0]:.1f}x, "
                         f"transfer {ref['transfer'][0] / new['transfer'][0]:.1f}x")
    if ("new", 1) in results:
        s, cold = stats["new", 1]["total"], results["new", 1]["cold"]
        met = {"p50": s[0] <= TARGETS["p50"], "p95": s[1] <= TARGETS["p95"], "cold": cold <= TARGETS["cold"]}
        lines.append("targets on one core (p50 ≤ 150 ms, p95 ≤ 300 ms, cold ≤ 2 s): "
                     + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in met.items()))
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bank", type=Path, help="A bank (default: build one under --work).")
    parser.add_argument("--work", type=Path, default=ROOT / "results" / "decide_latency")
    parser.add_argument("--clips", type=int, default=64, help="Clips to synthesise when building the bank.")
    parser.add_argument("--min-triplets", type=int, default=500)
    parser.add_argument("--observations", type=int, default=50)
    parser.add_argument("--threads", default="1,2")
    parser.add_argument("--impl", choices=("both", "new", "reference"), default="both")
    parser.add_argument("--reference", default=REFERENCE, help="Commit of the reference implementation.")
    parser.add_argument("--reference-observations", type=int, default=12)
    parser.add_argument("--candidates", default="{}",
                        help='CandidateConfig overrides as JSON, e.g. \'{"num_seeds": 24}\' (default: none).')
    parser.add_argument("--json", type=Path, help="Write every timing here.")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--observations-file", help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--spawned", type=float, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return

    args.work.mkdir(parents=True, exist_ok=True)
    bank = args.bank or build_bank(args.work, args.clips, args.min_triplets)
    obs_file = args.work / f"observations-{args.observations}.pkl"
    if not obs_file.exists():
        prepare_observations(args.observations, obs_file)
    impls = ("reference", "new") if args.impl == "both" else (args.impl,)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        roots = {"new": None}
        if "reference" in impls:
            roots["reference"] = vendor(args.reference, Path(tmp) / "reference")
        for threads in (int(t) for t in args.threads.split(",")):
            for impl in impls:
                count = args.reference_observations if impl == "reference" else args.observations
                results[impl, threads] = run_worker(roots[impl], threads, count, bank, obs_file, args.candidates)
                print(f"{impl} {threads}T: {len(results[impl, threads]['warm'])} decisions", flush=True)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"\ndecide latency at {commit} (reference {args.reference}), bank {bank}, "
          f"{args.observations} cluttered 640x480 observations, candidate overrides {args.candidates}")
    print(report(results, args.reference_observations))
    if args.json:
        args.json.write_text(json.dumps({f"{i}-{t}": r for (i, t), r in results.items()}, indent=1))


if __name__ == "__main__":
    main()
