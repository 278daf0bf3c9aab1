"""Simple drawn HOI4D scenes with a known contact, for tests and benchmarks (no renderer needed).

A right (or left) hand reaches from the left and touches the left face of a box-shaped object with its
thumb and index tips at a known frame (optionally a left hand also reaches from the right). Everything
is drawn with exact geometry in a static world seen by a camera that may translate, so the truth is
known: per-frame 3-D joints, their projections (the pickle's ``kps2D``), palette masks, depth in metres,
and the contact pixels.

The hand skin is drawn :data:`SKIN_OFFSET` in front of the joints (joints lie inside the fingers), the
fingers other than thumb and index wrap *behind* the object (their pixels show the object, so their
depth lies on the object surface in front of them: the case :mod:`membank.ingest.contact` must survive).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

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

    frames: Any  # (T, H, W, 3) uint8 (or a lazy sequence of frames)
    depth: Any  # (T, H, W) float32 m
    masks: Any  # (T, H, W) uint8 palette indices
    hands: dict  # side -> {frame: pickle dict}
    events: list[Event]
    intrinsics: Intrinsics
    camera_poses: np.ndarray  # (T, 4, 4) camera-to-world
    joints_cam: np.ndarray  # (T, 21, 3) m, camera frame per frame
    contact_frame: int  # first frame the hand touches
    contact_world: np.ndarray  # (5, 3) fingertips at contact (thumb … pinky), world frame
    side: str = "right"
    object_box_world: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # x0, y0, x1, y1 at OBJECT_DEPTH
    truth: dict | None = None  # side -> (joints_cam (T, 21, 3), contact_world (5, 3)), every hand drawn

    def contact_pixels(self, frame: int, side: str | None = None) -> np.ndarray:
        """``(5, 2)`` px where the ``side`` hand's contact points appear in ``frame`` (static object)."""
        world = self.contact_world if side is None or self.truth is None else self.truth[side][1]
        T = np.linalg.inv(self.camera_poses[frame])
        return self.intrinsics.project(world @ T[:3, :3].T + T[:3, 3])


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
    lazy: bool = False,
    events: list[Event] | None = None,
    approach: float = 0.8,
    two_hands: bool = False,
) -> DrawnClip:
    """Draw a clip.

    Args:
        camera_shift: metres the camera moves along +x over the clip (0 = static camera).
        pickle_frames: frames that get a hand pickle (default: every frame the whole hand is in view).
        lazy: ``frames``/``depth``/``masks`` are sequences that render each frame when indexed (for big
            clips: the writer then holds one frame at a time); otherwise arrays.
        events: default Reachout → Grasp (from 2 frames before contact) → Pickup.
        approach: metres the hand travels (linearly, from frame 0) to reach the object at ``contact_frame``.
        two_hands: a right hand from the left and a left hand from the right (palette index 3, as in C20
            Chair), both touching at ``contact_frame``; ``side`` is then ignored.
    """
    reaches = [("right", "left"), ("left", "right")] if two_hands else [(side, "left")]
    scene = _Scene(width, height, num_frames, contact_frame, reaches, camera_shift, seed, approach)
    rng = np.random.default_rng(seed + 1)
    hands: dict[str, dict[int, dict]] = {}
    for path in scene.hands:
        per_frame = hands.setdefault(path.side, {})
        for t in range(num_frames):
            uv = scene.K.project(path.joints_cam[t])
            in_view = ((uv >= 0) & (uv < (width, height))).all()
            if (pickle_frames is None and in_view) or (pickle_frames is not None and t in pickle_frames):
                per_frame[t] = {
                    "poseCoeff": rng.normal(0, 0.2, 48).astype(np.float32),
                    "beta": np.zeros(10, np.float32),
                    "trans": path.joints_cam[t, hand.WRIST].astype(np.float32),
                    "kps2D": uv.astype(np.float32),
                }
    if events is None:
        events = [
            Event("Reachout", 0, contact_frame - 2),
            Event("Grasp", contact_frame - 2, contact_frame + 6),
            Event("Pickup", contact_frame + 6, num_frames),
        ]
    if lazy:
        frames, depth, masks = (_LazyChannel(scene, i) for i in range(3))
    else:
        rendered = [scene.render(t) for t in range(num_frames)]
        frames, depth, masks = (np.stack([r[i] for r in rendered]) for i in range(3))
    truth = {p.side: (p.joints_cam, p.joints_world[contact_frame, list(hand.FINGERTIPS)].copy()) for p in scene.hands}
    first = scene.hands[0]
    return DrawnClip(frames, depth, masks, hands, events, scene.K, scene.poses, first.joints_cam, contact_frame,
                     truth[first.side][1], first.side, scene.box, truth)


@dataclass
class _HandPath:
    side: str
    hand_index: int  # palette index (right 2; left 3, as in C20 Chair)
    joints_world: np.ndarray  # (T, 21, 3)
    joints_cam: np.ndarray  # (T, 21, 3)


