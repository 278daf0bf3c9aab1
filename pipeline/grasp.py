"""The parallel-jaw grasp, in GraspNet's convention, and orientation distances that respect its symmetry.

Grasp frame (graspnetAPI, HGGD, AnyGrasp)::

            closing (y)
               ^
               |   finger
      palm ]---+=========>  approach (x): the fingers reach ``depth`` beyond ``t`` along +x
               |   finger
               v
    z = x × y  (finger thickness direction, out of the page)

``t`` is the grasp centre between the fingers, ``width`` the finger opening (metres), ``depth`` how far
the fingertips reach past ``t`` along the approach axis. All in the camera frame unless said otherwise.

A parallel-jaw grasp equals itself rotated 180° about its approach axis, so every orientation distance
here takes the smaller of the two variants.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

GRASPNET_ARRAY_LEN = 17
DEFAULT_DEPTH = 0.02
DEFAULT_HEIGHT = 0.02

# Rotation of the GraspNet frame into a robot tool frame with z = approach, y = closing:
# tool x = −gn z, tool y = gn y, tool z = gn x.
GRASPNET_TO_TOOL = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

# 180° about the approach axis (x): the grasp's indistinguishable twin.
FLIP_ABOUT_APPROACH = np.diag([1.0, -1.0, -1.0])


@dataclass
class Grasp:
    """One parallel-jaw grasp: ``t`` (3,) m, ``R`` (3, 3) columns = (approach, closing, x × y)."""

    t: np.ndarray
    R: np.ndarray
    width: float
    depth: float = DEFAULT_DEPTH
    score: float = 0.0
    height: float = DEFAULT_HEIGHT
    object_id: int = -1
    extras: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        if not np.allclose(self.R.T @ self.R, np.eye(3), atol=1e-5) or np.linalg.det(self.R) < 0:
            raise ValueError(f"grasp rotation is not a proper rotation matrix:\n{self.R}")

    @property
    def approach(self) -> np.ndarray:
        """(3,) unit approach direction (column 0)."""
        return self.R[:, 0]

    @property
    def closing(self) -> np.ndarray:
        """(3,) unit finger-closing direction (column 1)."""
        return self.R[:, 1]

    def to_graspnet_array(self) -> np.ndarray:
        """graspnetAPI's 17-float row ``[score, width, height, depth, R (9, row-major), t (3), object_id]``."""
        return np.concatenate(
            [[self.score, self.width, self.height, self.depth], self.R.reshape(9), self.t, [self.object_id]]
        ).astype(np.float64)

    @classmethod
    def from_graspnet_array(cls, row: np.ndarray) -> Grasp:
        """Inverse of :meth:`to_graspnet_array` (float32 rows, as graspnetAPI saves them, are fine)."""
        a = np.asarray(row, dtype=np.float64)
        if a.shape != (GRASPNET_ARRAY_LEN,):
            raise ValueError(f"a graspnetAPI grasp row has 17 floats, got shape {a.shape}")
        R = a[4:13].reshape(3, 3)
        # graspnetAPI writes float32; re-orthonormalise only when rounding broke the check.
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-5):
            u, _, vt = np.linalg.svd(R)
            R = u @ vt
        return cls(
            t=a[13:16], R=R, width=float(a[1]), depth=float(a[3]), score=float(a[0]),
            height=float(a[2]), object_id=int(a[16]),
        )

    def twin(self) -> Grasp:
        """The same physical grasp rotated 180° about its approach axis."""
        return Grasp(self.t, self.R @ FLIP_ABOUT_APPROACH, self.width, self.depth, self.score,
                     self.height, self.object_id, dict(self.extras))

    def tool_pose(self) -> np.ndarray:
        """``(4, 4)`` pose of a tool frame (z = approach, y = closing) at the fingertip centre, ``t + depth·x``."""
        T = np.eye(4)
        T[:3, :3] = self.R @ GRASPNET_TO_TOOL
        T[:3, 3] = self.t + self.depth * self.approach
        return T

    @classmethod
    def from_tool_pose(cls, T: np.ndarray, width: float, depth: float = DEFAULT_DEPTH, **kw) -> Grasp:
        """Inverse of :meth:`tool_pose`."""
        T = np.asarray(T, dtype=np.float64)
        R = T[:3, :3] @ GRASPNET_TO_TOOL.T
        return cls(t=T[:3, 3] - depth * R[:, 0], R=R, width=width, depth=depth, **kw)

    def transformed(self, T: np.ndarray) -> Grasp:
        """This grasp expressed in another frame, given ``T`` (4, 4) mapping this frame into that one."""
        T = np.asarray(T, dtype=np.float64)
        return Grasp(T[:3, :3] @ self.t + T[:3, 3], T[:3, :3] @ self.R, self.width, self.depth,
                     self.score, self.height, self.object_id, dict(self.extras))


def grasps_to_array(grasps: list[Grasp]) -> np.ndarray:
    """``(N, 17)`` float64 graspnetAPI ``GraspGroup`` array."""
    return np.stack([g.to_graspnet_array() for g in grasps]) if grasps else np.zeros((0, GRASPNET_ARRAY_LEN))


def grasps_from_array(array: np.ndarray) -> list[Grasp]:
    """Grasps from an ``(N, 17)`` graspnetAPI array (``GraspGroup.grasp_group_array``, HGGD, AnyGrasp)."""
    a = np.asarray(array, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != GRASPNET_ARRAY_LEN:
        raise ValueError(f"a graspnetAPI grasp array is (N, 17), got shape {a.shape}")
    return [Grasp.from_graspnet_array(row) for row in a]


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians, [0, π]) between rotations; broadcasts over leading axes of ``(..., 3, 3)``."""
    trace = np.einsum("...ji,...ji->...", np.asarray(Ra), np.asarray(Rb))
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def orientation_distance(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Angle (radians) between two grasp orientations, the 180° twin about the approach axis counted as equal."""
    Rb = np.asarray(Rb)
    return np.minimum(rotation_angle(Ra, Rb), rotation_angle(Ra, Rb @ FLIP_ABOUT_APPROACH))


def frobenius_deviation(R_h: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The paper's ``‖I − R_hᵀ R‖_F`` (§III-D), the smaller over ``R`` and its 180° twin.

    Since ``‖I − Q‖_F = 2√2·sin(θ/2)`` for a rotation Q of angle θ, this is computed from
    :func:`orientation_distance` and broadcasts the same way.
    """
    return 2.0 * np.sqrt(2.0) * np.sin(orientation_distance(R_h, R) / 2.0)
