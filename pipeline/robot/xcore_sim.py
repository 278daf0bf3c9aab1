"""A simulated xCore controller with the ``xCoreSDK_python`` (v0.7.x) API surface, driving the simulated SR3.

Import it where the real module would go (``XCoreRobot(..., sdk=xcore_sim)``, or ``--controller sim``):
the classes, enums and methods the adapter uses exist here with the same names, arguments and ``ec``
behaviour (every call takes the error dict last; it is cleared and then filled with ``ec['ec']`` = 0 on
success or an error code and ``ec['message']``). Motion is non-real-time as on the controller:
``moveAppend`` queues, ``moveStart`` starts, and ``operationState`` reports ``moving`` until the queue is
done — each poll advances the simulation by ``POLL_SIM_SECONDS``.

Only what the real SDK documents is reproduced; where the public stubs leave a detail open (exact error
codes, a lost connection), the behaviour chosen here is documented on the member.

Fault injection for tests and rehearsals: :meth:`SimController.fail_next`, :meth:`SimController.emergency_stop`,
:meth:`SimController.drop_connection`. Controllers are found by IP in :data:`CONTROLLERS`; an unknown IP
starts a private one (its own PyBullet client with a table plane) on first connect.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.robot import sr3
from pipeline.robot.sim import SimSR3, joint_speed_fraction

SDK_VERSION = "0.7.1-sim"
POLL_SIM_SECONDS = 0.1
# Error codes (the public stubs do not list the controller's numbers; these are this simulator's).
EC_OK = 0
EC_NETWORK = 1001
EC_NOT_POWERED = 2001
EC_WRONG_MODE = 2002
EC_ESTOP = 2003
EC_UNREACHABLE = 3001
EC_BAD_ARGUMENT = 4001


class OperateMode(IntEnum):
    manual = 0
    automatic = 1
    unknown = -1


class PowerState(IntEnum):
    on = 0
    off = 1
    estop = 2
    gstop = 3
    unknown = -1


class MotionControlMode(IntEnum):
    Idle = 0
    NrtCommandMode = 1
    NrtRLTask = 2
    RtCommandMode = 3


class OperationState(IntEnum):
    idle = 0
    jog = 1
    rtControlling = 2
    drag = 3
    rlProgram = 4
    demo = 5
    dynamicIdentify = 6
    frictionIdentify = 7
    loadIdentify = 8
    moving = 9
    jogging = 10
    unknown = -1


class CoordinateType(IntEnum):
    flangeInBase = 0
    endInRef = 1


class Event(IntEnum):
    moveExecution = 0
    safety = 1


class StopLevel(IntEnum):
    stop0 = 0
    stop1 = 1
    stop2 = 2
    suppleStop = 3


class NetworkException(RuntimeError):
    """Raised by the constructor when no controller answers (as the C++ SDK's NetworkException)."""


class PyString:
    """Output string argument (the command id filled in by ``moveAppend``)."""

    def __init__(self, value: str = "") -> None:
        self._value = value

    def content(self) -> str:
        return self._value

    def __str__(self) -> str:
        return self._value


class PyTypeVectorInt(list):
    """Integer vector argument (in/out) of the xPanel Modbus calls."""


class JointPosition:
    def __init__(self, joints) -> None:
        self.joints = [float(v) for v in joints]


class CartesianPosition:
    """``[x, y, z, rx, ry, rz]`` (m, rad; R = Rz·Ry·Rx) or 16 row-major floats."""

    def __init__(self, values=None) -> None:
        values = [0.0] * 6 if values is None else [float(v) for v in values]
        if len(values) == 16:
            T = np.asarray(values).reshape(4, 4)
            values = [*T[:3, 3], *Rotation.from_matrix(T[:3, :3]).as_euler("xyz")]
        if len(values) != 6:
            raise ValueError(f"CartesianPosition takes 6 or 16 values, got {len(values)}")
        self.trans = values[:3]
        self.rpy = values[3:]
        self.confData: list[int] = []
        self.elbow = 0.0

    @property
    def pos(self) -> list[float]:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", self.rpy).as_matrix()
        T[:3, 3] = self.trans
        return T.reshape(-1).tolist()


class MoveAbsJCommand:
    def __init__(self, target, speed: float = -1, zone: float = -1) -> None:
        self.target = target if isinstance(target, JointPosition) else JointPosition(target)
        self.speed, self.zone = float(speed), float(zone)
        self.jointSpeed = -1.0


class MoveLCommand:
    def __init__(self, target, speed: float = -1, zone: float = -1) -> None:
        self.target = target if isinstance(target, CartesianPosition) else CartesianPosition(target)
        self.speed, self.zone = float(speed), float(zone)
        self.rotSpeed = -1.0


class MoveJCommand(MoveLCommand):
    """The SDK's joint-interpolated move to a Cartesian target: same fields as MoveLCommand."""


class RobotInfo:
    def __init__(self) -> None:
        self.id, self.version, self.type, self.joint_num, self.mac = "sim-0", SDK_VERSION, "xMateSR3", 6, "00:00"


class _Model:
    def __init__(self, controller: SimController) -> None:
        self._c = controller

    def calcFk(self, joints, *args):
        ec = args[-1]
        T = sr3.forward_kinematics(np.asarray(list(joints), float))
        self._c._ok(ec)
        return CartesianPosition(T.reshape(-1).tolist())

    def calcIk(self, target, *args):
        ec = args[-1]
        q = sr3.inverse_kinematics(np.asarray(target.pos).reshape(4, 4), self._c.robot.joint_positions())
        if q is None:
            self._c._fail(ec, EC_UNREACHABLE, "calcIk: target out of reach")
            return [0.0] * 6
        self._c._ok(ec)
        return q.tolist()


class SimController:
    """One simulated controller: the SR3 in a PyBullet client, its modes, power and command queue.

    ``do_gripper`` maps a digital output (board, port) to closing the simulated gripper; ``di_held`` maps a
    digital input to "object held"; ``xpanel_device`` answers the flange RS485 Modbus calls
    (a :class:`pipeline.robot.modbus.DHRegisterDevice` over the simulated gripper by default).
    """

    def __init__(self, robot: SimSR3, do_gripper=(0, 0), di_held=(0, 1)) -> None:
        from pipeline.robot.modbus import DHRegisterDevice

        self.robot = robot
        self.do_gripper, self.di_held = tuple(do_gripper), tuple(di_held)
        self.xpanel_device = DHRegisterDevice(robot.gripper)
        self.operate_mode = OperateMode.manual
        self.power = PowerState.off
        self.motion_mode = MotionControlMode.Idle
        self.default_speed = 100.0
        self.default_zone = 0.0
        self.connected = False
        self.reachable = True
        self.queue: list = []
        self._running: list = []
        self._active: np.ndarray | None = None
        self._faults: dict[str, tuple[int, str]] = {}
        self.digital_out: dict[tuple[int, int], bool] = {}
        self.rs485_enabled = False
        self.event_info = {"cmdID": "", "reachTarget": False, "wayPointIndex": 0, "error": 0, "remark": "",
                           "customInfo": ""}
        self.calls: list[str] = []
        self._scheduled: list[list] = []

    # ----- fault injection -------------------------------------------------------------------------------
    def fail_next(self, method: str, code: int = EC_BAD_ARGUMENT, message: str = "injected error") -> None:
        """The next call of ``method`` reports ``ec`` = ``code`` and does nothing."""
        self._faults[method] = (code, message)

    def emergency_stop(self) -> None:
        """Press the e-stop: motion aborts (stop0: power off), power state becomes ``estop``."""
        self._abort("emergency stop")
        self.power = PowerState.estop

    def schedule(self, polls: int, action) -> None:
        """Run ``action()`` (e.g. :meth:`emergency_stop`) during the ``polls``-th next ``operationState`` poll."""
        self._scheduled.append([int(polls), action])

    def drop_connection(self) -> None:
        """Cut the network: every later call reports a network error; the controller stops the arm first,
        as it does on a disconnect."""
        self._abort("connection lost")
        self.reachable = False

    # ----- internals -------------------------------------------------------------------------------------
    def _ok(self, ec: dict) -> None:
        ec.clear()
        ec.update({"ec": EC_OK, "message": ""})

    def _fail(self, ec: dict, code: int, message: str) -> None:
        ec.clear()
        ec.update({"ec": code, "message": message})

    def _enter(self, name: str, ec: dict) -> bool:
        """Common checks of every call; False (with ``ec`` filled) when the call must not proceed."""
        self.calls.append(name)
        if not (self.reachable and self.connected):
            self._fail(ec, EC_NETWORK, "network error: no connection to the robot controller")
            return False
        if name in self._faults:
            code, message = self._faults.pop(name)
            self._fail(ec, code, message)
            return False
        self._ok(ec)
        return True

    def _abort(self, why: str) -> None:
        if self._running or self._active is not None:
            self.event_info.update(error=EC_ESTOP if "stop" in why else EC_NETWORK, remark=why, reachTarget=False)
        self._running, self._active = [], None
        self.robot.stop()

    def _start_next(self) -> bool:
        while self._running:
            cmd = self._running.pop(0)
            try:
                if isinstance(cmd, MoveAbsJCommand):
                    q = np.asarray(cmd.target.joints)
                    if q.shape != (6,) or not sr3.within_limits(q):
                        raise ValueError("joint target outside the soft limits")
                    frac = cmd.jointSpeed if cmd.jointSpeed > 0 else joint_speed_fraction(self._speed(cmd) / 1000)
                    self._active = self.robot.joint_path(q, speed_fraction=frac)
                else:
                    T_flange = np.asarray(cmd.target.pos).reshape(4, 4)
                    self._active = self.robot.linear_path(T_flange @ self.robot.T_flange_tcp, self._speed(cmd) / 1000)
                self._cursor = 0
                return True
            except ValueError as exc:
                self.event_info.update(error=EC_UNREACHABLE, remark=f"target unreachable: {exc}", reachTarget=False)
                self._running = []
                return False
        return False

    def _speed(self, cmd) -> float:
        return cmd.speed if cmd.speed > 0 else self.default_speed

    def _advance(self) -> None:
        steps = int(round(POLL_SIM_SECONDS / self.robot.time_step))
        while steps > 0 and (self._active is not None or self._running):
            if self._active is None and not self._start_next():
                return
            n = min(steps, len(self._active) - self._cursor)
            self.robot.follow(self._active[self._cursor : self._cursor + n], settle=False)
            self._cursor += n
            steps -= n
            if self._cursor >= len(self._active):
                self.robot.follow(self._active[-1:], settle=True, strict=False)
                self._active = None
                if not self._running:
                    self.event_info.update(reachTarget=True, error=0)

    def _motion_allowed(self, ec: dict) -> bool:
        if self.power in (PowerState.estop, PowerState.gstop):
            self._fail(ec, EC_ESTOP, f"robot is in {self.power.name}: reset the safety stop first")
            return False
        if self.power != PowerState.on:
            self._fail(ec, EC_NOT_POWERED, "robot power is off")
            return False
        if self.motion_mode != MotionControlMode.NrtCommandMode:
            self._fail(ec, EC_WRONG_MODE, "motion control mode is not NrtCommandMode")
            return False
        return True


CONTROLLERS: dict[str, SimController] = {}


def serve(ip: str, robot: SimSR3 | None = None, **kw) -> SimController:
    """Make a simulated controller answer at ``ip`` (with ``robot``, or a private SR3 on a table plane)."""
    if robot is None:
        import pybullet as p

        robot = SimSR3()
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=robot.client)
        p.createMultiBody(0, plane, physicsClientId=robot.client)
    CONTROLLERS[ip] = SimController(robot, **kw)
    return CONTROLLERS[ip]


