"""Small generated banks for the curation, viz and export tests and benchmarks (no ingest, no downloads)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from membank import hand, schema
from membank.bank import Bank

CATEGORIES = (("Mug", "C2"), ("Bottle", "C3"), ("Kettle", "C8"))


def hand_keypoints(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """A plausible right hand ``(21, 3)`` in metres, camera frame, ~0.5 m in front of the camera."""
    kp = np.zeros((hand.NUM_JOINTS, 3))
    spread = np.deg2rad([-50, -15, 0, 12, 25])
    lengths = np.array([[0.035, 0.035, 0.03, 0.025], [0.085, 0.04, 0.025, 0.02], [0.08, 0.045, 0.028, 0.02],
                        [0.075, 0.04, 0.026, 0.02], [0.07, 0.032, 0.02, 0.018]]) * scale
    for f, chain in enumerate(hand.FINGERS.values()):
        direction = np.array([np.sin(spread[f]), -np.cos(spread[f]), 0.0])
        bend = rng.uniform(0.1, 0.6)
        pos = np.zeros(3)
        for j, joint in enumerate(chain):
            angle = bend * j
            d = direction * np.cos(angle) + np.array([0, 0, 1.0]) * np.sin(angle)
            pos = pos + lengths[f, j] * d
            kp[joint] = pos
    R = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    return (kp @ R.T + np.array([0.0, 0.0, 0.5]) + rng.normal(0, 0.05, 3)).astype(np.float32)


def crop_image(rng: np.random.Generator, size: int = 64) -> np.ndarray:
    base = rng.integers(0, 255, (8, 8, 3), dtype=np.uint8)
    import cv2

    return cv2.resize(base, (size, size), interpolation=cv2.INTER_CUBIC)


def blob_mask(size: int, centre: tuple[int, int], radius: int) -> np.ndarray:
    yy, xx = np.mgrid[:size, :size]
    return (((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) <= radius**2).astype(np.uint8) * 255


def make_row(rng: np.random.Generator, index: int, *, clip: str | None = None, category: int = 0,
             kp3: np.ndarray | None = None, image: np.ndarray | None = None, n_contacts: int = 5,
             off_mask: int = 0, size: int = 64, side: str = "right") -> dict:
    cat, cat_id = CATEGORIES[category]
    clip = clip or f"ZY2021080000{index % 3}/H1/{cat_id}/N{index % 4}/S{index}/s01/T1"
    kp3 = hand_keypoints(rng) if kp3 is None else kp3
    if side == "left":
        kp3 = hand.mirror(kp3)
    image = crop_image(rng, size) if image is None else image
    mask = blob_mask(size, (size // 2, size // 2), size // 3)
    pts = [(size / 2 + rng.uniform(-3, 3), size / 2 + rng.uniform(-3, 3)) for _ in range(n_contacts - off_mask)]
    pts += [(1.0, 1.0)] * off_mask
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    uv = (kp3 @ K.T)[:, :2] / kp3[:, 2:3]
    return {
        "triplet_id": schema.triplet_id("synthetic", clip, index, side),
        "source": "synthetic", "clip": clip, "category": cat, "category_id": cat_id, "task": "Pick and place",
        "task_id": "T1", "event": "Grasp", "hand_side": side, "contact_frame": index, "source_frame": max(index - 3, 0),
        "keypoints_2d": uv.astype(np.float32), "keypoints_3d": kp3, "gesture": hand.canonicalize(kp3, side),
        "image": schema.encode_png(image), "image_width": image.shape[1], "image_height": image.shape[0],
        "crop_box": np.array([100, 80, 100 + image.shape[1], 80 + image.shape[0]], np.int32),
        "contact_points": np.asarray(pts, np.float32).reshape(-1, 2),
        "object_mask": schema.encode_png(mask[: image.shape[0], : image.shape[1]]),
        "intrinsics": K, "frame_width": 640, "frame_height": 480, "part": "body",
    }


def make_bank(path, rows: list[dict]) -> Bank:
    bank = Bank.create(path)
    bank.append(schema.rows_to_table(rows), run_id="test")
    return bank
