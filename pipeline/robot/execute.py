"""Grasp execution: camera-frame grasp → checked plan in the base frame → pre-grasp, approach, close, lift.

Every check (workspace box, table clearance of the gripper, reachability of each pose and of the
straight approach and lift lines) runs in :func:`plan_grasp`, before any command reaches the robot; a
grasp that fails one raises :class:`GraspRefused`, which :func:`execute_grasp` reports as outcome
``'refused'`` with the reason. Given grasps best first (a generator's candidates in selection order),
:func:`plan_first` plans the first that passes, as a grasp planner does: a grasp the arm cannot carry out
is no grasp, and the next-best one near the same contact usually is.

Of the grasp and its 180° twin about the approach axis (the same physical grasp), the plan takes the
one whose wrist angle (joint 6) is closer to the robot's current one.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.grasp import Grasp
from pipeline.robot.gripper_geometry import WHEELTEC_120, GripperGeometry
from pipeline.robot.protocols import Gripper, MotionError, RobotError, UnreachableError

OUTCOMES = ("success", "refused", "no_contact", "slipped", "motion_error")


class GraspRefused(ValueError):
    """The grasp is out of reach, out of the workspace, or would drive the gripper into the table."""


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box (base frame, m) the TCP must stay in, plus a cylinder around the base it must avoid."""

    lower: tuple[float, float, float] = (-0.70, -0.70, 0.0)
    upper: tuple[float, float, float] = (0.70, 0.70, 0.80)
    min_radius: float = 0.15

    def violation(self, point: np.ndarray) -> str | None:
        """Why ``point`` (3,) is outside, or None."""
        p = np.asarray(point, dtype=np.float64)
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        for axis, name in enumerate("xyz"):
            if not lo[axis] <= p[axis] <= hi[axis]:
                return f"{name} = {p[axis]:.3f} m is outside the workspace [{lo[axis]:.3f}, {hi[axis]:.3f}]"
        if np.hypot(p[0], p[1]) < self.min_radius:
            return f"{np.hypot(p[0], p[1]):.3f} m from the base axis is closer than {self.min_radius:.3f} m"
        return None


@dataclass
class ExecuteConfig:
    """How a grasp is carried out. Distances m, speeds m/s, force N."""

    pregrasp_distance: float = 0.10
    lift_height: float = 0.15
    move_speed: float = 0.25
    approach_speed: float = 0.08
    lift_speed: float = 0.08
    # Extra opening beyond the grasp's width on the way in; 0: a grasp's width already is the opening the
    # candidate checks cleared (GraspNet widths include their margin).
    open_margin: float = 0.0
    force: float | None = None
    table_z: float = 0.0
    table_clearance: float = 0.002
    min_lift: float = 0.10
    workspace: Workspace = field(default_factory=Workspace)
    gripper: GripperGeometry = WHEELTEC_120


@dataclass
class GraspPlan:
    """A checked grasp in the base frame: tool poses (4, 4) and the joint angles (6,) that reach them;
    ``rank`` the grasp's place in the list :func:`plan_first` was given (0: the first choice)."""

    grasp: Grasp
    flipped: bool
    T_pregrasp: np.ndarray
    T_grasp: np.ndarray
    T_lift: np.ndarray
    q_pregrasp: np.ndarray
    q_grasp: np.ndarray
    q_lift: np.ndarray
    open_width: float
    rank: int = 0


@dataclass
class ExecutionResult:
    """What happened. ``outcome`` ∈ :data:`OUTCOMES`; ``lift`` (m) only when an object height was observed."""

    outcome: str
    message: str = ""
    plan: GraspPlan | None = None
    width: float | None = None
    object_held: bool = False
    lift: float | None = None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.outcome == "success"


def gripper_corners(T_base_tcp: np.ndarray, width: float, geometry: GripperGeometry = WHEELTEC_120) -> np.ndarray:
    """``(24, 3)`` corners of the palm and both finger boxes (opened to ``width``), base frame."""
    g = geometry
    z_tip, z_palm = 0.0, -g.finger_length
    px, py, fx = g.palm_depth / 2, g.palm_width / 2, g.finger_height / 2
    boxes = [
        # (x range, y range, z range) in the tool frame (origin between the fingertips)
        ((-px, px), (-py, py), (z_palm - g.palm_thickness, z_palm)),
        ((-fx, fx), (width / 2, width / 2 + g.finger_thickness), (z_palm, z_tip)),
        ((-fx, fx), (-width / 2 - g.finger_thickness, -width / 2), (z_palm, z_tip)),
    ]
    pts = np.array([[x, y, z] for bx, by, bz in boxes for x in bx for y in by for z in bz])
    T = np.asarray(T_base_tcp, dtype=np.float64)
    return pts @ T[:3, :3].T + T[:3, 3]


