"""The parametric hand as PyBullet bodies: skin-coloured capsules that follow a set of 21 joints.

One static body per bone (20 capsules), one for the palm (a box) and one for a forearm stub, all
collision-free with the rest of the scene (collision filter 0) so that a rendered hand never pushes an
object. Segmentation tells the hand by its body ids::

    rig = HandRig(client_id, HandModel(1.0), "right")
    rig.set_keypoints(kp_world)      # (21, 3) world-frame joints, e.g. from HandModel.keypoints
    mask = rig.mask(frame.body)      # (H, W) bool from a RenderedFrame
    pts = rig.contact_points(body_id, link_index, max_distance=0.004)   # (n, 3) on the object, world
    rig.remove()

The capsules are sized for the model's bone lengths; the distal ones stop one radius short of the tip so
the fingertip surface is where the tip joint is.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from membank.hand import (
    BONES,
    FINGERTIPS,
    INDEX_MCP,
    MIDDLE_MCP,
    NUM_JOINTS,
    PINKY_MCP,
    WRIST,
    HandSide,
)
from pipeline.sim.hand_model import FOREARM_LENGTH, FOREARM_RADIUS, PALM_THICKNESS, SKIN_RGBA, HandModel


def _quat_z_to(direction: np.ndarray) -> list[float]:
    """Quaternion (x, y, z, w) turning +z onto ``direction``."""
    d = direction / np.linalg.norm(direction)
    axis = np.cross([0.0, 0.0, 1.0], d)
    s = np.linalg.norm(axis)
    if s < 1e-9:
        return [0.0, 0.0, 0.0, 1.0] if d[2] > 0 else [1.0, 0.0, 0.0, 0.0]
    angle = np.arctan2(s, d[2])
    axis = axis / s * np.sin(angle / 2)
    return [*axis.tolist(), float(np.cos(angle / 2))]


def _quat_from_matrix(R: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()


class HandRig:
    """PyBullet bodies of one hand in client ``client``; see the module docstring."""

    def __init__(self, client: int, model: HandModel, side: HandSide = "right", rgba=SKIN_RGBA) -> None:
        self.client = client
        self.model = model
        self.side = side
        lengths = model.bone_lengths()
        radii = model.bone_radii()
        self._bones: list[tuple[int, int, int, float]] = []  # (body, parent joint, child joint, offset)
        for (parent, child), length, radius in zip(BONES, lengths, radii, strict=True):
            # Distal capsules end a radius short of the tip; the others span joint to joint.
            seg = length - radius if child in FINGERTIPS else length
            body = self._static_body(p.GEOM_CAPSULE, rgba, radius=radius, length=max(seg, 1e-3))
            self._bones.append((body, parent, child, seg))
        s = model.size
        palm_half = [0.040 * s, 0.030 * s, PALM_THICKNESS * s / 2]
        self._palm = self._static_body(p.GEOM_BOX, rgba, halfExtents=palm_half)
        self._forearm = self._static_body(p.GEOM_CAPSULE, rgba, radius=FOREARM_RADIUS * s, length=FOREARM_LENGTH * s)
        self.body_ids: tuple[int, ...] = (*(b[0] for b in self._bones), self._palm, self._forearm)

    def _static_body(self, geom: int, rgba, **size) -> int:
        # The collision API calls a capsule's length "height"; the visual API calls it "length".
        col_size = {("height" if k == "length" else k): v for k, v in size.items()}
        col = p.createCollisionShape(geom, physicsClientId=self.client, **col_size)
        vis = p.createVisualShape(geom, rgbaColor=list(rgba), physicsClientId=self.client, **size)
        body = p.createMultiBody(0.0, col, vis, basePosition=[0.0, 0.0, -10.0], physicsClientId=self.client)
        p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=self.client)
        return body

    def set_keypoints(self, keypoints_world: np.ndarray) -> None:
        """Place the capsules on ``(21, 3)`` world-frame joints (a pose of this rig's model and side)."""
        kp = np.asarray(keypoints_world, dtype=np.float64)
        if kp.shape != (NUM_JOINTS, 3):
            raise ValueError(f"hand keypoints must be (21, 3), got {kp.shape}")
        for body, parent, child, seg in self._bones:
            d = kp[child] - kp[parent]
            d = d / np.linalg.norm(d)
            centre = kp[parent] + d * seg / 2
            p.resetBasePositionAndOrientation(body, centre.tolist(), _quat_z_to(d), physicsClientId=self.client)
        x = kp[MIDDLE_MCP] - kp[WRIST]
        x /= np.linalg.norm(x)
        across = kp[INDEX_MCP] - kp[PINKY_MCP]
        if self.side == "left":
            across = -across
        z = np.cross(x, across)
        z /= np.linalg.norm(z)
        y = np.cross(z, x)
        R = np.stack([x, y, z], axis=1)
        palm_centre = (kp[WRIST] + kp[INDEX_MCP] + kp[MIDDLE_MCP] + kp[PINKY_MCP]) / 4 + x * 0.005 * self.model.size
        p.resetBasePositionAndOrientation(
            self._palm, palm_centre.tolist(), _quat_from_matrix(R), physicsClientId=self.client
        )
        forearm_centre = kp[WRIST] - x * (FOREARM_LENGTH / 2 + 0.01) * self.model.size
        p.resetBasePositionAndOrientation(
            self._forearm, forearm_centre.tolist(), _quat_z_to(x), physicsClientId=self.client
        )

    def hide(self) -> None:
        """Move the hand far out of every view."""
        for body in self.body_ids:
            p.resetBasePositionAndOrientation(body, [0.0, 0.0, -10.0], [0, 0, 0, 1], physicsClientId=self.client)

    def mask(self, body: np.ndarray, forearm: bool = True) -> np.ndarray:
        """``(H, W)`` bool hand pixels of a segmentation ``body`` image (RenderedFrame.body); ``forearm=False``
        leaves out the forearm stub (the hand up to the wrist, like HOI4D's 'Right Hand' label)."""
        ids = self.body_ids if forearm else tuple(b for b in self.body_ids if b != self._forearm)
        return np.isin(body, ids)

    def contact_points(self, body_id: int, link_index: int | None = None, max_distance: float = 0.004) -> np.ndarray:
        """``(n, 3)`` world points on ``body_id`` (one link, or all) within ``max_distance`` of the hand's skin.

        Uses PyBullet's closest points between each hand body and the object (collision filters do not
        apply to this query), so a grasp in contact or slightly interpenetrating yields points.
        """
        pts = []
        for hand_body in self.body_ids:
            kwargs = {} if link_index is None else {"linkIndexB": link_index}
            for c in p.getClosestPoints(hand_body, body_id, max_distance, physicsClientId=self.client, **kwargs):
                pts.append(c[6])
        return np.asarray(pts, dtype=np.float64).reshape(-1, 3)

    def remove(self) -> None:
        """Delete the bodies from the client."""
        for body in self.body_ids:
            p.removeBody(body, physicsClientId=self.client)
        self.body_ids = ()
