"""Real grippers behind the :class:`~pipeline.robot.protocols.Gripper` protocol.

- :class:`DHGripper`: a DH-Robotics-style Modbus-RTU gripper on any register bus (USB-RS485 via
  :class:`~pipeline.robot.modbus.ModbusRTUClient`, or the SR3 flange via
  :class:`~pipeline.robot.xcore.XPanelModbus`).
- :class:`DigitalIOGripper`: a pneumatic / IO-triggered gripper on the controller's digital outputs, with
  an optional "object present" digital input.

The paper's WHEELTEC gripper speaks an unpublished protocol; a DH-style register map is the common
alternative and the one implemented (DH-Robotics publish theirs for their AG/PGE grippers).
"""

from __future__ import annotations

import math
import time

from pipeline.robot import modbus
from pipeline.robot.gripper_geometry import WHEELTEC_120
from pipeline.robot.protocols import GripperError, GripResult


class DHGripper:
    """DH-style two-finger gripper over a register bus.

    Args:
        bus: ``read(register, count)`` / ``write(register, values)``.
        max_width: opening at full stroke, m.
        max_force: force at 100 %, N (to convert the ``force`` arguments).
        open_value: the position register value meaning fully open (1000 on most DH units; 0 on some).
        timeout: seconds to wait for a move to finish.
    """

    def __init__(self, bus, max_width: float = WHEELTEC_120.max_width, max_force: float = WHEELTEC_120.max_force,
                 open_value: int = 1000, force: float = 40.0, speed_pct: int = 50, timeout: float = 5.0,
                 poll_interval: float = 0.02) -> None:
        self.bus = bus
        self.max_width, self.max_force, self.open_value = max_width, max_force, open_value
        self.force, self.speed_pct = force, speed_pct
        self.timeout, self.poll_interval = timeout, poll_interval

    def _value(self, width: float) -> int:
        frac = min(max(width / self.max_width, 0.0), 1.0)
        return int(round(1000 * (frac if self.open_value == 1000 else 1.0 - frac)))

    def _width(self, value: int) -> float:
        frac = value / 1000.0 if self.open_value == 1000 else 1.0 - value / 1000.0
        return frac * self.max_width

    def _force_pct(self, force: float | None) -> int:
        return int(min(max(round(100 * (self.force if force is None else force) / self.max_force), 20), 100))

    def initialise(self) -> None:
        """Write the init register and wait until the gripper reports it is initialised."""
        self.bus.write(modbus.REG_INIT, [1])
        self._wait(modbus.REG_INIT_STATE, lambda s: s == 1, "initialisation")

    def _wait(self, register: int, done, what: str) -> int:
        deadline = time.monotonic() + self.timeout
        while True:
            (state,) = self.bus.read(register, 1)
            if done(state):
                return state
            if time.monotonic() > deadline:
                raise GripperError(f"gripper {what} did not finish within {self.timeout:.1f} s (state {state})")
            time.sleep(self.poll_interval)

    def _ensure_initialised(self) -> None:
        (state,) = self.bus.read(modbus.REG_INIT_STATE, 1)
        if state != 1:
            self.initialise()

    def move_to(self, width: float, speed: float | None = None, force: float | None = None) -> None:
        self._ensure_initialised()
        self.bus.write(modbus.REG_FORCE, [self._force_pct(force)])
        self.bus.write(modbus.REG_SPEED, [self.speed_pct])
        self.bus.write(modbus.REG_POSITION, [self._value(width)])
        self._wait(modbus.REG_GRIP_STATE, lambda s: s != modbus.GRIP_MOVING, "move")

    def open(self, width: float | None = None) -> None:
        self.move_to(self.max_width if width is None else width)

    def close(self, force: float | None = None) -> GripResult:
        self.move_to(0.0, force=force)
        (state,) = self.bus.read(modbus.REG_GRIP_STATE, 1)
        w = self.width()
        return GripResult(width=w, object_detected=state == modbus.GRIP_CAUGHT, stalled=state == modbus.GRIP_CAUGHT)

    def width(self) -> float:
        (value,) = self.bus.read(modbus.REG_CURRENT_POSITION, 1)
        return self._width(value)

    def object_held(self) -> bool:
        (state,) = self.bus.read(modbus.REG_GRIP_STATE, 1)
        return state == modbus.GRIP_CAUGHT

    def stop(self) -> None:
        (value,) = self.bus.read(modbus.REG_CURRENT_POSITION, 1)
        self.bus.write(modbus.REG_POSITION, [value])


class DigitalIOGripper:
    """A gripper switched by one digital output (on = close), optionally with an "object present" input.

    Args:
        io: has ``set_do(board, port, state)`` and ``get_di(board, port)``
            (:class:`~pipeline.robot.xcore.XCoreRobot` does).
        close_port: ``(board, port)`` of the output that closes the gripper.
        held_port: ``(board, port)`` of the sensor input, or None: then a closed gripper is *assumed* to hold
            its object (an IO gripper cannot tell), and ``width`` is NaN.
        settle_s: seconds the jaws need to finish moving.
    """

    def __init__(self, io, close_port: tuple[int, int] = (0, 0), held_port: tuple[int, int] | None = None,
                 max_width: float = WHEELTEC_120.max_width, settle_s: float = 0.5) -> None:
        self.io, self.close_port, self.held_port = io, close_port, held_port
        self.max_width, self.settle_s = max_width, settle_s
        self._closed = False

    def _set(self, closed: bool) -> None:
        self.io.set_do(*self.close_port, closed)
        self._closed = closed
        time.sleep(self.settle_s)

    def open(self, width: float | None = None) -> None:
        self._set(False)

    def move_to(self, width: float, speed: float | None = None, force: float | None = None) -> None:
        # Two states only: anything narrower than half the stroke means closed.
        self._set(width < self.max_width / 2)

    def close(self, force: float | None = None) -> GripResult:
        self._set(True)
        held = self.object_held()
        return GripResult(width=math.nan, object_detected=held, stalled=held)

    def width(self) -> float:
        return math.nan

    def object_held(self) -> bool:
        # Without a sensor, or in a dry run (the sensor cannot see a grasp that was not made), a closed
        # gripper is taken to hold its object.
        if self.held_port is None or getattr(self.io, "dry_run", False):
            return self._closed
        return bool(self.io.get_di(*self.held_port))

    def stop(self) -> None:
        """An IO gripper cannot stop mid-stroke; nothing to do."""
