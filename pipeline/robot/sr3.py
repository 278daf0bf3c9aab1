"""The Rokae xMate SR3: kinematic numbers, forward kinematics, limit-respecting IK, and a primitive URDF.

Numbers re-authored from the public ``xMateSR3.urdf.xacro`` (GitHub: RokaeRobot/rokae_ros2);
no meshes: every link is a cylinder, the gripper boxes.

Frames (all base frame, metres, radians)::

    joint i:  T_{i-1,i}(q_i) = Trans(JOINT_ORIGINS[i]) · Rot(JOINT_AXES[i], q_i)
    flange:   the frame after joint 6 (at q = 0 it sits at (0, 0.136, 1.0175), axes = base axes)
    tcp:      flange · T_FLANGE_TCP: z = approach (out of the flange), y = finger closing,
              origin between the fingertips (see pipeline.robot.gripper_geometry)

At q = 0 the arm stands straight up; with joint 2 = +90° it lies along +x (reach ≈ 0.70 m).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pipeline.robot.gripper_geometry import WHEELTEC_120, GripperGeometry
from pipeline.robot.protocols import UnreachableError

JOINT_NAMES = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")
JOINT_ORIGINS = np.array(
    [[0.0, 0.0, 0.334], [0.0, 0.0, 0.0], [0.05, 0.0, 0.29], [-0.05, 0.0, 0.29], [0.0, 0.136, 0.0], [0.0, 0.0, 0.1035]]
)
JOINT_AXES = np.array(
    [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]
)
JOINT_LOWER = np.array([-3.0543, -2.3562, -3.0543, -3.0543, -3.0543, -3.0543])
JOINT_UPPER = np.array([3.0543, 2.2689, 2.3562, 3.0543, 3.0543, 3.0543])
JOINT_EFFORT = np.array([66.0, 66.0, 29.0, 16.0, 16.0, 16.0])
JOINT_VELOCITY = np.full(6, np.pi)
LINK_MASSES = np.array([2.727, 3.179, 1.601, 1.882, 1.507, 0.634])
BASE_MASS = 2.0  # not in the public model; only matters if the base is not fixed

FLANGE_AT_ZERO = np.array([0.0, 0.136, 1.0175])
NOMINAL_REACH = 0.705  # datasheet; the model gives √(0.6835² + 0.136²) ≈ 0.697 from the joint-1 axis
SHOULDER_HEIGHT = 0.334

# Elbow bent, tool pointing straight down in front of the robot: flange at (0.409, 0.136, 0.390), tool y = base y.
HOME_Q = np.array([0.0, 0.3, -1.8, 0.0, 2.1 - np.pi, 0.0])

T_FLANGE_TCP = np.eye(4)
T_FLANGE_TCP[2, 3] = WHEELTEC_120.tcp_offset


# Skew matrices K of the joint axes and their squares, for Rodrigues' R(q) = I + sin q K + (1 - cos q) K².
_K = np.zeros((6, 3, 3))
_K[:, 0, 1], _K[:, 0, 2], _K[:, 1, 2] = -JOINT_AXES[:, 2], JOINT_AXES[:, 1], -JOINT_AXES[:, 0]
_K[:, 1, 0], _K[:, 2, 0], _K[:, 2, 1] = JOINT_AXES[:, 2], -JOINT_AXES[:, 1], JOINT_AXES[:, 0]
_KK = _K @ _K
_EYE6 = np.eye(6)


def _chain(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations ``(..., 6, 3, 3)`` and origins ``(..., 6, 3)`` (base frame) of the frames after joints 1–6
    for joint angles ``q`` (..., 6); entry 5 is the flange.

    The forward kinematics of every solver iteration, so kept to as few array operations as the chain
    allows: per joint one rotation product and one origin update, on the whole batch at once.
    """
    q = np.asarray(q, dtype=np.float64)
    s, c = np.sin(q)[..., None, None], np.cos(q)[..., None, None]
    rots = np.eye(3) + s * _K + (1.0 - c) * _KK
    R = np.empty_like(rots)
    p = np.empty(q.shape[:-1] + (6, 3))
    R[..., 0, :, :] = rots[..., 0, :, :]
    p[..., 0, :] = JOINT_ORIGINS[0]
    for i in range(1, 6):
        p[..., i, :] = p[..., i - 1, :] + R[..., i - 1, :, :] @ JOINT_ORIGINS[i]
        R[..., i, :, :] = R[..., i - 1, :, :] @ rots[..., i, :, :]
    return R, p


