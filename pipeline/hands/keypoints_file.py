"""Hand keypoints from a JSON file, for users with a detector of their own.

Format (one hand, or ``{"hands": [hand, ...]}``)::

    {
      "side": "right",                      # the person's own hand: "right" | "left" (required)
      "score": 0.93,                        # optional, default 1
      "keypoints_2d": [[u, v], ...],        # 21 × 2 pixels in the colour image, membank.hand order
      "keypoints_3d": [[x, y, z], ...],     # 21 × 3 camera frame (OpenCV), metres
      "relative_3d": [[x, y, z], ...]       # 21 × 3 metric shape in any frame (WiLoR/HaMeR, mediapipe world)
    }

Give ``keypoints_2d``, ``keypoints_3d``, or both; ``"keypoints"`` is accepted for either (its column
count tells which). 2D-only hands are lifted with the depth image (fused with ``relative_3d`` when given);
3D-only hands are projected with the intrinsics. A hand with ``"format": "wilor"`` holds WiLoR/HaMeR's
raw outputs instead (see :mod:`pipeline.hands.wilor`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from membank.hand import HAND_SIDES, NUM_JOINTS
from pipeline.hands.lifting import LiftConfig, lift_keypoints
from pipeline.observation import HandPose, Observation


class KeypointsFileDetector:
    """A :class:`~pipeline.hands.base.HandDetector` that reads its hands from a JSON file."""

    name = "keypoints-file"

    def __init__(self, path: str | Path, lift: LiftConfig | None = None) -> None:
        self.path = Path(path)
        self.lift = lift
        self.records = read_keypoints_file(self.path)

    def detect(self, observation: Observation) -> list[HandPose]:
        hands = []
        for i, rec in enumerate(self.records):
            try:
                hands.append(hand_from_record(rec, observation, self.lift))
            except ValueError as e:
                raise ValueError(f"{self.path}: hand {i}: {e}") from e
        return sorted(hands, key=lambda h: -h.score)


def read_keypoints_file(path: str | Path) -> list[dict]:
    """The hand records of a keypoints file, checked for shape and side; raises ValueError naming the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: keypoints file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a JSON keypoints file ({e})") from None
    records = data.get("hands", [data]) if isinstance(data, dict) else data
    if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
        raise ValueError(f"{path}: expected a hand object or {{'hands': [...]}}")
    for i, rec in enumerate(records):
        if rec.get("format", "keypoints") == "wilor":
            continue
        if rec.get("side") not in HAND_SIDES:
            raise ValueError(f"{path}: hand {i}: 'side' must be 'right' or 'left', got {rec.get('side')!r}")
        if "keypoints" in rec:
            arr = np.asarray(rec["keypoints"], dtype=np.float64)
            key = "keypoints_2d" if arr.ndim == 2 and arr.shape[1] == 2 else "keypoints_3d"
            rec.setdefault(key, rec["keypoints"])
        if "keypoints_2d" not in rec and "keypoints_3d" not in rec:
            raise ValueError(f"{path}: hand {i} has neither 'keypoints_2d' nor 'keypoints_3d'")
        for key, dim in (("keypoints_2d", 2), ("keypoints_3d", 3), ("relative_3d", 3)):
            if key in rec:
                try:
                    arr = np.asarray(rec[key], dtype=np.float64)
                except (TypeError, ValueError):
                    raise ValueError(f"{path}: hand {i}: '{key}' is not a numeric array") from None
                if arr.shape != (NUM_JOINTS, dim):
                    raise ValueError(f"{path}: hand {i}: '{key}' must be 21 × {dim}, got shape {arr.shape}")
    return records


def hand_from_record(record: dict, observation: Observation, lift: LiftConfig | None = None) -> HandPose:
    """One file record → a :class:`HandPose` in ``observation``'s camera."""
    if record.get("format", "keypoints") == "wilor":
        from pipeline.hands.wilor import hand_from_wilor_record

        return hand_from_wilor_record(record, observation, lift)
    score = float(record.get("score", 1.0))
    k2 = np.asarray(record["keypoints_2d"], np.float64) if "keypoints_2d" in record else None
    k3 = np.asarray(record["keypoints_3d"], np.float64) if "keypoints_3d" in record else None
    if k3 is not None:
        if (k3[:, 2] <= 0).any():
            raise ValueError("keypoints_3d must be in front of the camera (z > 0, metres)")
        k2 = observation.intrinsics.project(k3) if k2 is None else k2
        return HandPose(k2, k3, record["side"], score)
    rel = np.asarray(record["relative_3d"], np.float64) if "relative_3d" in record else None
    lifted = lift_keypoints(k2, observation.depth, observation.intrinsics, rel, lift)
    return HandPose(k2, lifted.keypoints_3d, record["side"], score)


def write_keypoints_file(path: str | Path, hands: list[HandPose]) -> Path:
    """Save hands in the format :class:`KeypointsFileDetector` reads (2D and 3D keypoints both)."""
    path = Path(path)
    path.write_text(json.dumps({"hands": [hand_to_record(h) for h in hands]}, indent=1))
    return path


def hand_to_record(hand: HandPose) -> dict:
    """One hand as a keypoints-file record (2D and 3D keypoints, side, score)."""
    return {
        "side": hand.side,
        "score": hand.score,
        "keypoints_2d": hand.keypoints_2d.tolist(),
        "keypoints_3d": hand.keypoints_3d.tolist(),
    }
