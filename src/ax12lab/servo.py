"""``AX12(bus, id)``: one servo in SI units.

Positions in rad (0 .. 5.236 rad = 300 deg, count 512 ~ the centre), speeds
in rad/s (positive = counter-clockwise, the direction in which the position
count grows), load and torque as fractions of full scale, volts, deg C.

As a context manager the handle disables the torque when the block ends,
normally or by an exception::

    with Bus.open("/dev/ttyUSB0") as bus, AX12(bus, 1) as servo:
        servo.torque_enable = True
        servo.goal_position = 2.6      # rad
        print(servo.present_position)  # rad
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

from ax12lab.bus import Bus
from ax12lab.protocol.control_table import POSITION_MAX_COUNT, RAD_PER_COUNT, register

#: Highest position, rad (300 deg).
POSITION_RANGE_RAD = POSITION_MAX_COUNT * RAD_PER_COUNT


@dataclass(frozen=True)
class ServoState:
    """What a single block READ of addresses 36..43 returns, in SI.

    Attributes
    ----------
    position : float
        Present position, rad.
    speed : float
        Present speed, rad/s (signed).
    load : float
        Present load, fraction of full scale (signed, -1..1).
    voltage : float
        Supply voltage, V.
    temperature : float
        Internal temperature, deg C.
    """

    position: float
    speed: float
    load: float
    voltage: float
    temperature: float


class AX12:
    """One AX-12 on a :class:`~ax12lab.bus.Bus`, in SI units.

    Parameters
    ----------
    bus : Bus
        The bus it is on.
    id : int
        Its id, 0..253.
    """

    def __init__(self, bus: Bus, id: int) -> None:
        if isinstance(id, bool) or not isinstance(id, int) or not 0 <= id <= 253:
            raise ValueError(f"servo id must be 0..253, got {id!r}")
        self.bus = bus
        self.id = id

    def __repr__(self) -> str:
        return f"AX12(id={self.id}, bus={self.bus!r})"

    # ------------------------------------------------------------ generic
    def get(self, name: str) -> float | int:
        """Read register ``name`` and convert it to SI (see the control table)."""
        r = register(name)
        return r.to_si(self.bus.read(self.id, r))

    def set(self, name: str, value: float) -> None:
        """Convert SI ``value`` to raw and write it to register ``name``."""
        r = register(name)
        self.bus.write(self.id, r, r.from_si(value))

    # ----------------------------------------------------------- identity
    def ping(self) -> int | None:
        """The model number (12), or None at Status Return Level 0."""
        return self.bus.ping(self.id)

    @property
    def model_number(self) -> int:
        """Model number (12 for an AX-12)."""
        return self.bus.read(self.id, "model_number")

    @property
    def firmware_version(self) -> int:
        """Firmware version."""
        return self.bus.read(self.id, "firmware_version")

    # ----------------------------------------------------------- position
    @property
    def goal_position(self) -> float:
        """Goal position, rad (0 .. 5.236)."""
        return float(self.get("goal_position"))

    @goal_position.setter
    def goal_position(self, rad: float) -> None:
        self.set("goal_position", rad)

    @property
    def present_position(self) -> float:
        """Measured position, rad."""
        return float(self.get("present_position"))

    def move(self, position_rad: float, speed_rad_s: float | None = None) -> None:
        """Set goal position (and optionally moving speed) in one WRITE.

        Parameters
        ----------
        position_rad : float
            Goal position, rad.
        speed_rad_s : float, optional
            Speed limit, rad/s (> 0); None keeps the current one.
        """
        pos = register("goal_position").from_si(position_rad)
        if speed_rad_s is None:
            self.bus.write(self.id, "goal_position", pos)
            return
        if speed_rad_s <= 0:
            raise ValueError(
                f"speed_rad_s must be > 0 rad/s in joint mode, got {speed_rad_s!r} "
                "(0 would mean 'no limit' to the servo; pass None to keep the current one)"
            )
        speed = register("moving_speed").from_si(speed_rad_s)
        self.bus.write_block(self.id, {"goal_position": pos, "moving_speed": max(1, speed)})

    # -------------------------------------------------------------- speed
    @property
    def moving_speed(self) -> float:
        """Moving Speed, rad/s.

        Joint mode: the speed limit of a move (0 = no limit: as fast as the
        servo can). Wheel mode: the commanded speed, negative = clockwise.
        """
        return float(self.get("moving_speed"))

    @moving_speed.setter
    def moving_speed(self, rad_s: float) -> None:
        self.set("moving_speed", rad_s)

    @property
    def present_speed(self) -> float:
        """Estimated speed, rad/s (signed)."""
        return float(self.get("present_speed"))

    # ---------------------------------------------------------- telemetry
    @property
    def present_load(self) -> float:
        """Estimated load, fraction of full scale (-1..1, negative = clockwise)."""
        return float(self.get("present_load"))

    @property
    def present_voltage(self) -> float:
        """Supply voltage, V."""
        return float(self.get("present_voltage"))

    @property
    def present_temperature(self) -> float:
        """Internal temperature, deg C."""
        return float(self.get("present_temperature"))

    @property
    def moving(self) -> bool:
        """True while moving towards the goal."""
        return bool(self.bus.read(self.id, "moving"))

    def state(self) -> ServoState:
        """Position, speed, load, voltage and temperature in one READ."""
        raw = self.bus.read_block(self.id, "present_position", "present_temperature")
        return ServoState(
            position=register("present_position").to_si(raw["present_position"]),
            speed=register("present_speed").to_si(raw["present_speed"]),
            load=register("present_load").to_si(raw["present_load"]),
            voltage=register("present_voltage").to_si(raw["present_voltage"]),
            temperature=register("present_temperature").to_si(raw["present_temperature"]),
        )

    # ------------------------------------------------------ torque & LED
    @property
    def torque_enable(self) -> bool:
        """True while the motor is driven."""
        return bool(self.bus.read(self.id, "torque_enable"))

    @torque_enable.setter
    def torque_enable(self, on: bool) -> None:
        self.bus.write(self.id, "torque_enable", int(bool(on)))

    @property
    def led(self) -> bool:
        """The LED."""
        return bool(self.bus.read(self.id, "led"))

    @led.setter
    def led(self, on: bool) -> None:
        self.bus.write(self.id, "led", int(bool(on)))

    @property
    def torque_limit(self) -> float:
        """Torque limit, fraction of full torque (0..1)."""
        return float(self.get("torque_limit"))

    @torque_limit.setter
    def torque_limit(self, fraction: float) -> None:
        self.set("torque_limit", fraction)

    @property
    def max_torque(self) -> float:
        """Max Torque (EEPROM; loaded into torque_limit at power on), fraction (0..1)."""
        return float(self.get("max_torque"))

    @max_torque.setter
    def max_torque(self, fraction: float) -> None:
        self.set("max_torque", fraction)

    @property
    def punch(self) -> float:
        """Punch (minimum drive), fraction of full scale."""
        return float(self.get("punch"))

    @punch.setter
    def punch(self, fraction: float) -> None:
        self.set("punch", fraction)

    # --------------------------------------------------------- compliance
    @property
    def compliance_margin(self) -> tuple[float, float]:
        """(CW, CCW) compliance margin, rad: the error band with no drive."""
        raw = self.bus.read_block(self.id, "cw_compliance_margin", "ccw_compliance_margin")
        r = register("cw_compliance_margin")
        return (r.to_si(raw["cw_compliance_margin"]), r.to_si(raw["ccw_compliance_margin"]))

    @compliance_margin.setter
    def compliance_margin(self, rad: float | tuple[float, float]) -> None:
        cw, ccw = (rad, rad) if isinstance(rad, int | float) else rad
        r = register("cw_compliance_margin")
        self.bus.write_block(
            self.id,
            {"cw_compliance_margin": r.from_si(cw), "ccw_compliance_margin": r.from_si(ccw)},
        )

    @property
    def compliance_slope(self) -> tuple[float, float]:
        """(CW, CCW) compliance slope, rad: the error at which drive is full.

        The servo acts in 7 steps (2, 4, 8, ..., 128 counts); in-between
        values behave as the step below.
        """
        raw = self.bus.read_block(self.id, "cw_compliance_slope", "ccw_compliance_slope")
        r = register("cw_compliance_slope")
        return (r.to_si(raw["cw_compliance_slope"]), r.to_si(raw["ccw_compliance_slope"]))

    @compliance_slope.setter
    def compliance_slope(self, rad: float | tuple[float, float]) -> None:
        cw, ccw = (rad, rad) if isinstance(rad, int | float) else rad
        r = register("cw_compliance_slope")
        self.bus.write_block(
            self.id,
            {"cw_compliance_slope": r.from_si(cw), "ccw_compliance_slope": r.from_si(ccw)},
        )

    # -------------------------------------------------------------- modes
    @property
    def angle_limits(self) -> tuple[float, float]:
        """(CW, CCW) angle limits, rad; (0, 0) means wheel mode."""
        raw = self.bus.read_block(self.id, "cw_angle_limit", "ccw_angle_limit")
        r = register("cw_angle_limit")
        return (r.to_si(raw["cw_angle_limit"]), r.to_si(raw["ccw_angle_limit"]))

    @property
    def mode(self) -> str:
        """``"wheel"`` when both angle limits are 0, else ``"joint"``."""
        raw = self.bus.read_block(self.id, "cw_angle_limit", "ccw_angle_limit")
        return "wheel" if raw["cw_angle_limit"] == raw["ccw_angle_limit"] == 0 else "joint"

    def set_joint_mode(self, cw_limit_rad: float = 0.0, ccw_limit_rad: float | None = None) -> None:
        """Joint mode between two angle limits, rad (default the full 0..300 deg).

        The limits live in EEPROM: the write takes a few ms.
        """
        ccw = POSITION_RANGE_RAD if ccw_limit_rad is None else ccw_limit_rad
        r = register("cw_angle_limit")
        lo, hi = r.from_si(cw_limit_rad), r.from_si(ccw)
        if lo >= hi:
            raise ValueError(
                f"the CW limit ({cw_limit_rad:g} rad) must be below the CCW limit ({ccw:g} rad)"
            )
        self.bus.write_block(self.id, {"cw_angle_limit": lo, "ccw_angle_limit": hi})

    def set_wheel_mode(self, speed_rad_s: float = 0.0) -> None:
        """Wheel mode (endless turn): both angle limits 0, then ``moving_speed``.

        Parameters
        ----------
        speed_rad_s : float
            Initial speed, rad/s (negative = clockwise); 0 stops.
        """
        raw_speed = register("moving_speed").from_si(speed_rad_s)
        self.bus.write_block(self.id, {"cw_angle_limit": 0, "ccw_angle_limit": 0})
        self.bus.write(self.id, "moving_speed", raw_speed)

    # ---------------------------------------------------- context manager
    def __enter__(self) -> AX12:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        try:
            self.torque_enable = False
        except (OSError, ValueError) as err:
            if exc_type is None:
                raise
            # Do not hide the exception that ended the block.
            warnings.warn(f"could not disable the torque of servo {self.id}: {err}", stacklevel=2)
