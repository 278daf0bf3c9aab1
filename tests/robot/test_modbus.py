import math

import pytest

from pipeline.robot import modbus
from pipeline.robot.grippers import DHGripper, DigitalIOGripper
from pipeline.robot.protocols import Gripper, GripperError


class Jaws:
    """A stand-in actuator: closing stops at ``obstacle`` m when something is between the fingers."""

    max_width = 0.12

    def __init__(self, obstacle=None):
        self.obstacle, self._w = obstacle, 0.12

    def move_to(self, width, speed=None, force=None):
        self._w = max(width, self.obstacle) if self.obstacle is not None and width < self._w else width

    def close(self, force=None):
        self.move_to(0.0)

    def width(self):
        return self._w

    def object_held(self):
        return self.obstacle is not None and abs(self._w - self.obstacle) < 1e-9


def test_crc16_matches_the_modbus_reference_frame():
    # The canonical example: read 10 holding registers from slave 1 → "01 03 00 00 00 0A C5 CD".
    assert modbus.frame(1, bytes.fromhex("030000000A")) == bytes.fromhex("01030000000AC5CD")
    assert modbus.check_frame(bytes.fromhex("01030000000AC5CD")) == bytes.fromhex("01030000000A")
    with pytest.raises(GripperError, match="CRC"):
        modbus.check_frame(bytes.fromhex("01030000000AC5CE"))


def test_client_and_simulated_port_speak_byte_exact_rtu():
    dev = modbus.DHRegisterDevice(Jaws())
    port = modbus.SimulatedRTUPort(dev, slave=1)
    bus = modbus.ModbusRTUClient(port, slave=1)
    bus.write(modbus.REG_INIT, [1])
    assert port.requests[-1] == modbus.frame(1, bytes.fromhex("0601000001"))
    assert bus.read(modbus.REG_INIT_STATE, 3) == [1, modbus.GRIP_REACHED, 1000]
    bus.write(modbus.REG_FORCE, [30, 40, 500])  # function 0x10: force, speed, position in one frame
    assert port.requests[-1][1] == 0x10
    assert bus.read(modbus.REG_CURRENT_POSITION) == [500]


def test_modbus_errors_are_clear():
    port = modbus.SimulatedRTUPort(modbus.DHRegisterDevice(Jaws()), slave=1)
    with pytest.raises(GripperError, match="exception 2 \\(illegal data address\\)"):
        modbus.ModbusRTUClient(port, 1).read(0x0300)
    with pytest.raises(GripperError, match="exception 3 \\(illegal data value\\)"):
        modbus.ModbusRTUClient(port, 1).write(modbus.REG_FORCE, [5])
    with pytest.raises(GripperError, match="no answer from modbus slave 7"):
        modbus.ModbusRTUClient(port, 7).read(modbus.REG_INIT_STATE)


@pytest.mark.parametrize("open_value", [1000, 0])
def test_dh_gripper_reports_width_and_caught_objects(open_value):
    jaws = Jaws(obstacle=0.045)
    bus = modbus.ModbusRTUClient(modbus.SimulatedRTUPort(modbus.DHRegisterDevice(jaws, open_value=open_value)))
    gripper = DHGripper(bus, open_value=open_value, poll_interval=0.0)
    assert isinstance(gripper, Gripper)
    gripper.open()
    assert gripper.width() == pytest.approx(0.12)
    result = gripper.close(force=30.0)
    assert result.object_detected and result.stalled
    assert result.width == pytest.approx(0.045, abs=0.12 / 1000)
    assert gripper.object_held()
    gripper.open(0.08)
    assert gripper.width() == pytest.approx(0.08, abs=0.12 / 1000)
    assert not gripper.object_held()


def test_dh_gripper_closing_on_nothing():
    gripper = DHGripper(modbus.DHRegisterDevice(Jaws()), poll_interval=0.0)
    result = gripper.close()
    assert not result.object_detected and result.width == pytest.approx(0.0)


class IO:
    def __init__(self):
        self.do, self.di = {}, {}

    def set_do(self, board, port, state):
        self.do[(board, port)] = state

    def get_di(self, board, port):
        return self.di.get((board, port), False)


def test_digital_io_gripper():
    io = IO()
    with_sensor = DigitalIOGripper(io, close_port=(0, 3), held_port=(0, 4), settle_s=0.0)
    io.di[(0, 4)] = True
    assert with_sensor.close().object_detected and io.do[(0, 3)] is True
    with_sensor.open()
    assert io.do[(0, 3)] is False
    blind = DigitalIOGripper(io, close_port=(0, 3), settle_s=0.0)
    assert math.isnan(blind.width())
    assert blind.close().object_detected  # without a sensor a closed gripper is assumed to hold


def test_dh_gripper_over_a_real_serial_line():
    """pyserial on one end of a pseudo-terminal, a simulated DH gripper answering on the other."""
    import os
    import select
    import threading

    pytest.importorskip("serial")
    master, slave_fd = os.openpty()
    port_name = os.ttyname(slave_fd)
    device = modbus.SimulatedRTUPort(modbus.DHRegisterDevice(Jaws(obstacle=0.03)), slave=2)
    stop = threading.Event()

    def serve():
        buf = b""
        while not stop.is_set():
            if not select.select([master], [], [], 0.05)[0]:
                continue
            buf += os.read(master, 256)
            # A request is complete when its length (known from the function code) has arrived.
            need = 8 if len(buf) < 7 or buf[1] != 0x10 else 9 + buf[6]
            if len(buf) >= need:
                device.write(buf[:need])
                buf = buf[need:]
                os.write(master, device.read(256))

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        port = modbus.open_serial_port(port_name, timeout=0.5)
        gripper = DHGripper(modbus.ModbusRTUClient(port, slave=2), poll_interval=0.0)
        result = gripper.close()
        assert result.object_detected
        assert result.width == pytest.approx(0.03, abs=0.12 / 1000)
        port.close()
    finally:
        stop.set()
        thread.join(1.0)
        os.close(master)
        os.close(slave_fd)
