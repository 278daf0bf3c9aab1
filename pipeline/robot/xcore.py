"""The real Rokae SR3 through the xCore SDK's Python binding (``xCoreSDK_python`` v0.7.x), behind the
:class:`~pipeline.robot.protocols.Robot` protocol.

The binding is not on PyPI: it comes from the GitHub releases of RokaeRobot/xCoreSDK-Python and is
imported lazily (:func:`import_sdk`). :mod:`pipeline.robot.xcore_sim` has the same API surface and runs the
simulated SR3, so everything here can be rehearsed without an arm (``membank robot rehearse``).

Conversions at this edge only: our 4×4 poses ↔ the SDK's ``[x, y, z, rx, ry, rz]`` (m, rad,
R = Rz·Ry·Rx, i.e. scipy's extrinsic ``'xyz'``; checked against the controller's own matrix on connect),
m/s ↔ mm/s, and the TCP (fingertips) ↔ the flange: the adapter selects ``tool0``/``wobj0`` and sends
flange poses ``T_base_flange = T_base_tcp · T_flange_tcp⁻¹``.

Safety defaults: TCP speed 0.1 m/s, never above ``max_speed`` (0.25 m/s); every Cartesian target must
lie in the workspace box and every joint target in the SR3's limits, checked before a command is sent;
``dry_run=True`` sends only queries and logs every command that would change the robot's state.
Errors: a non-zero ``ec['ec']`` becomes :class:`RobotError` (or :class:`MotionError`); an e-stop or guard
stop :class:`SafetyStopError`; an unreachable controller :class:`RobotConnectionError` — each after a
best-effort stop.
"""

from __future__ import annotations

import importlib
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.robot import sr3
from pipeline.robot.execute import Workspace
from pipeline.robot.protocols import (
    MotionError,
    RobotConnectionError,
    RobotError,
    SafetyStopError,
    UnreachableError,
)

log = logging.getLogger("pipeline.robot.xcore")

SDK_MODULE = "xCoreSDK_python"
INSTALL_HINT = (
    "the Rokae xCore SDK Python binding (xCoreSDK_python, v0.7.x) is not installed; it is not on PyPI. "
    "Download xCoreSDK-Python-<version>-linux-x86_64.tar.gz from the releases of "
    "https://github.com/RokaeRobot/xCoreSDK-Python, unpack it, and put the folder holding "
    "xCoreSDK_python*.so on PYTHONPATH (or pass its path as sdk_path / --sdk-path). "
    "To rehearse without an arm, use the simulated controller (--controller sim)."
)
# Calls that change the robot's state: not sent in a dry run.
COMMANDS = frozenset({
    "setOperateMode", "setPowerState", "setMotionControlMode", "setDefaultSpeed", "setDefaultZone", "setToolset",
    "moveReset", "moveAppend", "moveStart", "stop", "setDO", "setxPanelVout", "setxPanelRS485", "recoverState",
    "clearServoAlarm",
})


def import_sdk(sdk_path: str | Path | None = None):
    """The ``xCoreSDK_python`` module (optionally from the folder ``sdk_path``); ImportError with a hint."""
    if sdk_path is not None:
        folder = str(Path(sdk_path).expanduser())
        if folder not in sys.path:
            sys.path.insert(0, folder)
    try:
        return importlib.import_module(SDK_MODULE)
    except ImportError as exc:
        raise ImportError(INSTALL_HINT) from exc


def pose_to_xyzrpy(T: np.ndarray) -> list[float]:
    """``(4, 4)`` → ``[x, y, z, rx, ry, rz]`` with R = Rz(rz)·Ry(ry)·Rx(rx) (m, rad)."""
    T = np.asarray(T, dtype=np.float64)
    return [*T[:3, 3].tolist(), *Rotation.from_matrix(T[:3, :3]).as_euler("xyz").tolist()]


