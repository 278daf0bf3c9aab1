"""Dedupe speed: membank.curate.find_duplicates vs the all-pairs baseline.

find_duplicates runs a blocked all-pairs gesture test first and decodes crops only for triplets that have
a gesture twin; the baseline builds the dense gesture-distance and image-similarity matrices over every
triplet (memory grows with N², which is why the library does not do it that way).

Banks are generated: plausible hands with 64×64 crops, plus 2% planted near-duplicates (same hand ±0.2 mm,
same crop ±3 grey levels), in two regimes: "one grasp" (every hand the same grasp with a little bend, so
nearly every triplet has a gesture twin and every crop must be looked at) and "varied" (each finger bent
independently, 0–80°). Both methods must find the same pairs; the script checks that.

Run: .venv/bin/python benchmarks/curate_dedupe.py [--sizes 1000,4000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from membank import curate, hand, schema
from membank.bank import Bank
from membank.testing import hand_keypoints, make_row


def varied_hand(rng: np.random.Generator) -> np.ndarray:
    """A right hand ``(21, 3)`` m with each finger bent on its own (0–80° per joint)."""
    kp = np.zeros((hand.NUM_JOINTS, 3))
    lengths = (0.035, 0.045, 0.03, 0.025)
    for f, chain in enumerate(hand.FINGERS.values()):
        spread = np.deg2rad(-50 + 18 * f) + rng.normal(0, 0.05)
        bend = rng.uniform(0.0, 1.4)
        pos = np.zeros(3)
        for j, joint in enumerate(chain):
            d = np.array([np.sin(spread) * np.cos(bend * j), -np.cos(spread) * np.cos(bend * j), np.sin(bend * j)])
            pos = pos + lengths[j] * (2.0 if j == 0 and f > 0 else 1.0) * d
            kp[joint] = pos
    R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    return (kp @ R.T + np.array([0.0, 0.0, 0.5])).astype(np.float32)


def build(path: Path, n: int, rng: np.random.Generator, varied: bool) -> tuple[Bank, int]:
    make_hand = varied_hand if varied else hand_keypoints
    rows = [make_row(rng, i, category=i % 3, kp3=make_hand(rng)) for i in range(n)]
    planted = max(1, n // 50)
    for k, src in enumerate(rng.choice(n, planted, replace=False)):
        kp3 = rows[src]["keypoints_3d"] + rng.normal(0, 2e-4, (21, 3)).astype(np.float32)
        dup = make_row(rng, n + k, category=int(src) % 3, kp3=kp3, off_mask=1)
        img = schema.decode_image(rows[src]["image"]).astype(int) + rng.integers(-3, 4, (64, 64, 3))
        dup["image"] = schema.encode_png(np.clip(img, 0, 255).astype(np.uint8))
        rows.append(dup)
    bank = Bank.create(path)
    bank.append(schema.rows_to_table(rows), run_id="bench")
    return bank, planted


def all_pairs(bank: Bank, gesture_threshold: float, image_threshold: float) -> set[frozenset[str]]:
    """Baseline: every pair's gesture distance and image cosine, no index."""
    table = bank.read_triplets(["triplet_id", "gesture", "image"])
    ids = table.column("triplet_id").to_pylist()
    g = schema.gestures(table)
    desc = np.stack([curate.image_descriptor(b) for b in table.column("image").to_pylist()])
    flat = g.reshape(len(ids), -1)
    sq = (flat**2).sum(1)
    d2 = np.maximum(sq[:, None] + sq[None, :] - 2 * flat @ flat.T, 0) / hand.NUM_JOINTS
    close = (np.sqrt(d2) <= gesture_threshold) & (desc @ desc.T >= image_threshold)
    i, j = np.nonzero(np.triu(close, 1))
    return {frozenset((ids[a], ids[b])) for a, b in zip(i, j, strict=True)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,4000")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'gestures':>9} {'triplets':>9} {'planted':>8} {'find_duplicates s':>18} {'all-pairs s':>12} "
          f"{'speed-up':>9} {'same':>5}")
    for varied in (False, True):
        for n in (int(size) for size in args.sizes.split(",")):
            run(n, varied, rng)


def run(n: int, varied: bool, rng: np.random.Generator) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        bank, planted = build(Path(tmp) / "bank", n, rng, varied)
        t0 = time.perf_counter()
        groups, _ = curate.find_duplicates(bank)
        t1 = time.perf_counter()
        pairs = all_pairs(bank, 0.05, 0.95)
        t2 = time.perf_counter()
        ours = {frozenset((g.keep, d)) for g in groups for d in g.drop}
        same = ours == pairs  # planted pairs only: no group here has more than two members
        regime = "varied" if varied else "one grasp"
        print(f"{regime:>9} {bank.manifest['counts']['triplets']:>9} {planted:>8} {t1 - t0:>18.3f} "
              f"{t2 - t1:>12.3f} {(t2 - t1) / (t1 - t0):>8.1f}x {str(same):>5}")

if __name__ == "__main__":
    main()
