"""Where a person's hand goes to hold a part: the grasp placements of the synthetic world.

One rule places every grasping hand of the world, the clips' (what the bank remembers) and the
evaluation's person (what a user shows the robot), so that both hold a part the same way:

1. a grasp target of the object (:class:`pipeline.sim.objects.GraspTarget`: part, grasp type, site frame)
   is turned within its yaw and tilt ranges and, half the time, flipped 180° about its approach axis;
2. the hand's grasp site (:meth:`pipeline.sim.hand_model.HandModel.grasp_site`) is put on it;
3. each such placement is scored for comfort: the forearm pointing back towards the person's shoulder,
   the approach across the person's line of sight rather than along it, no joint under the table.

:func:`ranked_placements` draws ``n`` placements and returns them best first (a little noise in the
score, as people do not all pick the single most comfortable way). Frames: world, z up, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from membank.hand import HandSide
from pipeline.sim.hand_model import Articulation, HandModel
from pipeline.sim.objects import GraspTarget

COMFORT_NOISE = 0.05
# Joints below the table top (plus this margin) cost comfort steeply: a hand cannot be there.
TABLE_MARGIN = 0.004


@dataclass(frozen=True)
class Placement:
    """One way to hold a grasp target.

    Attributes:
        comfort: the score :func:`ranked_placements` sorts by (higher is better).
        T_world_obj: ``(4, 4)`` the object's pose the placement was made for.
        wrist: ``(4, 4)`` hand frame H → world.
        site: ``(4, 4)`` the grasp site in the world (z = approach direction).
        keypoints: ``(21, 3)`` float64 joints, world frame, metres.
    """

    comfort: float
    T_world_obj: np.ndarray
    wrist: np.ndarray
    site: np.ndarray
    keypoints: np.ndarray


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def comfort(wrist: np.ndarray, site: np.ndarray, keypoints: np.ndarray, shoulder: np.ndarray, eye: np.ndarray,
            table_z: float) -> float:
    """How natural a placement is for a person with this ``shoulder`` and ``eye`` (world, metres)."""
    to_user = shoulder - wrist[:3, 3]
    score = float(-wrist[:3, 0] @ to_user / np.linalg.norm(to_user))
    view = site[:3, 3] - eye
    score -= 0.7 * abs(float(site[:3, 2] @ view / np.linalg.norm(view)))
    score -= 40.0 * max(0.0, table_z + TABLE_MARGIN - float(keypoints[:, 2].min()))
    return score


def ranked_placements(
    hand: HandModel,
    target: GraspTarget,
    side: HandSide,
    shoulder: np.ndarray,
    eye: np.ndarray,
    rng: np.random.Generator,
    n: int = 64,
    object_pose: np.ndarray | None = None,
    table_z: float = 0.0,
    articulation: Articulation | None = None,
) -> list[Placement]:
    """``n`` placements of ``hand`` on ``target``, most comfortable first.

    Args:
        hand: the hand model (its size scales the grasp site).
        target: the grasp target, in the object frame.
        side: the hand.
        shoulder, eye: ``(3,)`` the person's shoulder and eyes, world.
        rng: all sampling comes from it (per placement: object yaw when ``object_pose`` is None, target
            yaw, target tilt, flip, comfort noise).
        object_pose: ``(4, 4)`` where the object stands; None = on the table at ``table_z`` with a random
            yaw per placement (a clip turns its object so that the grasp suits the person).
        table_z: height of the table top.
        articulation: the hand's joint angles; default the grasp type's own.
    """
    name = target.grasp_type
    site_in_hand = hand.grasp_site(name, side, target.radius)
    art = articulation or hand.articulation(name, target.radius)
    local = hand.local_keypoints(art, side)
    flip = _pose(Rotation.from_euler("z", np.pi).as_matrix(), np.zeros(3))
    out = []
    for _ in range(n):
        if object_pose is None:
            T_world_obj = _pose(Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix(), [0, 0, table_z])
        else:
            T_world_obj = np.asarray(object_pose, dtype=np.float64)
        site = T_world_obj @ target.site(rng.uniform(*target.yaw_range), rng.uniform(*target.tilt_range))
        if rng.random() < 0.5:
            site = site @ flip
        wrist = site @ np.linalg.inv(site_in_hand)
        kp = local @ wrist[:3, :3].T + wrist[:3, 3]
        score = comfort(wrist, site, kp, shoulder, eye, table_z) + rng.normal(0.0, COMFORT_NOISE)
        out.append(Placement(score, T_world_obj, wrist, site, kp))
    out.sort(key=lambda c: -c.comfort)
    return out
