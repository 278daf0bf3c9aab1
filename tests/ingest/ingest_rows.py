"""Valid synthetic triplet rows for bank and schema tests."""

from __future__ import annotations

import numpy as np

from membank import hand, schema


def hand_keypoints(seed: int) -> np.ndarray:
    """``(21, 3)`` float32 plausible hand about 0.5 m in front of the camera."""
    rng = np.random.default_rng(seed)
    kp = np.zeros((21, 3))
    for f, chain in enumerate(hand.FINGERS.values()):
        base = np.array([0.02 * (f - 2), -0.03, 0.0])
        for j, idx in enumerate(chain):
            kp[idx] = base + np.array([0.0, -0.025 * (j + 1), 0.005 * j]) + rng.normal(0, 2e-3, 3)
    kp[hand.THUMB_CMC:hand.THUMB_TIP + 1, 0] -= 0.03
    return (kp + np.array([0.0, 0.0, 0.5])).astype(np.float32)


def triplet_row(i: int, source: str = "hoi4d", clip: str = "ZY20210800001/H1/C2/N01/S1/s01/T1",
                category: str = "Mug", side: str = "right") -> dict:
    kp3 = hand_keypoints(i)
    crop = np.full((16, 16, 3), i % 255, np.uint8)
    mask = np.zeros((16, 16), np.uint8)
    mask[4:12, 4:12] = 255
    return {
        "triplet_id": schema.triplet_id(source, clip, i, side),
        "source": source, "clip": clip, "category": category, "category_id": "C2", "task": "Pick and place",
        "task_id": "T1", "event": "Grasp", "hand_side": side, "contact_frame": i, "source_frame": 0,
        "keypoints_2d": np.arange(42, dtype=np.float32), "keypoints_3d": kp3,
        "gesture": hand.canonicalize(kp3, side), "image": schema.encode_png(crop), "image_width": 16,
        "image_height": 16, "crop_box": np.array([0, 0, 16, 16]), "contact_points": np.array([[5.0, 6.0], [7, 8]]),
        "object_mask": schema.encode_png(mask), "intrinsics": np.eye(3), "frame_width": 320, "frame_height": 180,
    }
