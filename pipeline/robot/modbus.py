"""Modbus-RTU for grippers: CRC-16/MODBUS framing, a register client over any serial-like port, and the
DH-Robotics-style two-finger register map (as a simulated device, for tests and rehearsals).

A *register bus* is anything with ``read(register, count) -> list[int]`` and ``write(register, values)``:
:class:`ModbusRTUClient` (USB-RS485 adapter, via pyserial or any object with ``write(bytes)`` and
``read(n) -> bytes``), :class:`pipeline.robot.xcore.XPanelModbus` (the SR3's flange RS485), or
:class:`DHRegisterDevice` itself.

DH-style map (as DH-Robotics publish it for their grippers), 16-bit holding registers:

=======  ==================================================================
0x0100   initialise: write 1 (or 0xA5 for a full calibration)
0x0101   force, 20–100 % of the maximum
0x0102   speed, 1–100 %
0x0103   target position, 0–1000 per-mille of the stroke
0x0200   initialisation state (0 not, 1 done, 2 in progress)
0x0201   grip state (0 moving, 1 reached, 2 object caught, 3 object dropped)
0x0202   current position, per-mille
=======  ==================================================================

Public drivers disagree on whether 1000 means open or closed; ``open_value`` says which (check it on the
hardware with a slow move first).
"""

from __future__ import annotations

import struct

from pipeline.robot.gripper_geometry import WHEELTEC_120
from pipeline.robot.protocols import GripperError

REG_INIT = 0x0100
REG_FORCE = 0x0101
REG_SPEED = 0x0102
REG_POSITION = 0x0103
REG_INIT_STATE = 0x0200
REG_GRIP_STATE = 0x0201
REG_CURRENT_POSITION = 0x0202
GRIP_MOVING, GRIP_REACHED, GRIP_CAUGHT, GRIP_DROPPED = 0, 1, 2, 3

READ_HOLDING, READ_INPUT, WRITE_SINGLE, WRITE_MULTIPLE = 0x03, 0x04, 0x06, 0x10
EXCEPTION_NAMES = {1: "illegal function", 2: "illegal data address", 3: "illegal data value", 4: "device failure"}


