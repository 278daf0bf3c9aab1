import numpy as np
import pytest

from pipeline.grasp import Grasp
from pipeline.robot import sr3
from pipeline.robot.execute import ExecuteConfig, GraspRefused, execute_grasp, plan_first, plan_grasp
from pipeline.robot.sim import SimSR3

# A camera 0.8 m above the table looking straight down: camera x = base −y, y = base −x, z = base −z.
T_BASE_CAM = np.eye(4)
T_BASE_CAM[:3, :3] = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_BASE_CAM[:3, 3] = [0.45, 0.0, 0.8]


def top_down(point_base, closing_base=(0.0, 1.0, 0.0), width=0.08, depth=0.02) -> Grasp:
    """A camera-frame grasp approaching straight down onto ``point_base``."""
    R_cam_base = T_BASE_CAM[:3, :3].T
    a = R_cam_base @ np.array([0.0, 0.0, -1.0])
    y = R_cam_base @ np.asarray(closing_base, float)
    t = R_cam_base @ (np.asarray(point_base, float) - T_BASE_CAM[:3, 3])
    return Grasp(t=t, R=np.column_stack([a, y, np.cross(a, y)]), width=width, depth=depth)


class Recorder:
    """Wraps a robot and records every motion command."""

    def __init__(self, robot):
        self.robot, self.commands = robot, []

    def __getattr__(self, name):
        attr = getattr(self.robot, name)
        if name in ("move_joints", "move_linear", "home", "stop"):
            def record(*args, **kw):
                self.commands.append(name)
                return attr(*args, **kw)
            return record
        return attr


@pytest.fixture
def robot():
    r = SimSR3()
    yield r
    r.close()