def joint_frames(q: np.ndarray) -> np.ndarray:
    """``(..., 7, 4, 4)``: frames of joints 1–6 (after the joint's rotation) and, last, the flange (= frame 6).

    Entry i (i < 6) has its origin at joint i+1 and is rotated by q_1 … q_{i+1}; that joint's axis in the
    base frame is ``frame[:3, :3] @ JOINT_AXES[i]``.
    """
    R, p = _chain(q)
    out = np.zeros((*R.shape[:-3], 7, 4, 4))
    out[..., :6, :3, :3] = R
    out[..., :6, :3, 3] = p
    out[..., :6, 3, 3] = 1.0
    out[..., 6, :, :] = out[..., 5, :, :]
    return out


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """``T_base_flange`` (..., 4, 4) for joint angles ``q`` (..., 6) rad."""
    return joint_frames(q)[..., 6, :, :]


def _chain_jacobian(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The flange's geometric Jacobian ``(..., 6, 6)`` from :func:`_chain`'s rotations and origins."""
    axes = np.einsum("...ijk,ik->...ij", R, JOINT_AXES)  # (..., 6, 3) joint axes, base frame
    d = p[..., 5:6, :] - p  # (..., 6, 3) joint origin → flange
    a0, a1, a2 = axes[..., 0], axes[..., 1], axes[..., 2]
    d0, d1, d2 = d[..., 0], d[..., 1], d[..., 2]
    J = np.empty(axes.shape[:-2] + (6, 6))
    J[..., 0, :] = a1 * d2 - a2 * d1
    J[..., 1, :] = a2 * d0 - a0 * d2
    J[..., 2, :] = a0 * d1 - a1 * d0
    J[..., 3:, :] = np.swapaxes(axes, -1, -2)
    return J


def jacobian(q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian of the flange, ``(..., 6, 6)``: rows (v_x, v_y, v_z, ω_x, ω_y, ω_z), base frame."""
    return _chain_jacobian(*_chain(q))


def within_limits(q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Whether joint angles ``q`` (..., 6) lie inside the SR3 joint limits."""
    q = np.asarray(q)
    return np.all((q >= JOINT_LOWER - tol) & (q <= JOINT_UPPER + tol), axis=-1)


def _rotvec(R: np.ndarray) -> np.ndarray:
    """``(..., 3)`` rotation vectors of rotations ``R`` (..., 3, 3): the closed-form log map, with scipy's
    robust conversion only near 180° where the closed form loses precision."""
    cos = np.clip((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    skew = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    sin = np.sin(angle)
    # angle / (2 sin angle) → 1/2 + angle²/12 as angle → 0.
    scale = np.where(sin > 1e-6, angle / (2.0 * np.maximum(sin, 1e-12)), 0.5 + angle * angle / 12.0)
    out = skew * scale[..., None]
    near_pi = angle > np.pi - 1e-3
    if near_pi.any():
        out[near_pi] = Rotation.from_matrix(R[near_pi]).as_rotvec()
    return out


def _pose_error(T_target: np.ndarray, R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``(..., 6)`` (position error, rotation-vector error), base frame, of the flange at rotation ``R``
    (..., 3, 3) and position ``p`` (..., 3) relative to ``T_target`` ((4, 4) or (..., 4, 4))."""
    dp = T_target[..., :3, 3] - p
    R_err = T_target[..., :3, :3] @ np.swapaxes(R, -1, -2)
    return np.concatenate([dp, _rotvec(R_err)], axis=-1)


# The IK solver's defaults: iterations per seed, position (m) and rotation (rad) tolerances.
IK_ITERATIONS = 200
IK_POSITION_TOLERANCE = 1e-4
IK_ROTATION_TOLERANCE = 1e-3


def inverse_kinematics(
    T_base_flange: np.ndarray,
    seed: np.ndarray | None = None,
    *,
    restarts: int = 48,
    max_iterations: int = IK_ITERATIONS,
    position_tolerance: float = IK_POSITION_TOLERANCE,
    rotation_tolerance: float = IK_ROTATION_TOLERANCE,
    rng: np.random.Generator | int | None = 0,
) -> np.ndarray | None:
    """Joint angles (6,) rad that put the flange at ``T_base_flange`` (4, 4), or None when unreachable.

    Damped least squares on the analytic Jacobian, clamping every iterate into the joint limits, so the
    answer is never outside them. The seed (default :data:`HOME_Q`) is tried first; if it does not
    converge, ``restarts`` random configurations are run as one batch and the converged solution closest
    to the seed (in joint space) wins; if none converges, the closest of :func:`ik_solutions`' within the
    limits (so every pose :func:`reachable` passes gets an answer).
    """
    T_target = np.asarray(T_base_flange, dtype=np.float64)
    seed = HOME_Q if seed is None else np.clip(np.asarray(seed, dtype=np.float64), JOINT_LOWER, JOINT_UPPER)
    q, _ = _solve_batch(T_target, seed[None], max_iterations, position_tolerance, rotation_tolerance)
    if q.size:
        return q[0]
    if restarts <= 0:
        return None
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    seeds = gen.uniform(JOINT_LOWER, JOINT_UPPER, size=(restarts, 6))
    sols, _ = _solve_batch(T_target, seeds, max_iterations, position_tolerance, rotation_tolerance)
    if not sols.size:
        # None converged (a pose near the edge of the workspace or of the limits): the closed form's.
        _, sols = ik_solutions(T_target)
        sols = sols[within_limits(sols)]
        if not len(sols):
            return None
    # Joint distance with the wrist weighted less: picking the closest solution mostly fixes the arm shape.
    return sols[np.argmin(np.abs(sols - seed) @ np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0]))]


