"""What the runtime sees: one RGB-D observation, and hands detected in it.

Frames: the camera frame is OpenCV's (x right, y down, z forward), metres; pixels (u, v) put the centre of
pixel (col, row) at (col, row). ``T_base_cam`` maps camera-frame points into the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from membank.camera import Intrinsics
from membank.hand import HAND_SIDES, NUM_JOINTS, HandSide, validate


@dataclass
class Observation:
    """One RGB-D frame of the scene.

    Attributes:
        color: ``(H, W, 3)`` uint8 RGB.
        depth: ``(H, W)`` float32 metres, 0 (or non-finite) = no reading.
        intrinsics: pinhole intrinsics of ``color`` and ``depth`` (same size, registered).
        T_base_cam: ``(4, 4)`` camera → robot base, or None when the camera is not calibrated to a robot.
        object_masks: scoring aid for the synthetic world only: name → ``(H, W)`` bool mask of a whole object.
        part_masks: the same for object parts (e.g. ``'mug/handle'``).
    """

    color: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    T_base_cam: np.ndarray | None = None
    object_masks: dict[str, np.ndarray] = field(default_factory=dict)
    part_masks: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.color = np.asarray(self.color)
        self.depth = np.asarray(self.depth, dtype=np.float32)
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.color.shape != (h, w, 3) or self.color.dtype != np.uint8:
            raise ValueError(
                f"observation colour must be ({h}, {w}, 3) uint8 RGB to match the intrinsics, "
                f"got {self.color.shape} {self.color.dtype}"
            )
        if self.depth.shape != (h, w):
            raise ValueError(f"observation depth must be ({h}, {w}) float metres, got {self.depth.shape}")
        if self.T_base_cam is not None:
            self.T_base_cam = np.asarray(self.T_base_cam, dtype=np.float64)
            if self.T_base_cam.shape != (4, 4):
                raise ValueError(f"T_base_cam must be (4, 4), got {self.T_base_cam.shape}")
        for kind, masks in (("object", self.object_masks), ("part", self.part_masks)):
            for name, mask in masks.items():
                if np.shape(mask) != (h, w):
                    raise ValueError(f"{kind} mask {name!r} is {np.shape(mask)}, expected ({h}, {w})")

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return self.intrinsics.size


@dataclass
class HandPose:
    """One detected hand.

    Attributes:
        keypoints_2d: ``(21, 2)`` float64 pixels (u, v) in the observation image, joint order of membank.hand.
        keypoints_3d: ``(21, 3)`` float64 camera frame, metres.
        side: 'right' | 'left' (the person's own hand, not the image side).
        score: detector confidence in [0, 1].
    """

    keypoints_2d: np.ndarray
    keypoints_3d: np.ndarray
    side: HandSide
    score: float = 1.0

    def __post_init__(self) -> None:
        self.keypoints_2d = validate(self.keypoints_2d)
        self.keypoints_3d = validate(self.keypoints_3d)
        if self.keypoints_2d.shape != (NUM_JOINTS, 2):
            raise ValueError(f"HandPose.keypoints_2d must be (21, 2) pixels, got {self.keypoints_2d.shape}")
        if self.keypoints_3d.shape != (NUM_JOINTS, 3):
            raise ValueError(f"HandPose.keypoints_3d must be (21, 3) metres, got {self.keypoints_3d.shape}")
        if self.side not in HAND_SIDES:
            raise ValueError(f"HandPose.side must be 'right' or 'left', got {self.side!r}")
        self.score = float(self.score)
