"""``membank robot …``: the SR3 model's numbers, a rehearsal of a full pick, and executing a ``grasp.json``.

Heavy imports (pybullet, the SDK) happen inside the commands so ``membank --help`` stays fast.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import typer

robot_app = typer.Typer(
    name="robot",
    help="The Rokae SR3: model numbers, rehearsals on the simulated controller, executing a grasp (real or sim).",
    no_args_is_help=True,
    add_completion=False,
)

SIM_IP = "sim"
GRIPPERS = ("dh-xpanel", "dh-serial", "io")


def register(app: typer.Typer) -> None:
    """Add ``robot info``, ``robot rehearse`` and ``robot execute`` to ``app``."""
    app.add_typer(robot_app, name="robot")


@robot_app.command("info")
def info() -> None:
    """Print the SR3 model the simulator and the planner use: joints, limits, reach, home, gripper."""
    import numpy as np

    from pipeline.robot import sr3
    from pipeline.robot.gripper_geometry import WHEELTEC_120

    typer.echo("Rokae xMate SR3 (from xMateSR3.urdf.xacro, rokae_ros2)")
    typer.echo(f"{'joint':8s} {'origin xyz (m)':24s} {'axis':12s} {'limits (deg)':20s} effort")
    for i, name in enumerate(sr3.JOINT_NAMES):
        o, ax = sr3.JOINT_ORIGINS[i], sr3.JOINT_AXES[i]
        lim = f"{np.degrees(sr3.JOINT_LOWER[i]):.0f} … {np.degrees(sr3.JOINT_UPPER[i]):.0f}"
        typer.echo(f"{name:8s} {str(np.round(o, 4).tolist()):24s} {str(ax.astype(int).tolist()):12s} {lim:20s} "
                   f"{sr3.JOINT_EFFORT[i]:.0f} Nm")
    flange = sr3.forward_kinematics(np.zeros(6))[:3, 3]
    typer.echo(f"flange at q = 0: {np.round(flange, 4).tolist()} m; nominal reach {sr3.NOMINAL_REACH} m")
    tcp = (sr3.forward_kinematics(sr3.HOME_Q) @ sr3.T_FLANGE_TCP)[:3, 3]
    typer.echo(f"home q = {np.round(sr3.HOME_Q, 4).tolist()} rad, TCP at {np.round(tcp, 3).tolist()} m, tool down")
    g = WHEELTEC_120
    typer.echo(f"gripper: {g.max_width * 1000:.0f} mm opening, fingers {g.finger_length * 1000:.0f} mm, "
               f"TCP {g.tcp_offset * 1000:.0f} mm from the flange along its z")


def _connect(controller: str, dry_run: bool, sdk_path: Path | None, speed: float, scene_client: int | None = None):
    """An :class:`XCoreRobot` on the real controller at ``controller`` (an IP) or on the simulated one."""
    from pipeline.robot.xcore import XCoreRobot

    if controller == SIM_IP:
        from pipeline.robot import xcore_sim
        from pipeline.robot.sim import SimSR3

        if scene_client is not None:
            xcore_sim.serve(SIM_IP, SimSR3(scene_client))
        robot = XCoreRobot(SIM_IP, sdk=xcore_sim, dry_run=dry_run, speed=speed, poll_interval=0.0)
    else:
        robot = XCoreRobot(controller, sdk_path=sdk_path, dry_run=dry_run, speed=speed)
    robot.connect()
    return robot


def _gripper(kind: str, robot, port: str | None, slave: int, open_value: int):
    from pipeline.robot.grippers import DHGripper, DigitalIOGripper
    from pipeline.robot.modbus import ModbusRTUClient, open_serial_port
    from pipeline.robot.xcore import XPanelModbus

    if kind == "dh-xpanel":
        gripper = DHGripper(XPanelModbus(robot, slave), open_value=open_value)
    elif kind == "dh-serial":
        if not port:
            raise typer.BadParameter("--gripper dh-serial needs --port (e.g. /dev/ttyUSB0)")
        gripper = DHGripper(ModbusRTUClient(open_serial_port(port), slave), open_value=open_value)
    elif kind == "io":
        return DigitalIOGripper(robot, close_port=(0, 0), held_port=(0, 1))
    else:
        raise typer.BadParameter(f"unknown gripper {kind!r}; choose one of {', '.join(GRIPPERS)}")
    if not robot.dry_run:
        gripper.initialise()
    return gripper


def _print_log(robot) -> None:
    for record in robot.commands:
        if record.name in ("moveAppend", "setPowerState", "setOperateMode", "setMotionControlMode", "setDO",
                           "XPRWModbusRTUReg", "stop") or not record.sent:
            typer.echo(f"  {record}")


def _check_model(robot: str) -> None:
    if robot.lower() != "sr3":
        raise typer.BadParameter(f"--robot {robot!r}: only the Rokae SR3 ('sr3') is supported")


@robot_app.command("rehearse")
def rehearse(
    robot_model: str = typer.Option("sr3", "--robot", help="Arm model; only the Rokae SR3 ('sr3')."),
    controller: str = typer.Option(SIM_IP, "--controller", help="'sim' (the simulated controller) or the SR3's IP."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Log every command instead of sending it."),
    gripper: str = typer.Option("dh-xpanel", "--gripper", help="dh-xpanel | dh-serial | io."),
    port: str | None = typer.Option(None, "--port", help="Serial device of a dh-serial gripper."),
    x: float = typer.Option(0.45, "--x", help="Object position in the base frame, m."),
    y: float = typer.Option(0.05, "--y", help="Object position in the base frame, m."),
    size: float = typer.Option(0.05, "--size", help="Side of the box to pick (sim), m."),
    speed: float = typer.Option(0.1, "--speed", help="TCP speed, m/s (capped at 0.25)."),
    sdk_path: Path | None = typer.Option(None, "--sdk-path", help="Folder holding xCoreSDK_python*.so."),
) -> None:
    """A full pick through the xCore adapter: connect, power, NRT mode, approach, grasp, lift, release, home.

    On the simulated controller a box stands on the table at (x, y); on a real SR3 the same top-down
    grasp is planned at (x, y) and, unless you drop --dry-run, executed: clear the workspace first.
    """
    import numpy as np

    from pipeline.grasp import Grasp
    from pipeline.robot.execute import execute_grasp

    _check_model(robot_model)
    if controller != SIM_IP and not dry_run:
        typer.confirm(f"Move the real SR3 at {controller}? The workspace must be clear", abort=True)
    client, box = None, None
    if controller == SIM_IP:
        import pybullet as p

        client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        p.createMultiBody(0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client), physicsClientId=client)
        half = [size / 2, size / 2, size * 0.8]
        box = p.createMultiBody(0.15, p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client),
                                basePosition=[x, y, half[2]], physicsClientId=client)
        p.changeDynamics(box, -1, lateralFriction=0.8, physicsClientId=client)
    logging.basicConfig(level=logging.WARNING)
    robot = _connect(controller, dry_run, sdk_path, speed, client)
    try:
        grip = _gripper(gripper, robot, port, 1, 1000)
        top = size * 1.6
        # Top-down in the base frame: approach −z, fingers closing along base y.
        grasp = Grasp(t=[x, y, top - 0.015], R=np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
                      width=min(size + 0.03, 0.12), depth=0.02)

        def height() -> float:
            import pybullet as p

            return float(p.getBasePositionAndOrientation(box, physicsClientId=client)[0][2])

        result = execute_grasp(robot, grip, grasp, np.eye(4), object_height=height if box is not None else None)
        if result.outcome not in ("refused",):
            grip.open()
            robot.home()
        typer.echo(f"commands ({'dry run' if dry_run else 'sent'}):")
        _print_log(robot)
        lift = f", object raised {result.lift * 100:.1f} cm" if result.lift is not None else ""
        typer.echo(f"outcome: {result.outcome}{lift}{' — ' + result.message if result.message else ''}")
    finally:
        robot.disconnect()
        if client is not None:
            import pybullet as p

            from pipeline.robot import xcore_sim

            xcore_sim.CONTROLLERS.pop(SIM_IP, None)
            p.disconnect(client)


@robot_app.command("execute")
def execute(
    grasp_json: Path = typer.Argument(..., help="A grasp.json from `membank grasp` (camera-frame grasp)."),
    t_base_cam: Path | None = typer.Option(
        None, "--T-base-cam", help="Camera → base calibration (JSON or .npy); default: the grasp file's base pose."),
    robot_model: str = typer.Option("sr3", "--robot", help="Arm model; only the Rokae SR3 ('sr3')."),
    controller: str = typer.Option(..., "--controller", help="The SR3's IP, or 'sim' to rehearse."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Log every command instead of sending it."),
    gripper: str = typer.Option("dh-xpanel", "--gripper", help="dh-xpanel | dh-serial | io."),
    port: str | None = typer.Option(None, "--port", help="Serial device of a dh-serial gripper."),
    slave: int = typer.Option(1, "--slave", help="Modbus slave id of the gripper."),
    open_value: int = typer.Option(1000, "--open-value", help="Position register value that means open (1000 or 0)."),
    speed: float = typer.Option(0.1, "--speed", help="TCP speed, m/s (capped at 0.25)."),
    sdk_path: Path | None = typer.Option(None, "--sdk-path", help="Folder holding xCoreSDK_python*.so."),
    alternatives: bool = typer.Option(
        True, "--alternatives/--no-alternatives",
        help="When the arm cannot carry out the chosen grasp, plan the decision's other candidates, best first."),
) -> None:
    """Execute a grasp on the SR3: every check first (reach, workspace, table, the straight approach and lift
    lines), then pre-grasp, approach, close, lift. Prints the outcome and which candidate was carried out;
    exit code 1 when every grasp was refused or the grasp failed."""
    import numpy as np

    from pipeline.grasp import Grasp
    from pipeline.robot.execute import execute_grasp

    _check_model(robot_model)
    try:
        record = json.loads(Path(grasp_json).read_text())
        g = record.get("grasp", record)
        if not g:
            raise ValueError("it holds no grasp (the decision found none)")
        grasps = [Grasp.from_graspnet_array(np.asarray(a, dtype=np.float64))
                  for a in [g["graspnet_array"], *(record.get("alternatives", []) if alternatives else [])]]
    except FileNotFoundError:
        raise typer.BadParameter(f"{grasp_json}: file not found") from None
    except (ValueError, KeyError, TypeError) as e:
        raise typer.BadParameter(f"{grasp_json}: not a grasp.json ({type(e).__name__}: {e})") from None
    if t_base_cam is not None:
        from pipeline.hand_eye import load_T_base_cam

        try:
            T = load_T_base_cam(t_base_cam)
        except ValueError as e:
            raise typer.BadParameter(str(e)) from None
    elif "tool_pose_base" in g:
        # The grasp file already carries the base-frame pose: recover T_base_cam from the two tool poses.
        T = np.asarray(g["tool_pose_base"]) @ np.linalg.inv(np.asarray(g["tool_pose"]))
    else:
        raise typer.BadParameter(f"{grasp_json} has no base-frame pose; pass --T-base-cam")
    if controller != SIM_IP and not dry_run:
        typer.confirm(f"Move the real SR3 at {controller}? The workspace must be clear", abort=True)
    client = None
    if controller == SIM_IP:
        import pybullet as p

        client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=client)
    robot = _connect(controller, dry_run, sdk_path, speed, client)
    try:
        result = execute_grasp(robot, _gripper(gripper, robot, port, slave, open_value), grasps, T)
        if dry_run:
            _print_log(robot)
        if result.plan is not None and result.plan.rank:
            typer.echo(f"the chosen grasp cannot be carried out: candidate #{result.plan.rank + 1} of "
                       f"{len(grasps)} (selection order) instead")
        typer.echo(f"outcome: {result.outcome}{' — ' + result.message if result.message else ''}")
    finally:
        robot.disconnect()
        if client is not None:
            import pybullet as p

            from pipeline.robot import xcore_sim

            xcore_sim.CONTROLLERS.pop(SIM_IP, None)
            p.disconnect(client)
    if not result.success:
        raise typer.Exit(1)
