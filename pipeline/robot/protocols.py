"""What the runtime needs from an arm and a gripper, real or simulated, and the errors they raise.

Units everywhere: metres, radians, seconds, base frame. ``T_base_tcp`` is the tool frame of
pipeline.robot.gripper_geometry (z = approach, y = closing, origin between the fingertips).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class RobotError(RuntimeError):
    """The arm reported a problem, or a command could not be carried out."""


class RobotConnectionError(RobotError):
    """The controller cannot be reached, or the connection dropped."""


class SafetyStopError(RobotError):
    """The controller is in an emergency or guard stop; it needs a person before it moves again."""


class MotionError(RobotError):
    """A motion was rejected by the controller or did not finish."""


class UnreachableError(MotionError, ValueError):
    """No joint configuration within the limits reaches the pose (or the straight path to it)."""


class GripperError(RuntimeError):
    """The gripper did not answer, answered garbage, or reported a fault."""


@dataclass
class GripResult:
    """What a close reported: final opening ``width`` (m), whether an object is between the fingers, and
    whether the fingers stopped before the target (stalled on something)."""

    width: float
    object_detected: bool
    stalled: bool


@runtime_checkable
class Robot(Protocol):
    """A six-axis arm with a tool frame at the gripper's fingertip centre."""

    def connect(self) -> None:
        """Connect, and bring the arm to a state that accepts motion commands (mode, power, NRT mode)."""

    def disconnect(self) -> None:
        """Stop and disconnect."""

    def home(self) -> None:
        """Joint move to the home configuration."""

    def move_joints(self, q: np.ndarray, speed: float | None = None) -> None:
        """Joint-interpolated move to ``q`` (6,) rad; ``speed`` = TCP speed in m/s (None: the default).
        Returns when the arm has arrived; raises :class:`MotionError` otherwise."""

    def move_linear(self, T_base_tcp: np.ndarray, speed: float | None = None) -> None:
        """Straight-line TCP move to ``T_base_tcp`` (4, 4) at ``speed`` m/s; returns on arrival."""

    def joint_positions(self) -> np.ndarray:
        """``(6,)`` current joint angles, rad."""

    def tcp_pose(self) -> np.ndarray:
        """``(4, 4)`` current ``T_base_tcp``."""

    def inverse_kinematics(self, T_base_tcp: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray | None:
        """Joint angles (6,) inside the limits that put the TCP at ``T_base_tcp``, nearest ``seed``; None if
        unreachable. Never moves the arm."""

    def stop(self) -> None:
        """Stop any motion now (planned stop, power kept)."""


@runtime_checkable
class Gripper(Protocol):
    """A parallel-jaw gripper (control_msgs/GripperCommand- and Franka-style)."""

    max_width: float

    def open(self, width: float | None = None) -> None:
        """Open to ``width`` m (None: fully)."""

    def close(self, force: float | None = None) -> GripResult:
        """Close until the fingers stall on an object or meet; ``force`` in N (None: the default)."""

    def move_to(self, width: float, speed: float | None = None, force: float | None = None) -> None:
        """Move the fingers to an opening of ``width`` m."""

    def width(self) -> float:
        """Current opening in m (NaN when the gripper cannot measure it)."""

    def object_held(self) -> bool:
        """Whether the gripper reports an object between its fingers now."""

    def stop(self) -> None:
        """Stop the fingers where they are."""
