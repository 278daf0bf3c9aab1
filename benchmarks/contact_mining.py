"""Mined contact points against the synthetic world's truth: source-frame surface miner vs contact-frame baseline.

For each seed, `membank synth hoi4d` renders a clip set (kept under ``--work`` so a re-run skips the
rendering) and every clip is mined three ways, side by side:

- ``surface``: the default miner (contact points on the unoccluded object at the source frame, near the
  lifted skeleton carried there; :func:`membank.ingest.contact.surface_contact_points`);
- ``contact-frame`` (baseline): ``MiningOptions(source_surface=False)``, the contact frame's points carried to
  the source frame and snapped onto the part (what the miner did before the surface step);
- ``surface, true joints``: the default miner fed the renderer's exact 3-D joints instead of the lifted
  ones, the ceiling for data whose 3-D hands are exact (HOI4D's MANO fits through ``--mano``).

Scores per triplet point, in full-frame pixels: distance to the nearest true contact (median, p90), whether
it lies on the grasped part's own mask in the part-label image (a 1 px tolerance; HOI4D's palette gives
most parts of a rigid object one index, so the miner cannot snap onto the part), and the recall of the
true contacts in view (within 10 px of a mined point).

Run: .venv/bin/python benchmarks/contact_mining.py [--seeds 0,1,2] [--clips 12] [--size 640x360] [--work DIR]
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from membank.ingest import contact
from membank.ingest.contact import MiningOptions, mine_clip
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots

METHODS = ("surface", "contact-frame", "surface, true joints")


def full_frame_points(row: dict) -> np.ndarray:
    """``(k, 2)`` contact points of a triplet row in full-frame pixels of its source frame."""
    x0, y0, x1, y1 = row["crop_box"]
    pts = np.asarray(row["contact_points"], float)
    s = row["image_width"] / (x1 - x0)
    return (pts + 0.5) / s - 0.5 + np.array([x0, y0], float)


def score_points(full: np.ndarray, truth: dict) -> dict:
    """Per-point error (px) and on-part flags, and the recall of the true contacts in view, for one triplet."""
    gt = np.asarray(truth["contact_points_2d"], float)
    d = np.linalg.norm(full[:, None] - gt[None], axis=-1)
    labels = np.asarray(truth["part_labels"])
    want = truth["parts"][truth["grasped_part"]]
    on_part = []
    for u, v in np.rint(full).astype(int):
        on_part.append(bool((labels[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2] == want).any()))
    visible = np.asarray(truth["contact_visible"], bool)
    recall = float((d.min(axis=0)[visible] < 10.0).mean()) if visible.any() else float("nan")
    return {"errors": d.min(axis=1).tolist(), "on_part": on_part, "recall": recall}


def _mine(job: tuple[str, str, str]) -> tuple[str, str, list[dict]]:
    from pipeline.sim.clips import read_truth

    root, clip_id, method = job
    truth = read_truth(Path(root), clip_id)
    options = MiningOptions(source_surface=method != "contact-frame")
    lifted = contact.keypoints_3d
    if method == "surface, true joints":
        exact = np.asarray(truth["keypoints_3d"][truth["contact_frame"]], float)
        contact.keypoints_3d = lambda *args, **kwargs: (exact, "truth")
    try:
        rows = mine_clip(Hoi4dClip(Hoi4dRoots.discover(Path(root)), clip_id), options).rows
    finally:
        contact.keypoints_3d = lifted  # pool workers run the next clip's jobs too
    scored = [{**score_points(full_frame_points(r), truth), "clip": clip_id, "part": truth["grasped_part"],
               "category": truth["category"]} for r in rows]
    return root, method, scored


def main() -> None:
    from synth_sets import clip_ids, rendered_sets

    with rendered_sets(__doc__.splitlines()[0]) as (args, roots):
        seeds = list(roots)
        jobs = [(str(root), c, m) for root in roots.values() for c in clip_ids(root) for m in METHODS]
        results: dict[tuple[str, str], list[dict]] = {}
        with ProcessPoolExecutor(args.workers) as pool:
            for root, method, scored in pool.map(_mine, jobs):
                results.setdefault((root, method), []).extend(scored)

    print(f"{len(seeds)} seeds × {args.clips} clips at {args.size}; per point: error to the nearest true contact, "
          "on the grasped part's own mask; recall of the true contacts in view within 10 px")
    print(f"{'seed':>4}  {'method':<22} {'triplets':>8} {'median px':>9} {'p90 px':>7} {'on part':>13} {'recall':>6}")
    for method in METHODS:
        pooled = []
        for seed, root in roots.items():
            rows = results.get((str(root), method), [])
            pooled += rows
            _print_line(str(seed), method, rows)
        if len(seeds) > 1:
            _print_line("all", method, pooled)
    for seed, root in roots.items():
        for r in results.get((str(root), METHODS[0]), []):
            if not all(r["on_part"]):
                off = sum(not o for o in r["on_part"])
                print(f"seed {seed}, {METHODS[0]}: {off} point(s) off the {r['category']} {r['part']} in {r['clip']}")


def _print_line(seed: str, method: str, rows: list[dict]) -> None:
    errors = [e for r in rows for e in r["errors"]]
    on = [o for r in rows for o in r["on_part"]]
    if not errors:
        print(f"{seed:>4}  {method:<22} {len(rows):>8}   (no triplets)")
        return
    recall = np.nanmean([r["recall"] for r in rows])
    print(f"{seed:>4}  {method:<22} {len(rows):>8} {np.median(errors):9.1f} {np.percentile(errors, 90):7.1f} "
          f"{sum(on):>5}/{len(on):<4} {sum(on) / len(on):4.0%} {recall:6.2f}")


if __name__ == "__main__":
    main()
