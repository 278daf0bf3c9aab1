"""The simulated SR3 with its two-finger gripper, as one PyBullet body that can live in a scene's client.

``SimSR3`` implements the :class:`~pipeline.robot.protocols.Robot` protocol and ``SimGripper`` the
:class:`~pipeline.robot.protocols.Gripper` one. Both drive the body with position-controlled motors
(arm torques capped at the SR3's joint efforts, finger force capped at the gripper's) and advance the
shared simulation themselves, so a scene (objects, table, camera) only has to be in the same client.

The robot's API is in its base frame; ``T_world_base`` places the base in the PyBullet world.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.robot import sr3
from pipeline.robot.gripper_geometry import WHEELTEC_120, GripperGeometry
from pipeline.robot.protocols import GripResult, MotionError, UnreachableError

DEFAULT_TIME_STEP = 1.0 / 240.0
FINGER_FRICTION = 1.5
DEFAULT_GRIP_FORCE = 40.0
# The xCore joint-speed bands for a commanded TCP speed (mm/s → fraction of max joint speed), §1.2.
_JOINT_SPEED_BANDS = ((100.0, 0.1), (200.0, 0.3), (500.0, 0.5), (800.0, 0.8), (np.inf, 1.0))
# Arm motors: torque caps (3 × the SR3's joint efforts), position gains, target velocities.
_ARM_FORCES = (sr3.JOINT_EFFORT * 3.0).tolist()
_ARM_GAINS = [0.3] * 6
_ZERO_VELOCITIES = [0.0] * 6


def joint_speed_fraction(speed_m_s: float) -> float:
    """Fraction of the maximum joint speed that the xCore controller uses for a TCP speed (m/s)."""
    mm = speed_m_s * 1000.0
    return next(frac for bound, frac in _JOINT_SPEED_BANDS if mm < bound)


def _quintic(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling of ``s`` ∈ [0, 1]."""
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class SimSR3:
    """The SR3 + gripper in PyBullet.

    Args:
        client: a PyBullet client id to share (a scene's); None connects a private DIRECT client with
            gravity, which :meth:`close` disconnects.
        T_world_base: ``(4, 4)`` pose of the robot base in the world (default identity).
        q: initial joint angles (default :data:`~pipeline.robot.sr3.HOME_Q`).
        speed: default TCP speed (m/s) of moves that do not give one.
    """

    def __init__(
        self,
        client: int | None = None,
        T_world_base: np.ndarray | None = None,
        gripper: GripperGeometry = WHEELTEC_120,
        q: np.ndarray | None = None,
        speed: float = 0.25,
    ) -> None:
        import pybullet as p

        self._p = p
        self._owns_client = client is None
        self.client = p.connect(p.DIRECT) if client is None else int(client)
        if self._owns_client:
            p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        self.geometry = gripper
        self.T_flange_tcp = np.eye(4)
        self.T_flange_tcp[2, 3] = gripper.tcp_offset
        self.speed = float(speed)
        self.T_world_base = np.eye(4) if T_world_base is None else np.asarray(T_world_base, dtype=np.float64)
        self.time_step = float(p.getPhysicsEngineParameters(physicsClientId=self.client)["fixedTimeStep"])
        self.body = self._load()
        names = {p.getJointInfo(self.body, j, physicsClientId=self.client)[1].decode(): j
                 for j in range(p.getNumJoints(self.body, physicsClientId=self.client))}
        self.arm_joints = [names[n] for n in sr3.JOINT_NAMES]
        self.finger_joints = [names["finger_left_joint"], names["finger_right_joint"]]
        self.tcp_link = names["tcp_joint"]
        for link in self.finger_joints:
            p.changeDynamics(self.body, link, lateralFriction=FINGER_FRICTION, spinningFriction=0.01,
                             frictionAnchor=True, physicsClientId=self.client)
        self.connected = False
        self.gripper = SimGripper(self)
        self.reset(sr3.HOME_Q if q is None else q, self.geometry.max_width)

    def _load(self) -> int:
        p = self._p
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="sr3_")
        try:
            with os.fdopen(fd, "w") as f:
                f.write(sr3.sr3_urdf(self.geometry))
            pos = self.T_world_base[:3, 3]
            orn = Rotation.from_matrix(self.T_world_base[:3, :3]).as_quat()
            return p.loadURDF(path, pos.tolist(), orn.tolist(), useFixedBase=True,
                              flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=self.client)
        finally:
            os.unlink(path)

    def close(self) -> None:
        """Disconnect the private client (a shared one is left to its owner)."""
        if self._owns_client and self._p.isConnected(self.client):
            self._p.disconnect(self.client)

    # ----- state -----------------------------------------------------------------------------------------
    def reset(self, q: np.ndarray, width: float | None = None) -> None:
        """Teleport the arm to ``q`` (6,) (and the fingers to ``width``) and hold it there; no physics."""
        q = np.asarray(q, dtype=np.float64)
        if not sr3.within_limits(q):
            raise ValueError(f"joint angles {np.round(q, 4).tolist()} are outside the SR3 limits")
        for j, v in zip(self.arm_joints, q, strict=True):
            self._p.resetJointState(self.body, j, float(v), 0.0, physicsClientId=self.client)
        half = (self.geometry.max_width if width is None else width) / 2.0
        for j in self.finger_joints:
            self._p.resetJointState(self.body, j, half, 0.0, physicsClientId=self.client)
        self._hold_arm(q)
        self.gripper._drive_fingers(half, self.geometry.max_force)

    def restore(self, state_id: int) -> None:
        """``p.restoreState`` plus the motors: a snapshot holds joint states but not motor targets, so
        without this the arm would chase whatever it was last commanded before the snapshot was restored."""
        self._p.restoreState(stateId=state_id, physicsClientId=self.client)
        self._hold_arm(self.joint_positions())
        self.gripper._drive_fingers(float(self.gripper._finger_positions().mean()), self.geometry.max_force)

    def joint_positions(self) -> np.ndarray:
        """``(6,)`` measured joint angles, rad."""
        states = self._p.getJointStates(self.body, self.arm_joints, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def tcp_pose(self) -> np.ndarray:
        """``(4, 4)`` ``T_base_tcp`` from the measured joints."""
        return sr3.forward_kinematics(self.joint_positions()) @ self.T_flange_tcp

    def step(self, n: int = 1) -> None:
        """Advance the shared simulation ``n`` steps."""
        for _ in range(n):
            self._p.stepSimulation(physicsClientId=self.client)

    # ----- Robot protocol ----------------------------------------------------------------------------------
    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        self.stop()
        self.connected = False

    def home(self) -> None:
        self.move_joints(sr3.HOME_Q)

    def inverse_kinematics(self, T_base_tcp: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray | None:
        seed = self.joint_positions() if seed is None else seed
        return sr3.inverse_kinematics(sr3.flange_pose_for_tcp(T_base_tcp, self.T_flange_tcp), seed)

    def stop(self) -> None:
        self._hold_arm(self.joint_positions())

    def move_joints(self, q: np.ndarray, speed: float | None = None) -> None:
        self.follow(self.joint_path(q, speed))

    def move_linear(self, T_base_tcp: np.ndarray, speed: float | None = None) -> None:
        self.follow(self.linear_path(T_base_tcp, speed))

    def joint_path(self, q: np.ndarray, speed: float | None = None, speed_fraction: float | None = None) -> np.ndarray:
        """``(N, 6)`` per-step joint targets of a minimum-jerk joint move from the current angles to ``q``.

        The joint speed is ``speed_fraction`` of the SR3's maximum, or the xCore band for TCP ``speed`` m/s.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (6,) or not sr3.within_limits(q):
            raise UnreachableError(f"joint target {np.round(q, 4).tolist()} is outside the SR3 limits")
        q0 = self.joint_positions()
        frac = speed_fraction if speed_fraction is not None else joint_speed_fraction(self.speed if speed is None
                                                                                        else speed)
        vmax = sr3.JOINT_VELOCITY * frac
        duration = max(float(np.max(np.abs(q - q0) / vmax)) * 1.875, 0.1)  # 1.875 = quintic peak / mean speed
        s = _quintic(np.linspace(0.0, 1.0, max(int(np.ceil(duration / self.time_step)), 1) + 1)[1:])
        return q0 + s[:, None] * (q - q0)

    def linear_path(self, T_base_tcp: np.ndarray, speed: float | None = None) -> np.ndarray:
        """``(N, 6)`` per-step joint targets of a straight TCP line at ``speed`` m/s (see :meth:`plan_linear`)."""
        path = self.plan_linear(T_base_tcp)
        T0 = self.tcp_pose()
        T1 = np.asarray(T_base_tcp, dtype=np.float64)
        dist = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
        angle = float(Rotation.from_matrix(T1[:3, :3] @ T0[:3, :3].T).magnitude())
        duration = max(dist / (self.speed if speed is None else speed), angle / 1.0, 0.05) * 1.875
        n = max(int(np.ceil(duration / self.time_step)), 1)
        u = _quintic(np.linspace(0.0, 1.0, n + 1)[1:]) * (len(path) - 1)
        i = np.minimum(np.floor(u).astype(int), max(len(path) - 2, 0))
        f = (u - i)[:, None]
        nxt = np.minimum(i + 1, len(path) - 1)
        return path[i] * (1 - f) + path[nxt] * f

    def plan_linear(self, T_base_tcp: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray:
        """``(K, 6)`` joint waypoints of a straight TCP line from the current (or ``seed``) configuration to
        ``T_base_tcp`` (see :func:`pipeline.robot.sr3.line_waypoints`)."""
        return sr3.line_waypoints(self.joint_positions() if seed is None else seed, T_base_tcp, self.T_flange_tcp)

    def _hold_arm(self, q: np.ndarray | list[float]) -> None:
        """Position-control the arm joints toward ``q`` (6,) rad."""
        self._p.setJointMotorControlArray(
            self.body, self.arm_joints, self._p.POSITION_CONTROL, targetPositions=list(q),
            targetVelocities=_ZERO_VELOCITIES, forces=_ARM_FORCES, positionGains=_ARM_GAINS,
            physicsClientId=self.client,
        )

    def follow(self, q_path: np.ndarray, settle: bool = True, strict: bool = True, tolerance: float = 5e-3) -> None:
        """Track per-step joint targets ``q_path`` (N, 6), one simulation step each; with ``settle``, keep
        stepping (up to 0.5 s) until the last target is reached, and with ``strict`` raise
        :class:`MotionError` when it is not (something blocks the arm)."""
        # On Python floats: the loop runs a thousand times an execution, where converting numpy rows costs
        # about as much as the motor command.
        for q in np.asarray(q_path, dtype=np.float64).tolist():
            self._hold_arm(q)
            self.step()
        if not settle or len(q_path) == 0:
            return
        target = q_path[-1]
        for _ in range(int(0.5 / self.time_step)):
            if np.max(np.abs(self.joint_positions() - target)) < tolerance:
                return
            self.step()
        err = np.abs(self.joint_positions() - target)
        if strict and np.max(err) > 4 * tolerance:
            raise MotionError(
                f"the simulated SR3 did not reach its target (joint error {np.round(err, 3).tolist()} rad): "
                "blocked by a collision?"
            )

    # ----- contacts ----------------------------------------------------------------------------------------
    def finger_contacts(self) -> tuple[set[int], set[int]]:
        """Bodies (other than the robot) touching the left and the right finger."""
        out = []
        for link in self.finger_joints:
            pts = self._p.getContactPoints(bodyA=self.body, linkIndexA=link, physicsClientId=self.client)
            out.append({c[2] for c in pts if c[2] != self.body})
        return out[0], out[1]

    def held_body(self) -> int | None:
        """The body touched by both fingers while they are not fully closed, else None."""
        left, right = self.finger_contacts()
        both = left & right
        if not both or self.gripper.width() <= self.geometry.closed_width:
            return None
        return min(both)


class SimGripper:
    """The simulated SR3's gripper: two position-controlled fingers with a force cap."""

    def __init__(self, robot: SimSR3) -> None:
        self.robot = robot
        self.max_width = robot.geometry.max_width
        self.force = DEFAULT_GRIP_FORCE

    def _drive_fingers(self, half: float, force: float) -> None:
        r = self.robot
        r._p.setJointMotorControlArray(
            r.body, r.finger_joints, r._p.POSITION_CONTROL, targetPositions=[half, half],
            targetVelocities=[0.0, 0.0], forces=[force, force], positionGains=[0.2, 0.2],
            physicsClientId=r.client,
        )

    def _finger_positions(self) -> np.ndarray:
        r = self.robot
        return np.array([s[0] for s in r._p.getJointStates(r.body, r.finger_joints, physicsClientId=r.client)])

    def _run_until_still(self, target_half: float, timeout_s: float) -> None:
        r = self.robot
        still, last = 0, self._finger_positions()
        for _ in range(int(timeout_s / r.time_step)):
            r.step()
            pos = self._finger_positions()
            if np.all(np.abs(pos - target_half) < 5e-4):
                return
            still = still + 1 if np.all(np.abs(pos - last) < 2e-5) else 0
            last = pos
            if still >= 24:
                return

    def open(self, width: float | None = None) -> None:
        self.move_to(self.max_width if width is None else width)

    def move_to(self, width: float, speed: float | None = None, force: float | None = None) -> None:
        half = float(np.clip(width, 0.0, self.max_width)) / 2.0
        self._drive_fingers(half, self.robot.geometry.max_force if force is None else force)
        self._run_until_still(half, 1.5)

    def close(self, force: float | None = None) -> GripResult:
        force = self.force if force is None else float(np.clip(force, 0.0, self.robot.geometry.max_force))
        self._drive_fingers(0.0, force)
        self._run_until_still(0.0, 2.0)
        # Let the contact forces build up before judging the grip.
        self.robot.step(int(0.1 / self.robot.time_step))
        w = self.width()
        return GripResult(width=w, object_detected=self.object_held(), stalled=w > self.robot.geometry.closed_width)

    def width(self) -> float:
        return float(self._finger_positions().sum())

    def object_held(self) -> bool:
        return self.robot.held_body() is not None

    def stop(self) -> None:
        self._drive_fingers(float(self._finger_positions().mean()), self.force)
