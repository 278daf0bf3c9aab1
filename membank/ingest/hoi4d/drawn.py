"""Simple drawn HOI4D scenes with a known contact, for tests and benchmarks (no renderer needed).

A right (or left) hand reaches from the left and touches the left face of a box-shaped object with its
thumb and index tips at a known frame. Everything is drawn with exact geometry in a static world seen by
a camera that may translate, so the truth is known: per-frame 3-D joints, their projections (the pickle's
``kps2D``), palette masks, depth in metres, and the contact pixels.

The hand skin is drawn :data:`SKIN_OFFSET` in front of the joints (joints lie inside the fingers), the
fingers other than thumb and index wrap *behind* the object (their pixels show the object, so their
depth lies on the object surface in front of them: the case :mod:`membank.ingest.contact` must survive).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from membank import hand
from membank.camera import Intrinsics
from membank.ingest.hoi4d.writer import Event

SKIN_OFFSET = 0.008  # m, joint centre behind the visible skin
BACKGROUND_DEPTH = 1.0  # m
OBJECT_DEPTH = 0.6  # m, front face of the box


@dataclass
class DrawnClip:
    """Arrays ready for :func:`membank.ingest.hoi4d.writer.write_clip` plus the truth."""

    frames: np.ndarray  # (T, H, W, 3) uint8
    depth: np.ndarray  # (T, H, W) float32 m
    masks: np.ndarray  # (T, H, W) uint8 palette indices
    hands: dict  # side -> {frame: pickle dict}
    events: list[Event]
    intrinsics: Intrinsics
    camera_poses: np.ndarray  # (T, 4, 4) camera-to-world
    joints_cam: np.ndarray  # (T, 21, 3) m, camera frame per frame
    contact_frame: int  # first frame the hand touches
    contact_world: np.ndarray  # (5, 3) fingertips at contact (thumb … pinky), world frame
    side: str = "right"
    object_box_world: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # x0, y0, x1, y1 at OBJECT_DEPTH
    extra: dict = field(default_factory=dict)

    def contact_pixels(self, frame: int) -> np.ndarray:
        """``(5, 2)`` px where the contact points appear in ``frame`` (static object, moving camera)."""
        T = np.linalg.inv(self.camera_poses[frame])
        cam = self.contact_world @ T[:3, :3].T + T[:3, 3]
        return self.intrinsics.project(cam)


def _hand_template(side: str) -> np.ndarray:
    """``(21, 3)`` joints (m) of a pinching hand in a local frame: x forward (fingers), y down, z away."""
    kp = np.zeros((21, 3))
    # thumb and index curl to meet at the pinch point (0.11, 0.0, 0); other fingers go forward and behind
    kp[hand.THUMB_CMC] = (0.03, 0.025, 0.0)
    kp[hand.THUMB_MCP] = (0.06, 0.035, 0.0)
    kp[hand.THUMB_IP] = (0.085, 0.025, 0.0)
    kp[hand.THUMB_TIP] = (0.11, 0.012, 0.0)
    kp[hand.INDEX_MCP] = (0.085, -0.03, 0.0)
    kp[hand.INDEX_PIP] = (0.105, -0.04, 0.0)
    kp[hand.INDEX_DIP] = (0.115, -0.025, 0.0)
    kp[hand.INDEX_TIP] = (0.11, -0.012, 0.0)
    for name, y in (("middle", -0.05), ("ring", -0.065), ("pinky", -0.08)):
        mcp, pip, dip, tip = hand.FINGERS[name]
        kp[mcp] = (0.08, y + 0.02, 0.01)
        kp[pip] = (0.115, y + 0.01, 0.03)
        kp[dip] = (0.13, y + 0.01, 0.05)
        kp[tip] = (0.135, y + 0.01, 0.065)
    if side == "left":
        kp[:, 1] *= -1.0
    return kp


def draw_clip(
    width: int = 160,
    height: int = 120,
    num_frames: int = 30,
    contact_frame: int = 12,
    side: str = "right",
    camera_shift: float = 0.0,
    seed: int = 0,
    pickle_frames: set[int] | None = None,
) -> DrawnClip:
    """Draw a clip.

    Args:
        camera_shift: metres the camera moves along +x over the clip (0 = static camera).
        pickle_frames: frames that get a hand pickle (default: every frame the hand is visible).
    """
    import cv2

    rng = np.random.default_rng(seed)
    scale = width / 160.0
    K = Intrinsics(150.0 * scale, 150.0 * scale, width / 2 - 0.5, height / 2 - 0.5, width, height)
    box = (0.0, -0.06, 0.12, 0.08)  # world x0, y0, x1, y1 of the box front face at OBJECT_DEPTH
    poses = np.tile(np.eye(4), (num_frames, 1, 1))
    poses[:, 0, 3] = np.linspace(0.0, camera_shift, num_frames)

    template = _hand_template(side)
    # At contact the pinch point sits on the box's left face (x = box x0), mid height, on the front plane.
    pinch_local = np.array([0.11, 0.0, 0.0])
    contact_offset = np.array([box[0], 0.01, OBJECT_DEPTH]) - pinch_local
    start_offset = contact_offset + np.array([-0.8, 0.05, -0.05])
    joints_world = np.empty((num_frames, 21, 3))
    for t in range(num_frames):
        a = min(t / contact_frame, 1.0)
        joints_world[t] = template + (1 - a) * start_offset + a * contact_offset
    # Thumb and index tips touch the left face; the other tips wrap behind the box: all five are contacts.
    contact_world = joints_world[contact_frame, list(hand.FINGERTIPS)].copy()

    frames = np.empty((num_frames, height, width, 3), np.uint8)
    depth = np.empty((num_frames, height, width), np.float32)
    masks = np.zeros((num_frames, height, width), np.uint8)
    joints_cam = np.empty_like(joints_world)
    hands: dict[int, dict] = {}
    hand_index = 2 if side == "right" else 3  # C20's left-hand index; the clip must use C20 for left hands
    texture = rng.integers(0, 40, (height, width, 1), dtype=np.uint8)
    for t in range(num_frames):
        w2c = np.linalg.inv(poses[t])
        img = np.empty((height, width, 3), np.uint8)
        img[:] = (90, 110, 90)
        img += texture
        d = np.full((height, width), BACKGROUND_DEPTH, np.float32)
        m = np.zeros((height, width), np.uint8)
        corners = np.array([[box[0], box[1], OBJECT_DEPTH], [box[2], box[3], OBJECT_DEPTH]])
        corners = corners @ w2c[:3, :3].T + w2c[:3, 3]
        (x0, y0), (x1, y1) = K.project(corners)
        xa, ya, xb, yb = round(x0), round(y0), round(x1), round(y1)
        img[max(ya, 0) : max(yb, 0), max(xa, 0) : max(xb, 0)] = (200, 40, 40)
        d[max(ya, 0) : max(yb, 0), max(xa, 0) : max(xb, 0)] = OBJECT_DEPTH
        m[max(ya, 0) : max(yb, 0), max(xa, 0) : max(xb, 0)] = 1

        jc = joints_world[t] @ w2c[:3, :3].T + w2c[:3, 3]
        joints_cam[t] = jc
        uv = K.project(jc)
        radius = max(1, round(3 * scale))
        hand_layer = np.zeros((height, width), np.uint8)
        hand_depth = np.zeros((height, width), np.float32)
        for parent, child in hand.BONES:
            layer = np.zeros((height, width), np.uint8)
            p0, p1 = uv[parent], uv[child]
            cv2.line(layer, (round(p0[0]), round(p0[1])), (round(p1[0]), round(p1[1])), 1, 2 * radius)
            z = 0.5 * (jc[parent, 2] + jc[child, 2]) - SKIN_OFFSET
            sel = layer.astype(bool)
            # a bone behind the object surface is hidden where the object is
            visible = sel & ~((m == 1) & (z > d))
            hand_layer[visible] = 1
            hand_depth[visible] = np.where(hand_depth[visible] > 0, np.minimum(hand_depth[visible], z), z)
        palm = uv[[hand.WRIST, hand.INDEX_MCP, hand.MIDDLE_MCP, hand.RING_MCP, hand.PINKY_MCP]]
        palm_layer = np.zeros((height, width), np.uint8)
        cv2.fillPoly(palm_layer, [np.round(palm).astype(np.int32)], 1)
        palm_sel = palm_layer.astype(bool) & (hand_layer == 0)
        hand_layer[palm_sel] = 1
        hand_depth[palm_sel] = float(jc[[0, 5, 9, 13, 17], 2].mean()) - SKIN_OFFSET
        hs = hand_layer.astype(bool)
        img[hs] = (225, 180, 150)
        d[hs] = hand_depth[hs]
        m[hs] = hand_index
        frames[t], depth[t], masks[t] = img, d, m
        visible_joints = ((uv >= 0) & (uv < (width, height))).all()
        if (pickle_frames is None and visible_joints) or (pickle_frames is not None and t in pickle_frames):
            hands[t] = {
                "poseCoeff": rng.normal(0, 0.2, 48).astype(np.float32),
                "beta": np.zeros(10, np.float32),
                "trans": jc[hand.WRIST].astype(np.float32),
                "kps2D": uv.astype(np.float32),
            }
    events = [
        Event("Reachout", 0, contact_frame - 2),
        Event("Grasp", contact_frame - 2, contact_frame + 6),
        Event("Pickup", contact_frame + 6, num_frames),
    ]
    return DrawnClip(frames, depth, masks, {side: hands}, events, K, poses, joints_cam, contact_frame,
                     contact_world, side, box)
