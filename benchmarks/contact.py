"""Where the contact point lands: C^T of the full decision vs the pointed point p* (the "w/o transfer" contact).

Evaluation episodes (pipeline.eval: a rendered table scene, the simulated person's pointing and grasp
gestures as the runtime senses them) of the tasks the generated bank covers; the bank holds
``--per-entry`` triplets per (category, part, grasp type) of pipeline.testing.runtime_data.BANK_ENTRIES,
rendered from other instances.
A contact counts when it lies on the intended part's pixels. Also prints the median seconds per stage.

    python benchmarks/contact.py [--episodes 8] [--per-entry 4] [--backend offline] [--scene clutter]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import numpy as np

from pipeline.decide import DecideConfig, decide
from pipeline.pointing import PointingError
from pipeline.testing.runtime_data import BANK_ENTRIES, build_bank


def main() -> None:
    from pipeline.eval.episode import prepare_episode
    from pipeline.eval.tasks import load_tasks

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=8, help="seeds per task")
    ap.add_argument("--per-entry", type=int, default=4)
    ap.add_argument("--top-k", type=int, default=3)
    ap.add_argument("--backend", default="offline")
    ap.add_argument("--scene", default="single", help="scene kind: single | clutter")
    args = ap.parse_args()
    tasks = load_tasks()
    timings: dict[str, list[float]] = {}
    total = {"C^T": 0, "p*": 0, "n": 0}
    with tempfile.TemporaryDirectory() as tmp:
        bank = build_bank(Path(tmp) / "bank", args.per_entry)
        print(f"{args.scene} scenes; bank: {args.per_entry} triplets per entry, backend {args.backend}, "
              f"top-K {args.top_k}")
        for category, part, _, _ in BANK_ENTRIES:
            hits = {"C^T": 0, "p*": 0}
            n = failed = 0
            for seed in range(args.episodes):
                ep = prepare_episode(tasks[f"{category}.{part}"], args.scene, seed)
                try:
                    if ep.pointing.pose is None:  # the detector found no pointing hand
                        raise PointingError(ep.pointing.why)
                    d = decide(ep.observation, ep.pointing.pose, ep.grasp.pose, bank,
                               DecideConfig(generator=False, top_k=args.top_k, backend=args.backend))
                except (PointingError, ValueError):
                    failed += 1
                    continue
                finally:
                    ep.close()
                n += 1
                for key, px in (("C^T", d.contact_pixel), ("p*", d.target_pixel)):
                    u, v = np.round(px).astype(int)
                    hits[key] += bool(ep.part_mask[v, u])
                for stage, s in d.timings.items():
                    timings.setdefault(stage, []).append(s)
            total["C^T"] += hits["C^T"]
            total["p*"] += hits["p*"]
            total["n"] += n
            print(f"  {category + '.' + part:15s}C^T on part {hits['C^T']}/{n}   p* on part {hits['p*']}/{n}"
                  + (f"   ({failed} pointing failures)" if failed else ""))
    print(f"  all            C^T on part {total['C^T']}/{total['n']}   p* on part {total['p*']}/{total['n']}")
    print("median seconds per stage: " + ", ".join(f"{k} {statistics.median(v):.3f}" for k, v in timings.items()))


if __name__ == "__main__":
    main()
