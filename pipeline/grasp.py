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

from membank.camera import Intrinsics, valid_depth_mask

GRASPNET_ARRAY_LEN = 17
DEFAULT_DEPTH = 0.02
DEFAULT_HEIGHT = 0.02

# Rotation of the GraspNet frame into a robot tool frame with z = approach, y = closing:
# tool x = −gn z, tool y = gn y, tool z = gn x.
GRASPNET_TO_TOOL = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

# 180° about the approach axis (x): the grasp's indistinguishable twin.
FLIP_ABOUT_APPROACH = np.diag([1.0, -1.0, -1.0])
# ``R @ FLIP_ABOUT_APPROACH`` as a column-sign product: the same numbers without a matrix product.
_FLIP_SIGNS = np.diag(FLIP_ABOUT_APPROACH)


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
    return np.minimum(rotation_angle(Ra, Rb), rotation_angle(Ra, Rb * _FLIP_SIGNS))


def frobenius_deviation(R_h: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The paper's ``‖I − R_hᵀ R‖_F`` (§III-D), the smaller over ``R`` and its 180° twin.

    Since ``‖I − Q‖_F = 2√2·sin(θ/2)`` for a rotation Q of angle θ, this is computed from
    :func:`orientation_distance` and broadcasts the same way.
    """
    return 2.0 * np.sqrt(2.0) * np.sin(orientation_distance(R_h, R) / 2.0)


# Default opening for a pose built straight from the gesture: most of the SR3 gripper's 0.12 m stroke, so
# the jaws clear the part before closing.
DIRECT_WIDTH = 0.10


def contact_point_3d(pixel: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, radius: int = 3,
                     mask: np.ndarray | None = None, band: float = 0.01) -> np.ndarray:
    """Lift a contact pixel C^T to the camera frame.

    Args:
        pixel: ``(2,)`` (u, v) in the full observation image.
        depth: ``(H, W)`` float metres, 0 / non-finite = no reading.
        intrinsics: :class:`membank.camera.Intrinsics` of ``depth``.
        radius: half-size of the square window whose median valid depth is used (depth is noisy and has
            holes exactly at edges, where contact points like to sit).
        mask: ``(H, W)`` bool, the target object's pixels. Where the pixel itself has no reading on it and
            the window holds some with valid depth, only they count: at an object's edge the window also
            sees what lies behind the object, and where that is most of it the median is the
            background's, tens of centimetres off.
        band: where the pixel itself has a reading (on the mask, if given), only the window's readings within
            this of it count: the median smooths the pixel's own surface, not the lid round a knob or the
            body behind a handle, centimetres further.

    Returns:
        ``(3,)`` float64 camera-frame point, metres.

    Raises:
        ValueError: when the pixel is outside the image or no valid depth lies within ``radius``·4 pixels.
    """
    u, v = (float(c) for c in np.asarray(pixel, dtype=np.float64).reshape(2))
    h, w = depth.shape
    if not (-0.5 <= u < w - 0.5 and -0.5 <= v < h - 0.5):
        raise ValueError(f"contact pixel ({u:.1f}, {v:.1f}) lies outside the {w}x{h} depth image")
    col, row = int(round(u)), int(round(v))
    own = float(depth[row, col]) if valid_depth_mask(depth[row, col]) and (mask is None or mask[row, col]) else None
    for r in (radius, 2 * radius, 4 * radius):
        rows, cols = slice(max(row - r, 0), row + r + 1), slice(max(col - r, 0), col + r + 1)
        win = depth[rows, cols]
        ok = valid_depth_mask(win)
        if own is not None:
            ok &= np.abs(win - own) <= band
        elif mask is not None and (ok & mask[rows, cols]).any():
            ok &= mask[rows, cols]
        if ok.any():
            return intrinsics.deproject(np.array([u, v]), float(np.median(win[ok])))
    raise ValueError(f"no valid depth within {4 * radius} px of contact pixel ({u:.1f}, {v:.1f})")


def direct_grasp(
    point: np.ndarray,
    R_h: np.ndarray,
    width: float = DIRECT_WIDTH,
    depth: float = DEFAULT_DEPTH,
    inset: float = 0.0,
    score: float = 1.0,
) -> Grasp:
    """The grasp built from C^T and R_h alone, the paper's "w/o grasp generator" path (§III-D).

    Args:
        point: ``(3,)`` contact point C^T, camera frame, metres (see :func:`contact_point_3d`).
        R_h: ``(3, 3)`` gripper orientation from :func:`pipeline.rotation.hand_rotation`.
        width: jaw opening, metres.
        depth: how far the fingertips reach past the grasp centre along the approach, metres.
        inset: move the grasp centre this far past the contact point along the approach (the contact point is
            on the visible surface; a positive inset centres the jaws inside a thick part).

    Returns:
        :class:`Grasp` with ``t = point + inset·approach`` and ``R = R_h``.
    """
    R = np.asarray(R_h, dtype=np.float64)
    t = np.asarray(point, dtype=np.float64).reshape(3) + inset * R[:, 0]
    return Grasp(t=t, R=R, width=width, depth=depth, score=score, extras={"source": "direct"})


def gaussian_attention(points: np.ndarray, center: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian attention weights ``exp(−‖p − c‖² / 2σ²)`` around the contact point (paper §III-D).

    Args:
        points: ``(..., D)`` positions: grasp centres ``(N, 3)`` in metres, or a pixel grid ``(H, W, 2)``.
        center: ``(D,)`` the attention centre (C^T in the same frame and unit).
        sigma: standard deviation, same unit; must be positive.

    Returns:
        ``(...)`` float64 weights in (0, 1], 1 at the centre.
    """
    if not sigma > 0:
        raise ValueError(f"attention sigma must be positive, got {sigma}")
    p = np.asarray(points, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    if p.shape[-1:] != c.shape:
        raise ValueError(f"attention points {p.shape} and centre {c.shape} differ in dimension")
    return np.exp(-np.sum((p - c) ** 2, axis=-1) / (2.0 * sigma**2))


def closing_deviation(closing: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``1 − |c · y_i|``: how far each grasp's closing axis (column 1 of ``R`` ``(..., 3, 3)``) turns from
    the axis ``closing`` ``(3,)``, in [0, 1]; a grasp and its 180° twin score the same."""
    c = np.asarray(closing, dtype=np.float64)
    return 1.0 - np.abs(np.asarray(R)[..., :, 1] @ (c / np.linalg.norm(c)))


def selection_scores(
    candidates: list[Grasp],
    R_h: np.ndarray | None,
    lam: float,
    attention_center: np.ndarray | None = None,
    attention_sigma: float | None = None,
    closing: np.ndarray | None = None,
) -> np.ndarray:
    """``s_i − λ‖I − R_hᵀ R_i‖_F`` of each candidate (180° twins equal), see :func:`select_grasp`.

    With an attention centre, ``s_i`` is the candidate's score times its Gaussian attention weight.
    With ``closing`` ``(3,)`` instead of ``R_h``, the orientation term is λ·:func:`closing_deviation`.
    Without either (the "w/o rotation mapping" ablation) the orientation term is dropped.
    """
    if R_h is not None and closing is not None:
        raise ValueError("selection takes an orientation R_h or a closing axis, not both")
    if not candidates:
        return np.zeros(0)
    s = np.array([g.score for g in candidates], dtype=np.float64)
    if attention_center is not None:
        if attention_sigma is None:
            raise ValueError("gaussian attention needs attention_sigma with attention_center")
        s = s * gaussian_attention(np.stack([g.t for g in candidates]), attention_center, attention_sigma)
    if R_h is not None and lam != 0:
        s = s - lam * frobenius_deviation(np.asarray(R_h), np.stack([g.R for g in candidates]))
    if closing is not None and lam != 0:
        s = s - lam * closing_deviation(closing, np.stack([g.R for g in candidates]))
    return s


def selection_order(
    candidates: list[Grasp],
    R_h: np.ndarray | None,
    lam: float,
    attention_center: np.ndarray | None = None,
    attention_sigma: float | None = None,
    closing: np.ndarray | None = None,
) -> np.ndarray:
    """``(N,)`` int: the candidates' indices by :func:`selection_scores`, best first, ties to the earlier
    candidate; the first is :func:`select_grasp`'s choice, the rest what an executor tries when the arm
    cannot carry it out."""
    s = selection_scores(candidates, R_h, lam, attention_center, attention_sigma, closing)
    return np.argsort(-s, kind="stable")


def select_grasp(
    candidates: list[Grasp],
    R_h: np.ndarray | None,
    lam: float = 1.0,
    attention_center: np.ndarray | None = None,
    attention_sigma: float | None = None,
    closing: np.ndarray | None = None,
) -> tuple[int, Grasp]:
    """G* = argmax_i ``s_i − λ‖I − R_hᵀ R_i‖_F`` (paper eq. 4), the 180° twin about the approach counted equal.

    Args:
        candidates: generator grasps (camera frame), e.g. from ``pipeline.candidates.generate_candidates``.
        R_h: ``(3, 3)`` desired orientation, or None to rank by score alone.
        lam: λ, weight of the orientation deviation (which lies in [0, 2√2]) against the score.
        attention_center, attention_sigma: optional Gaussian attention around C^T (metres, camera frame).
        closing: ``(3,)`` a closing axis to rank by instead of ``R_h`` (:func:`closing_deviation`).

    Returns:
        ``(index, grasp)`` where ``grasp`` is the chosen candidate, turned into whichever of itself and its
        180° twin is closer to R_h (the same physical grasp; the robot then needs the smaller wrist turn).
        Ties go to the earlier candidate.
    """
    if not candidates:
        raise ValueError("select_grasp got no candidate grasps")
    i = int(selection_order(candidates, R_h, lam, attention_center, attention_sigma, closing)[0])
    return i, nearer_twin(candidates[i], R_h)


def nearer_twin(grasp: Grasp, R_h: np.ndarray | None) -> Grasp:
    """Whichever of ``grasp`` and its 180° twin about the approach is closer to ``R_h`` (3, 3), the grasp
    itself on a tie or without ``R_h``."""
    if R_h is not None:
        twin = grasp.twin()
        if rotation_angle(R_h, twin.R) < rotation_angle(R_h, grasp.R):
            return twin
    return grasp
