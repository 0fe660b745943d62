"""The paper's experiments on a real servo, through the Dynamixel bus.

Real hardware has no camera here and no voltage register, so each experiment
is recorded by polling Present Position over the bus, and the constant
voltage of Fig. 3 is made the one way Protocol 1.0 allows: wheel mode, where
Moving Speed sets the PWM duty (raw / 1023 of the supply, the supply read
from Present Voltage). Everything runs the same against ``ax12lab sim
serve`` (a pty), which is how it is tested.

Safety: the servo's angle limits are read first and restored at the end,
the wheel-mode run stops early before the potentiometer's dead zone, and the
torque is switched off at the end, on an error and on Ctrl-C.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ax12lab.experiments.reproduce import (
    PAPER_STEP_TARGET_RAD,
    TRACK_OFFSET_RAD,
    draw_figures,
    model_summary,
    track_all,
)
from ax12lab.model import PAPER_KD, PAPER_KP, PAPER_STEP_VOLTAGE, ServoParams
from ax12lab.recording import write_recording

HW_STEPS = (
    "connect",
    "8 V step (wheel mode): record",
    "8 V step: identify A, B",
    "10 deg step: record",
    "10 deg step: identify kp, kd",
    "tracking: internal",
    "tracking: feedforward",
    "tracking: preview",
    "figures",
)

#: Where the wheel-mode run starts and the latest angle it may reach, rad.
WHEEL_START_RAD = math.radians(30.0)
WHEEL_STOP_RAD = math.radians(270.0)
#: The closed-loop step on hardware: 140 -> 150 deg (away from the range ends).
STEP_FROM_RAD = math.radians(140.0)


def _poll(bus: Any, servo_id: int, res: float, t0: float, until: float, stop_rad: float | None):
    """Read Present Position as fast as the bus allows until ``until`` (clock time).

    Returns lists of sample times (the midpoint of request and reply, s from
    ``t0``), angles (rad) and round-trip times (s).
    """
    from ax12lab.errors import BusTimeout, CorruptReply

    clock = bus.link.clock
    t: list[float] = []
    q: list[float] = []
    rt: list[float] = []
    while clock.now() < until:
        t_req = clock.now()
        try:
            raw = bus.read(servo_id, "present_position")
        except (BusTimeout, CorruptReply):
            continue  # a lost sample; the recording goes on with the next one
        t_rep = clock.now()
        t.append(0.5 * (t_req + t_rep) - t0)
        q.append(raw * res)
        rt.append(t_rep - t_req)
        if stop_rad is not None and q[-1] >= stop_rad:
            break
    return t, q, rt


def _record_step(
    bus: Any,
    servo_id: int,
    res: float,
    command: Callable[[], None],
    duration_s: float,
    stop_rad: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """50 ms at rest, then ``command()`` at t = 0, then ``duration_s`` of Present Position.

    Returns times (s, t = 0 when the command was sent) and angles (rad).
    Samples after the command whose round trip took far longer than usual
    (the host stalled) are dropped: when they were taken is not known to better than that
    round trip, and a sample at an unknown time is worse than none.
    """
    clock = bus.link.clock
    pre_t0 = clock.now()
    t_pre, q_pre, rt_pre = _poll(bus, servo_id, res, pre_t0, pre_t0 + 0.05, None)
    t0 = clock.now()
    command()
    t, q, rt = _poll(bus, servo_id, res, t0, t0 + duration_s, stop_rad)
    trips = np.asarray(rt)
    keep = trips <= 2.0 * np.median(rt_pre + rt) + 0.5e-3
    # Frames at rest keep whatever their timing: the servo does not move there.
    times = np.concatenate([np.asarray(t_pre) - (t0 - pre_t0), np.asarray(t)[keep]])
    angles = np.concatenate([np.asarray(q_pre), np.asarray(q)[keep]])
    return times, angles


def _settle(bus: Any, servo_id: int, goal_raw: int, seconds: float) -> None:
    bus.write(servo_id, "goal_position", goal_raw)
    clock = bus.link.clock
    clock.sleep_until(clock.now() + seconds)


def reproduce_hardware(
    port: str,
    out_dir: str | Path,
    *,
    baudrate: int = 1_000_000,
    servo_id: int = 1,
    params: ServoParams | None = None,
    duration_s: float = 3.0,
    plots: bool = True,
    progress: Callable[[str], None] = lambda _: None,
) -> dict[str, Any]:
    """Run the paper's experiments on the servo ``servo_id`` behind ``port``.

    Parameters
    ----------
    port : str
        Serial device (``/dev/ttyUSB0``), a pty from ``ax12lab sim serve``,
        or a pyserial URL.
    out_dir : str or Path
        Folder for recordings and figures.
    baudrate : int
        Bus speed, bit/s.
    servo_id : int
        The servo.
    params : ServoParams, optional
        Starting values for what is not identified here (supply, resolution);
        default the paper's.
    duration_s : float
        Length of each tracking run, s.
    plots : bool
        Draw the figures.
    progress : callable
        Called with each name of :data:`HW_STEPS` once done.

    Returns
    -------
    dict
        The same layout as :func:`ax12lab.experiments.reproduce.reproduce_sim`.
    """
    from ax12lab.bus import Bus
    from ax12lab.control.channels import BusChannel
    from ax12lab.identify import identify_pd, identify_step
    from ax12lab.servo import AX12

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = params or ServoParams.paper()
    res = base.position_resolution_rad
    results: dict[str, Any] = {"source": f"hardware on {port}, servo {servo_id}", "files": {}}

    # Retries: a command lost to noise is sent again (WRITEs here are idempotent).
    with Bus.open(port, baudrate=baudrate, retries=2) as bus, AX12(bus, servo_id) as servo:
        model = bus.ping(servo_id)
        supply = servo.present_voltage
        cw_limit = bus.read(servo_id, "cw_angle_limit")
        ccw_limit = bus.read(servo_id, "ccw_angle_limit")
        results["servo"] = {"id": servo_id, "model": model, "supply_v": supply}
        base = base.replace(supply_v=supply)
        progress(HW_STEPS[0])

        # Fig. 3: a constant PWM duty in wheel mode, from rest.
        _settle(bus, servo_id, round(WHEEL_START_RAD / res), 1.0)
        duty = min(1023, round(PAPER_STEP_VOLTAGE / supply * 1023))
        voltage = duty / 1023 * supply
        try:
            bus.write_block(servo_id, {"cw_angle_limit": 0, "ccw_angle_limit": 0})
            t, q = _record_step(
                bus,
                servo_id,
                res,
                lambda: bus.write(servo_id, "moving_speed", duty),
                0.6,
                WHEEL_STOP_RAD,
            )
        finally:
            bus.write(servo_id, "moving_speed", 0)
            bus.write_block(servo_id, {"cw_angle_limit": cw_limit, "ccw_angle_limit": ccw_limit})
        write_recording(
            out / "step.csv",
            {"t": t, "q": q},
            {"experiment": "wheel-mode step", "duty_raw": duty, "voltage_applied_v": voltage},
        )
        results["files"]["step_recording"] = "step.csv"
        progress(HW_STEPS[1])
        step = identify_step(t, voltage=voltage, q=q)
        results["step"] = step.to_dict()
        identified = step.to_params(base.replace(kp=PAPER_KP, kd=PAPER_KD))
        progress(HW_STEPS[2])

        # Fig. 4: a 10 deg step of the goal, 140 -> 150 deg.
        target = STEP_FROM_RAD + PAPER_STEP_TARGET_RAD
        _settle(bus, servo_id, round(STEP_FROM_RAD / res), 1.0)
        goal_raw = round(target / res)
        t, q = _record_step(
            bus, servo_id, res, lambda: bus.write(servo_id, "goal_position", goal_raw), 0.5
        )
        write_recording(
            out / "position_step.csv",
            {"t": t, "q": q},
            {"experiment": "position step", "target_rad": goal_raw * res},
        )
        results["files"]["position_step_recording"] = "position_step.csv"
        progress(HW_STEPS[3])
        pd = identify_pd(t, q, target=goal_raw * res, params=identified)
        results["pd"] = pd.to_dict()
        identified = pd.to_params()
        identified.save(out / "identified_params.json")
        results["identified"] = identified.to_dict()
        results["files"]["identified_params"] = "identified_params.json"
        results["model"] = model_summary(identified)
        progress(HW_STEPS[4])

        # Fig. 6 over the bus itself (a Zigbee dongle works with `ax12lab track`).
        def channel() -> BusChannel:
            _settle(bus, servo_id, round(TRACK_OFFSET_RAD / res), 0.5)
            return BusChannel(bus, servo_id, identified)

        runs = track_all(
            channel,
            identified,
            out,
            results,
            duration_s=duration_s,
            progress=lambda name: progress(f"tracking: {name}"),
        )

    if plots:
        draw_figures(
            step,
            pd,
            runs,
            out,
            results,
            titles=(
                "Fig. 3: wheel-mode step (polled over the bus)",
                "Fig. 4: 10 deg closed-loop step (140 -> 150 deg)",
                "Fig. 6: 5 Hz, 5 deg sine over the bus",
            ),
        )
    progress(HW_STEPS[-1])
    return results
