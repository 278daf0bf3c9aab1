"""Pointing target error vs keypoint noise and outliers: RANSAC ray (pipeline.pointing) vs a plain fit.

The baseline is what the paper calls the traditional approach: one least-squares line through the wrist
and the index finger's keypoints as given, no outlier removal. Scenes are the analytic plane + boxes of
pipeline.testing.pointing_scenes (exact depth), hands either a straight generated finger or the synthetic world's
parametric ``pointing`` hand (pipeline.sim.hand_model) aimed at a surface point from 0.3 m.

Run: .venv/bin/python benchmarks/pointing_accuracy.py [--trials 40]
"""

from __future__ import annotations

import argparse

import numpy as np

from membank.hand import INDEX_MCP, INDEX_TIP, WRIST
from pipeline.observation import HandPose
from pipeline.pointing import (
    POINTING_JOINTS,
    PointingConfig,
    PointingError,
    fit_pointing_ray,
    intersect_depth,
    locate_target,
)
from pipeline.testing.pointing_scenes import INTRINSICS, Scene, observation, pointing_hand, true_hit

SCENE = Scene(boxes=[(np.array([-0.05, 0.05, 0.65]), np.array([0.05, 0.2, 0.75])),
                     (np.array([-0.25, 0.10, 0.70]), np.array([-0.15, 0.22, 0.80]))])
PIXELS = [(160, 150), (95, 160), (220, 200), (140, 210)]


def _hands(kind: str, rng: np.random.Generator):
    for pixel in PIXELS:
        target = true_hit(SCENE, np.zeros(3), INTRINSICS.deproject(np.array(pixel, float), 1.0))
        if kind == "generated":
            user = np.array([0.45, -0.35, -0.6]) / np.linalg.norm([0.45, -0.35, -0.6])
            wrist = target + user * (0.3 + 0.18)
            kp = pointing_hand(wrist, target - wrist)
        else:
            from pipeline.eval.user import EXACT, Person, pointing_gesture
            from pipeline.sim.hand_model import HandModel

            user = np.array([0.45, -0.35, -0.6]) / np.linalg.norm([0.45, -0.35, -0.6])
            person = Person(HandModel(), "right", target + 0.6 * user, target + 0.6 * user, (1.0, 1.0, 1.0, 1.0))
            kp = pointing_gesture(person, target, rng, EXACT)
        origin, d, _ = fit_pointing_ray(kp)
        yield kp, true_hit(SCENE, origin, d)


def _corrupt(kp, rng, noise, outlier):
    out = kp + rng.normal(0, noise, kp.shape)
    if outlier:
        joint = rng.choice([WRIST, *POINTING_JOINTS])
        axis = (kp[INDEX_TIP] - kp[INDEX_MCP]) / np.linalg.norm(kp[INDEX_TIP] - kp[INDEX_MCP])
        off = rng.normal(size=3)
        off -= (off @ axis) * axis
        out[joint] += off / np.linalg.norm(off) * rng.uniform(0.03, 0.08) + axis * rng.uniform(-0.03, 0.03)
    return out


def _ransac(kp, obs, config):
    return locate_target(HandPose(INTRINSICS.project(kp), kp, "right"), obs, config).point


def _baseline(kp, obs, config):
    pts = kp[[WRIST, *POINTING_JOINTS]]
    centre = pts.mean(0)
    d = np.linalg.svd(pts - centre)[2][0]
    d = d if (pts[-1] - pts[0]) @ d > 0 else -d
    origin = centre + ((kp[WRIST] - centre) @ d) * d
    return intersect_depth(origin, d, obs, float((kp[INDEX_TIP] - origin) @ d), config)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=10, help="corruptions per hand and condition")
    parser.add_argument("--inlier-threshold", type=float, default=PointingConfig().inlier_threshold,
                        help="RANSAC inlier distance, metres")
    args = parser.parse_args()
    obs = observation(SCENE)
    config = PointingConfig(inlier_threshold=args.inlier_threshold)
    print(f"RANSAC inlier threshold {config.inlier_threshold * 100:.1f} cm, {args.trials} trials per hand and row")
    rng = np.random.default_rng(0)
    print(f"{'hand':<11}{'noise mm':>9}{'outlier':>8} | {'RANSAC median/p90/max cm':>25} {'fail':>5} |"
          f" {'plain fit median/p90/max cm':>28} {'fail':>5}")
    for kind in ("generated", "parametric"):
        try:
            hands = list(_hands(kind, rng))
        except ImportError:
            print(f"{kind:<11} (pipeline.sim.hand_model not available)")
            continue
        for noise in (0.0, 0.001, 0.003, 0.005):
            for outlier in (False, True):
                errs = {"ransac": [], "plain": []}
                fails = {"ransac": 0, "plain": 0}
                for kp, hit in hands:
                    for _ in range(args.trials):
                        noisy = _corrupt(kp, rng, noise, outlier)
                        for name, fn in (("ransac", _ransac), ("plain", _baseline)):
                            try:
                                errs[name].append(np.linalg.norm(fn(noisy, obs, config) - hit) * 100)
                            except PointingError:
                                fails[name] += 1
                cells = []
                for name in ("ransac", "plain"):
                    e = np.array(errs[name]) if errs[name] else np.array([np.nan])
                    cells.append(f"{np.median(e):7.2f} {np.percentile(e, 90):7.2f} {e.max():7.2f}    {fails[name]:>5}")
                flag = "yes" if outlier else "no"
                print(f"{kind:<11}{noise * 1000:>9.0f}{flag:>8} | {cells[0]:>31} | {cells[1]:>34}")


if __name__ == "__main__":
    main()
