"""Hand keypoints from a JSON file, for users with a detector of their own.

The format is :mod:`membank.keypoints_file`'s (read there, shared with ``membank ingest captures``).
2D-only hands are lifted with the depth image (fused with ``relative_3d`` when given);
3D-only hands are projected with the intrinsics. A hand with ``"format": "wilor"`` holds WiLoR/HaMeR's
raw outputs instead (see :mod:`pipeline.hands.wilor`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from membank.keypoints_file import read_keypoints_file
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
