"""Simulator speed: servo-ticks per second of ``ServoPlant`` against scipy's lsim.

One servo-tick is 1 ms of one servo (one internal controller step). The peer
is ``scipy.signal.lsim`` simulating the same linear closed loop (goal ->
position, no quantisation) over the same horizon at 1 kHz, measured in the
same run. Each figure is the best of several repetitions (the machine is
noisy; the best is the least disturbed).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from scipy import signal

from ax12lab.model import ServoParams, internal_loop_tf
from ax12lab.sim.plant import ServoPlant


def _best(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _plant_run(params: ServoParams, n: int, ticks: int, quantize: bool) -> float:
    def go() -> None:
        plant = ServoPlant(params, n, quantize=quantize, q0=math.radians(100.0))
        plant.goal[:] = math.radians(110.0)
        plant.step(ticks)

    go()  # compile / warm caches
    return _best(go, 3)


def run(args: Any) -> list[dict[str, Any]]:
    params = ServoParams.paper()
    horizon_s = 10.0 if args.quick else 100.0
    ticks = round(horizon_s * params.control_rate_hz)
    rows: list[dict[str, Any]] = []

    num, den = internal_loop_tf(params)
    sys_ = signal.lti(num, den)
    t = np.arange(ticks + 1) / params.control_rate_hz
    u = np.full_like(t, math.radians(10.0))

    def lsim() -> None:
        signal.lsim(sys_, u, t)

    lsim_s = _best(lsim, 3)
    lsim_rate = ticks / lsim_s

    for quantize in (False, True):
        wall = _plant_run(params, 1, ticks, quantize)
        rate = ticks / wall
        rows.append(
            {
                "name": f"plant_single_{'quantised' if quantize else 'linear'}",
                "n_servos": 1,
                "horizon_s": horizon_s,
                "quantize": quantize,
                "servo_ticks_per_s": rate,
                "peer": "scipy.signal.lsim (linear closed loop, same horizon)",
                "peer_ticks_per_s": lsim_rate,
                "ratio": rate / lsim_rate,
            }
        )
    for n in (18, 1000):
        h = horizon_s if n <= 18 else horizon_s / 10
        k = round(h * params.control_rate_hz)
        wall = _plant_run(params, n, k, True)
        rows.append(
            {
                "name": f"plant_{n}_servos_quantised",
                "n_servos": n,
                "horizon_s": h,
                "quantize": True,
                "servo_ticks_per_s": n * k / wall,
            }
        )
    # Cost of one call for one tick: what the simulated bus pays per event.
    plant = ServoPlant(params, 18)
    plant.step(1)
    calls = 2000 if args.quick else 20000
    per_call = _best(lambda: [plant.step(1) for _ in range(calls)], 3) / calls
    rows.append(
        {"name": "plant_18_servos_one_tick_call", "n_servos": 18, "us_per_call": per_call * 1e6}
    )
    return rows
