"""Encoded instruction packets against the ROBOTIS e-manual's Protocol 1.0 examples."""

from __future__ import annotations

import pytest

from ax12lab.protocol.packets import (
    BROADCAST_ID,
    ErrorFlags,
    Instruction,
    InstructionPacket,
    StatusPacket,
    UnsupportedInstructionError,
    checksum,
    encode_action,
    encode_bulk_read,
    encode_factory_reset,
    encode_ping,
    encode_read,
    encode_reg_write,
    encode_status,
    encode_sync_write,
    encode_write,
)


def hx(text: str) -> bytes:
    return bytes.fromhex(text)


def test_ping_example():
    assert encode_ping(1) == hx("FF FF 01 02 01 FB")


def test_read_example():
    # e-manual: read the internal temperature (0x2B, 1 byte) of id 1
    assert encode_read(1, 0x2B, 1) == hx("FF FF 01 04 02 2B 01 CC")


def test_status_example():
    # e-manual: the reply to that READ, 32 degC
    assert encode_status(1, 0, b"\x20") == hx("FF FF 01 03 00 20 DB")


def test_broadcast_write_example():
    # e-manual: set the id of a lone servo to 1 via broadcast (WRITE at 0x03)
    assert encode_write(BROADCAST_ID, 0x03, b"\x01") == hx("FF FF FE 04 03 03 01 F6")


def test_action_and_factory_reset_examples():
    assert encode_action() == hx("FF FF FE 02 05 FA")
    assert encode_factory_reset(0) == hx("FF FF 00 02 06 F7")


def test_sync_write_example():
    # e-manual: four servos, goal position + moving speed (4 bytes at 0x1E)
    data = {
        0: hx("10 00 50 01"),
        1: hx("20 02 60 03"),
        2: hx("30 00 70 01"),
        3: hx("20 02 80 03"),
    }
    pkt = encode_sync_write(0x1E, 4, data)
    assert pkt == hx(
        "FF FF FE 18 83 1E 04 00 10 00 50 01 01 20 02 60 03 02 30 00 70 01 03 20 02 80 03 12"
    )
    assert pkt[3] == (4 + 1) * 4 + 4


def test_reg_write_and_dataclasses_agree():
    assert (
        encode_reg_write(1, 0x1E, b"\xf4\x01")
        == InstructionPacket(1, Instruction.REG_WRITE, b"\x1e\xf4\x01").encode()
    )
    assert (
        encode_status(7, ErrorFlags.OVERLOAD, b"\x01\x02")
        == StatusPacket(7, ErrorFlags.OVERLOAD, b"\x01\x02").encode()
    )


def test_checksum_is_inverted_low_byte():
    assert checksum(bytes((1, 2, 1))) == 0xFB
    assert checksum(bytes([0xFF] * 10)) == (~(0xFF * 10)) & 0xFF


@pytest.mark.parametrize(
    ("call", "fragment"),
    [
        (lambda: encode_ping(255), "id must be"),
        (lambda: encode_ping(-1), "id must be"),
        (lambda: encode_read(BROADCAST_ID, 0, 1), "id must be an integer 0..253"),
        (lambda: encode_read(1, 256, 1), "address"),
        (lambda: encode_read(1, 0, 0), "read length"),
        (lambda: encode_write(1, 30, b""), "1..252 bytes"),
        (lambda: encode_write(1, 30, [1, 2]), "must be bytes"),
        (lambda: encode_factory_reset(BROADCAST_ID), "id must be"),
        (lambda: encode_sync_write(30, 2, {}), "at least one"),
        (lambda: encode_sync_write(30, 2, {1: b"\x00"}), "exactly 2 bytes"),
        (lambda: encode_sync_write(30, 2, {254: b"\x00\x00"}), "sync_write id"),
        (lambda: encode_sync_write(30, 4, {i: bytes(4) for i in range(60)}), "split it"),
        (lambda: encode_status(1, 256), "error byte"),
        (lambda: InstructionPacket(1, 2, bytes(254)), "253 parameter"),
    ],
)
def test_bad_arguments_raise_value_error(call, fragment):
    with pytest.raises(ValueError, match=fragment):
        call()


def test_bulk_read_is_refused_by_name():
    assert Instruction.BULK_READ == 0x92
    with pytest.raises(UnsupportedInstructionError, match=r"per id|each servo"):
        encode_bulk_read({1: (36, 2)})


def test_error_flags_values_and_names():
    expected = {
        "INPUT_VOLTAGE": 0x01,
        "ANGLE_LIMIT": 0x02,
        "OVERHEATING": 0x04,
        "RANGE": 0x08,
        "CHECKSUM": 0x10,
        "OVERLOAD": 0x20,
        "INSTRUCTION": 0x40,
    }
    assert {f.name: f.value for f in ErrorFlags} == expected
    assert ErrorFlags(0x24).describe() == "OVERHEATING|OVERLOAD"
    assert ErrorFlags(0).describe() == "none"
    assert "BIT7" in ErrorFlags(0x80).describe()
