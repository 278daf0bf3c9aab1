import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.robot import sr3, xcore_sim
from pipeline.robot.execute import execute_grasp
from pipeline.robot.grippers import DHGripper, DigitalIOGripper
from pipeline.robot.protocols import MotionError, RobotConnectionError, SafetyStopError, UnreachableError
from pipeline.robot.sim import SimSR3
from pipeline.robot.xcore import XCoreRobot, XPanelModbus, import_sdk, pose_to_xyzrpy, xyzrpy_to_pose

from .test_execute import T_BASE_CAM, top_down

IP = "192.168.0.160"


@pytest.fixture
def controller(scene):
    robot = SimSR3(scene.client)
    ctl = xcore_sim.serve(IP, robot)
    yield ctl
    xcore_sim.CONTROLLERS.pop(IP, None)


@pytest.fixture
def arm(controller):
    r = XCoreRobot(IP, sdk=xcore_sim, poll_interval=0.0)
    r.connect()
    return r


def test_the_sdk_is_imported_lazily_with_an_install_hint():
    with pytest.raises(ImportError, match="not on PyPI.*RokaeRobot/xCoreSDK-Python.*--controller sim"):
        import_sdk("/nonexistent/sdk")


def test_pose_conversion_is_rz_ry_rx():
    rx, ry, rz = 0.3, -0.7, 1.9
    c, s = np.cos, np.sin
    Rx = np.array([[1, 0, 0], [0, c(rx), -s(rx)], [0, s(rx), c(rx)]])
    Ry = np.array([[c(ry), 0, s(ry)], [0, 1, 0], [-s(ry), 0, c(ry)]])
    Rz = np.array([[c(rz), -s(rz), 0], [s(rz), c(rz), 0], [0, 0, 1]])
    T = xyzrpy_to_pose([0.1, 0.2, 0.3, rx, ry, rz])
    np.testing.assert_allclose(T[:3, :3], Rz @ Ry @ Rx, atol=1e-12)
    np.testing.assert_allclose(pose_to_xyzrpy(T), [0.1, 0.2, 0.3, rx, ry, rz], atol=1e-12)


def test_connect_runs_the_documented_sequence(controller, arm):
    calls = [c.name for c in arm.commands]
    order = ["setOperateMode", "setPowerState", "setMotionControlMode", "setDefaultSpeed", "setToolset"]
    assert [calls.index(n) for n in order] == sorted(calls.index(n) for n in order)
    assert controller.power == xcore_sim.PowerState.on
    assert controller.operate_mode == xcore_sim.OperateMode.automatic
    assert controller.motion_mode == xcore_sim.MotionControlMode.NrtCommandMode
    assert controller.default_speed == pytest.approx(100.0)  # 0.1 m/s, the conservative default
    assert arm.state() == {"power": "on", "mode": "automatic", "operation": "idle"}


def test_moves_arrive_and_speeds_are_capped(controller, arm):
    T = arm.tcp_pose()
    T[:3, 3] += [0.0, 0.05, -0.10]
    arm.move_linear(T, speed=5.0)
    np.testing.assert_allclose(arm.tcp_pose()[:3, 3], T[:3, 3], atol=2e-3)
    movel = [c for c in arm.commands if c.name == "moveAppend"][-1].args[0][0]
    assert movel.speed == pytest.approx(250.0)  # clipped to max_speed 0.25 m/s
    # The SDK receives the flange pose: TCP minus the gripper length along the tool z.
    sent = xyzrpy_to_pose([*movel.target.trans, *movel.target.rpy])
    np.testing.assert_allclose(sent @ sr3.T_FLANGE_TCP, T, atol=1e-9)
    arm.home()
    np.testing.assert_allclose(arm.joint_positions(), sr3.HOME_Q, atol=5e-3)


