"""Hand → gripper rotation mapping R_h (paper §III-C).

The hand frame comes from three joints of the grasp gesture: thumb MCP (2), index MCP (5) and index tip (8).
X runs from the thumb MCP to the index MCP, the XY-plane is the plane through the three joints, Y is the
in-plane direction towards the index tip (perpendicular to X) and Z = X × Y is the plane's normal.

The hand is read as a two-finger gripper whose jaws are the thumb and the index finger::

            index tip (8)
                 *
                 |            Y_hand = approach (gripper x): where the fingers reach
                 |            X_hand = closing  (gripper y): the thumb → index line
                 |            Z_hand = plane normal;  gripper z = x × y = −Z_hand
                 |
     thumb MCP   |   index MCP
        (2) *----+---->* (5)         hand (thumb, index)      GraspNet gripper
            |<-- X_hand -->|                                      closing (y)
                                      Y_hand  ─────────────►   approach (x)
                                      X_hand  ─────────────►   closing  (y)
                                      −Z_hand ─────────────►   x × y    (z)

    R_h = [Y_hand | X_hand | −Z_hand]   (columns, camera frame)

So a pinch whose thumb → index line runs along camera +x and whose fingers point down camera +z gives
approach = +z, closing = +x, z-column = +z × +x = +y::

    R_h = [[0, 1, 0],
           [0, 0, 1],
           [1, 0, 0]]

The mapping needs no handedness-dependent cross product: approach and closing are differences of joints,
and the third column is their cross product. A left hand that is the mirror image of a right hand
therefore yields the mirror images of the right hand's approach and closing axes (the third column follows
from them), which is what a gripper imitating either hand should do. Closing from thumb to index or from
index to thumb is the same parallel-jaw grasp (the 180° twin, see :mod:`pipeline.grasp`).
"""

from __future__ import annotations

import numpy as np

from membank.hand import HAND_SIDES, INDEX_MCP, INDEX_TIP, JOINT_NAMES, PINKY_MCP, THUMB_MCP, WRIST, HandSide, validate

# Below this, a reference length or the sine between the reference directions counts as zero (relative to
# the hand's own size, so it works in any unit).
_DEGENERATE_REL_EPS = 1e-4


def hand_axes(keypoints_3d: np.ndarray) -> np.ndarray:
    """The hand frame of the grasp gesture.

    Args:
        keypoints_3d: ``(21, 3)`` joints, camera frame, metres.

    Returns:
        ``(3, 3)`` float64 whose columns are X_hand, Y_hand, Z_hand in the camera frame (see the module docs).

    Raises:
        ValueError: when thumb MCP, index MCP and index tip coincide or are collinear.
    """
    kp = validate(keypoints_3d)
    if kp.shape != (21, 3):
        raise ValueError(f"hand_axes needs one hand's (21, 3) 3D keypoints, got {kp.shape}")
    thumb, index, tip = kp[THUMB_MCP], kp[INDEX_MCP], kp[INDEX_TIP]
    lx = index - thumb
    lt = tip - thumb
    size = max(np.linalg.norm(kp - kp.mean(axis=0), axis=1).max(), np.finfo(float).tiny)
    if np.linalg.norm(lx) <= _DEGENERATE_REL_EPS * size:
        raise ValueError(
            f"degenerate grasp gesture: {JOINT_NAMES[THUMB_MCP]} and {JOINT_NAMES[INDEX_MCP]} coincide; "
            "cannot define the gripper closing axis"
        )
    z = np.cross(lx, lt)
    sine = np.linalg.norm(z) / max(np.linalg.norm(lx) * np.linalg.norm(lt), np.finfo(float).tiny)
    if sine <= _DEGENERATE_REL_EPS:
        raise ValueError(
            f"degenerate grasp gesture: {JOINT_NAMES[THUMB_MCP]}, {JOINT_NAMES[INDEX_MCP]} and "
            f"{JOINT_NAMES[INDEX_TIP]} are collinear; cannot define the gripper approach axis"
        )
    x = lx / np.linalg.norm(lx)
    z = z / np.linalg.norm(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def hand_rotation(keypoints_3d: np.ndarray, side: HandSide) -> np.ndarray:
    """R_h: the gripper orientation a grasp gesture asks for, GraspNet convention, camera frame.

    Args:
        keypoints_3d: ``(21, 3)`` joints of the grasp gesture, camera frame, metres.
        side: 'right' | 'left'; both map the same way (see the module docs), it is checked for consistency.

    Returns:
        ``(3, 3)`` float64 rotation, columns = approach (Y_hand), closing (X_hand), approach × closing.
    """
    if side not in HAND_SIDES:
        raise ValueError(f"hand side must be 'right' or 'left', got {side!r}")
    axes = hand_axes(keypoints_3d)
    approach, closing = axes[:, 1], axes[:, 0]
    return np.stack([approach, closing, np.cross(approach, closing)], axis=1)


def hand_closing(keypoints_3d: np.ndarray, side: HandSide) -> np.ndarray:
    """The closing axis a grasp gesture asks for: ``(3,)`` float64 unit, camera frame (its sign is arbitrary:
    a parallel-jaw grasp and its 180° twin are one grasp).

    The direction in the palm's plane across the knuckle line (index MCP → pinky MCP): a hand holding a
    handle, a bar or a body has it along its knuckles (the palm's long crease), and two jaws squeeze it
    across. Unlike :func:`hand_rotation` this says nothing about the approach: a person showing a grasp
    from where they stand reaches in along their own arm, which the robot's arm across the table does not
    share; the approach is left to the grasp generator and the arm.

    Args:
        keypoints_3d: ``(21, 3)`` joints of the grasp gesture, camera frame, metres.
        side: 'right' | 'left' (the axis is the same line for both; checked for consistency).

    Raises:
        ValueError: when the wrist, index MCP and pinky MCP coincide or are collinear.
    """
    if side not in HAND_SIDES:
        raise ValueError(f"hand side must be 'right' or 'left', got {side!r}")
    kp = validate(keypoints_3d)
    if kp.shape != (21, 3):
        raise ValueError(f"hand_closing needs one hand's (21, 3) 3D keypoints, got {kp.shape}")
    knuckles = kp[PINKY_MCP] - kp[INDEX_MCP]
    normal = np.cross(kp[INDEX_MCP] - kp[WRIST], kp[PINKY_MCP] - kp[WRIST])
    across = np.cross(knuckles, normal)
    size = max(np.linalg.norm(kp - kp.mean(axis=0), axis=1).max(), np.finfo(float).tiny)
    if np.linalg.norm(across) <= (_DEGENERATE_REL_EPS * size) ** 3:
        raise ValueError(
            f"degenerate grasp gesture: {JOINT_NAMES[WRIST]}, {JOINT_NAMES[INDEX_MCP]} and "
            f"{JOINT_NAMES[PINKY_MCP]} are collinear; cannot define the palm"
        )
    return across / np.linalg.norm(across)
