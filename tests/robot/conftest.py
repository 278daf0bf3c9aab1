"""Small PyBullet scenes for the robot tests: a table plane, primitive objects, a fixed RGB-D camera."""

from __future__ import annotations

import numpy as np
import pytest

from membank.camera import Intrinsics


def look_at(eye, target) -> np.ndarray:
    """``T_world_cam`` (OpenCV axes) of a camera at ``eye`` looking at ``target``, world z up."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def render(client: int, intr: Intrinsics, T_world_cam: np.ndarray, near: float = 0.05, far: float = 3.0):
    """(rgb uint8, depth float32 m, seg int32 body ids) through PyBullet's TinyRenderer."""
    import pybullet as p

    view = np.linalg.inv(T_world_cam @ np.diag([1.0, -1.0, -1.0, 1.0]))
    W, H = intr.width, intr.height
    proj = np.array([
        [2 * intr.fx / W, 0, 1 - 2 * intr.cx / W, 0],
        [0, 2 * intr.fy / H, 2 * intr.cy / H - 1, 0],
        [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0, 0, -1, 0],
    ])
    _, _, rgba, zbuf, seg = p.getCameraImage(
        W, H, view.T.reshape(-1).tolist(), proj.T.reshape(-1).tolist(),
        renderer=p.ER_TINY_RENDERER, physicsClientId=client,
    )
    rgba = np.asarray(rgba, np.uint8).reshape(H, W, 4)
    zbuf = np.asarray(zbuf, np.float64).reshape(H, W)
    depth = far * near / (far - (far - near) * zbuf)
    seg = np.asarray(seg, np.int32).reshape(H, W)
    depth[seg < 0] = 0.0
    return rgba[..., :3].copy(), depth.astype(np.float32), seg


class Scene:
    """A private DIRECT client with gravity, a table plane at z = 0 and helpers to add primitives."""

    def __init__(self) -> None:
        import pybullet as p

        self.p = p
        self.client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
        self.table = p.createMultiBody(0, plane, physicsClientId=self.client)

    def box(self, center, half, mass=0.15, yaw=0.0) -> int:
        p = self.p
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=self.client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=[0.8, 0.3, 0.2, 1],
                                  physicsClientId=self.client)
        orn = p.getQuaternionFromEuler([0, 0, yaw])
        body = p.createMultiBody(mass, col, vis, list(center), orn, physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=self.client)
        return body

    def cylinder(self, center, radius, height, mass=0.15) -> int:
        p = self.p
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=self.client)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=[0.2, 0.5, 0.8, 1],
                                  physicsClientId=self.client)
        body = p.createMultiBody(mass, col, vis, list(center), physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=self.client)
        return body

    def height(self, body: int) -> float:
        return float(self.p.getBasePositionAndOrientation(body, physicsClientId=self.client)[0][2])

    def settle(self, steps: int = 120) -> None:
        for _ in range(steps):
            self.p.stepSimulation(physicsClientId=self.client)

    def close(self) -> None:
        self.p.disconnect(self.client)


@pytest.fixture
def scene():
    s = Scene()
    yield s
    s.close()


CAMERA = Intrinsics(fx=220.0, fy=220.0, cx=119.5, cy=89.5, width=240, height=180)
# In front of the robot, looking back and down at the work area around (0.45, 0, 0).
T_WORLD_CAM = look_at([0.95, 0.25, 0.55], [0.45, 0.0, 0.03])
