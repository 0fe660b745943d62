"""The AX-12A control table: addresses, defaults, validation and SI conversions."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ax12lab.model import ServoParams
from ax12lab.protocol.control_table import (
    CONTROL_TABLE,
    CONTROL_TABLE_SIZE,
    decode_block,
    default_table,
    register,
    registers_in,
)

# (name, address, size, access, default) from the facts file / e-manual
EXPECTED = [
    ("model_number", 0, 2, "R", 12),
    ("firmware_version", 2, 1, "R", None),
    ("id", 3, 1, "RW", 1),
    ("baud_rate", 4, 1, "RW", 1),
    ("return_delay_time", 5, 1, "RW", 250),
    ("cw_angle_limit", 6, 2, "RW", 0),
    ("ccw_angle_limit", 8, 2, "RW", 1023),
    ("temperature_limit", 11, 1, "RW", 70),
    ("min_voltage_limit", 12, 1, "RW", 60),
    ("max_voltage_limit", 13, 1, "RW", 140),
    ("max_torque", 14, 2, "RW", 1023),
    ("status_return_level", 16, 1, "RW", 2),
    ("alarm_led", 17, 1, "RW", 36),
    ("shutdown", 18, 1, "RW", 36),
    ("torque_enable", 24, 1, "RW", 0),
    ("led", 25, 1, "RW", 0),
    ("cw_compliance_margin", 26, 1, "RW", 1),
    ("ccw_compliance_margin", 27, 1, "RW", 1),
    ("cw_compliance_slope", 28, 1, "RW", 32),
    ("ccw_compliance_slope", 29, 1, "RW", 32),
    ("goal_position", 30, 2, "RW", None),
    ("moving_speed", 32, 2, "RW", None),
    ("torque_limit", 34, 2, "RW", None),
    ("present_position", 36, 2, "R", None),
    ("present_speed", 38, 2, "R", None),
    ("present_load", 40, 2, "R", None),
    ("present_voltage", 42, 1, "R", None),
    ("present_temperature", 43, 1, "R", None),
    ("registered", 44, 1, "R", 0),
    ("moving", 46, 1, "R", 0),
    ("lock", 47, 1, "RW", 0),
    ("punch", 48, 2, "RW", 32),
]


def test_table_matches_the_facts_file():
    got = [(r.name, r.address, r.size, r.access, r.default) for r in CONTROL_TABLE]
    assert got == EXPECTED
    assert CONTROL_TABLE_SIZE == 50
    for r in CONTROL_TABLE:
        assert r.area == ("EEPROM" if r.address < 24 else "RAM")


def test_registers_do_not_overlap():
    used: set[int] = set()
    for r in CONTROL_TABLE:
        assert used.isdisjoint(r.addresses), r.name
        used |= set(r.addresses)
    assert set(range(50)) - used == {10, 19, 20, 21, 22, 23, 45}


def test_default_table_bytes():
    t = default_table()
    assert len(t) == CONTROL_TABLE_SIZE
    assert t[0:2] == bytes([12, 0])
    assert t[3] == 1 and t[4] == 1 and t[5] == 250
    assert t[8:10] == bytes([0xFF, 0x03])
    assert t[16] == 2 and t[17] == 36 and t[18] == 36
    assert t[48:50] == bytes([32, 0])
    values = decode_block(0, bytes(t))
    assert values["torque_limit"] == values["max_torque"] == 1023
    assert values["firmware_version"] == 24


def test_lookup_by_name_address_and_tolerant_spelling():
    assert register("goal_position").address == 30
    assert register(30).name == "goal_position"
    assert register("Goal Position") is register("goal-position") is register("30")


def test_unknown_name_lists_close_names():
    with pytest.raises(ValueError, match="did you mean goal_position"):
        register("goal_postion")
    with pytest.raises(ValueError, match="position"):
        register("position")


def test_high_byte_address_is_explained():
    with pytest.raises(ValueError, match="high byte of goal_position"):
        register(31)
    with pytest.raises(ValueError, match="no AX-12 register at address 10"):
        register(10)


def test_validate_rejects_read_only_and_out_of_range():
    with pytest.raises(ValueError, match=r"present_position \(address 36\) is read-only"):
        register("present_position").validate(100)
    with pytest.raises(
        ValueError, match=r"goal_position = 1024 is out of range: allowed 0\.\.1023"
    ):
        register("goal_position").validate(1024)
    with pytest.raises(ValueError, match=r"status_return_level = 3 .* 0\.\.2"):
        register("status_return_level").validate(3)
    with pytest.raises(ValueError, match="integer"):
        register("goal_position").validate(1.5)
    assert register("present_position").validate(100, for_write=False) == 100
    assert register("goal_position").validate(512.0) == 512


def test_encode_decode_little_endian():
    r = register("goal_position")
    assert r.encode(0x1FF) == b"\xff\x01"
    assert r.decode(b"\xff\x01") == 0x1FF
    with pytest.raises(ValueError):
        r.decode(b"\x01")


def test_position_scale_is_the_models():
    p = ServoParams.paper()
    r = register("goal_position")
    assert r.to_si(1023) == pytest.approx(p.position_range_rad)
    assert r.to_si(1) == pytest.approx(p.position_resolution_rad)
    assert math.degrees(r.to_si(1)) == pytest.approx(0.2933, abs=1e-4)
    assert r.from_si(math.radians(150.2)) == 512
    assert r.from_si(math.radians(0.1)) == 0
    with pytest.raises(ValueError, match=r"goal_position = .* rad is out of range"):
        r.from_si(math.radians(301))


def test_speed_direction_bit():
    r = register("present_speed")
    unit = 0.111 * 2 * math.pi / 60
    assert r.to_si(100) == pytest.approx(100 * unit)
    assert r.to_si(1024 + 100) == pytest.approx(-100 * unit)
    assert r.from_si(-100 * unit) == 1124
    assert register("moving_speed").from_si(0.0) == 0
    with pytest.raises(ValueError, match="out of range"):
        register("moving_speed").from_si(1100 * unit)


def test_load_voltage_temperature_delay_baud():
    assert register("present_load").to_si(1024 + 1023) == pytest.approx(-1.0)
    assert register("present_load").to_si(512) == pytest.approx(512 / 1023)
    assert register("present_voltage").to_si(121) == pytest.approx(12.1)
    assert register("present_temperature").to_si(32) == 32.0
    assert register("return_delay_time").to_si(250) == pytest.approx(500e-6)
    assert register("baud_rate").to_si(1) == 1_000_000
    assert register("baud_rate").from_si(57_600) == 34
    assert register("baud_rate").to_si(34) == pytest.approx(57_142.857, rel=1e-6)
    assert register("max_torque").from_si(0.5) == 512


@given(st.sampled_from(CONTROL_TABLE), st.data())
def test_si_round_trip_for_every_raw_value(reg, data):
    raw = data.draw(st.integers(reg.minimum, reg.maximum))
    if reg.kind in ("speed", "load") and raw == 0x400:
        raw = 0  # "minus zero" maps to zero
    if reg.kind == "baud" and raw > 40:
        return  # low baud values are too close together for a float round trip to be unique
    assert reg.from_si(reg.to_si(raw)) == raw


def test_registers_in_block():
    names = [r.name for r in registers_in(30, 6)]
    assert names == ["goal_position", "moving_speed", "torque_limit"]
    assert [r.name for r in registers_in(36, 8)][-1] == "present_temperature"
    assert decode_block(36, bytes([0x00, 0x02, 0x05, 0x04])) == {
        "present_position": 512,
        "present_speed": 0x405,
    }