def _wrist_distance(q: np.ndarray, q_now: np.ndarray) -> float:
    return float(abs(q[5] - q_now[5]))


def plan_grasp(robot, grasp_cam: Grasp, T_base_cam: np.ndarray, config: ExecuteConfig | None = None) -> GraspPlan:
    """Check a camera-frame grasp and plan it in the base frame; raises :class:`GraspRefused` (nothing moves)."""
    cfg = config or ExecuteConfig()
    T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
    if T_base_cam.shape != (4, 4):
        raise ValueError(f"T_base_cam must be (4, 4), got {T_base_cam.shape}")
    if grasp_cam.width > cfg.gripper.max_width + 1e-9:
        raise GraspRefused(f"grasp width {grasp_cam.width * 1000:.0f} mm exceeds the gripper's "
                           f"{cfg.gripper.max_width * 1000:.0f} mm")
    open_width = float(min(cfg.gripper.max_width, grasp_cam.width + cfg.open_margin))
    q_now = robot.joint_positions()
    base = grasp_cam.transformed(T_base_cam)
    reasons = []
    options = []
    for flipped, g in ((False, base), (True, base.twin())):
        try:
            options.append(_plan_one(robot, g, flipped, open_width, q_now, cfg))
        except GraspRefused as exc:
            reasons.append(str(exc))
    # The straight lines, the costly check, only until one twin passes, the one nearer the wrist first.
    for plan in sorted(options, key=lambda plan: _wrist_distance(plan.q_grasp, q_now)):
        try:
            _check_lines(robot, plan)
            return plan
        except GraspRefused as exc:
            reasons.append(str(exc))
    # Both twins share position and approach, so the first reason speaks for both.
    raise GraspRefused(reasons[0])


def plan_first(robot, grasps: Sequence[Grasp], T_base_cam: np.ndarray, config: ExecuteConfig | None = None
               ) -> GraspPlan:
    """The plan of the first of ``grasps`` (camera frame, best first) that :func:`plan_grasp` accepts, its
    ``rank`` set; :class:`GraspRefused` with the first grasp's reason when none is accepted."""
    if not len(grasps):
        raise ValueError("plan_first got no grasps")
    first = None
    for rank, g in enumerate(grasps):
        try:
            plan = plan_grasp(robot, g, T_base_cam, config)
        except GraspRefused as exc:
            first = first or exc
            continue
        plan.rank = rank
        return plan
    more = f" (and the {len(grasps) - 1} other grasps)" if len(grasps) > 1 else ""
    raise GraspRefused(f"{first}{more}")


def _plan_one(robot, g: Grasp, flipped: bool, open_width: float, q_now: np.ndarray, cfg: ExecuteConfig) -> GraspPlan:
    T_grasp = g.tool_pose()
    T_pre = T_grasp.copy()
    T_pre[:3, 3] -= cfg.pregrasp_distance * g.approach
    T_lift = T_grasp.copy()
    T_lift[2, 3] += cfg.lift_height
    for name, T in (("grasp", T_grasp), ("pre-grasp", T_pre), ("lift", T_lift)):
        why = cfg.workspace.violation(T[:3, 3])
        if why:
            raise GraspRefused(f"{name} pose at {np.round(T[:3, 3], 3).tolist()} m (base frame): {why}")
    for name, T in (("grasp", T_grasp), ("pre-grasp", T_pre)):
        lowest = float(gripper_corners(T, open_width, cfg.gripper)[:, 2].min())
        if lowest < cfg.table_z + cfg.table_clearance:
            raise GraspRefused(f"at the {name} pose the gripper would reach z = {lowest:.3f} m, below the table "
                               f"surface at {cfg.table_z:.3f} m + {cfg.table_clearance * 1000:.0f} mm clearance")
    q_grasp = robot.inverse_kinematics(T_grasp, q_now)
    if q_grasp is None:
        raise GraspRefused(f"grasp pose at {np.round(T_grasp[:3, 3], 3).tolist()} m is out of the SR3's reach "
                           "(no joint configuration within the limits)")
    q_pre = robot.inverse_kinematics(T_pre, q_grasp)
    q_lift = robot.inverse_kinematics(T_lift, q_grasp)
    if q_pre is None or q_lift is None:
        which = "pre-grasp" if q_pre is None else "lift"
        raise GraspRefused(f"the {which} pose of the grasp at {np.round(T_grasp[:3, 3], 3).tolist()} m is out of reach")
    return GraspPlan(g, flipped, T_pre, T_grasp, T_lift, q_pre, q_grasp, q_lift, open_width)


