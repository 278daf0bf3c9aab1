"""The two gestures of an episode, made from the parametric hand (:mod:`pipeline.sim.hand_model`).

- **Pointing**: the hand in the ``pointing`` pose, held where a user standing at the side of the table
  would hold it (``distance`` from the target, coming from ``user_direction``), aimed so that the line the
  runtime fits through wrist and index finger passes through the target — then the aim is perturbed by an
  angular error and every joint by keypoint noise.
- **Grasp**: the hand in the task's grasp type, turned so that the runtime's rotation mapping
  (:func:`pipeline.rotation.hand_rotation`) of the noise-free gesture gives exactly the task's intended
  gripper orientation, held above the target; then perturbed by an orientation error and keypoint noise.

Noise defaults (:class:`GestureNoise`) and why:

- ``pointing_deg = 3°`` per axis (≈ 4.2° RMS cone): mid-air finger-ray pointing without a cursor is off by
  a few degrees even when people aim carefully, most of it a systematic offset between the finger ray and
  the eye–fingertip line (Mayer et al., "Modeling distant pointing…", CHI 2015; Mayer et al., "The effect
  of offset correction and cursor on mid-air pointing…", CHI 2018). At the 0.3 m hand–target distance used
  here that moves the hit 1–3 cm: enough to land on a neighbouring part, not on another object — the
  paper's "approximate region". These figures are from the cited studies' reported orders of magnitude,
  not re-measured here; set your own from your users.
- ``grasp_deg = 10°`` (isotropic axis–angle): a person showing "hold it like this" to a camera does not
  reproduce an orientation better than roughly ten degrees; it is a chosen value, not a measured one.
- ``keypoint_m = 2.5 mm`` per joint per axis, independent: the runtime lifts 2D keypoints with the depth
  map (the paper uses stereo depth for exactly this), so what remains is mostly the 2D detector's error;
  a few pixels (≈ 3–5 px) at 0.5–0.6 m with f = 600 px is 2.5–5 mm laterally, and we take the lower end
  because a straight, unoccluded pointing finger is the easiest case for a detector (aligned 3D errors of
  single-image reconstructions such as WiLoR/HaMeR, PA-MPJPE ≈ 5–7 mm on FreiHAND/HO3D, include curled
  and occluded fingers). Independent joint noise on a finger only ~8 cm long tilts the fitted ray a lot:
  measured with the runtime's own fit (tests/episodes), 2.5 mm alone gives 2.2° RMS, and with the aim
  error 3.4° RMS in total (median miss of the target 2.2 cm at 0.3 m); 5 mm would give 5.4° RMS.

All randomness comes from the ``rng`` the caller passes (the episode's own generator).
Frames: "world" is the robot base frame (z up, metres); gestures are returned in the OpenCV camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from membank.camera import Intrinsics
from membank.hand import INDEX_MCP, INDEX_TIP, HandSide
from pipeline.observation import HandPose
from pipeline.pointing import fit_pointing_ray
from pipeline.rotation import hand_rotation

# A user standing at the robot's left (+y), hand raised: the ray comes down at about 50° onto the table.
USER_DIRECTION = (0.0, 0.64, 0.77)
POINTING_DISTANCE = 0.30
GRASP_SHOW_OFFSET = (0.0, 0.0, 0.15)


@dataclass(frozen=True)
class GestureNoise:
    """Noise of simulated gestures; defaults justified in the module docstring."""

    pointing_deg: float = 3.0
    grasp_deg: float = 10.0
    keypoint_m: float = 0.0025

    def __post_init__(self) -> None:
        if min(self.pointing_deg, self.grasp_deg, self.keypoint_m) < 0:
            raise ValueError(f"gesture noise must be non-negative, got {self}")


NO_NOISE = GestureNoise(0.0, 0.0, 0.0)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _frame(primary: np.ndarray, hint: np.ndarray) -> np.ndarray:
    """Orthonormal columns (primary, hint ⟂ primary, primary × that)."""
    a = _unit(primary)
    b = hint - a * (hint @ a)
    if np.linalg.norm(b) < 1e-9:
        b = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    b = _unit(b)
    return np.column_stack([a, b, np.cross(a, b)])


def _to_hand_pose(kp_world: np.ndarray, T_world_cam: np.ndarray, intrinsics: Intrinsics, side: HandSide) -> HandPose:
    T_cam_world = np.linalg.inv(T_world_cam)
    kp_cam = kp_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    if np.any(kp_cam[:, 2] <= 0.01):
        raise ValueError("gesture hand is behind or at the camera; move the camera or the user")
    return HandPose(keypoints_2d=intrinsics.project(kp_cam), keypoints_3d=kp_cam, side=side)


def _jitter(kp: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    return kp + rng.normal(0.0, sigma, kp.shape) if sigma > 0 else kp


def perturb_direction(direction: np.ndarray, sigma_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``direction`` tilted by independent N(0, σ) angles about two axes perpendicular to it."""
    d = _unit(np.asarray(direction, dtype=np.float64))
    if sigma_deg <= 0:
        return d
    F = _frame(d, np.array([0.0, 0.0, 1.0]))
    tilt = np.radians(rng.normal(0.0, sigma_deg, 2))
    rot = Rotation.from_rotvec(F[:, 1] * tilt[0]) * Rotation.from_rotvec(F[:, 2] * tilt[1])
    return rot.apply(d)


