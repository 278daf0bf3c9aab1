"""Latency of the affordance transfer (``pipeline.transfer.transfer_points``, offline backend) on the
evaluation's crops, single-variant and with Robo-ABC's 8-variant TTA, next to a reference implementation.

The transfer inputs are those of the evaluation's decisions: cluttered 640×480 episodes of the synthetic
world (``prepare_episode(task, 'clutter', seed)`` over every task, as ``benchmarks/decide_latency.py``
makes them) run through ``pipeline.decide.decide`` with its defaults up to the call of ``transfer_points``,
which is recorded instead of run: the retrieved source crop and its contact points, the target ROI crop
with its estimated mask and depth, and ``allowed`` = the object's pixels within 2 cm of the pointed point.
The bank is the small synthetic one of the tests (``pipeline.testing.runtime_data.build_bank``: 128 px
source crops of the synthetic world), so what is retrieved is not what a real bank would give.

Each implementation runs in fresh worker processes pinned to one core with one BLAS/OpenMP thread, every
input single-variant and with TTA, after one warm-up transfer, ``--repeats`` times per worker; ``--rounds``
workers per implementation alternate with the other's, and each transfer's time is its fastest run (the
machine's noise only ever adds time). ``--reference`` (default: the commit before the transfer speed-ups)
is vendored into a temporary folder with ``git archive`` and imported from there, so the ratio of the two
holds on a noisy machine. Also reported: how many transferred points (and TTA winners) the two
implementations share exactly.

    .venv/bin/python benchmarks/transfer_latency.py [--observations 40] [--reference 7c72b35] [--repeats 2]
        [--rounds 2] [--work results/transfer_latency]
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
from decide_latency import THREAD_VARS, prepare_observations, vendor

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = "7c72b35"  # main before the transfer speed-ups
TARGET_P50 = 0.040  # seconds per single-variant transfer, one core


class _Recorded(Exception):
    """Raised by the recorder in place of the transfer: the decision need not go further."""

    def __init__(self, call: dict) -> None:
        super().__init__("transfer inputs recorded")
        self.call = call


def record_transfers(observations: Path, bank_root: Path, path: Path) -> int:
    """The ``transfer_points`` inputs of the decisions on ``observations``, pickled to ``path``; returns how
    many (decisions that fail before the transfer, e.g. a ray that hits nothing, are skipped)."""
    import pipeline.decide
    from pipeline.decide import DecideConfig, decide
    from pipeline.testing.runtime_data import build_bank

    def recorder(source, points, target, matcher, **options) -> None:
        raise _Recorded({"source": source, "points": points, "target": target, **options})

    bank = build_bank(bank_root)
    calls = []
    real = pipeline.decide.transfer_points
    pipeline.decide.transfer_points = recorder
    try:
        for name, obs, pointing, grasp, _ in pickle.loads(observations.read_bytes()):
            try:
                decide(obs, pointing, grasp, bank, DecideConfig())
            except _Recorded as rec:
                calls.append({"name": name, **rec.call})
            except ValueError:  # PointingError included: no transfer in this decision
                pass
    finally:
        pipeline.decide.transfer_points = real
    path.write_bytes(pickle.dumps(calls))
    return len(calls)


def worker(calls_file: Path, repeats: int) -> None:
    """One process: a warm-up, then every recorded transfer single-variant and with TTA, each ``repeats``
    times keeping the fastest; JSON to stdout."""
    from pipeline.features import load_matcher
    from pipeline.transfer import transfer_points

    calls = pickle.loads(calls_file.read_bytes())
    matcher = load_matcher("offline", None)
    out = {}
    for tta in (False, True):
        rows = []
        for i, call in enumerate([calls[0], *calls]):
            options = {k: call[k] for k in ("restrict_to_mask", "allowed")}
            best = np.inf
            for _ in range(repeats):
                t = time.perf_counter()
                r = transfer_points(call["source"], call["points"], call["target"], matcher, tta=tta, **options)
                best = min(best, time.perf_counter() - t)
            rows.append({"s": best, "points": r.points.tolist(), "variant": r.variant,
                         "confidence": r.confidence.tolist()})
            if i == 0:
                rows.pop()  # the warm-up
        out["tta" if tta else "single"] = rows
    json.dump(out, sys.stdout)


def run_worker(impl_root: Path | None, calls_file: Path, repeats: int) -> dict:
    env = dict(os.environ, **{v: "1" for v in THREAD_VARS})
    env["PYTHONPATH"] = str(impl_root or ROOT)
    core = sorted(os.sched_getaffinity(0))[:1]
    out = subprocess.run([sys.executable, __file__, "--worker", str(calls_file), "--repeats", str(repeats)],
                         env=env, capture_output=True, text=True, preexec_fn=lambda: os.sched_setaffinity(0, core))
    if out.returncode:
        raise SystemExit(f"worker {impl_root or 'new'} failed:\n{out.stderr}")
    return json.loads(out.stdout)


def fastest(a: dict | None, b: dict) -> dict:
    """Worker output ``b`` with each transfer's time the smaller of ``a``'s and ``b``'s."""
    if a is not None:
        for mode, rows in b.items():
            for row, prev in zip(rows, a[mode], strict=True):
                row["s"] = min(row["s"], prev["s"])
    return b


