"""2D hand keypoints → camera-frame 3D with the depth image (paper §III-A's projection + depth read-out).

A keypoint's own depth pixel gives its 3D position directly, but only where the joint is visible: a
joint hidden behind the palm or an object reads the occluder's depth, and one just off the finger's
silhouette reads the background. Where the detector also gives the hand's relative 3D shape (mediapipe's
world landmarks, WiLoR/HaMeR's MANO joints), that shape is posed against the 2D keypoints with PnP and
then scaled about the camera centre (which leaves every projection unchanged) so its depth agrees with
the joints whose depth readings agree with it. Those joints keep their measured positions; the rest take
the posed shape's, so an occluded fingertip stays where the hand's shape puts it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from membank.camera import Intrinsics, valid_depth_mask
from membank.hand import NUM_JOINTS, validate


@dataclass(frozen=True)
class LiftConfig:
    """Knobs of :func:`lift_keypoints` (metres, pixels).

    Attributes:
        window: half-size of the square of depth pixels read around each keypoint.
        foreground_band: of the window's readings, those within this of the nearest form the joint's
            surface (a thin finger in front of the background keeps its own depth).
        agreement: a joint whose reading is further than this from the posed shape is occluded or off
            the hand, and takes the shape's position.
        max_hand_depth_spread: without a shape, a reading further than this from the hand's median
            depth is not the hand's.
        surface_offset: added to measured depths (a joint lies about a finger radius behind the skin the
            camera sees; 0 keeps the paper's plain read-out).
        max_rescale: the shape is metric, so PnP already places it at roughly the right depth; a depth
            agreement that needs scaling it by more than this factor (either way) means the readings are
            not of the hand (e.g. the depth image was taken without it) and the posed shape is kept.
    """

    window: int = 2
    foreground_band: float = 0.015
    agreement: float = 0.02
    max_hand_depth_spread: float = 0.12
    surface_offset: float = 0.0
    max_rescale: float = 1.6


@dataclass
class LiftedHand:
    """Result of :func:`lift_keypoints`.

    Attributes:
        keypoints_3d: ``(21, 3)`` float64 camera frame, metres.
        measured: ``(21,)`` bool, True where the position comes from the joint's own depth reading.
        readings: ``(21,)`` float64 the depth read at each keypoint, metres (NaN = none).
    """

    keypoints_3d: np.ndarray
    measured: np.ndarray
    readings: np.ndarray


def read_keypoint_depths(keypoints_2d: np.ndarray, depth: np.ndarray, config: LiftConfig | None = None) -> np.ndarray:
    """Depth of each keypoint's surface: ``(21, 2)`` px → ``(21,)`` metres, NaN where nothing was read.

    Reads the ``(2·window + 1)²`` pixels around the keypoint and takes the median of the foreground band.
    """
    config = config or LiftConfig()
    h, w = depth.shape
    valid = valid_depth_mask(depth)
    out = np.full(len(keypoints_2d), np.nan)
    r = config.window
    for j, (u, v) in enumerate(np.rint(keypoints_2d).astype(int)):
        x0, x1, y0, y1 = max(u - r, 0), min(u + r + 1, w), max(v - r, 0), min(v + r + 1, h)
        if x1 <= x0 or y1 <= y0:
            continue
        vals = depth[y0:y1, x0:x1][valid[y0:y1, x0:x1]]
        if vals.size:
            out[j] = float(np.median(vals[vals <= vals.min() + config.foreground_band]))
    return out


def pose_shape(relative_3d: np.ndarray, keypoints_2d: np.ndarray, intrinsics: Intrinsics) -> np.ndarray | None:
    """The relative shape ``(21, 3)`` (metres, any origin and orientation) posed so it projects onto
    ``keypoints_2d`` ``(21, 2)`` px: ``(21, 3)`` camera frame, or None when PnP finds no pose in front of
    the camera."""
    obj = np.ascontiguousarray(relative_3d, dtype=np.float64)
    img = np.ascontiguousarray(keypoints_2d, dtype=np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, intrinsics.matrix, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    ok, rvec, tvec = cv2.solvePnP(obj, img, intrinsics.matrix, None, rvec, tvec, True, cv2.SOLVEPNP_ITERATIVE)
    R = cv2.Rodrigues(rvec)[0]
    posed = obj @ R.T + tvec.reshape(3)
    return posed if ok and (posed[:, 2] > 0).all() else None


def lift_keypoints(
    keypoints_2d: np.ndarray,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    relative_3d: np.ndarray | None = None,
    config: LiftConfig | None = None,
) -> LiftedHand:
    """Camera-frame 3D keypoints from 2D keypoints, the depth image and (optionally) the relative shape.

    Args:
        keypoints_2d: ``(21, 2)`` pixels.
        depth: ``(H, W)`` float metres (0 = no reading), registered to the image of ``keypoints_2d``.
        relative_3d: ``(21, 3)`` metric hand shape in any frame (e.g. mediapipe world landmarks, MANO joints).

    Raises:
        ValueError: when neither the depth nor the shape places the hand (no shape and fewer than three
            joints with a depth reading, or a shape PnP cannot pose).
    """
    config = config or LiftConfig()
    uv = validate(keypoints_2d)
    if uv.shape != (NUM_JOINTS, 2):
        raise ValueError(f"lifting needs (21, 2) pixel keypoints, got {uv.shape}")
    depth = np.asarray(depth, dtype=np.float64)
    if depth.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth is {depth.shape[::-1]} (W, H) but intrinsics are for {intrinsics.size}")
    readings = read_keypoint_depths(uv, depth, config) + config.surface_offset
    has = np.isfinite(readings)
    if relative_3d is None:
        return _lift_without_shape(uv, readings, has, intrinsics, config)
    posed = pose_shape(validate(relative_3d), uv, intrinsics)
    if posed is None:
        raise ValueError("cannot pose the hand's relative 3D shape against its 2D keypoints (PnP failed)")
    scale, measured = _consensus_scale(readings, has, posed[:, 2], config.agreement)
    if not 1.0 / config.max_rescale <= scale <= config.max_rescale:
        scale, measured = 1.0, np.zeros(NUM_JOINTS, dtype=bool)
    kp = scale * posed
    kp[measured] = intrinsics.deproject(uv[measured], readings[measured])
    return LiftedHand(keypoints_3d=kp, measured=measured, readings=readings)


def _consensus_scale(
    readings: np.ndarray, has: np.ndarray, model_z: np.ndarray, agreement: float
) -> tuple[float, np.ndarray]:
    """Scale about the camera centre that brings most joints' model depth within ``agreement`` of their reading.

    Each joint's own ratio is a hypothesis (a consensus vote rather than a median: when the palm hides
    many curled fingertips, the hidden ones can be nearly half the hand). The winner is refined to the
    median ratio of the joints that agree with it. Returns ``(scale, agreeing joints (21,) bool)``.
    """
    if not has.any():
        return 1.0, has.copy()
    ratios = readings[has] / model_z[has]
    residual = np.abs(readings[has][None, :] - ratios[:, None] * model_z[has][None, :])
    votes = (residual < agreement).sum(axis=1)
    # Ties: the larger scale, since occluders can only read nearer than the hand, never further.
    best = np.lexsort((ratios, votes))[-1]
    agree = has.copy()
    agree[has] = residual[best] < agreement
    scale = float(np.median(readings[agree] / model_z[agree]))
    agree = has & (np.abs(np.where(has, readings, 0.0) - scale * model_z) < agreement)
    return scale, agree


def _lift_without_shape(
    uv: np.ndarray, readings: np.ndarray, has: np.ndarray, intrinsics: Intrinsics, config: LiftConfig
) -> LiftedHand:
    if has.sum() < 3:
        raise ValueError(
            f"only {int(has.sum())} of 21 hand keypoints have a depth reading; cannot place the hand in 3D"
        )
    centre = float(np.median(readings[has]))
    measured = has & (np.abs(np.where(has, readings, centre) - centre) < config.max_hand_depth_spread)
    z = np.where(measured, readings, centre)
    return LiftedHand(keypoints_3d=intrinsics.deproject(uv, z), measured=measured, readings=readings)