def test_a_top_down_grasp_becomes_a_tool_pose_pointing_down(robot):
    g = top_down([0.45, 0.05, 0.05])
    assert g.approach @ [0.0, 0.0, 1.0] == pytest.approx(1.0)  # camera +z: away from the camera, downward
    plan = plan_grasp(robot, g, T_BASE_CAM)
    np.testing.assert_allclose(plan.T_grasp[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
    # The TCP (fingertip centre) is ``depth`` below the grasp centre; the pre-grasp is straight above.
    np.testing.assert_allclose(plan.T_grasp[:3, 3], [0.45, 0.05, 0.03], atol=1e-9)
    np.testing.assert_allclose(plan.T_pregrasp[:3, 3], [0.45, 0.05, 0.13], atol=1e-9)
    assert plan.T_lift[2, 3] == pytest.approx(0.03 + ExecuteConfig().lift_height)
    assert sr3.within_limits(plan.q_grasp)


@pytest.mark.parametrize("wrist", [1.3, -1.3])
def test_the_twin_with_the_closer_wrist_angle_is_chosen(robot, wrist):
    q = sr3.HOME_Q.copy()
    q[5] = wrist
    robot.reset(q)
    g = top_down([0.45, 0.0, 0.05], closing_base=(1.0, 0.0, 0.0))
    plan = plan_grasp(robot, g, T_BASE_CAM)
    other = plan_grasp(robot, g.twin(), T_BASE_CAM)  # the same two options, listed the other way round
    assert plan.flipped != other.flipped
    np.testing.assert_allclose(plan.q_grasp, other.q_grasp, atol=1e-6)
    twin_q6 = robot.inverse_kinematics((plan.grasp.twin()).tool_pose(), robot.joint_positions())[5]
    assert abs(plan.q_grasp[5] - wrist) < abs(twin_q6 - wrist)
    # Both twins put the fingers on the same line: the chosen closing axis is ± base x.
    assert abs(plan.T_grasp[:3, 1] @ [1.0, 0.0, 0.0]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("point", "width", "why"),
    [
        ([1.1, 0.0, 0.05], 0.08, "workspace"),
        ([0.62, 0.3, 0.05], 0.08, "reach"),
        ([0.45, 0.0, 0.0215], 0.08, "table"),
        ([0.45, 0.0, 0.05], 0.15, "exceeds"),
        ([0.02, 0.05, 0.05], 0.08, "base axis"),
    ],
)
def test_unusable_grasps_are_refused_before_any_command(robot, point, width, why):
    rec = Recorder(robot)
    q0 = robot.joint_positions()
    result = execute_grasp(rec, robot.gripper, top_down(point, width=width), T_BASE_CAM)
    assert result.outcome == "refused"
    assert why in result.message
    assert rec.commands == []
    np.testing.assert_allclose(robot.joint_positions(), q0, atol=1e-9)
    with pytest.raises(GraspRefused):
        plan_grasp(robot, top_down(point, width=width), T_BASE_CAM)


def test_the_first_grasp_the_arm_can_carry_out_is_planned(robot):
    out_of_reach, outside, fine = top_down([0.62, 0.3, 0.05]), top_down([1.1, 0.0, 0.05]), top_down([0.45, 0.05, 0.05])
    plan = plan_first(robot, [out_of_reach, outside, fine, top_down([0.4, 0.0, 0.05])], T_BASE_CAM)
    assert plan.rank == 2
    np.testing.assert_allclose(plan.T_grasp[:3, 3], [0.45, 0.05, 0.03], atol=1e-9)
    assert plan_first(robot, [fine, out_of_reach], T_BASE_CAM).rank == 0
    # None plans: the first grasp's reason, and how many others were tried.
    with pytest.raises(GraspRefused, match=r"reach.*\(and the 1 other grasps\)"):
        plan_first(robot, [out_of_reach, outside], T_BASE_CAM)
    with pytest.raises(ValueError, match="no grasps"):
        plan_first(robot, [], T_BASE_CAM)


def test_a_box_is_grasped_by_the_first_candidate_that_plans(scene):
    box = scene.box([0.45, 0.05, 0.04], [0.025, 0.03, 0.04])
    scene.settle(60)
    robot = SimSR3(scene.client)
    result = execute_grasp(robot, robot.gripper, [top_down([0.62, 0.3, 0.05]), top_down([0.45, 0.05, 0.07])],
                           T_BASE_CAM, object_height=lambda: scene.height(box))
    assert result.outcome == "success", result.message
    assert result.plan.rank == 1
    assert robot.held_body() == box


def test_a_box_is_grasped_and_lifted(scene):
    box = scene.box([0.45, 0.05, 0.04], [0.025, 0.03, 0.04])
    scene.settle(60)
    robot = SimSR3(scene.client)
    result = execute_grasp(robot, robot.gripper, top_down([0.45, 0.05, 0.07]), T_BASE_CAM,
                           object_height=lambda: scene.height(box))
    assert result.outcome == "success", result.message
    assert result.lift >= 0.10
    assert robot.held_body() == box
    left, right = robot.finger_contacts()
    assert box in left and box in right
    assert result.width == pytest.approx(0.06, abs=0.006)  # the box is 6 cm across the closing axis
    robot.gripper.open()
    scene.settle(240)
    assert robot.held_body() is None


def test_closing_on_nothing_is_no_contact(scene):
    robot = SimSR3(scene.client)
    result = execute_grasp(robot, robot.gripper, top_down([0.45, -0.1, 0.06]), T_BASE_CAM)
    assert result.outcome == "no_contact"
    assert result.width < robot.geometry.closed_width


def test_a_grasp_that_slips_is_reported(scene):
    # A heavy, slippery box: the fingers touch it but cannot lift it 10 cm.
    box = scene.box([0.45, 0.05, 0.04], [0.025, 0.03, 0.04], mass=6.0)
    scene.p.changeDynamics(box, -1, lateralFriction=0.05, physicsClientId=scene.client)
    scene.settle(60)
    robot = SimSR3(scene.client)
    result = execute_grasp(robot, robot.gripper, top_down([0.45, 0.05, 0.07]), T_BASE_CAM,
                           object_height=lambda: scene.height(box))
    assert result.outcome == "slipped"
    assert result.lift is not None and result.lift < 0.10


def test_restoring_a_snapshot_also_resets_the_motors(scene):
    robot = SimSR3(scene.client)
    state = scene.p.saveState(physicsClientId=scene.client)
    q0 = robot.joint_positions()
    execute_grasp(robot, robot.gripper, top_down([0.45, -0.1, 0.06]), T_BASE_CAM)  # moves, closes on nothing
    robot.restore(state)
    scene.settle(240)
    np.testing.assert_allclose(robot.joint_positions(), q0, atol=2e-3)
    assert robot.gripper.width() == pytest.approx(robot.geometry.max_width, abs=1e-3)