class _Scene:
    """The static world, the camera path and the hand path; :meth:`render` draws one frame."""

    def __init__(self, width, height, num_frames, contact_frame, reaches, camera_shift, seed, approach):
        self.width, self.height = width, height
        self.scale = width / 160.0
        self.K = Intrinsics(150.0 * self.scale, 150.0 * self.scale, width / 2 - 0.5, height / 2 - 0.5, width, height)
        self.box = (0.0, -0.06, 0.12, 0.08)  # world x0, y0, x1, y1 of the box front face at OBJECT_DEPTH
        self.poses = np.tile(np.eye(4), (num_frames, 1, 1))
        self.poses[:, 0, 3] = np.linspace(0.0, camera_shift, num_frames)
        w2c = np.linalg.inv(self.poses)
        a = np.minimum(np.arange(num_frames) / contact_frame, 1.0)[:, None, None]
        self.hands = []
        for side, from_side in reaches:
            template = _hand_template(side)
            # At contact the pinch point sits on the box's left (right) face, mid height, on the front plane;
            # thumb and index tips touch that face, the other tips wrap behind the box: all five are contacts.
            # A hand from the right is the same hand turned 180° about the view axis (chirality kept).
            sign = 1.0 if from_side == "left" else -1.0
            template = template * np.array([sign, sign, 1.0])
            face_x = self.box[0] if from_side == "left" else self.box[2]
            contact_offset = np.array([face_x, 0.01, OBJECT_DEPTH]) - np.array([0.11 * sign, 0.0, 0.0])
            start_offset = contact_offset + np.array([-approach * sign, 0.05, -0.05])
            joints_world = template + (1 - a) * start_offset + a * contact_offset
            joints_cam = np.einsum("tij,tkj->tki", w2c[:, :3, :3], joints_world) + w2c[:, None, :3, 3]
            self.hands.append(_HandPath(side, 2 if side == "right" else 3, joints_world, joints_cam))
        self.texture = np.random.default_rng(seed).integers(0, 40, (height, width, 1), dtype=np.uint8)
        self.cache: dict[int, tuple] = {}  # the last rendered frame, for the lazy channels

    def render(self, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(H, W, 3)`` uint8 RGB, ``(H, W)`` float32 depth m, ``(H, W)`` uint8 palette mask of frame ``t``."""
        h, w = self.height, self.width
        w2c = np.linalg.inv(self.poses[t])
        img = np.empty((h, w, 3), np.uint8)
        img[:] = (90, 110, 90)
        img += self.texture
        d = np.full((h, w), BACKGROUND_DEPTH, np.float32)
        m = np.zeros((h, w), np.uint8)
        box = self.box
        corners = np.array([[box[0], box[1], OBJECT_DEPTH], [box[2], box[3], OBJECT_DEPTH]])
        (x0, y0), (x1, y1) = self.K.project(corners @ w2c[:3, :3].T + w2c[:3, 3])
        obj = (slice(max(round(y0), 0), max(round(y1), 0)), slice(max(round(x0), 0), max(round(x1), 0)))
        img[obj], d[obj], m[obj] = (200, 40, 40), OBJECT_DEPTH, 1

        hand_depth = np.zeros((h, w), np.float32)  # 0 = no hand
        hand_label = np.zeros((h, w), np.uint8)
        for path in self.hands:
            self._draw_hand(path.joints_cam[t], path.hand_index, m, d, hand_depth, hand_label)
        hs = hand_depth > 0
        img[hs] = (225, 180, 150)
        d[hs] = hand_depth[hs]
        m[hs] = hand_label[hs]
        return img, d, m

    def _draw_hand(self, jc, hand_index, m, d, hand_depth, hand_label) -> None:
        """Z-buffer one hand (capsule bones + palm) into ``hand_depth``/``hand_label``; hidden by the box."""
        import cv2

        h, w = self.height, self.width
        uv = self.K.project(jc)
        radius = max(1, round(3 * self.scale))
        own = np.zeros((h, w), np.float32)
        for parent, child in hand.BONES:
            p0, p1 = uv[parent], uv[child]
            xa = int(max(min(p0[0], p1[0]) - radius - 1, 0))
            ya = int(max(min(p0[1], p1[1]) - radius - 1, 0))
            xb = int(min(max(p0[0], p1[0]) + radius + 2, w))
            yb = int(min(max(p0[1], p1[1]) + radius + 2, h))
            if xb <= xa or yb <= ya:
                continue
            layer = np.zeros((yb - ya, xb - xa), np.uint8)
            cv2.line(layer, (round(p0[0]) - xa, round(p0[1]) - ya), (round(p1[0]) - xa, round(p1[1]) - ya), 1,
                     2 * radius)
            z = 0.5 * (jc[parent, 2] + jc[child, 2]) - SKIN_OFFSET
            roi = (slice(ya, yb), slice(xa, xb))
            # a bone behind the object surface is hidden where the object is
            visible = layer.astype(bool) & ~((m[roi] == 1) & (z > d[roi]))
            od = own[roi]
            od[visible] = np.where(od[visible] > 0, np.minimum(od[visible], z), z)
        palm = uv[[hand.WRIST, hand.INDEX_MCP, hand.MIDDLE_MCP, hand.RING_MCP, hand.PINKY_MCP]]
        palm_layer = np.zeros((h, w), np.uint8)
        cv2.fillPoly(palm_layer, [np.round(palm).astype(np.int32)], 1)
        palm_sel = palm_layer.astype(bool) & (own == 0)
        own[palm_sel] = float(jc[[0, 5, 9, 13, 17], 2].mean()) - SKIN_OFFSET
        nearer = (own > 0) & ((hand_depth == 0) | (own < hand_depth))
        hand_depth[nearer] = own[nearer]
        hand_label[nearer] = hand_index


class _LazyChannel:
    """Sequence view of one channel (0 RGB, 1 depth, 2 mask) of a scene; renders on indexing, caches one frame."""

    def __init__(self, scene: _Scene, channel: int) -> None:
        self.scene, self.channel = scene, channel

    def __len__(self) -> int:
        return len(self.scene.poses)

    def __getitem__(self, t: int) -> np.ndarray:
        cache = self.scene.cache
        if t not in cache:
            cache.clear()
            cache[t] = self.scene.render(t)
        return cache[t][self.channel]