def report(results: dict[str, dict]) -> str:
    """p50 / p95 per mode and implementation, speed-ups, and how many results the two share exactly."""
    lines = [f"{'ms per transfer':<22}{'reference p50 / p95':>22}{'new p50 / p95':>18}{'speed-up p50':>14}"]
    for mode in ("single", "tta"):
        ref, new = ([r["s"] * 1e3 for r in results[impl][mode]] for impl in ("reference", "new"))
        label = f"{mode} (n={len(ref)})"
        lines.append(f"{label:<22}{np.median(ref):>13.1f} / {np.percentile(ref, 95):>6.1f}"
                     f"{np.median(new):>9.1f} / {np.percentile(new, 95):>6.1f}"
                     f"{np.median(ref) / np.median(new):>13.1f}x")
    for mode in ("single", "tta"):
        pairs = list(zip(results["reference"][mode], results["new"][mode], strict=True))
        points = [(np.array(a["points"]), np.array(b["points"])) for a, b in pairs]
        same = sum(int((pa == pb).all(axis=1).sum()) for pa, pb in points)
        total = sum(len(pa) for pa, _ in points)
        conf = max(float(np.abs(np.subtract(a["confidence"], b["confidence"])).max()) for a, b in pairs)
        line = f"{mode}: identical transferred points {same}/{total}, max |Δ confidence| {conf:.1e}"
        if mode == "tta":
            line += f", same winning variant {sum(a['variant'] == b['variant'] for a, b in pairs)}/{len(pairs)}"
        lines.append(line)
    p50 = np.median([r["s"] for r in results["new"]["single"]])
    lines.append(f"target p50 ≤ {TARGET_P50 * 1e3:.0f} ms single-variant on one core: "
                 f"{'met' if p50 <= TARGET_P50 else 'NOT met'}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--observations", type=int, default=40, help="Episodes to prepare (some have no transfer).")
    parser.add_argument("--reference", default=REFERENCE, help="Commit of the reference implementation.")
    parser.add_argument("--work", type=Path, default=ROOT / "results" / "transfer_latency")
    parser.add_argument("--repeats", type=int, default=2, help="Runs of each transfer per worker.")
    parser.add_argument("--rounds", type=int, default=2, help="Workers per implementation, alternating.")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker, args.repeats)
        return

    args.work.mkdir(parents=True, exist_ok=True)
    obs_file = args.work / f"observations-{args.observations}.pkl"
    if not obs_file.exists():
        prepare_observations(args.observations, obs_file)
    calls_file = args.work / f"transfers-{args.observations}.pkl"
    if not calls_file.exists():
        with tempfile.TemporaryDirectory() as tmp:
            record_transfers(obs_file, Path(tmp) / "bank", calls_file)
    n = len(pickle.loads(calls_file.read_bytes()))
    with tempfile.TemporaryDirectory() as tmp:
        roots = {"reference": vendor(args.reference, Path(tmp) / "reference"), "new": None}
        results = {}
        # Rounds alternate the two, so a stretch of load on the machine falls on both.
        for _ in range(args.rounds):
            for impl, root in roots.items():
                results[impl] = fastest(results.get(impl), run_worker(root, calls_file, args.repeats))
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    print(f"transfer latency at {commit} (reference {args.reference}), offline backend, {n} transfers recorded "
          f"from {args.observations} cluttered 640x480 episodes, one core, "
          f"fastest of {args.rounds} × {args.repeats} runs each")
    print(report(results))


if __name__ == "__main__":
    main()