def _check_lines(robot, plan: GraspPlan) -> None:
    """The approach and lift lines of ``plan`` on robots that can plan them; :class:`GraspRefused` if not."""
    plan_line = getattr(robot, "plan_linear", None)
    if plan_line is not None:
        try:
            plan_line(plan.T_grasp, seed=plan.q_pregrasp)
            plan_line(plan.T_lift, seed=plan.q_grasp)
        except UnreachableError as exc:
            raise GraspRefused(f"approach or lift line is not feasible: {exc}") from exc


def execute_grasp(
    robot,
    gripper: Gripper,
    grasp_cam: Grasp | Sequence[Grasp],
    T_base_cam: np.ndarray,
    config: ExecuteConfig | None = None,
    object_height: Callable[[], float] | None = None,
) -> ExecutionResult:
    """Plan (all checks first), then pre-grasp (joint move), approach (line), close, lift (line up).

    Args:
        robot: a :class:`~pipeline.robot.protocols.Robot`.
        gripper: a :class:`~pipeline.robot.protocols.Gripper`.
        grasp_cam: the grasp in the camera frame (GraspNet convention), or grasps best first: the first
            that plans is executed (:func:`plan_first`; ``result.plan.rank`` says which).
        T_base_cam: ``(4, 4)`` camera → robot base.
        object_height: optional probe of the target's height (m, any fixed frame); with it, success also
            needs the object raised by ``config.min_lift``.

    Returns:
        An :class:`ExecutionResult`: 'success' when the gripper still holds something after the lift
        (and the object rose enough), 'no_contact' when the close found nothing, 'slipped' when it was
        lost (or not raised) during the lift, 'refused' when planning refused, 'motion_error' when the
        robot raised :class:`MotionError` mid-way (the robot is stopped).

    Raises:
        SafetyStopError, RobotConnectionError, GripperError: not grasp outcomes but a robot that needs a
        person; they propagate after the adapter stopped what it could.
    """
    cfg = config or ExecuteConfig()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    try:
        grasps = [grasp_cam] if isinstance(grasp_cam, Grasp) else list(grasp_cam)
        plan = plan_first(robot, grasps, T_base_cam, cfg)
    except GraspRefused as exc:
        return ExecutionResult("refused", str(exc), timings={"plan": time.perf_counter() - t0})
    timings["plan"] = time.perf_counter() - t0
    z0 = object_height() if object_height else None
    try:
        t = time.perf_counter()
        gripper.open(plan.open_width)
        robot.move_joints(plan.q_pregrasp, cfg.move_speed)
        robot.move_linear(plan.T_grasp, cfg.approach_speed)
        timings["approach"] = time.perf_counter() - t
        t = time.perf_counter()
        grip = gripper.close(cfg.force)
        timings["close"] = time.perf_counter() - t
        if not grip.object_detected:
            closed = "" if np.isnan(grip.width) else f" to {grip.width * 1000:.1f} mm"
            return ExecutionResult("no_contact", f"the gripper closed{closed} and reports no object",
                                   plan, grip.width, False, timings=timings)
        t = time.perf_counter()
        robot.move_linear(plan.T_lift, cfg.lift_speed)
        timings["lift"] = time.perf_counter() - t
    except MotionError as exc:
        # Blocked or rejected mid-way: a grasp outcome. Safety stops and lost connections are not; they
        # propagate (the adapter has already stopped the arm).
        with contextlib.suppress(RobotError):
            robot.stop()
        return ExecutionResult("motion_error", str(exc), plan, timings=timings)
    held = gripper.object_held()
    width = gripper.width()
    lift = None if z0 is None else float(object_height() - z0)
    if not held:
        return ExecutionResult("slipped", "the object slipped out during the lift", plan, width, False, lift, timings)
    if lift is not None and lift < cfg.min_lift:
        return ExecutionResult("slipped", f"the object rose only {lift * 100:.1f} cm (< {cfg.min_lift * 100:.0f} cm)",
                               plan, width, True, lift, timings)
    return ExecutionResult("success", "", plan, width, True, lift, timings)
