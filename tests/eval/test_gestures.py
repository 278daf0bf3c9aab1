"""Simulated gestures: noise-free ones mean exactly the target and the intended orientation; noise is seeded."""

import numpy as np
import pytest

from membank.camera import Intrinsics
from pipeline.eval.user import NO_NOISE, GestureNoise, grasp_gesture, pointing_gesture
from pipeline.pointing import fit_pointing_ray
from pipeline.rotation import hand_rotation

hand_model = pytest.importorskip("pipeline.sim.hand_model")

K = Intrinsics(fx=600.0, fy=600.0, cx=320.0, cy=240.0, width=640, height=480)


def camera_pose():
    """Camera at (1.0, 0, 0.55) looking at (0.42, 0, 0): columns = OpenCV axes in the base frame."""
    eye, at = np.array([1.0, 0.0, 0.55]), np.array([0.42, 0.0, 0.0])
    z = (at - eye) / np.linalg.norm(at - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


@pytest.mark.parametrize("side", ["right", "left"])
def test_noise_free_pointing_ray_hits_target(side):
    T = camera_pose()
    target = np.array([0.45, 0.05, 0.04])
    hand = pointing_gesture(hand_model.HandModel(), target, T, K, np.random.default_rng(0), NO_NOISE, side=side)
    origin, direction, _ = fit_pointing_ray(hand.keypoints_3d)
    target_cam = np.linalg.inv(T)[:3, :3] @ target + np.linalg.inv(T)[:3, 3]
    off = target_cam - origin
    assert np.linalg.norm(off - (off @ direction) * direction) < 1e-6
    assert off @ direction > 0  # the target is in front of the finger
    assert np.allclose(hand.keypoints_2d, K.project(hand.keypoints_3d))


def test_pointing_noise_is_seeded_and_sized():
    T = camera_pose()
    target = np.array([0.45, 0.05, 0.04])
    model = hand_model.HandModel()
    noise = GestureNoise()
    a = pointing_gesture(model, target, T, K, np.random.default_rng(7), noise)
    b = pointing_gesture(model, target, T, K, np.random.default_rng(7), noise)
    assert np.array_equal(a.keypoints_3d, b.keypoints_3d)
    misses = []
    for seed in range(60):
        h = pointing_gesture(model, target, T, K, np.random.default_rng(seed), noise)
        o, d, _ = fit_pointing_ray(h.keypoints_3d)
        tc = np.linalg.inv(T)[:3, :3] @ target + np.linalg.inv(T)[:3, 3]
        misses.append(np.degrees(np.arccos(np.clip(d @ (tc - o) / np.linalg.norm(tc - o), -1, 1))))
    # The defaults' documented effect on the runtime's ray: ≈ 3.4° RMS (aim 3° per axis + 2.5 mm joints).
    assert 2.5 < np.sqrt(np.mean(np.square(misses))) < 4.5


@pytest.mark.parametrize("grasp_type", ["pinch_pad", "power", "lateral", "tripod", "hook"])
def test_noise_free_grasp_gesture_maps_to_intended_rotation(grasp_type):
    T = camera_pose()
    R_world = np.column_stack([[0, 0, -1.0], [0, 1.0, 0], np.cross([0, 0, -1.0], [0, 1.0, 0])])
    hand = grasp_gesture(hand_model.HandModel(), grasp_type, R_world, [0.45, 0.0, 0.2], T, K,
                         np.random.default_rng(0), NO_NOISE)
    R_cam = np.linalg.inv(T)[:3, :3] @ R_world
    assert np.allclose(hand_rotation(hand.keypoints_3d, "right"), R_cam, atol=1e-6)