class xMateRobot:  # noqa: N801 — the SDK's class name
    """The SDK's class for six-axis cobots (xMateSR3 among them); the constructor connects."""

    def __init__(self, remoteIP: str = "", localIP: str = "") -> None:  # noqa: N803
        self._ip = remoteIP
        if remoteIP not in CONTROLLERS:
            serve(remoteIP)
        self._c = CONTROLLERS[remoteIP]
        if not self._c.reachable:
            raise NetworkException(f"failed to connect to robot controller {remoteIP}")
        self._c.connected = True

    # connection
    def connectToRobot(self, ec) -> None:
        self._c.calls.append("connectToRobot")
        if not self._c.reachable:
            self._c._fail(ec, EC_NETWORK, f"failed to connect to robot controller {self._ip}")
            return
        self._c.connected = True
        self._c._ok(ec)

    def disconnectFromRobot(self, ec) -> None:
        if self._c._enter("disconnectFromRobot", ec):
            self._c._abort("disconnect")
            self._c.connected = False

    def sdkVersion(self) -> str:
        return SDK_VERSION

    def robotInfo(self, ec) -> RobotInfo:
        self._c._enter("robotInfo", ec)
        return RobotInfo()

    # modes and power
    def setOperateMode(self, mode, ec) -> None:
        if self._c._enter("setOperateMode", ec):
            self._c.operate_mode = OperateMode(int(mode))

    def operateMode(self, ec) -> OperateMode:
        return self._c.operate_mode if self._c._enter("operateMode", ec) else OperateMode.unknown

    def setPowerState(self, on: bool, ec) -> None:
        if not self._c._enter("setPowerState", ec):
            return
        if self._c.power in (PowerState.estop, PowerState.gstop):
            self._c._fail(ec, EC_ESTOP, f"cannot change power in {self._c.power.name}: call recoverState first")
            return
        if on and self._c.operate_mode != OperateMode.automatic:
            self._c._fail(ec, EC_WRONG_MODE, "power on needs automatic operate mode on this robot")
            return
        if not on:
            self._c._abort("power off")
        self._c.power = PowerState.on if on else PowerState.off

    def powerState(self, ec) -> PowerState:
        return self._c.power if self._c._enter("powerState", ec) else PowerState.unknown

    def recoverState(self, item: int, ec) -> None:
        if self._c._enter("recoverState", ec) and self._c.power in (PowerState.estop, PowerState.gstop):
            self._c.power = PowerState.off

    def clearServoAlarm(self, ec) -> None:
        self._c._enter("clearServoAlarm", ec)

    def setMotionControlMode(self, mode, ec) -> None:
        if self._c._enter("setMotionControlMode", ec):
            self._c.motion_mode = MotionControlMode(int(mode))

    def setDefaultSpeed(self, speed: float, ec) -> None:
        if self._c._enter("setDefaultSpeed", ec):
            if not 5 <= speed <= 4000:
                self._c._fail(ec, EC_BAD_ARGUMENT, f"default speed {speed} mm/s outside 5–4000")
                return
            self._c.default_speed = float(speed)

    def setDefaultZone(self, zone: float, ec) -> None:
        if self._c._enter("setDefaultZone", ec):
            if not 0 <= zone <= 200:
                self._c._fail(ec, EC_BAD_ARGUMENT, f"default zone {zone} mm outside 0–200")
                return
            self._c.default_zone = float(zone)

    def setToolset(self, tool, wobj, ec) -> None:
        # The simulator only knows the flange tool and the base work object.
        if self._c._enter("setToolset", ec) and (tool, wobj) != ("tool0", "wobj0"):
            self._c._fail(ec, EC_BAD_ARGUMENT, f"unknown toolset {tool!r}/{wobj!r} (the simulator has tool0/wobj0)")

    # motion
    def moveReset(self, ec) -> None:
        if self._c._enter("moveReset", ec):
            self._c.queue = []
            self._c._abort("reset")

    def moveAppend(self, cmds, cmdID: PyString, ec) -> None:  # noqa: N803
        if not self._c._enter("moveAppend", ec):
            return
        cmds = list(cmds) if isinstance(cmds, list | tuple) else [cmds]
        if not 1 <= len(cmds) <= 100 or len({type(c) for c in cmds}) != 1:
            self._c._fail(ec, EC_BAD_ARGUMENT, "moveAppend takes 1–100 commands of one type")
            return
        if not self._c._motion_allowed(ec):
            return
        self._c.queue.extend(cmds)
        cmdID._value = f"cmd{len(self._c.calls)}"
        self._c.event_info.update(cmdID=cmdID._value)

    def moveStart(self, ec) -> None:
        if not self._c._enter("moveStart", ec) or not self._c._motion_allowed(ec):
            return
        self._c._running.extend(self._c.queue)
        self._c.queue = []
        self._c.event_info.update(reachTarget=False, error=0, remark="")

    def stop(self, ec) -> None:
        if self._c._enter("stop", ec):
            self._c._abort("stop")

    def operationState(self, ec) -> OperationState:
        for item in list(self._c._scheduled):
            item[0] -= 1
            if item[0] <= 0:
                self._c._scheduled.remove(item)
                item[1]()
        if not self._c._enter("operationState", ec):
            return OperationState.unknown
        self._c._advance()
        busy = self._c._active is not None or self._c._running
        return OperationState.moving if busy else OperationState.idle

    def queryEventInfo(self, event, ec) -> dict:
        self._c._enter("queryEventInfo", ec)
        return dict(self._c.event_info)

    # state
    def jointPos(self, ec) -> list[float]:
        self._c._enter("jointPos", ec)
        return self._c.robot.joint_positions().tolist()

    def posture(self, ct, ec) -> list[float]:
        self._c._enter("posture", ec)
        T = sr3.forward_kinematics(self._c.robot.joint_positions())
        return [*T[:3, 3], *Rotation.from_matrix(T[:3, :3]).as_euler("xyz")]

    def cartPosture(self, ct, ec) -> CartesianPosition:
        self._c._enter("cartPosture", ec)
        return CartesianPosition(sr3.forward_kinematics(self._c.robot.joint_positions()).reshape(-1).tolist())

    def model(self) -> _Model:
        return _Model(self._c)

    # IO
    def setDO(self, board: int, port: int, state: bool, ec) -> None:
        if not self._c._enter("setDO", ec):
            return
        self._c.digital_out[(board, port)] = bool(state)
        if (board, port) == self._c.do_gripper:
            gripper = self._c.robot.gripper
            gripper.close() if state else gripper.open()

    def getDO(self, board: int, port: int, ec) -> bool:
        self._c._enter("getDO", ec)
        return self._c.digital_out.get((board, port), False)

    def getDI(self, board: int, port: int, ec) -> bool:
        self._c._enter("getDI", ec)
        return (board, port) == self._c.di_held and self._c.robot.held_body() is not None

    def setxPanelVout(self, opt: int, ec) -> None:
        self._c._enter("setxPanelVout", ec)

    def setxPanelRS485(self, opt: int, enable: bool, ec) -> None:
        if self._c._enter("setxPanelRS485", ec):
            self._c.rs485_enabled = bool(enable)

    def XPRWModbusRTUReg(self, slave, func, reg, dtype, num, data, crc_reverse, ec) -> None:  # noqa: N802
        if not self._c._enter("XPRWModbusRTUReg", ec):
            return
        if not self._c.rs485_enabled:
            self._c._fail(ec, EC_WRONG_MODE, "xPanel RS485 is not enabled (setxPanelRS485)")
            return
        dev = self._c.xpanel_device
        try:
            if func in (0x03, 0x04):
                data[:] = dev.read(reg, num)
            elif func in (0x06, 0x10):
                dev.write(reg, list(data)[: max(num, 1)])
            else:
                raise ValueError(f"function 0x{func:02x} not supported")
        except ValueError as exc:
            self._c._fail(ec, EC_BAD_ARGUMENT, f"modbus: {exc}")