def crc16_modbus(data: bytes) -> int:
    """CRC-16/MODBUS (poly 0xA001 reflected, init 0xFFFF); sent little-endian after the frame."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def frame(slave: int, pdu: bytes) -> bytes:
    """An RTU frame: slave id, PDU (function + data), CRC (low byte first)."""
    body = bytes([slave & 0xFF]) + pdu
    return body + struct.pack("<H", crc16_modbus(body))


def check_frame(raw: bytes) -> bytes:
    """The slave id + PDU of a received frame; :class:`GripperError` on a short frame or a bad CRC."""
    if len(raw) < 4:
        raise GripperError(f"modbus frame too short ({len(raw)} bytes): {raw.hex()}")
    body, (crc,) = raw[:-2], struct.unpack("<H", raw[-2:])
    if crc16_modbus(body) != crc:
        raise GripperError(f"modbus CRC mismatch in {raw.hex()} (line noise, wrong baud rate or two masters?)")
    return body


class ModbusRTUClient:
    """Register bus over a serial port; functions 0x03, 0x06 and 0x10.

    Args:
        port: an open ``serial.Serial`` (see :func:`open_serial_port`) or anything with ``write(bytes)``
            and ``read(n) -> bytes`` that returns fewer bytes on timeout.
        slave: the device's slave id.
    """

    def __init__(self, port, slave: int = 1) -> None:
        self.port, self.slave = port, int(slave)

    def _transact(self, pdu: bytes, reply_len: int) -> bytes:
        """Send ``pdu``; return the reply PDU, which is ``reply_len`` bytes (function code included)."""
        reset = getattr(self.port, "reset_input_buffer", None)
        if reset is not None:
            reset()
        self.port.write(frame(self.slave, pdu))
        head = self.port.read(2)
        if len(head) < 2:
            raise GripperError(f"no answer from modbus slave {self.slave} (check power, wiring, baud rate, slave id)")
        if head[1] & 0x80:
            rest = self.port.read(3)
            body = check_frame(head + rest)
            code = body[2]
            raise GripperError(f"modbus slave {self.slave} refused function 0x{pdu[0]:02x}: exception {code} "
                               f"({EXCEPTION_NAMES.get(code, 'unknown')})")
        rest = self.port.read(reply_len - 1 + 2)
        body = check_frame(head + rest)
        if body[0] != self.slave or body[1] != pdu[0]:
            raise GripperError(f"modbus reply from slave {body[0]} function 0x{body[1]:02x} does not match the "
                               f"request to slave {self.slave} function 0x{pdu[0]:02x}")
        return body[1:]

    def read(self, register: int, count: int = 1) -> list[int]:
        reply = self._transact(struct.pack(">BHH", READ_HOLDING, register, count), 2 + 2 * count)
        if reply[1] != 2 * count:
            raise GripperError(f"modbus read of {count} registers at 0x{register:04x} returned {reply[1]} bytes")
        return list(struct.unpack(f">{count}H", reply[2:]))

    def write(self, register: int, values: list[int]) -> None:
        values = [int(v) & 0xFFFF for v in values]
        if len(values) == 1:
            self._transact(struct.pack(">BHH", WRITE_SINGLE, register, values[0]), 5)
        else:
            pdu = struct.pack(f">BHHB{len(values)}H", WRITE_MULTIPLE, register, len(values), 2 * len(values), *values)
            self._transact(pdu, 5)


def open_serial_port(device: str, baudrate: int = 115200, timeout: float = 0.2):
    """An 8N1 ``serial.Serial`` on ``device`` (e.g. ``/dev/ttyUSB0``); needs the ``robot`` extra (pyserial)."""
    try:
        import serial
    except ImportError as exc:
        raise ImportError("a serial Modbus gripper needs pyserial: pip install 'membank[robot]' (or pyserial)") from exc
    try:
        return serial.Serial(device, baudrate=baudrate, bytesize=8, parity="N", stopbits=1, timeout=timeout)
    except serial.SerialException as exc:
        raise GripperError(f"cannot open serial port {device}: {exc}") from exc


class DHRegisterDevice:
    """The DH-style gripper's register map, answering for an actuator (e.g. the simulated gripper).

    The actuator needs ``max_width``, ``move_to(width, force=…)``, ``close(force)``, ``width()`` and
    ``object_held()``. Moves complete within the write (the simulation is synchronous).
    """

    def __init__(self, actuator, open_value: int = 1000, max_force: float = WHEELTEC_120.max_force) -> None:
        self.actuator = actuator
        self.open_value = open_value
        self.max_force = max_force
        self.regs = {REG_INIT: 0, REG_FORCE: 50, REG_SPEED: 50, REG_POSITION: open_value,
                     REG_INIT_STATE: 0, REG_GRIP_STATE: GRIP_REACHED, REG_CURRENT_POSITION: open_value}

    def _to_width(self, value: int) -> float:
        frac = value / 1000.0 if self.open_value == 1000 else 1.0 - value / 1000.0
        return frac * self.actuator.max_width

    def _to_value(self, width: float) -> int:
        frac = min(max(width / self.actuator.max_width, 0.0), 1.0)
        return int(round(1000 * (frac if self.open_value == 1000 else 1.0 - frac)))

    def read(self, register: int, count: int = 1) -> list[int]:
        out = []
        for r in range(register, register + count):
            if r not in self.regs:
                raise ValueError(f"illegal data address 0x{r:04x}")
            if r == REG_CURRENT_POSITION:
                self.regs[r] = self._to_value(self.actuator.width())
            out.append(self.regs[r])
        return out

    def write(self, register: int, values: list[int]) -> None:
        for r, v in zip(range(register, register + len(values)), values, strict=True):
            if r not in (REG_INIT, REG_FORCE, REG_SPEED, REG_POSITION):
                raise ValueError(f"illegal data address 0x{r:04x} (read-only or unknown)")
            if r == REG_FORCE and not 20 <= v <= 100 or r == REG_SPEED and not 1 <= v <= 100:
                raise ValueError(f"illegal data value {v} for register 0x{r:04x}")
            if r == REG_POSITION and not 0 <= v <= 1000:
                raise ValueError(f"illegal data value {v} for the position register (0–1000)")
            self.regs[r] = int(v)
            if r == REG_INIT and v in (1, 0xA5):
                self.actuator.move_to(self.actuator.max_width)
                self.regs[REG_INIT_STATE] = 1
            elif r == REG_POSITION:
                self._move(int(v))

    def _move(self, value: int) -> None:
        if self.regs[REG_INIT_STATE] != 1:
            raise ValueError("illegal data value: the gripper is not initialised (write 1 to 0x0100)")
        target = self._to_width(value)
        force = self.regs[REG_FORCE] / 100.0 * self.max_force
        if target < self.actuator.width():
            if target <= 1e-4:
                self.actuator.close(force)
            else:
                self.actuator.move_to(target, force=force)
            caught = self.actuator.object_held() and self.actuator.width() > target + 0.002
            self.regs[REG_GRIP_STATE] = GRIP_CAUGHT if caught else GRIP_REACHED
        else:
            self.actuator.move_to(target, force=force)
            self.regs[REG_GRIP_STATE] = GRIP_REACHED


class SimulatedRTUPort:
    """A serial port with a Modbus-RTU slave behind it (a register device): feed it request frames with
    ``write``, read the reply with ``read`` — byte-exact, CRC and exception replies included."""

    def __init__(self, device: DHRegisterDevice, slave: int = 1) -> None:
        self.device, self.slave = device, slave
        self._out = b""
        self.requests: list[bytes] = []

    def reset_input_buffer(self) -> None:
        self._out = b""

    def write(self, raw: bytes) -> int:
        self.requests.append(bytes(raw))
        try:
            body = check_frame(bytes(raw))
        except GripperError:
            return len(raw)  # a real slave ignores a corrupt frame: the master times out
        if body[0] != self.slave:
            return len(raw)
        func = body[1]
        try:
            if func in (READ_HOLDING, READ_INPUT):
                reg, count = struct.unpack(">HH", body[2:6])
                vals = self.device.read(reg, count)
                pdu = struct.pack(f">BB{count}H", func, 2 * count, *vals)
            elif func == WRITE_SINGLE:
                reg, value = struct.unpack(">HH", body[2:6])
                self.device.write(reg, [value])
                pdu = body[1:6]
            elif func == WRITE_MULTIPLE:
                reg, count, _ = struct.unpack(">HHB", body[2:7])
                self.device.write(reg, list(struct.unpack(f">{count}H", body[7 : 7 + 2 * count])))
                pdu = struct.pack(">BHH", func, reg, count)
            else:
                pdu = bytes([func | 0x80, 1])
        except ValueError as exc:
            pdu = bytes([func | 0x80, 2 if "address" in str(exc) else 3])
        self._out += frame(self.slave, pdu)
        return len(raw)

    def read(self, n: int) -> bytes:
        out, self._out = self._out[:n], self._out[n:]
        return out