def xyzrpy_to_pose(v) -> np.ndarray:
    """Inverse of :func:`pose_to_xyzrpy`."""
    v = np.asarray(list(v), dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", v[3:6]).as_matrix()
    T[:3, 3] = v[:3]
    return T


@dataclass
class CommandRecord:
    """One SDK call the adapter made (or, in a dry run, would have made)."""

    name: str
    args: tuple
    sent: bool
    time: float = field(default_factory=time.monotonic)

    def __str__(self) -> str:
        shown = ", ".join(_describe(a) for a in self.args)
        return f"{'' if self.sent else '[dry-run] '}{self.name}({shown})"


def _describe(a) -> str:
    if isinstance(a, float):
        return f"{a:.4f}"
    if isinstance(a, list | tuple):
        return "[" + ", ".join(_describe(x) for x in a) + "]"
    target = getattr(a, "target", None)
    if target is not None:
        values = getattr(target, "joints", None) or [*getattr(target, "trans", []), *getattr(target, "rpy", [])]
        return f"{type(a).__name__}({_describe(list(values))}, speed={a.speed:g} mm/s, zone={a.zone:g} mm)"
    return repr(a) if not hasattr(a, "name") else str(a.name)


class XCoreRobot:
    """The SR3 over the xCore SDK (or its simulator).

    Args:
        ip: the controller's address.
        sdk: the SDK module (default: :func:`import_sdk`); pass :mod:`pipeline.robot.xcore_sim` to rehearse.
        speed: default TCP speed, m/s (clipped to ``max_speed``).
        zone_mm: blend radius of every move, mm (0 = stop exactly at each target).
        workspace: base-frame box every Cartesian TCP target must lie in.
        dry_run: send queries only; log every state-changing command instead of sending it.
        motion_timeout: seconds a single move may take before it is stopped and reported.
    """

    def __init__(self, ip: str, *, sdk=None, sdk_path: str | Path | None = None, local_ip: str = "",
                 speed: float = 0.10, max_speed: float = 0.25, zone_mm: float = 0.0,
                 workspace: Workspace | None = None, dry_run: bool = False, motion_timeout: float = 60.0,
                 poll_interval: float = 0.05) -> None:
        self.ip, self.local_ip = ip, local_ip
        self._sdk, self._sdk_path = sdk, sdk_path
        self.max_speed = float(max_speed)
        self.speed = min(float(speed), self.max_speed)
        self.zone_mm = float(zone_mm)
        self.workspace = workspace or Workspace()
        self.dry_run = dry_run
        self.motion_timeout, self.poll_interval = motion_timeout, poll_interval
        self.commands: list[CommandRecord] = []
        self._robot = None
        self._virtual_q: np.ndarray | None = None

    @property
    def sdk(self):
        if self._sdk is None:
            self._sdk = import_sdk(self._sdk_path)
        return self._sdk

    # ----- plumbing ----------------------------------------------------------------------------------------
    def _call(self, name: str, *args):
        """Call ``robot.name(*args, ec)``; raise on a non-zero ``ec``. Commands are skipped in a dry run."""
        if self._robot is None:
            raise RobotConnectionError(f"not connected to the SR3 at {self.ip}: call connect() first")
        sent = not (self.dry_run and name in COMMANDS)
        self.commands.append(CommandRecord(name, args, sent))
        if not sent:
            log.info("dry-run: %s", self.commands[-1])
            return None
        ec: dict = {}
        try:
            result = getattr(self._robot, name)(*args, ec)
        except Exception as exc:  # the binding raises its own exception types (network, argument, …)
            raise self._classify(name, -1, f"{type(exc).__name__}: {exc}") from exc
        code = int(ec.get("ec", 0) or 0)
        if code:
            raise self._classify(name, code, str(ec.get("message", "")))
        return result

    def _classify(self, name: str, code: int, message: str) -> RobotError:
        """Turn an error of call ``name`` into our exception after probing the controller; stops the arm."""
        where = f"SR3 at {self.ip}: {name} failed (ec {code}): {message}"
        probe: dict = {}
        try:
            power = self._robot.powerState(probe)
        except Exception:  # noqa: BLE001 — any failure of the probe means the link is gone
            probe = {"ec": -1}
        if int(probe.get("ec", 0) or 0):
            return RobotConnectionError(f"lost the connection to the {where}")
        self.halt()
        if int(power) in (int(self.sdk.PowerState.estop), int(self.sdk.PowerState.gstop)):
            return SafetyStopError(f"{where} — the robot is in {getattr(power, 'name', power)}; release the stop "
                                   "and recover it on the pendant before reconnecting")
        if name.startswith("move") or name in ("operationState", "queryEventInfo"):
            return MotionError(f"{where}; the robot was stopped")
        return RobotError(where)

    def halt(self) -> None:
        """Best-effort stop and queue reset that never raises (used on every error path)."""
        if self._robot is None or self.dry_run:
            return
        for name in ("stop", "moveReset"):
            ec: dict = {}
            try:
                getattr(self._robot, name)(ec)
                self.commands.append(CommandRecord(name, (), True))
            except Exception:  # noqa: BLE001
                log.warning("could not send %s to the SR3 at %s", name, self.ip)

    # ----- connection --------------------------------------------------------------------------------------
    def connect(self) -> None:
        """Connect, then automatic mode, power on, NRT command mode, speed/zone defaults, tool0/wobj0."""
        sdk = self.sdk
        try:
            self._robot = sdk.xMateRobot(self.ip, self.local_ip) if self.local_ip else sdk.xMateRobot(self.ip)
        except Exception as exc:
            raise RobotConnectionError(f"cannot connect to the SR3 controller at {self.ip}: {exc} (check the "
                                       "network, the controller version ≥ 3.2.1 and that the SDK is authorised)"
                                       ) from exc
        info = self._call("robotInfo")
        kind = str(getattr(info, "type", ""))
        if kind and "SR3" not in kind:
            log.warning("controller at %s reports robot type %r, not an SR3: limits and reach may differ", self.ip,
                        kind)
        power = self._call("powerState")
        if int(power) in (int(sdk.PowerState.estop), int(sdk.PowerState.gstop)):
            raise SafetyStopError(f"SR3 at {self.ip} is in {getattr(power, 'name', power)}: release the stop first")
        self._call("setOperateMode", sdk.OperateMode.automatic)
        self._call("setPowerState", True)
        self._call("setMotionControlMode", sdk.MotionControlMode.NrtCommandMode)
        self._call("setDefaultSpeed", max(5.0, self.speed * 1000.0))
        self._call("setDefaultZone", self.zone_mm)
        self._call("setToolset", "tool0", "wobj0")
        self._check_pose_convention()
        self._virtual_q = self._read_joints()

    def _check_pose_convention(self) -> None:
        ct = self.sdk.CoordinateType.flangeInBase
        xyzrpy = self._call("posture", ct)
        matrix = np.asarray(list(self._call("cartPosture", ct).pos), dtype=np.float64).reshape(4, 4)
        if not np.allclose(xyzrpy_to_pose(xyzrpy), matrix, atol=1e-4):
            raise RobotError(f"SR3 at {self.ip}: posture() and cartPosture().pos disagree — the Euler convention "
                             "is not R = Rz·Ry·Rx on this controller; refusing to send Cartesian moves")

    def disconnect(self) -> None:
        if self._robot is None:
            return
        try:
            self.stop()
            self._call("disconnectFromRobot")
        finally:
            self._robot = None

    # ----- state -------------------------------------------------------------------------------------------
    def _read_joints(self) -> np.ndarray:
        return np.asarray(list(self._call("jointPos")), dtype=np.float64)[:6]

    def joint_positions(self) -> np.ndarray:
        # In a dry run the arm does not move: report where the commands so far would have put it.
        return self._virtual_q.copy() if self.dry_run and self._virtual_q is not None else self._read_joints()

    def tcp_pose(self) -> np.ndarray:
        if self.dry_run and self._virtual_q is not None:
            return sr3.forward_kinematics(self._virtual_q) @ sr3.T_FLANGE_TCP
        pos = self._call("cartPosture", self.sdk.CoordinateType.flangeInBase).pos
        return np.asarray(list(pos), dtype=np.float64).reshape(4, 4) @ sr3.T_FLANGE_TCP

    def state(self) -> dict[str, str]:
        """Power, operate mode and operation state, by name."""
        out = {}
        for key, name in (("power", "powerState"), ("mode", "operateMode"), ("operation", "operationState")):
            value = self._call(name)
            out[key] = getattr(value, "name", str(value))
        return out

    def inverse_kinematics(self, T_base_tcp: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray | None:
        """IK on the SR3 model (never moves the arm); the controller re-solves Cartesian moves itself."""
        seed = self.joint_positions() if seed is None else seed
        return sr3.inverse_kinematics(sr3.flange_pose_for_tcp(T_base_tcp), seed)

    def plan_linear(self, T_base_tcp: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray:
        """Joint waypoints of a straight TCP line on the SR3 model (raises UnreachableError); never moves."""
        return sr3.line_waypoints(self.joint_positions() if seed is None else seed, T_base_tcp)

    # ----- motion ------------------------------------------------------------------------------------------
    def _speed_mm(self, speed: float | None) -> float:
        v = self.speed if speed is None else min(float(speed), self.max_speed)
        return max(5.0, v * 1000.0)

    def home(self) -> None:
        self.move_joints(sr3.HOME_Q)

    def move_joints(self, q: np.ndarray, speed: float | None = None) -> None:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (6,) or not sr3.within_limits(q):
            raise UnreachableError(f"joint target {np.round(q, 4).tolist()} is outside the SR3 limits; not sent")
        why = self.workspace.violation((sr3.forward_kinematics(q) @ sr3.T_FLANGE_TCP)[:3, 3])
        if why:
            raise UnreachableError(f"joint target puts the TCP outside the workspace ({why}); not sent")
        cmd = self.sdk.MoveAbsJCommand(q.tolist(), self._speed_mm(speed), self.zone_mm)
        self._run(cmd)
        if self.dry_run:
            self._virtual_q = q.copy()
        else:
            self._check_arrival(q)

    def move_linear(self, T_base_tcp: np.ndarray, speed: float | None = None) -> None:
        T = np.asarray(T_base_tcp, dtype=np.float64)
        why = self.workspace.violation(T[:3, 3])
        if why:
            raise UnreachableError(f"Cartesian target {np.round(T[:3, 3], 3).tolist()}: {why}; not sent")
        q_end = self.inverse_kinematics(T)
        if q_end is None:
            raise UnreachableError(f"Cartesian target {np.round(T[:3, 3], 3).tolist()} is out of the SR3's reach")
        # MoveLCommand takes the [x, y, z, rx, ry, rz] list itself (as well as a CartesianPosition).
        target = pose_to_xyzrpy(sr3.flange_pose_for_tcp(T))
        self._run(self.sdk.MoveLCommand(target, self._speed_mm(speed), self.zone_mm))
        if self.dry_run:
            self._virtual_q = q_end
        else:
            reached = self.tcp_pose()
            if np.linalg.norm(reached[:3, 3] - T[:3, 3]) > 2e-3:
                self.halt()
                raise MotionError(f"SR3 stopped {np.linalg.norm(reached[:3, 3] - T[:3, 3]) * 1000:.1f} mm short of "
                                  f"{np.round(T[:3, 3], 3).tolist()}")

    def _run(self, cmd) -> None:
        self._call("moveReset")
        self._call("moveAppend", [cmd], self.sdk.PyString())
        self._call("moveStart")
        if not self.dry_run:
            self.wait_idle()

    def wait_idle(self, timeout: float | None = None) -> None:
        """Poll ``operationState`` until idle; then check the move's event info and the power state."""
        sdk = self.sdk
        limit = self.motion_timeout if timeout is None else timeout
        deadline = time.monotonic() + limit
        while True:
            state = self._call("operationState")
            if int(state) == int(sdk.OperationState.idle):
                break
            if int(state) == int(sdk.OperationState.unknown):
                raise self._classify("operationState", -1, "operation state unknown")
            if time.monotonic() > deadline:
                self.halt()
                raise MotionError(f"SR3 at {self.ip}: move did not finish within {limit:.0f} s; stopped")
            time.sleep(self.poll_interval)
        info = self._call("queryEventInfo", sdk.Event.moveExecution)
        error = info.get("error", 0) if isinstance(info, dict) else 0
        if error:
            raise self._classify("moveExecution", int(error) if str(error).lstrip("-").isdigit() else -1,
                                 str(info.get("remark", "")))
        power = self._call("powerState")
        if int(power) != int(sdk.PowerState.on):
            raise self._classify("moveExecution", -1, f"power state is {getattr(power, 'name', power)}")

    def _check_arrival(self, q: np.ndarray) -> None:
        err = np.abs(self._read_joints() - q)
        if np.max(err) > 5e-3:
            self.halt()
            raise MotionError(f"SR3 stopped away from its joint target (error {np.round(err, 4).tolist()} rad)")

    def stop(self) -> None:
        if self._robot is not None:
            self._call("stop")
            self._call("moveReset")

    # ----- IO and the flange RS485 -------------------------------------------------------------------------
    def set_do(self, board: int, port: int, state: bool) -> None:
        self._call("setDO", board, port, bool(state))

    def get_di(self, board: int, port: int) -> bool:
        return bool(self._call("getDI", board, port))

    def enable_xpanel_rs485(self, volts: int = 24) -> None:
        """Power the flange connector (12 or 24 V) and enable its RS485 line."""
        self._call("setxPanelVout", {12: 2, 24: 3}[volts])
        self._call("setxPanelRS485", {12: 2, 24: 3}[volts], True)

    def xpanel_modbus(self, slave: int, function: int, register: int, values: list[int] | None = None,
                      count: int = 1) -> list[int]:
        """One Modbus-RTU register transaction over the flange RS485 (``XPRWModbusRTUReg``, uint16)."""
        data = self.sdk.PyTypeVectorInt()
        if values is not None:
            data.extend(int(v) for v in values)
            count = len(values)
        if self.dry_run:
            # Not even reads: a dry run has not powered the flange connector.
            self.commands.append(CommandRecord("XPRWModbusRTUReg", (slave, function, register, list(data)), False))
            log.info("dry-run: %s", self.commands[-1])
            return []
        self._call("XPRWModbusRTUReg", slave, function, register, "uint16", count, data, False)
        return [int(v) for v in data]


class XPanelModbus:
    """Register bus over the SR3 flange RS485 (for :class:`~pipeline.robot.grippers.DHGripper`)."""

    def __init__(self, robot: XCoreRobot, slave: int = 1, volts: int = 24) -> None:
        self.robot, self.slave = robot, slave
        robot.enable_xpanel_rs485(volts)

    # What a dry run reports, since it cannot talk to the gripper: initialised, object caught, half open —
    # so that the whole pick sequence (including the lift) is walked through and logged.
    DRY_RUN_REGISTERS = {0x0200: 1, 0x0201: 2, 0x0202: 500}

    def read(self, register: int, count: int = 1) -> list[int]:
        if self.robot.dry_run:
            self.robot.xpanel_modbus(self.slave, 0x03, register, count=count)
            return [self.DRY_RUN_REGISTERS.get(r, 0) for r in range(register, register + count)]
        return self.robot.xpanel_modbus(self.slave, 0x03, register, count=count)

    def write(self, register: int, values: list[int]) -> None:
        self.robot.xpanel_modbus(self.slave, 0x06 if len(values) == 1 else 0x10, register, values=values)