def test_a_full_pick_with_the_flange_modbus_gripper(scene, controller, arm):
    box = scene.box([0.45, 0.05, 0.04], [0.025, 0.03, 0.04])
    scene.settle(60)
    gripper = DHGripper(XPanelModbus(arm), poll_interval=0.0)
    gripper.initialise()
    result = execute_grasp(arm, gripper, top_down([0.45, 0.05, 0.07]), T_BASE_CAM,
                           object_height=lambda: scene.height(box))
    assert result.outcome == "success", result.message
    assert result.lift >= 0.10
    assert gripper.object_held()
    assert result.width == pytest.approx(0.06, abs=0.006)
    gripper.open()
    scene.settle(240)
    assert not gripper.object_held()
    assert scene.height(box) < 0.05  # released: back on the table
    names = [c.name for c in arm.commands]
    assert "XPRWModbusRTUReg" in names and names.count("moveStart") >= 3


def test_a_pick_with_a_digital_io_gripper(scene, controller, arm):
    box = scene.box([0.45, 0.05, 0.04], [0.025, 0.03, 0.04])
    scene.settle(60)
    gripper = DigitalIOGripper(arm, close_port=(0, 0), held_port=(0, 1), settle_s=0.0)
    result = execute_grasp(arm, gripper, top_down([0.45, 0.05, 0.07]), T_BASE_CAM,
                           object_height=lambda: scene.height(box))
    assert result.outcome == "success", result.message
    assert controller.digital_out[(0, 0)] is True


def test_an_ec_error_is_a_clear_exception_and_the_robot_is_stopped(controller, arm):
    controller.fail_next("moveStart", 4001, "command queue rejected")
    with pytest.raises(MotionError, match=r"moveStart failed \(ec 4001\): command queue rejected"):
        arm.move_joints(sr3.HOME_Q + 0.1)
    assert controller.calls[-2:] == ["stop", "moveReset"]


def test_an_emergency_stop_mid_move_is_a_safety_error(scene, controller, arm):
    q0 = arm.joint_positions()
    controller.schedule(15, controller.emergency_stop)
    target = sr3.HOME_Q.copy()
    target[0] += 1.0
    with pytest.raises(SafetyStopError, match="estop"):
        arm.move_joints(target)
    q_stop = controller.robot.joint_positions()
    assert 0.01 < abs(q_stop[0] - q0[0]) < 0.9  # it had started, and it did not finish
    scene.settle(120)
    np.testing.assert_allclose(controller.robot.joint_positions(), q_stop, atol=2e-3)  # and it stays put
    with pytest.raises(SafetyStopError):
        XCoreRobot(IP, sdk=xcore_sim).connect()


def test_a_lost_connection_is_a_connection_error_and_the_robot_stops(scene, controller, arm):
    controller.schedule(2, controller.drop_connection)
    target = sr3.HOME_Q.copy()
    target[0] -= 1.0
    with pytest.raises(RobotConnectionError, match="lost the connection"):
        arm.move_joints(target)
    q_stop = controller.robot.joint_positions()
    scene.settle(120)
    np.testing.assert_allclose(controller.robot.joint_positions(), q_stop, atol=2e-3)
    with pytest.raises(RobotConnectionError, match="cannot connect"):
        XCoreRobot(IP, sdk=xcore_sim).connect()


def test_targets_outside_the_workspace_are_refused_before_any_command(controller, arm):
    sent = len(controller.calls)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("x", np.pi).as_matrix()
    T[:3, 3] = [0.45, 0.0, -0.05]  # below the table
    with pytest.raises(UnreachableError, match="workspace"):
        arm.move_linear(T)
    q = sr3.HOME_Q.copy()
    q[2] = 2.5  # beyond joint 3's +135°
    with pytest.raises(UnreachableError, match="limits"):
        arm.move_joints(q)
    assert controller.calls[sent:] == []


