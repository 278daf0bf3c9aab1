"""Adapter for WiLoR / HaMeR outputs (their 21 keypoints are already in membank.hand's order).

Their ``pred_keypoints_3d`` are MANO joints in metres with the global orientation but no translation, and
``pred_cam_t_full`` places them in a virtual camera with a fake focal length (5000 / 256 · max(W, H))
and the principal point at the image centre, so their depth is not metric for the real camera
(WiLoR's public demo code, ``cam_crop_to_full``). We keep what they get right, the 2D keypoints and the hand's
metric shape, and re-solve where the hand is with the real intrinsics and the depth map
(:func:`pipeline.hands.lifting.lift_keypoints`).

Left hands: WiLoR's demo mirrors the crop of a left hand and multiplies the joints' x by
``2·is_right − 1`` afterwards; pass those un-mirrored joints (what the demo renders), not the raw network
output.
"""

from __future__ import annotations

import numpy as np

from membank.hand import NUM_JOINTS, validate
from pipeline.hands.lifting import LiftConfig, lift_keypoints
from pipeline.observation import HandPose, Observation


def wilor_keypoints_2d(
    keypoints_3d: np.ndarray, cam_t_full: np.ndarray, focal_length: float, image_size: tuple[int, int]
) -> np.ndarray:
    """Project WiLoR/HaMeR joints ``(21, 3)`` + ``cam_t_full`` ``(3,)`` with their virtual full-image camera
    (focal ``focal_length``, principal point at the centre of ``image_size`` = (W, H)) → ``(21, 2)`` px."""
    p = validate(keypoints_3d) + np.asarray(cam_t_full, dtype=np.float64).reshape(3)
    if (p[:, 2] <= 0).any():
        raise ValueError("WiLoR joints + cam_t_full must lie in front of the camera")
    w, h = image_size
    return focal_length * p[:, :2] / p[:, 2:] + np.array([w / 2.0, h / 2.0])


def hand_from_wilor(
    pred_keypoints_3d: np.ndarray,
    is_right: bool,
    observation: Observation,
    *,
    keypoints_2d: np.ndarray | None = None,
    cam_t_full: np.ndarray | None = None,
    focal_length: float | None = None,
    score: float = 1.0,
    lift: LiftConfig | None = None,
) -> HandPose:
    """A WiLoR/HaMeR hand in ``observation``'s metric camera frame.

    Args:
        pred_keypoints_3d: ``(21, 3)`` the model's joints, metres, no translation.
        keypoints_2d: ``(21, 2)`` pixels, if you have them; else they are projected from
            ``cam_t_full`` ``(3,)`` and ``focal_length`` (the demo's ``pred_cam_t_full``, ``scaled_focal_length``).
    """
    shape = validate(pred_keypoints_3d)
    if shape.shape != (NUM_JOINTS, 3):
        raise ValueError(f"pred_keypoints_3d must be (21, 3), got {shape.shape}")
    if keypoints_2d is None:
        if cam_t_full is None or focal_length is None:
            raise ValueError("a WiLoR hand needs keypoints_2d, or cam_t_full and focal_length to project its joints")
        keypoints_2d = wilor_keypoints_2d(shape, cam_t_full, focal_length, observation.size)
    lifted = lift_keypoints(keypoints_2d, observation.depth, observation.intrinsics, shape, lift)
    return HandPose(keypoints_2d, lifted.keypoints_3d, "right" if is_right else "left", score)


def hand_from_wilor_record(record: dict, observation: Observation, lift: LiftConfig | None = None) -> HandPose:
    """A keypoints-file record with ``"format": "wilor"`` and WiLoR's own key names:
    ``pred_keypoints_3d``, ``is_right``, and ``keypoints_2d`` or ``pred_cam_t_full`` + ``focal_length``."""
    missing = {"pred_keypoints_3d", "is_right"} - record.keys()
    if missing:
        raise ValueError(f"WiLoR record lacks {sorted(missing)}")
    return hand_from_wilor(
        np.asarray(record["pred_keypoints_3d"], np.float64),
        bool(record["is_right"]),
        observation,
        keypoints_2d=np.asarray(record["keypoints_2d"], np.float64) if "keypoints_2d" in record else None,
        cam_t_full=record.get("pred_cam_t_full"),
        focal_length=record.get("focal_length"),
        score=float(record.get("score", 1.0)),
        lift=lift,
    )
