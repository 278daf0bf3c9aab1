"""Accuracy of the 3-D hand joints lifted from ``kps2D`` + depth at ingest, against the synthetic world's truth.

Renders (or reuses) synthetic HOI4D-layout clips, mines them with the ingest miner, and for every triplet
lifts its contact-frame ``kps2D`` three ways: with the previous chain-placement lifting (:func:`baseline_lift`,
kept here as the baseline only), with :func:`membank.ingest.lifting.lift_keypoints` given no object mask,
and with it given the object's pixels (every object index of the palette; the ingest miner passes the
contacted object's component, the same in these one-object clips), so that joints whose pixel shows the
object behind other skin are bounded by it. Against
``_truth/<clip>/truth.npz`` it prints, side by side:

- per-joint 3-D error (mm): all joints, joints whose pixel shows their own hand, hidden joints (pixel shows
  something else), the worst joint per hand;
- bone-length error (mm) over the 20 bones, and the share of hands that ``membank curate stats``'s
  ``bone-lengths`` check would flag (any bone outside [4, 120] mm);
- canonical-gesture error: RMS over the 21×3 coordinates of ``membank.hand.canonicalize`` differences
  (units of ‖index MCP − wrist‖);
- gesture top-1 retrieval: each hand's TRUE gesture queries the other clips' lifted gestures by cosine
  similarity (Alg. 1); 'type' = the retrieved clip has the same grasp type, 'oracle' = it is the clip a
  bank of true gestures would return;
- ms per hand.

    .venv/bin/python benchmarks/keypoint_lifting.py                     # 12 clips, seed 5, 640×360
    .venv/bin/python benchmarks/keypoint_lifting.py --root OUT [OUT…]   # existing `membank synth hoi4d` OUTs
    .venv/bin/python benchmarks/keypoint_lifting.py --depth-noise 3 --pixel-noise 2   # sensor + fit noise
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from membank import hand
from membank.camera import Intrinsics
from membank.curate import MAX_BONE_M, MIN_BONE_M
from membank.ingest import contact
from membank.ingest.hoi4d import Hoi4dClip, Hoi4dRoots
from membank.ingest.lifting import lift_keypoints

# --- the previous lifting (until this benchmark's commit), kept only as the baseline ------------------------
_OLD_BONES = np.array([b for f in ((0.040, 0.035, 0.030, 0.025), (0.090, 0.045, 0.025, 0.022),
                                   (0.088, 0.050, 0.030, 0.024), (0.082, 0.045, 0.028, 0.023),
                                   (0.075, 0.035, 0.022, 0.020)) for b in f])
_JUMP, _OFFSET = 0.06, 0.008


def baseline_lift(kps: np.ndarray, depth: np.ndarray, mask: np.ndarray, K: Intrinsics, side: str) -> np.ndarray:
    """Window-median depth at joints on the hand, the rest placed along the chain at template bone lengths
    (``side`` unused: the old lifting ignored chirality)."""
    h, w = depth.shape
    valid = mask & (depth > 0)
    D = float(np.median(depth[valid]))
    r = max(2, int(round(0.06 * (kps.max(axis=0) - kps.min(axis=0)).max())))
    z = np.full(21, np.nan)
    for j, (u, v) in enumerate(kps):
        iu, iv = int(round(u)), int(round(v))
        win = depth[max(iv - r, 0) : min(iv + r + 1, h), max(iu - r, 0) : min(iu + r + 1, w)]
        win = win[valid[max(iv - r, 0) : min(iv + r + 1, h), max(iu - r, 0) : min(iu + r + 1, w)]]
        if 0 <= iu < w and 0 <= iv < h and valid[iv, iu] and win.size >= 3 and abs(np.median(win) - D) <= _JUMP:
            z[j] = float(np.median(win)) + _OFFSET
    rays = K.deproject(kps, np.ones(21))
    pts = rays * z[:, None]
    ok = np.isfinite(z)
    par, chi = np.array(hand.BONES).T
    both = ok[par] & ok[chi]
    scale = 1.0
    if both.sum() >= 2:
        obs = np.linalg.norm(pts[chi[both]] - pts[par[both]], axis=1)
        scale = float(np.clip(np.median(obs / _OLD_BONES[both]), 0.6, 1.5))
    if not ok[0]:
        pts[0] = rays[0] * (D + _OFFSET)
    for b, (p, c) in enumerate(hand.BONES):
        if ok[c]:
            continue
        d = rays[c] / np.linalg.norm(rays[c])
        bb = float(d @ pts[p])
        disc = bb * bb - float(pts[p] @ pts[p]) + (_OLD_BONES[b] * scale) ** 2
        iu, iv = int(round(kps[c, 0])), int(round(kps[c, 1]))
        seen = float(depth[iv, iu]) if 0 <= iu < w and 0 <= iv < h and not mask[iv, iu] else 0.0
        roots = [bb - np.sqrt(disc), bb + np.sqrt(disc)] if disc >= 0 else []
        if seen > 0:
            behind = [lam for lam in roots if lam * d[2] >= seen]
            pts[c] = d * (max(behind) if behind else (seen + _OFFSET) / d[2])
        elif not [lam for lam in roots if lam > 0]:
            pts[c] = d * max(bb, 1e-3)
        else:
            pts[c] = d * min([lam for lam in roots if lam > 0], key=lambda lam: abs(lam * d[2] - D))
    return pts


# --- measurement ------------------------------------------------------------------------------------------
def _hands(root: Path):
    """(clip, side, grasp type, kps2d, depth, hand mask, K, true (21, 3), object mask) of every mined triplet."""
    from pipeline.sim.clips import read_truth

    roots = Hoi4dRoots.discover(root)
    opt = contact.MiningOptions(crop_size=64)
    for cid in roots.find_clips():
        clip = Hoi4dClip(roots, cid)
        truth = read_truth(root, cid.path)
        for row in contact.mine_clip(clip, opt).rows:
            t, side = row["contact_frame"], row["hand_side"]
            kps = np.asarray(row["keypoints_2d"], float)
            palette = clip.mask(t)
            mask = contact.hand_mask_of(palette, clip.category.hand_index(side), kps, opt.hand_box_pad)
            obj = np.isin(palette, np.array(clip.category.object_indices, np.uint8))
            yield (cid.path, side, truth["grasp_type"], kps, clip.depth([t])[t], mask, clip.intrinsics,
                   np.asarray(truth["keypoints_3d"][t], float), obj)


def _figures(lifted, truths, sides, clips, types, visible, seconds) -> dict[str, float]:
    lifted, truths = np.stack(lifted), np.stack(truths)
    err = np.linalg.norm(lifted - truths, axis=-1) * 1000
    bones, bones_true = hand.bone_lengths(lifted), hand.bone_lengths(truths)
    bad = ((bones < MIN_BONE_M) | (bones > MAX_BONE_M)).any(axis=1)
    g, g_true = hand.canonicalize_batch(lifted, sides), hand.canonicalize_batch(truths, sides)
    flat, flat_true = g.reshape(len(g), -1), g_true.reshape(len(g), -1)
    cos = _unit(flat_true) @ _unit(flat).T
    cos_oracle = _unit(flat_true) @ _unit(flat_true).T
    same_clip = np.asarray(clips)[:, None] == np.asarray(clips)[None]
    cos[same_clip], cos_oracle[same_clip] = -np.inf, -np.inf
    top, top_oracle = cos.argmax(axis=1), cos_oracle.argmax(axis=1)
    types = np.asarray(types)
    return {
        "joint error, mean (mm)": err.mean(),
        "joint error, median (mm)": float(np.median(err)),
        "joint error, p90 (mm)": float(np.percentile(err, 90)),
        "  joints on own hand pixel (mm)": err[visible].mean(),
        "  hidden joints (mm)": err[~visible].mean(),
        "worst joint per hand, mean (mm)": err.max(axis=1).mean(),
        "bone-length error, mean (mm)": np.abs(bones - bones_true).mean() * 1000,
        "bone-length error, p90 (mm)": float(np.percentile(np.abs(bones - bones_true), 90)) * 1000,
        "hands flagged by bone-lengths (%)": 100 * bad.mean(),
        "gesture RMS (canonical units)": float(np.sqrt(((g - g_true) ** 2).mean(axis=(1, 2))).mean()),
        "gesture top-1 same grasp type (%)": 100 * (types[top] == types).mean(),
        "gesture top-1 = oracle's (%)": 100 * (top == top_oracle).mean(),
        "ms per hand": 1000 * seconds / len(lifted),
    }


def _perturbed(samples: list, depth_sigma: float, pixel_sigma: float) -> list:
    """Samples with Gaussian noise on the depth readings (zeros stay zero) and on the 2-D joints (seeded)."""
    rng = np.random.default_rng(0)
    out = []
    for clip, side, grasp, kps, depth, mask, K, truth, obj in samples:
        noisy = np.where(depth > 0, depth + rng.normal(0, depth_sigma, depth.shape), 0).astype(np.float32)
        out.append((clip, side, grasp, kps + rng.normal(0, pixel_sigma, kps.shape), noisy, mask, K, truth, obj))
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, nargs="+", help="existing synthetic HOI4D root(s) (default: render one)")
    parser.add_argument("--clips", type=int, default=12)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--size", default="640x360")
    parser.add_argument("--depth-noise", type=float, default=0.0, help="Gaussian depth noise, mm (sensor-like)")
    parser.add_argument("--pixel-noise", type=float, default=0.0, help="Gaussian kps2D noise, px (a fitted hand)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        roots = args.root
        if roots is None:
            from pipeline.sim.clips import synth_hoi4d

            root = Path(tmp) / "synth"
            w, h = (int(x) for x in args.size.split("x"))
            t0 = time.perf_counter()
            synth_hoi4d(root, args.clips, seed=args.seed, size=(w, h))
            roots = [root]
            print(f"rendered {args.clips} clips (seed {args.seed}, {args.size}) in {time.perf_counter() - t0:.0f} s")
        samples = [s for root in roots for s in _hands(root)]
    if len(samples) < 2:
        raise SystemExit(f"only {len(samples)} triplets mined; need at least 2 clips with contacts")
    if args.depth_noise or args.pixel_noise:
        samples = _perturbed(samples, args.depth_noise / 1000, args.pixel_noise)
        print(f"perturbed: depth noise {args.depth_noise:g} mm, kps2D noise {args.pixel_noise:g} px")
    clips, sides, types = (list(x) for x in zip(*[s[:3] for s in samples], strict=True))
    truths = [s[7] for s in samples]
    visible = np.stack([s[5][np.clip(np.round(s[3][:, 1]).astype(int), 0, s[5].shape[0] - 1),
                             np.clip(np.round(s[3][:, 0]).astype(int), 0, s[5].shape[1] - 1)] for s in samples])
    results = {}
    methods = {
        "baseline (chain placement)": lambda s: baseline_lift(*s[3:7], side=s[1]),
        "least squares, no object": lambda s: lift_keypoints(*s[3:7], side=s[1]),
        "least squares (ingest)": lambda s: lift_keypoints(*s[3:7], side=s[1], object_mask=s[8]),
    }
    for name, lift in methods.items():
        t0 = time.perf_counter()
        lifted = [lift(s) for s in samples]
        results[name] = _figures(lifted, truths, sides, clips, types, visible, time.perf_counter() - t0)
    names = list(results)
    print(f"\n{len(samples)} hands from {len(set(clips))} clips; grasp types: "
          + ", ".join(f"{t} {types.count(t)}" for t in sorted(set(types))))
    print(f"{'':36s}" + "".join(f"{n:>28s}" for n in names))
    for key in results[names[0]]:
        print(f"{key:36s}" + "".join(f"{results[n][key]:28.2f}" for n in names))


if __name__ == "__main__":
    main()
