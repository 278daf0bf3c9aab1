"""The objects' masses and frictions let a two-finger gripper (SR3-like: ≤ 12 cm opening, 40 N) lift them.

The gripper is a floating palm with two prismatic fingers, driven by a fixed constraint (the usual
PyBullet recipe); it closes on each category's first grasp target — across the bar for power/hook
targets, along the closing direction for pinch-like ones — and lifts 10 cm. ROBOT_PART names the two
categories a robot holds elsewhere.
"""

import numpy as np
import pybullet as p
import pytest

from pipeline.sim import catalog
from pipeline.sim.objects import build_object

FINGER_HALF = (0.006, 0.008, 0.025)  # thickness along closing, width, length (m)
MAX_OPEN = 0.12
# Where a robot would rather hold what a person holds by a far-off handle: a kettle by its lid knob (right
# above the centre of mass), a pan by its rim. Elsewhere the category's first grasp target.
ROBOT_PART = {"kettle": "lid", "pan": "body"}


def _gripper(client: int) -> int:
    palm = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.075, 0.015, 0.01], physicsClientId=client)
    half = [FINGER_HALF[0], FINGER_HALF[1], FINGER_HALF[2]]
    finger = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    # Gripper frame: z = approach (fingers point along +z), x = closing.
    return p.createMultiBody(
        baseMass=0.4,
        baseCollisionShapeIndex=palm,
        basePosition=[0, 0, 1],
        linkMasses=[0.05, 0.05],
        linkCollisionShapeIndices=[finger, finger],
        linkVisualShapeIndices=[-1, -1],
        linkPositions=[[MAX_OPEN / 2 + FINGER_HALF[0], 0, 0.035], [-MAX_OPEN / 2 - FINGER_HALF[0], 0, 0.035]],
        linkOrientations=[[0, 0, 0, 1]] * 2,
        linkInertialFramePositions=[[0, 0, 0]] * 2,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
        linkParentIndices=[0, 0],
        linkJointTypes=[p.JOINT_PRISMATIC] * 2,
        linkJointAxis=[[-1, 0, 0], [1, 0, 0]],
        physicsClientId=client,
    )


def _quat(R: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()


@pytest.mark.parametrize("name", list(catalog.categories()))
def test_two_finger_gripper_lifts_it(client, name):
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client), physicsClientId=client)
    model = build_object(name, rng=0)
    obj = model.spawn(client)
    for _ in range(60):
        p.stepSimulation(physicsClientId=client)
    target = next(t for t in model.grasps if t.part == ROBOT_PART.get(name, model.grasps[0].part))
    site = obj.pose() @ target.site()
    approach = site[:3, 2]
    closing = site[:3, 0] if target.grasp_type in ("power", "hook") else site[:3, 1]
    R = np.stack([closing, np.cross(approach, closing), approach], axis=1)
    # Fingertips a little past the site along the approach; the palm stays back.
    centre = site[:3, 3] - approach * (0.035 + FINGER_HALF[2] - 0.012)
    g = _gripper(client)
    for j in (0, 1):
        p.resetJointState(g, j, 0.0, physicsClientId=client)
        p.changeDynamics(g, j, lateralFriction=1.0, physicsClientId=client)
    pre = centre - approach * 0.08
    p.resetBasePositionAndOrientation(g, pre.tolist(), _quat(R), physicsClientId=client)
    cid = p.createConstraint(g, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pre.tolist(), physicsClientId=client)

    def move(pos, steps):
        start = np.array(p.getBasePositionAndOrientation(g, physicsClientId=client)[0])
        for s in range(steps):
            q = start + (np.asarray(pos) - start) * (s + 1) / steps
            p.changeConstraint(cid, q.tolist(), _quat(R), maxForce=300, physicsClientId=client)
            p.stepSimulation(physicsClientId=client)

    p.changeConstraint(cid, pre.tolist(), _quat(R), maxForce=300, physicsClientId=client)
    move(centre, 120)
    close = MAX_OPEN / 2
    p.setJointMotorControlArray(g, [0, 1], p.POSITION_CONTROL, [close, close], forces=[40, 40], physicsClientId=client)
    for _ in range(120):
        p.stepSimulation(physicsClientId=client)
    z0 = obj.pose()[2, 3]
    move(centre + [0, 0, 0.10], 240)
    for _ in range(60):
        p.stepSimulation(physicsClientId=client)
    lowest = min(p.getAABB(obj.body_id, link, physicsClientId=client)[0][2] for link in obj.part_of_link)
    # Lifted clear of the table (a bowl held by its rim or a pan by its handle may tilt).
    assert obj.pose()[2, 3] - z0 > 0.05 and lowest > 0.015, f"{name}: {target.grasp_type} on {target.part}"