def _dls_step(J: np.ndarray, err: np.ndarray, damping: float) -> np.ndarray:
    """``(B, 6)`` damped-least-squares joint steps ``Jᵀ (J Jᵀ + λ I)⁻¹ err`` for Jacobians ``J`` (B, 6, 6)
    and pose errors ``err`` (B, 6)."""
    JJt = J @ np.swapaxes(J, -1, -2) + damping * _EYE6
    return np.einsum("nji,nj->ni", J, np.linalg.solve(JJt, err[..., None])[..., 0])


def _within_tolerance(err: np.ndarray, pos_tol: float, rot_tol: float) -> np.ndarray:
    """``(B,)`` whether pose errors ``err`` (B, 6) are inside the position and rotation tolerances."""
    return (np.linalg.norm(err[:, :3], axis=1) < pos_tol) & (np.linalg.norm(err[:, 3:], axis=1) < rot_tol)


def _dls_iterate(q: np.ndarray, J: np.ndarray, err: np.ndarray, damping: float = 1e-2) -> np.ndarray:
    """One clamped damped-least-squares step for a batch ``q`` (B, 6) with Jacobians ``J`` (B, 6, 6) and
    pose errors ``err`` (B, 6) at ``q``."""
    dq = _dls_step(J, err, damping)
    # Active set: a joint pressed against a limit that the step pushes further out is frozen, and the
    # step is recomputed with the others, so clamping does not stall the solver at the limit.
    # Only the rows with a frozen joint: for the others the recomputed step is the same.
    blocked = ((q <= JOINT_LOWER + 1e-9) & (dq < 0)) | ((q >= JOINT_UPPER - 1e-9) & (dq > 0))
    redo = np.flatnonzero(blocked.any(axis=1))
    if len(redo):
        dq[redo] = _dls_step(J[redo] * ~blocked[redo, None, :], err[redo], damping)
    # Cap the step so the linearisation stays valid, then clamp into the limits.
    scale = np.minimum(1.0, 0.5 / np.maximum(np.abs(dq).max(axis=1), 1e-12))[:, None]
    return np.clip(q + dq * scale, JOINT_LOWER, JOINT_UPPER)


