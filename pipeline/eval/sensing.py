"""How the runtime senses the person's gestures: rendered into RGB-D frames, detected, lifted with depth.

A person shows the pointing hand, then the grasp hand (:mod:`pipeline.eval.user`). Each is rendered into
a frame of the episode's camera with the scene behind it (:func:`gesture_frame`: the capsule hand of
:class:`pipeline.sim.hand_rig.HandRig`, which never touches the scene); the scene frame the runtime crops
from has no hand in it. What reaches the runtime is what a camera and a hand detector would give it:

1. **2-D keypoints** (:func:`detect`): the joints projected into the frame plus the error of a
   single-image hand reconstruction network of the class the paper uses (WiLoR; HaMeR is its published
   peer). Such networks return all 21 joints, occluded ones included, so every joint gets an error: an
   isotropic Gaussian per axis whose σ is a fraction of the hand's 2-D box (the longer side of the box
   round the projected joints, the normaliser of the PCK metric), larger for joints the frame does not
   show (:func:`visible_joints`). Defaults (:class:`DetectorNoise`): HaMeR reports on its in-the-wild
   HInt benchmark a PCK@0.05 of roughly 0.6 for visible and 0.3 for occluded joints (Pavlakos et al.,
   "Reconstructing Hands in 3D with Transformers", CVPR 2024, Table 3; WiLoR, Potamias et al. 2024,
   reports the same order on HInt). For a 2-D Gaussian, P(error < t) = 1 − exp(−t² / 2σ²), so those
   rates give σ = 0.74 · 0.05 and 1.18 · 0.05 of the box: 0.037 and 0.059. A hand shown to a static
   lab camera is easier than HInt's frames, so these are on the hard side.
2. **The hand's relative 3-D shape**, which these networks also give (MANO joints about the wrist):
   the true shape plus isotropic noise of σ = 3.4 mm per axis, a mean error of 5.5 mm after Procrustes
   alignment (WiLoR's PA-MPJPE on FreiHAND, Potamias et al. 2024).
3. **Lifting** by the runtime's own :func:`pipeline.hands.lifting.lift_keypoints` against the gesture
   frame's depth, as ``membank grasp`` lifts a detector's output; the pointing hand's index finger is then
   placed on its axis in that depth (:func:`pipeline.hands.finger.refine_pointing_hand`, the scene frame
   as the frame without the hand: the camera is static), as ``membank grasp`` does (:func:`sense_pointing`).

A hand of which fewer than :data:`MIN_JOINTS_IN_FRAME` joints fall in the frame is not detected (a
detector needs to see the hand). The real MediaPipe detector (``pipeline.hands.mediapipe_backend``) finds
no hand in these renders of the capsule hand (0 of 24 gesture frames, 12 cluttered episodes), so it is
not offered here.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from membank.hand import NUM_JOINTS, WRIST, HandSide
from pipeline.hands.finger import refine_pointing_hand
from pipeline.hands.lifting import lift_keypoints
from pipeline.observation import HandPose

MIN_JOINTS_IN_FRAME = 15
# A joint counts as seen when the frame shows the hand there no more than this in front of the joint
# (the skin over a joint is a finger radius, ≤ 1.3 cm, nearer the camera).
VISIBLE_TOLERANCE = 0.02


@dataclass(frozen=True)
class DetectorNoise:
    """Error of the simulated detector (sources in the module docstring).

    Attributes:
        visible, occluded: σ per image axis as a fraction of the hand's 2-D box, for joints the frame
            shows and does not show.
        shape: σ per axis of the relative 3-D joints, metres.
    """

    visible: float = 0.037
    occluded: float = 0.059
    shape: float = 0.0034

    def __post_init__(self) -> None:
        if min(self.visible, self.occluded, self.shape) < 0:
            raise ValueError(f"detector noise must be non-negative, got {self}")


@dataclass
class GestureFrame:
    """One rendered gesture: the frame, where the hand truly is, and which joints the frame shows.

    Attributes:
        frame: :class:`pipeline.sim.render.RenderedFrame` of the episode camera with the hand in it.
        hand_mask: ``(H, W)`` bool pixels of the hand.
        joints_cam: ``(21, 3)`` float64 true joints, camera frame, metres.
        visible: ``(21,)`` bool joints the frame shows.
        side: the hand.
    """

    frame: object
    hand_mask: np.ndarray
    joints_cam: np.ndarray
    visible: np.ndarray
    side: HandSide


@dataclass
class SensedHand:
    """What the runtime got for one gesture (``pose`` None: no hand detected, ``why`` says why)."""

    pose: HandPose | None
    keypoints_2d: np.ndarray | None = None
    why: str | None = None

    def error_3d(self, joints_cam: np.ndarray) -> float:
        """Mean 3-D joint error against the true ``(21, 3)`` joints, metres (NaN when nothing was sensed)."""
        if self.pose is None:
            return float("nan")
        return float(np.linalg.norm(self.pose.keypoints_3d - joints_cam, axis=1).mean())


def gesture_frame(scene, joints_world: np.ndarray, person) -> GestureFrame:
    """Render ``scene``'s camera with the person's hand at ``joints_world`` ``(21, 3)`` (world)."""
    from pipeline.sim.hand_rig import HandRig

    rig = HandRig(scene.client, person.hand, person.side, rgba=person.skin)
    try:
        rig.set_keypoints(joints_world)
        frame = scene.render()
        hand_mask = rig.mask(frame.body)
    finally:
        rig.remove()
    joints_cam = scene.camera.to_camera(np.asarray(joints_world, dtype=np.float64))
    uv = scene.camera.intrinsics.project(joints_cam)
    return GestureFrame(frame, hand_mask, joints_cam, visible_joints(uv, joints_cam[:, 2], frame.depth, hand_mask),
                        person.side)


def visible_joints(uv: np.ndarray, z: np.ndarray, depth: np.ndarray, hand_mask: np.ndarray) -> np.ndarray:
    """``(21,)`` bool: the joint's pixel shows the hand, no more than :data:`VISIBLE_TOLERANCE` in front of it.

    Args:
        uv: ``(21, 2)`` projected joints, pixels. z: ``(21,)`` their depths, metres.
        depth: ``(H, W)`` metres of the frame. hand_mask: ``(H, W)`` bool hand pixels of the frame.
    """
    h, w = depth.shape
    px = np.rint(uv).astype(int)
    inside = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h) & (z > 0)
    out = np.zeros(len(uv), dtype=bool)
    u, v = px[inside, 0], px[inside, 1]
    out[inside] = hand_mask[v, u] & (depth[v, u] > z[inside] - VISIBLE_TOLERANCE)
    return out


def detect(gesture: GestureFrame, intrinsics, rng: np.random.Generator,
           noise: DetectorNoise = DetectorNoise()) -> tuple[np.ndarray, np.ndarray] | None:
    """The simulated detector: ``((21, 2) px keypoints, (21, 3) relative shape about the wrist, m)``, or
    None when fewer than :data:`MIN_JOINTS_IN_FRAME` joints are in the frame."""
    uv = intrinsics.project(gesture.joints_cam)
    w, h = intrinsics.size
    in_frame = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (gesture.joints_cam[:, 2] > 0)
    if int(in_frame.sum()) < MIN_JOINTS_IN_FRAME:
        return None
    box = float((uv.max(axis=0) - uv.min(axis=0)).max())
    sigma = np.where(gesture.visible, noise.visible, noise.occluded) * box
    keypoints_2d = uv + rng.normal(0.0, 1.0, (NUM_JOINTS, 2)) * sigma[:, None]
    shape = gesture.joints_cam - gesture.joints_cam[WRIST]
    shape = shape + rng.normal(0.0, noise.shape, shape.shape)
    return keypoints_2d, shape


def sense(gesture: GestureFrame, intrinsics, rng: np.random.Generator,
          noise: DetectorNoise = DetectorNoise()) -> SensedHand:
    """The runtime's view of one gesture: detected in ``gesture.frame`` (:func:`detect`) and lifted with its
    depth by the runtime's :func:`pipeline.hands.lifting.lift_keypoints`."""
    detected = detect(gesture, intrinsics, rng, noise)
    if detected is None:
        return SensedHand(None, why=f"the {gesture.side} hand is mostly outside the camera's view")
    keypoints_2d, shape = detected
    try:
        lifted = lift_keypoints(keypoints_2d, gesture.frame.depth, intrinsics, relative_3d=shape)
    except ValueError as exc:
        return SensedHand(None, keypoints_2d, why=f"lifting failed: {exc}")
    return SensedHand(HandPose(keypoints_2d, lifted.keypoints_3d, gesture.side), keypoints_2d)


def sense_pointing(gesture: GestureFrame, intrinsics, rng: np.random.Generator, scene_depth: np.ndarray,
                   noise: DetectorNoise = DetectorNoise()) -> SensedHand:
    """:func:`sense` for the pointing hand, its index finger then placed on the finger's axis in the
    gesture frame's depth, ``scene_depth`` ``(H, W)`` metres (the same camera without the hand) telling the
    hand's pixels from the scene's."""
    sensed = sense(gesture, intrinsics, rng, noise)
    if sensed.pose is None:
        return sensed
    return replace(sensed, pose=refine_pointing_hand(sensed.pose, gesture.frame.depth, intrinsics, scene_depth))
