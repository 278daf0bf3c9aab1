"""Grasp candidates executed on the simulated SR3, on single-object scenes of the synthetic world.

For every category of the synthetic world (``--seeds`` scenes each, built by pipeline.eval.scenes), the
scene is rendered by its static camera, candidates come from ``pipeline.candidates.generate_candidates``
(default config, the object's mask for seeds), and the best ``--top-k`` are executed one after the other,
each in the scene rebuilt afresh (``pipeline.eval.scenes.rebuild_scene``), until one lifts the object ≥ 10 cm
with both fingers on it.

Side by side, the baseline: one top-down grasp at the object's visible centroid with the fingers across
its narrowest horizontal extent (what a pipeline without a generator would try).

Figures: per scene the number of candidates, seconds to prepare the cloud and to sample, the rank of the
first candidate that succeeded, seconds per executed attempt; then the share of objects with at least one
successful candidate (the issue's bar: ≥ 90 %), top-1 success, and the baseline's success.

With ``--kind clutter`` the target stands among 2–5 other objects (obstacles for the checks; a grasp that
lifts another object counts as ``wrong_object``).

Run: .venv/bin/python benchmarks/robot_candidates.py [--seeds 2] [--top-k 10] [--categories mug,hammer]
     [--kind single|clutter]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def baseline_grasp(obs, mask):
    """Top-down at the visible centroid, closing across the narrow horizontal extent (camera frame)."""
    from membank.camera import depth_to_points
    from pipeline.grasp import Grasp

    T = obs.T_base_cam
    pts = depth_to_points(obs.depth, obs.intrinsics)[mask & (obs.depth > 0)]
    base = pts @ T[:3, :3].T + T[:3, 3]
    xy = base[:, :2] - base[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    minor = np.array([*vt[1], 0.0])
    extent = float(np.ptp(xy @ vt[1]))
    top = float(np.percentile(base[:, 2], 95))
    t_base = np.array([*base[:, :2].mean(axis=0), max(top - 0.02, 0.025)])
    R_base = np.column_stack([[0.0, 0.0, -1.0], minor, np.cross([0.0, 0.0, -1.0], minor)])
    g = Grasp(t=t_base, R=R_base, width=min(extent + 0.03, 0.12), depth=0.02)
    return g.transformed(np.linalg.inv(T))


def run_scene(task, seed: int, top_k: int, kind: str = "single") -> dict:
    from pipeline.candidates import generate_candidates
    from pipeline.eval.scenes import build_scene, rebuild_scene
    from pipeline.robot.execute import execute_grasp

    scene = build_scene(task, kind, np.random.default_rng(seed))
    try:
        obs, frame = scene.observe()
        mask = scene.target.mask(frame.body)
        t0 = time.perf_counter()
        cands = generate_candidates(obs, object_mask=mask)
        t_cand = time.perf_counter() - t0
        timing = cands[0].extras.get("timing", {}) if cands else {}

        def attempt(grasp) -> tuple[str, float]:
            world = rebuild_scene(scene, rng=np.random.default_rng(seed))  # the build's, for a replay
            try:
                robot, target = world.robot, world.target
                t0 = time.perf_counter()
                result = execute_grasp(robot, robot.gripper, grasp, obs.T_base_cam,
                                       object_height=lambda: float(target.pose()[2, 3]))
                seconds = time.perf_counter() - t0
                # In clutter the lifted object must be the target.
                if result.success and robot.held_body() != target.body_id:
                    return "wrong_object", seconds
                return result.outcome, seconds
            finally:
                world.close()

        outcomes, t_exec = [], []
        for g in cands[:top_k]:
            outcome, seconds = attempt(g)
            outcomes.append(outcome)
            t_exec.append(seconds)
            if outcome == "success":
                break
        base, _ = attempt(baseline_grasp(obs, mask))
        return {
            "category": task.category, "candidates": len(cands), "seconds_candidates": t_cand,
            "seconds_cloud": timing.get("cloud"), "seconds_sample": timing.get("sample"),
            "outcomes": outcomes, "first_success": outcomes.index("success") + 1 if "success" in outcomes else None,
            "seconds_per_attempt": float(np.mean(t_exec)) if t_exec else None, "baseline": base,
        }
    finally:
        scene.close()


def main() -> None:
    from pipeline.eval.tasks import load_tasks

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2, help="scenes per category")
    ap.add_argument("--top-k", type=int, default=10, help="candidates tried per scene")
    ap.add_argument("--categories", default="", help="comma-separated subset")
    ap.add_argument("--kind", default="single", choices=("single", "clutter"),
                    help="scene kind (clutter: the target among 2–5 other objects, which are obstacles)")
    ap.add_argument("--out", type=Path, default=None, help="write the per-scene records as JSON")
    args = ap.parse_args()

    by_category = {}
    for task in load_tasks().values():
        by_category.setdefault(task.category, task)
    wanted = [c for c in args.categories.split(",") if c] or list(by_category)
    rows = []
    head = ("scene", "cands", "cloud s", "sample s", "1st ok", "s/try", "baseline")
    print(f"{head[0]:16s} {head[1]:>5s} {head[2]:>8s} {head[3]:>8s} {head[4]:>6s} {head[5]:>6s}  {head[6]:10s}")
    for cat in wanted:
        for seed in range(args.seeds):
            r = run_scene(by_category[cat], 1000 + seed, args.top_k, args.kind)
            rows.append(r)
            first = str(r["first_success"]) if r["first_success"] else "-"
            per = f"{r['seconds_per_attempt']:.2f}" if r["seconds_per_attempt"] else "-"
            cloud = f"{r['seconds_cloud']:.2f}" if r["seconds_cloud"] is not None else "-"
            sample = f"{r['seconds_sample']:.2f}" if r["seconds_sample"] is not None else "-"
            print(f"{cat + '/' + str(seed):16s} {r['candidates']:5d} {cloud:>8s} {sample:>8s} {first:>6s} {per:>6s}  "
                  f"{r['baseline']:10s}", flush=True)
    n = len(rows)
    any_ok = sum(r["first_success"] is not None for r in rows)
    top1 = sum(r["first_success"] == 1 for r in rows)
    base_ok = sum(r["baseline"] == "success" for r in rows)
    cand_s = np.mean([r["seconds_candidates"] for r in rows])
    print()
    print(f"{'':34s} {'candidates (any of top-' + str(args.top_k) + ')':>28s} {'candidates top-1':>17s} "
          f"{'baseline':>9s}")
    print(f"{'objects with a successful grasp':34s} {f'{any_ok}/{n} = {any_ok / n:.0%}':>28s} "
          f"{f'{top1}/{n} = {top1 / n:.0%}':>17s} {f'{base_ok}/{n} = {base_ok / n:.0%}':>9s}")
    print(f"mean seconds to generate candidates per scene: {cand_s:.2f}")
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