def _solve_batch(
    T_target: np.ndarray, seeds: np.ndarray, iterations: int, pos_tol: float, rot_tol: float, enough: int = 4
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """DLS from every seed (B, 6) toward ``T_target`` ((4, 4) or (B, 4, 4)) until ``enough`` (or all) have
    converged or ``iterations`` ran: the converged solutions within the limits (M, 6) and their
    :func:`_chain` (to reuse their forward kinematics)."""
    q = seeds.copy()
    R, p = _chain(q)
    err = _pose_error(T_target, R[:, 5], p[:, 5])
    ok = _within_tolerance(err, pos_tol, rot_tol)
    for _ in range(iterations):
        # A handful of converged restarts is enough to pick the one nearest the seed.
        if ok.sum() >= min(enough, len(q)):
            break
        q_next = _dls_iterate(q, _chain_jacobian(R, p), err)
        # Every joint pinned at a limit the step pushes against (or a zero step): the iterate is a fixed
        # point, and the remaining iterations would only repeat it.
        if np.array_equal(q_next, q):
            break
        q = q_next
        R, p = _chain(q)
        err = _pose_error(T_target, R[:, 5], p[:, 5])
        ok = _within_tolerance(err, pos_tol, rot_tol)
    keep = ok & within_limits(q)
    return q[keep], (R[keep], p[keep])


# The closed form. The SR3's wrist is not spherical (joint 5 sits 0.136 m off joint 4's axis, the flange 0.1035 m
# along joint 6's), but its IK still reduces to one unknown: the flange's z axis is joint 6's axis, so joint 5's
# origin w = flange − 0.1035·z is known; joint 5's axis u is ⟂ z (a circle of angle φ), joint 4's origin is
# w − 0.136·u, and joints 1–3 (a planar two-link arm in the vertical plane through the base axis) put it there
# in four ways (arm in front or behind, elbow one way or the other); such a (φ, branch) is a solution when u is
# also ⟂ joint 4's axis, one scalar equation f(φ) = 0, and joints 4–6 then follow in closed form.
# The numbers, from the chain: shoulder (joints 1 and 2) at JOINT_ORIGINS[0]; links to joints 3 and 4 in the
# arm plane (x, z), of lengths _L1, _L2 at angles _A1, _A2 from the link's z axis toward its x axis.
_SHOULDER = JOINT_ORIGINS[0] + JOINT_ORIGINS[1]
_L1, _L2 = float(np.hypot(*JOINT_ORIGINS[2, [0, 2]])), float(np.hypot(*JOINT_ORIGINS[3, [0, 2]]))
_A1, _A2 = float(np.arctan2(*JOINT_ORIGINS[2, [0, 2]])), float(np.arctan2(*JOINT_ORIGINS[3, [0, 2]]))
_D5, _D6 = float(JOINT_ORIGINS[4, 1]), float(JOINT_ORIGINS[5, 2])
_BRANCHES = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])  # (arm side, elbow sign)
# f is sampled at this many angles over the arc of φ that the two-link arm can reach (clustered toward the
# arc's ends, where the elbow angle changes fastest), each sign change refined by Illinois regula falsi.
_CLOSED_FORM_SAMPLES = 64
_CLOSED_FORM_STEPS = 12
_CLOSED_FORM_TOLERANCE = 1e-9  # m and rotation-matrix entries
_FINE_GRID = np.linspace(0.0, 1.0, 17)  # around an extremum of f: two sample intervals, 8× finer


def _closed_form_f(w, e1, e2, phi, branch=None):
    """f at angles ``phi`` (n, m) for wrist points ``w`` and circle bases ``e1``, ``e2`` (n, 3): (4, n, m) for
    every branch, or (n, m) for each row's ``branch`` (n,)."""
    c, s = np.cos(phi), np.sin(phi)
    u = [c * e1[:, k, None] + s * e2[:, k, None] for k in range(3)]
    d = [w[:, k, None] - _D5 * u[k] - _SHOULDER[k] for k in range(3)]
    horizontal = np.hypot(d[0], d[1])
    gamma = np.arctan2(horizontal, d[2])
    radial = (u[0] * d[0] + u[1] * d[1]) / np.maximum(horizontal, 1e-300)
    beta0 = np.arccos(np.clip((d[0] ** 2 + d[1] ** 2 + d[2] ** 2 - _L1**2 - _L2**2) / (2 * _L1 * _L2), -1.0, 1.0))
    if branch is None:
        side, elbow = _BRANCHES[:, 0, None, None], _BRANCHES[:, 1, None, None]
    else:
        side, elbow = _BRANCHES[branch, 0][:, None], _BRANCHES[branch, 1][:, None]
    beta = elbow * beta0
    t = side * gamma - _A2 + beta - np.arctan2(_L2 * np.sin(beta), _L1 + _L2 * np.cos(beta))
    return side * radial * np.sin(t) + u[2] * np.cos(t)


