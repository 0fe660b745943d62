"""``Bus`` and ``AX12`` against the in-process simulator (``sim:``), on simulated time."""

from __future__ import annotations

import time

import pytest

from ax12lab import AX12, Bus
from ax12lab.errors import BusTimeout
from ax12lab.protocol.packets import Instruction

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def bus():
    with Bus.open("sim:?ids=1,2") as b:
        yield b


def test_ping_scan_and_latency_from_link(bus):
    assert bus.latency_s == 0.0  # the sim link has no USB adapter
    assert bus.ping(1) == 12
    assert [(r.id, r.model) for r in bus.scan(range(5))] == [(1, 12), (2, 12)]


def test_timeout_runs_on_simulated_time(bus):
    clock = bus.link.clock
    t0, w0 = clock.now(), time.monotonic()
    with pytest.raises(BusTimeout) as info:
        bus.read(7, "present_position")
    assert info.value.id == 7 and info.value.instruction == Instruction.READ
    waited = clock.now() - t0
    assert waited == pytest.approx(info.value.timeout_s, abs=1e-4)
    assert time.monotonic() - w0 < 1.0


def test_status_return_levels_on_the_simulator(bus):
    clock = bus.link.clock
    bus.write(1, "status_return_level", 1)
    assert bus.status_return_level(1) == 1
    clock.sleep_until(clock.now() + 0.01)  # past the EEPROM write (the bus would wait for it)
    t0 = clock.now()
    bus.write(1, "led", 1)  # no reply at level 1: the bus must not wait a timeout
    assert clock.now() - t0 < bus.timeout_s(1, 8, 6) / 2
    assert bus.read(1, "led") == 1
    bus.write(1, "status_return_level", 0)
    assert bus.ping(1) is None
    bus.write(1, "status_return_level", 2)
    # The servo ignores the bus while it writes its EEPROM (~6 ms per byte); the
    # bus holds the next instruction back instead of losing it.
    assert bus.ping(1) == 12
    assert bus.stats.timeouts == 0


def test_servo_moves_in_si(bus):
    servo = AX12(bus, 1)
    with servo:
        servo.torque_enable = True
        servo.goal_position = 3.0
        bus.link.clock.sleep_until(bus.link.clock.now() + 1.0)
        assert servo.present_position == pytest.approx(3.0, abs=0.02)
    assert bus.read(1, "torque_enable") == 0