def test_dry_run_logs_every_command_and_moves_nothing(scene, controller):
    arm = XCoreRobot(IP, sdk=xcore_sim, dry_run=True)
    arm.connect()
    q0 = controller.robot.joint_positions()
    box = scene.box([0.45, 0.05, 0.04], [0.025, 0.03, 0.04])
    scene.settle(30)
    z_box = scene.height(box)
    gripper = DHGripper(XPanelModbus(arm), poll_interval=0.0)
    result = execute_grasp(arm, gripper, top_down([0.45, 0.05, 0.07]), T_BASE_CAM)
    assert result.outcome == "success"  # as far as a dry run can tell: every step was walked through
    np.testing.assert_allclose(controller.robot.joint_positions(), q0, atol=2e-3)
    assert scene.height(box) == pytest.approx(z_box, abs=1e-3)
    assert controller.power == xcore_sim.PowerState.off  # not even powered on
    skipped = [str(c) for c in arm.commands if not c.sent]
    assert any(s.startswith("[dry-run] moveAppend([MoveAbsJCommand(") for s in skipped)
    assert sum("MoveLCommand" in s for s in skipped) == 2  # approach and lift
    assert any(s.startswith("[dry-run] XPRWModbusRTUReg") for s in skipped)
    assert {c.name for c in arm.commands if c.sent} <= {"robotInfo", "powerState", "posture", "cartPosture",
                                                         "jointPos"}


def test_an_emergency_stop_during_a_pick_propagates_out_of_execute_grasp(scene, controller, arm):
    box = scene.box([0.45, 0.05, 0.04], [0.025, 0.03, 0.04])
    scene.settle(60)
    gripper = DHGripper(XPanelModbus(arm), poll_interval=0.0)
    controller.schedule(12, controller.emergency_stop)
    with pytest.raises(SafetyStopError):
        execute_grasp(arm, gripper, top_down([0.45, 0.05, 0.07]), T_BASE_CAM, object_height=lambda: scene.height(box))
    assert controller.power == xcore_sim.PowerState.estop


def test_execute_grasp_refuses_out_of_reach_grasps_before_the_controller_hears_anything(controller, arm):
    gripper = DHGripper(XPanelModbus(arm), poll_interval=0.0)
    sent = len(controller.calls)
    result = execute_grasp(arm, gripper, top_down([0.66, 0.3, 0.05]), T_BASE_CAM)
    assert result.outcome == "refused" and "reach" in result.message
    assert controller.calls[sent:] == ["jointPos"]  # the plan read where the arm is; nothing else


def test_the_simulated_controller_enforces_modes_and_power_like_the_sdk(controller):
    sdk = xcore_sim
    robot = sdk.xMateRobot(IP)
    ec = {"ec": 99, "stale": True}
    robot.setPowerState(True, ec)  # manual mode: refused
    assert ec["ec"] == sdk.EC_WRONG_MODE and "automatic" in ec["message"] and "stale" not in ec
    robot.setOperateMode(sdk.OperateMode.automatic, ec)
    robot.setPowerState(True, ec)
    assert ec == {"ec": 0, "message": ""} and robot.powerState(ec) == sdk.PowerState.on
    robot.moveAppend([sdk.MoveAbsJCommand(list(sr3.HOME_Q))], sdk.PyString(), ec)  # no NRT mode yet
    assert ec["ec"] == sdk.EC_WRONG_MODE
    robot.setMotionControlMode(sdk.MotionControlMode.NrtCommandMode, ec)
    mixed = [sdk.MoveAbsJCommand(list(sr3.HOME_Q)), sdk.MoveLCommand([0.4, 0.0, 0.4, np.pi, 0.0, 0.0])]
    robot.moveAppend(mixed, sdk.PyString(), ec)
    assert ec["ec"] == sdk.EC_BAD_ARGUMENT  # one command type per call
    target = sr3.HOME_Q + [0.2, 0, 0, 0, 0, 0]
    robot.moveAppend([sdk.MoveAbsJCommand(list(target), 200, 0)], sdk.PyString(), ec)
    robot.moveStart(ec)
    states = [robot.operationState(ec) for _ in range(200)]
    assert states[0] == sdk.OperationState.moving and states[-1] == sdk.OperationState.idle
    np.testing.assert_allclose(robot.jointPos(ec), target, atol=5e-3)
    assert robot.queryEventInfo(sdk.Event.moveExecution, ec)["reachTarget"] is True
    controller.emergency_stop()
    robot.setPowerState(True, ec)
    assert ec["ec"] == sdk.EC_ESTOP and robot.powerState(ec) == sdk.PowerState.estop
    robot.recoverState(1, ec)
    assert robot.powerState(ec) == sdk.PowerState.off
