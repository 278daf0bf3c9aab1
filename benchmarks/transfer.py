"""Affordance-transfer accuracy of a dense backend (default: the weight-free offline one), two ways.

1. Similarity-transform pairs: a generated textured object with a handle, and the same crop rotated by any
   angle, scaled 0.7–1.3×, shifted and put on a new background; contact points inside the mask, whose true
   target position is known exactly. Reports the pixel error (median, 90th percentile, max), with the
   target mask given and estimated (GrabCut).
2. Cross-instance pairs from the synthetic world (pipeline.sim): two instances of a category rendered by
   PyBullet, the source point on a part (the handle…), success = the transferred point lies on the same part
   of the other instance (Robo-ABC's DTM = 0), plus the mean distance to that part in pixels. 'same side'
   views turn both objects the same way; 'mirrored' turns the target the other way (part on the other side).

    python benchmarks/transfer.py [--pairs 30] [--backend offline] [--weights DIR]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pipeline.features import ImageView, load_matcher
from pipeline.testing.runtime_data import inside_points, sim_view, similarity_pair
from pipeline.transfer import transfer_points

SIM_CASES = (("mug", "handle"), ("kettle", "handle"), ("hammer", "handle"), ("pan", "handle"),
             ("bucket", "handle"), ("knife", "handle"), ("screwdriver", "handle"), ("bottle", "cap"))


def similarity(matcher, pairs: int, with_mask: bool) -> tuple[np.ndarray, float]:
    errs, t0 = [], time.perf_counter()
    for seed in range(pairs):
        (s, sm), (t, tm), A = similarity_pair(seed)
        pts = inside_points(sm, 5, seed)
        truth = pts @ A[:, :2].T + A[:, 2]
        r = transfer_points(ImageView(s, sm), pts, ImageView(t, tm if with_mask else None), matcher)
        errs.append(np.linalg.norm(r.points - truth, axis=1))
    return np.concatenate(errs), (time.perf_counter() - t0) / pairs


def cross_instance(matcher, category: str, part: str, pairs: int, mirrored: bool) -> tuple[int, int, float]:
    hits = n = 0
    dists = []
    for seed in range(pairs):
        rng = np.random.default_rng(seed)
        s_rgb, _, s_m, s_parts = sim_view(category, seed, rng.uniform(-1.3, -0.2))
        t_rgb, t_d, t_m, t_parts = sim_view(category, seed + 100, rng.uniform(-1.3, -0.2) * (-1 if mirrored else 1))
        if s_parts[part].sum() < 0.03 * s_m.sum() or t_parts[part].sum() < 0.03 * t_m.sum():
            continue  # the part is hidden in one of the views
        v, u = np.nonzero(s_parts[part])
        i = np.argmin((u - np.median(u)) ** 2 + (v - np.median(v)) ** 2)
        r = transfer_points(ImageView(s_rgb, s_m), np.array([[u[i], v[i]]], float), ImageView(t_rgb, t_m, t_d),
                            matcher)
        pu, pv = np.round(r.points[0]).astype(int)
        tv, tu = np.nonzero(t_parts[part])
        hits += bool(t_parts[part][pv, pu])
        n += 1
        dists.append(np.sqrt(((tu - pu) ** 2 + (tv - pv) ** 2).min()))
    return hits, n, float(np.mean(dists)) if dists else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=30, help="similarity pairs (and sim pairs per category / 3)")
    ap.add_argument("--backend", default="offline")
    ap.add_argument("--weights", default=None)
    args = ap.parse_args()
    matcher = load_matcher(args.backend, args.weights)
    print(f"backend: {args.backend}")
    print("similarity-transform pairs (160 px source crop, 192 px target, 5 points each)")
    for with_mask in (True, False):
        e, dt = similarity(matcher, args.pairs, with_mask)
        label = "target mask given    " if with_mask else "target mask estimated"
        print(f"  {label}: median {np.median(e):5.2f} px  p90 {np.percentile(e, 90):5.2f} px  "
              f"max {e.max():6.2f} px  ({len(e)} points, {dt:.2f} s/pair)")
    print("cross-instance pairs, synthetic world (256 px crops): on-part rate, mean distance to the part")
    total = {False: [0, 0], True: [0, 0]}
    for category, part in SIM_CASES:
        row = []
        for mirrored in (False, True):
            hits, n, dist = cross_instance(matcher, category, part, max(args.pairs // 3, 4), mirrored)
            total[mirrored][0] += hits
            total[mirrored][1] += n
            row.append(f"{'mirrored' if mirrored else 'same side'} {hits:2d}/{n:<2d} ({dist:4.1f} px)")
        print(f"  {category + '/' + part:20s} " + "   ".join(row))
    print(f"  all: same side {total[False][0]}/{total[False][1]}, mirrored {total[True][0]}/{total[True][1]}")


if __name__ == "__main__":
    main()