def perturb_rotation(R: np.ndarray, sigma_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``R`` pre-multiplied by a rotation whose axis–angle vector is N(0, σ²·I) (degrees)."""
    if sigma_deg <= 0:
        return np.asarray(R, dtype=np.float64)
    return Rotation.from_rotvec(np.radians(rng.normal(0.0, sigma_deg, 3))).as_matrix() @ R


def pointing_gesture(
    model,
    target_world: np.ndarray,
    T_world_cam: np.ndarray,
    intrinsics: Intrinsics,
    rng: np.random.Generator,
    noise: GestureNoise = GestureNoise(),
    side: HandSide = "right",
    user_direction: tuple[float, float, float] = USER_DIRECTION,
    distance: float = POINTING_DISTANCE,
) -> HandPose:
    """A pointing hand aimed at ``target_world`` (``(3,)`` base frame) with aim and keypoint noise.

    Args:
        model: a :class:`pipeline.sim.hand_model.HandModel`.
        target_world: the point the user means, base frame, metres.
        T_world_cam: ``(4, 4)`` camera → base.
        intrinsics: camera intrinsics (for the 2D keypoints).
        rng: the episode's generator.
        noise: gesture noise.
        side: the hand.
        user_direction: unit-ish vector from the target towards the user's hand (base frame).
        distance: fingertip-to-target distance along the ray, metres.

    Returns:
        :class:`HandPose` in the camera frame.
    """
    local = model.keypoints("pointing", np.eye(4), side)
    # Aim the line the runtime will fit (same RANSAC, same joints), not some other finger axis.
    centre, d_local, _ = fit_pointing_ray(local)
    palm_local = np.array([0.0, 0.0, -1.0])  # H's palm faces −z (hand_model docstring)

    target = np.asarray(target_world, dtype=np.float64)
    aim = -_unit(np.asarray(user_direction, dtype=np.float64))
    R = _frame(aim, np.array([0.0, 0.0, -1.0])) @ _frame(d_local, palm_local).T
    tip_along = (local[INDEX_TIP] - centre) @ d_local
    t = target - (distance + tip_along) * aim - R @ centre
    kp = local @ R.T + t
    # The person aims a little off: turn the whole hand about its fingertip.
    noisy_aim = perturb_direction(aim, noise.pointing_deg, rng)
    turn = _rotation_between(aim, noisy_aim)
    tip = kp[INDEX_TIP]
    kp = (kp - tip) @ turn.T + tip
    return _to_hand_pose(_jitter(kp, rng, noise.keypoint_m), T_world_cam, intrinsics, side)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = _unit(a), _unit(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return np.eye(3)
    return Rotation.from_rotvec(axis / s * np.arctan2(s, a @ b)).as_matrix()


def grasp_gesture(
    model,
    grasp_type: str,
    R_world: np.ndarray,
    site_world: np.ndarray,
    T_world_cam: np.ndarray,
    intrinsics: Intrinsics,
    rng: np.random.Generator,
    noise: GestureNoise = GestureNoise(),
    side: HandSide = "right",
    radius: float | None = None,
) -> HandPose:
    """A grasp gesture whose noise-free rotation mapping is ``R_world``, shown around ``site_world``.

    Args:
        model: a :class:`pipeline.sim.hand_model.HandModel`.
        grasp_type: the hand pose (a grasp type name of the hand model).
        R_world: ``(3, 3)`` intended gripper orientation, GraspNet columns, base frame.
        site_world: ``(3,)`` where the hand is held (base frame; e.g. above the target).
        T_world_cam, intrinsics, rng, noise, side: as :func:`pointing_gesture`.
        radius: the bar radius for the ``power`` type.

    Returns:
        :class:`HandPose` in the camera frame.
    """
    local = model.keypoints(grasp_type, np.eye(4), side, radius=radius)
    R_local = hand_rotation(local, side)
    R_hand = perturb_rotation(np.asarray(R_world, dtype=np.float64), noise.grasp_deg, rng) @ R_local.T
    centre = local[[INDEX_MCP, INDEX_TIP]].mean(axis=0)
    kp = (local - centre) @ R_hand.T + np.asarray(site_world, dtype=np.float64)
    return _to_hand_pose(_jitter(kp, rng, noise.keypoint_m), T_world_cam, intrinsics, side)