def ik_solutions(T_base_flange: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every joint configuration (closed form, see above; joint limits *not* applied) that puts the flange at
    each of the poses ``T_base_flange`` (N, 4, 4): ``(pose index (M,), q (M, 6))``, angles in [−π, π).

    Up to sampling: two solutions closer together than f's samples can be missed (the configuration a pose
    came from, for 0.5 % of random configurations within the limits; none of the 3 698 recorded candidate
    poses that 60 DLS steps from two seeds solve); every answer puts the flange on its pose to 1e-9."""
    T = np.asarray(T_base_flange, dtype=np.float64).reshape(-1, 4, 4)
    none = np.zeros(0, int), np.zeros((0, 6))
    z = T[:, :3, 2]
    w = T[:, :3, 3] - _D6 * z
    helper = np.where(np.abs(z[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(z, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(z, e1)
    # |joint 4 − shoulder|² = |v|² + D5² − 2·D5·ρ·cos(φ − φ0) must not exceed (L1 + L2)²: an arc around φ0.
    v = w - _SHOULDER
    a1, a2 = np.einsum("ij,ij->i", v, e1), np.einsum("ij,ij->i", v, e2)
    rho = np.hypot(a1, a2)
    kappa = (np.einsum("ij,ij->i", v, v) + _D5**2 - (_L1 + _L2) ** 2) / (2 * _D5 * np.maximum(rho, 1e-300))
    idx = np.flatnonzero(kappa <= 1.0)
    if not len(idx):
        return none
    half_arc = np.arccos(np.clip(kappa[idx], -1.0, 1.0))
    grid = -np.cos(np.pi * np.arange(_CLOSED_FORM_SAMPLES) / (_CLOSED_FORM_SAMPLES - 1))
    phi = np.arctan2(a2[idx], a1[idx])[:, None] + half_arc[:, None] * grid
    w, e1, e2 = w[idx], e1[idx], e2[idx]
    f = _closed_form_f(w, e1, e2, phi)  # (4, n, m)
    branch, row, k = np.nonzero((f[..., :-1] > 0) != (f[..., 1:] > 0))
    a, b = phi[row, k], phi[row, k + 1]
    fa, fb = f[branch, row, k], f[branch, row, k + 1]
    # Two roots between neighbouring samples show no sign change, but an extremum of f between them does:
    # around every extremum that keeps its sign, f is sampled again, finer.
    mid = f[..., 1:-1]
    rise, fall = mid - f[..., :-2], f[..., 2:] - mid
    same_sign = ((f[..., :-2] > 0) == (mid > 0)) & ((mid > 0) == (f[..., 2:] > 0))
    x_branch, x_row, x_k = np.nonzero((rise * fall <= 0) & same_sign)
    if len(x_row):
        fine = phi[x_row, x_k, None] + (phi[x_row, x_k + 2] - phi[x_row, x_k])[:, None] * _FINE_GRID
        ff = _closed_form_f(w[x_row], e1[x_row], e2[x_row], fine, x_branch)
        j, k = np.nonzero((ff[:, :-1] > 0) != (ff[:, 1:] > 0))
        branch, row = np.concatenate([branch, x_branch[j]]), np.concatenate([row, x_row[j]])
        a, b = np.concatenate([a, fine[j, k]]), np.concatenate([b, fine[j, k + 1]])
        fa, fb = np.concatenate([fa, ff[j, k]]), np.concatenate([fb, ff[j, k + 1]])
    if not len(row):
        return none
    w, e1, e2 = w[row], e1[row], e2[row]
    kept_b = np.zeros(len(row), bool)
    for _ in range(_CLOSED_FORM_STEPS):
        x = b - fb * (b - a) / (fb - fa)
        x = np.where(np.isfinite(x), x, (a + b) / 2)
        fx = _closed_form_f(w, e1, e2, x[:, None], branch)[:, 0]
        same = (fx > 0) == (fb > 0)
        # Illinois: the end kept twice in a row has its value halved, so the bracket shrinks from both sides.
        fa = np.where(same, np.where(kept_b, fa / 2, fa), fb)
        a = np.where(same, a, b)
        kept_b = same
        b, fb = x, fx
    side, elbow = _BRANCHES[branch, 0], _BRANCHES[branch, 1]
    u = np.cos(b)[:, None] * e1 + np.sin(b)[:, None] * e2
    d = w - _D5 * u - _SHOULDER
    beta = elbow * np.arccos(np.clip((np.einsum("ij,ij->i", d, d) - _L1**2 - _L2**2) / (2 * _L1 * _L2), -1.0, 1.0))
    q1 = np.arctan2(side * d[:, 1], side * d[:, 0])
    q2 = np.arctan2(side * np.hypot(d[:, 0], d[:, 1]), d[:, 2]) - _A1 - np.arctan2(
        _L2 * np.sin(beta), _L1 + _L2 * np.cos(beta))
    q3 = _A2 - _A1 - beta
    # Frame after joint 3: Rz(q1)·Ry(q2 − q3); joint 4 turns u (its y axis after joint 4) into place.
    c1, s1, ct, st = np.cos(q1), np.sin(q1), np.cos(q2 - q3), np.sin(q2 - q3)
    x3, y3, z3 = (np.stack(col, axis=1) for col in (
        (c1 * ct, s1 * ct, -st), (-s1, c1, np.zeros_like(c1)), (c1 * st, s1 * st, ct)))
    q4 = np.arctan2(-np.einsum("ij,ij->i", u, x3), np.einsum("ij,ij->i", u, y3))
    x4 = np.cos(q4)[:, None] * x3 + np.sin(q4)[:, None] * y3
    z_row = T[idx[row], :3, 2]
    q5 = np.arctan2(-np.einsum("ij,ij->i", z_row, x4), np.einsum("ij,ij->i", z_row, z3))
    x5 = np.cos(q5)[:, None] * x4 + np.sin(q5)[:, None] * z3
    x_row = T[idx[row], :3, 0]
    q6 = np.arctan2(np.einsum("ij,ij->i", x_row, u), np.einsum("ij,ij->i", x_row, x5))
    q = (np.stack([q1, q2, q3, q4, q5, q6], axis=1) + np.pi) % (2 * np.pi) - np.pi
    # Kept only where the flange lands on the pose: a sign change of f can also be a jump (joint 4's origin
    # crossing the base axis), and a root that the steps did not pin down is dropped.
    R, p = _chain(q)
    T_row = T[idx[row]]
    exact = (np.abs(p[:, 5] - T_row[:, :3, 3]).max(axis=1) < _CLOSED_FORM_TOLERANCE) & (
        np.abs(R[:, 5] - T_row[:, :3, :3]).max(axis=(1, 2)) < _CLOSED_FORM_TOLERANCE)
    return idx[row[exact]], q[exact]


def reachable(T_base_tcp: np.ndarray, T_flange_tcp: np.ndarray = T_FLANGE_TCP) -> np.ndarray:
    """``(N,)`` bool: whether the SR3 reaches each of the TCP poses ``(N, 4, 4)`` within its joint limits.

    True means :func:`ik_solutions` found a configuration within the limits that puts the tool exactly
    there (so the pose is reachable); False that it found none (up to its sampling: 0.5 % of random
    configurations' poses have theirs missed). The grasp candidates' screen: about 5 ms for 70 poses.
    A DLS screen from two seeds (60 iterations) calls 282 of the 2 096 reachable poses of 53 recorded screens
    unreachable and takes 35 ms. :func:`inverse_kinematics` falls back to these
    solutions where its own DLS finds none, so execution finds a configuration for every pose the screen
    passes (the straight lines between them are not screened).
    """
    T = np.asarray(T_base_tcp, dtype=np.float64).reshape(-1, 4, 4) @ np.linalg.inv(T_flange_tcp)
    ok = np.zeros(len(T), bool)
    if len(T):
        i, q = ik_solutions(T)
        ok[i[within_limits(q)]] = True
    return ok


def flange_pose_for_tcp(T_base_tcp: np.ndarray, T_flange_tcp: np.ndarray = T_FLANGE_TCP) -> np.ndarray:
    """``T_base_flange`` (4, 4) that puts the tool at ``T_base_tcp``."""
    return np.asarray(T_base_tcp, dtype=np.float64) @ np.linalg.inv(T_flange_tcp)


LINE_STEP = 0.005  # m between IK waypoints of a straight-line move
LINE_ROT_STEP = 0.03  # rad
# A larger joint jump between neighbouring waypoints means the arm would change configuration mid-line.
LINE_MAX_JUMP = 0.35  # rad


def line_waypoints(q0: np.ndarray, T_base_tcp: np.ndarray, T_flange_tcp: np.ndarray = T_FLANGE_TCP) -> np.ndarray:
    """``(K, 6)`` joint waypoints (every 5 mm / 0.03 rad) of a straight TCP line from configuration ``q0``
    to ``T_base_tcp``, each IK seeded by the previous one.

    Raises :class:`UnreachableError` when a waypoint has no solution in the limits or the arm would have
    to flip its configuration along the way.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    T0 = forward_kinematics(q0) @ T_flange_tcp
    T1 = np.asarray(T_base_tcp, dtype=np.float64)
    dist = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
    rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
    angle = float((rots[1] * rots[0].inv()).magnitude())
    n = max(int(np.ceil(max(dist / LINE_STEP, angle / LINE_ROT_STEP))), 1)
    s = np.linspace(0.0, 1.0, n + 1)[1:]
    T_tcp = np.tile(np.eye(4), (n, 1, 1))  # (n, 4, 4) the line's TCP poses
    T_tcp[:, :3, :3] = Slerp([0.0, 1.0], rots)(s).as_matrix()
    T_tcp[:, :3, 3] = T0[:3, 3] + s[:, None] * (T1[:3, 3] - T0[:3, 3])
    targets = T_tcp @ np.linalg.inv(T_flange_tcp)
    path = [q0]
    R, p = _chain(q0[None])  # the previous waypoint's frames, (1, 6, 3, 3) and (1, 6, 3)
    for k in range(n):
        # Seeded one linearised step ahead of the previous waypoint, the solver converges in one or two
        # iterations instead of crawling the 5 mm from the previous one.
        ahead = _dls_step(_chain_jacobian(R, p), _pose_error(targets[k], R[:, 5], p[:, 5]), 1e-6)[0]
        seed = np.clip(path[-1] + ahead, JOINT_LOWER, JOINT_UPPER)
        q, (R, p) = _solve_batch(targets[k], seed[None], IK_ITERATIONS, IK_POSITION_TOLERANCE,
                                 IK_ROTATION_TOLERANCE)
        if not q.size or np.max(np.abs(q[0] - path[-1])) > LINE_MAX_JUMP:
            raise UnreachableError(
                f"straight line to TCP {np.round(T1[:3, 3], 3).tolist()} leaves the SR3's reach or joint limits "
                f"at {np.round(T_tcp[k, :3, 3], 3).tolist()} ({s[k]:.0%} of the way)"
            )
        path.append(q[0])
    return np.stack(path)


def _inertia_xml(mass: float, size: tuple[float, float, float]) -> str:
    x, y, z = size
    ixx, iyy, izz = (mass / 12.0 * (y * y + z * z), mass / 12.0 * (x * x + z * z), mass / 12.0 * (x * x + y * y))
    return (f'<inertial><mass value="{mass:.4f}"/><inertia ixx="{ixx:.6f}" iyy="{iyy:.6f}" izz="{izz:.6f}" '
            'ixy="0" ixz="0" iyz="0"/></inertial>')


def _cylinder_between(a: np.ndarray, b: np.ndarray, radius: float, rgba: str) -> str:
    """Visual + collision cylinder from point ``a`` to ``b`` in the link frame."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.linalg.norm(d))
    mid = (a + b) / 2.0
    z = d / length
    rot = Rotation.align_vectors([z], [[0.0, 0.0, 1.0]])[0]
    rpy = rot.as_euler("xyz")
    origin = f'<origin xyz="{mid[0]:.5f} {mid[1]:.5f} {mid[2]:.5f}" rpy="{rpy[0]:.6f} {rpy[1]:.6f} {rpy[2]:.6f}"/>'
    geom = f'<geometry><cylinder radius="{radius}" length="{length:.5f}"/></geometry>'
    return (f'<visual>{origin}{geom}<material name="c{rgba.replace(" ", "_")}"><color rgba="{rgba}"/></material>'
            f'</visual><collision>{origin}{geom}</collision>')


def _box(center, size, rgba: str) -> str:
    origin = f'<origin xyz="{center[0]:.5f} {center[1]:.5f} {center[2]:.5f}"/>'
    geom = f'<geometry><box size="{size[0]:.5f} {size[1]:.5f} {size[2]:.5f}"/></geometry>'
    return (f'<visual>{origin}{geom}<material name="b{rgba.replace(" ", "_")}"><color rgba="{rgba}"/></material>'
            f'</visual><collision>{origin}{geom}</collision>')


# Cached: every evaluation execution loads the robot into a new world, and the text is the same each time.
@functools.lru_cache(maxsize=8)
def sr3_urdf(gripper: GripperGeometry | None = WHEELTEC_120) -> str:
    """URDF text of the SR3 (links ``base_link``, ``link1``…``link6``; ``link6`` is the flange) with primitive
    geometry, the real joint limits, efforts and link masses; with ``gripper``, a palm fixed to the flange,
    two prismatic fingers (``finger_left_joint`` / ``finger_right_joint``, each 0 … max_width/2 = the
    distance of its inner face from the centre) and a massless ``tcp`` link at the fingertip centre.
    """
    grey, white = "0.55 0.57 0.6 1", "0.92 0.92 0.92 1"
    parts = ['<?xml version="1.0"?>', '<robot name="xMateSR3">']
    parts.append(f'<link name="base_link">{_inertia_xml(BASE_MASS, (0.15, 0.15, 0.2))}'
                 f'{_cylinder_between([0, 0, 0], [0, 0, SHOULDER_HEIGHT - 0.04], 0.07, grey)}</link>')
    # Geometry of link i runs from its own origin to the next joint's origin (the link's bone).
    for i in range(6):
        nxt = JOINT_ORIGINS[i + 1] if i < 5 else np.array([0.0, 0.0, 0.0])
        body = ""
        if np.linalg.norm(nxt) > 1e-6:
            radius = 0.06 if i < 2 else 0.045
            # Shorten at both ends so neighbouring links do not overlap where they meet.
            a, b = 0.15 * nxt, 0.85 * nxt if i != 1 else nxt
            body = _cylinder_between(a, b, radius, white if i % 2 else grey)
        elif i == 5:
            body = _cylinder_between([0, 0, -0.03], [0, 0, -0.002], 0.04, grey)
        size = (0.1, 0.1, max(float(np.linalg.norm(nxt)), 0.05))
        parts.append(f'<link name="link{i + 1}">{_inertia_xml(LINK_MASSES[i], size)}{body}</link>')
        parent = "base_link" if i == 0 else f"link{i}"
        o, ax = JOINT_ORIGINS[i], JOINT_AXES[i]
        parts.append(
            f'<joint name="{JOINT_NAMES[i]}" type="revolute"><parent link="{parent}"/><child link="link{i + 1}"/>'
            f'<origin xyz="{o[0]} {o[1]} {o[2]}" rpy="0 0 0"/><axis xyz="{ax[0]:g} {ax[1]:g} {ax[2]:g}"/>'
            f'<limit lower="{JOINT_LOWER[i]}" upper="{JOINT_UPPER[i]}" effort="{JOINT_EFFORT[i]}" '
            f'velocity="{JOINT_VELOCITY[i]:.6f}"/></joint>'
        )
    if gripper is not None:
        parts.append(_gripper_urdf(gripper))
    parts.append("</robot>")
    return "\n".join(parts)


def _gripper_urdf(g: GripperGeometry) -> str:
    dark = "0.15 0.15 0.17 1"
    palm_c = (0.0, 0.0, g.palm_thickness / 2.0)
    palm = _box(palm_c, (g.palm_depth, g.palm_width, g.palm_thickness), dark)
    fz = g.palm_thickness + g.finger_length / 2.0
    out = [f'<link name="gripper_palm">{_inertia_xml(g.palm_mass, (g.palm_depth, g.palm_width, g.palm_thickness))}'
           f'{palm}</link>',
           '<joint name="gripper_mount" type="fixed"><parent link="link6"/><child link="gripper_palm"/>'
           '<origin xyz="0 0 0" rpy="0 0 0"/></joint>']
    fsize = (g.finger_height, g.finger_thickness, g.finger_length)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        box = _box((0.0, sign * g.finger_thickness / 2.0, fz), fsize, "0.3 0.3 0.32 1")
        out.append(f'<link name="finger_{side}">{_inertia_xml(g.finger_mass, fsize)}{box}</link>')
        out.append(
            f'<joint name="finger_{side}_joint" type="prismatic"><parent link="gripper_palm"/>'
            f'<child link="finger_{side}"/><origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 {sign:g} 0"/>'
            f'<limit lower="0" upper="{g.max_width / 2.0}" effort="{g.max_force}" velocity="0.2"/></joint>'
        )
    out.append('<link name="tcp"><inertial><mass value="0.001"/><inertia ixx="1e-7" iyy="1e-7" izz="1e-7" '
               'ixy="0" ixz="0" iyz="0"/></inertial></link>')
    out.append(f'<joint name="tcp_joint" type="fixed"><parent link="link6"/><child link="tcp"/>'
               f'<origin xyz="0 0 {g.tcp_offset}" rpy="0 0 0"/></joint>')
    return "\n".join(out)
