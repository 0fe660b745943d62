"""The AX-12 as an exact sampled-data system, vectorised over N servos.

Every internal controller tick (``1 / control_rate_hz``, 1 ms by default):

1. the goal is moved into the internal setpoint (at most ``moving_speed``
   rad/s when that is non-zero, as the Moving Speed register does);
2. the position is read quantised to the potentiometer's 10-bit grid, the
   setpoint quantised the same way;
3. the paper's PD law (10) v = kp e + kd de/dt is applied, the derivative a
   backward difference of the quantised error over one tick (the servo
   measures nothing else), with an optional compliance-margin deadband and
   punch (minimum drive);
4. v is saturated at +-supply_v x torque_limit and rounded to the PWM grid;
5. the plant A q'' + B q' = v is advanced over the tick *exactly* for that
   constant voltage (closed form, zero-order hold). With Coulomb friction the
   tick is split exactly where the speed crosses zero, so that sticking is
   exact too; no Euler step is taken anywhere.

Model (parameters, :class:`ax12lab.model.ServoParams`) is kept apart from
data (state arrays and command arrays on :class:`ServoPlant`), so a plant of
N servos is N columns of the same arrays. The tick loop is compiled with
numba: a Python loop over ticks costs microseconds per tick, numpy
vectorisation cannot remove the loop over time (each tick depends on the
last through the quantiser), and the benchmark goal is a single servo at
least 10x ``scipy.signal.lsim``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from ax12lab.model import ServoParams

#: Torque off: the H-bridge applies no voltage.
MODE_OFF = 0
#: The internal PD position controller drives the motor.
MODE_POSITION = 1
#: Open loop: the command voltage is applied as is (the paper's 8 V step).
MODE_VOLTAGE = 2
#: Centre of the range, 150 deg, rad: the default start angle.
CENTER_RAD = math.radians(150.0)


@numba.njit(cache=True)
def _free(q: float, w: float, v: float, t: float, A: float, B: float) -> tuple[float, float]:
    # Exact solution of A w' + B w = v over t seconds, q' = w.
    a = B / A
    one_minus_e = -math.expm1(-a * t)
    w_inf = v / B
    return q + w_inf * t + (w - w_inf) * one_minus_e / a, w_inf + (w - w_inf) * (1.0 - one_minus_e)


@numba.njit(cache=True)
def _coulomb(
    q: float, w: float, v: float, t: float, A: float, B: float, fc: float
) -> tuple[float, float]:
    # Exact motion with dry friction fc (volts): split where w crosses zero.
    remaining = t
    for _ in range(4):
        if remaining <= 0.0:
            break
        if w == 0.0:
            if abs(v) <= fc:
                return q, 0.0
            v_eff = v - fc if v > 0 else v + fc
        else:
            v_eff = v - fc if w > 0 else v + fc
        w_inf = v_eff / B
        if w != 0.0 and w_inf * w < 0.0:
            # Decelerating through zero: time at which w reaches 0 exactly.
            t_zero = (A / B) * math.log((w - w_inf) / (-w_inf))
            if t_zero < remaining:
                q, _ = _free(q, w, v_eff, t_zero, A, B)
                w = 0.0
                remaining -= t_zero
                continue
        return _free(q, w, v_eff, remaining, A, B)
    return q, w


@numba.njit(cache=True)
def _advance(
    n_ticks,
    dt,
    quantize,
    A,
    B,
    supply,
    res,
    max_count,
    pwm,
    fc,
    e_tick,
    g_tick,
    mode,
    goal,
    vcmd,
    kp,
    kd,
    torque_limit,
    moving_speed,
    margin_cw,
    margin_ccw,
    punch,
    q,
    w,
    sp,
    eprev,
    vout,
    rec_q,
    rec_w,
    rec_v,
    rec_qm,
    record,
):
    n = q.shape[0]
    for k in range(n_ticks):
        for i in range(n):
            qi = q[i]
            if quantize:
                c = math.floor(qi / res[i] + 0.5)
                c = min(max(c, 0.0), max_count[i])
                qm = c * res[i]
            else:
                qm = qi
            m = mode[i]
            if m == MODE_POSITION:
                g = goal[i]
                s = moving_speed[i]
                if s > 0.0:
                    d = g - sp[i]
                    step = s * dt
                    if d > step:
                        sp[i] += step
                    elif d < -step:
                        sp[i] -= step
                    else:
                        sp[i] = g
                else:
                    sp[i] = g
                spq = math.floor(sp[i] / res[i] + 0.5) * res[i] if quantize else sp[i]
                e = spq - qm
                de = (e - eprev[i]) / dt
                eprev[i] = e
                # 1e-9 rad of slack: e and the margins are whole counts times
                # the resolution, and an error equal to the margin is inside.
                # The CW margin is the CW side of the goal (positions below it,
                # e > 0), the CCW margin the side above it (e < 0).
                lo = -margin_ccw[i] - 1e-9
                hi = margin_cw[i] + 1e-9
                if (margin_cw[i] > 0.0 or margin_ccw[i] > 0.0) and lo <= e <= hi:
                    v = 0.0
                else:
                    v = kp[i] * e + kd[i] * de
                    if punch[i] > 0.0 and v != 0.0 and abs(v) < punch[i]:
                        v = punch[i] if v > 0 else -punch[i]
            else:
                # Not regulating: the setpoint follows the measured position so
                # that enabling torque later starts without a stale error.
                sp[i] = qm
                eprev[i] = 0.0
                v = vcmd[i] if m == MODE_VOLTAGE else 0.0
            vmax = supply[i] * torque_limit[i]
            if v > vmax:
                v = vmax
            elif v < -vmax:
                v = -vmax
            if quantize:
                v = math.floor(v / supply[i] * pwm[i] + 0.5) * supply[i] / pwm[i]
            vout[i] = v
            if fc[i] > 0.0:
                q[i], w[i] = _coulomb(qi, w[i], v, dt, A[i], B[i], fc[i])
            else:
                w_inf = v / B[i]
                wi = w[i]
                q[i] = qi + w_inf * dt + (wi - w_inf) * g_tick[i]
                w[i] = w_inf + (wi - w_inf) * e_tick[i]
            if record:
                rec_q[k, i] = q[i]
                rec_w[k, i] = w[i]
                rec_v[k, i] = v
                rec_qm[k, i] = qm


@dataclass(frozen=True)
class Trajectory:
    """What :meth:`ServoPlant.step` recorded, one row per internal tick.

    Attributes
    ----------
    t : ndarray, shape (n,)
        End time of each tick, s.
    q : ndarray, shape (n, N)
        True shaft angle at ``t``, rad.
    w : ndarray, shape (n, N)
        True shaft speed at ``t``, rad/s.
    v : ndarray, shape (n, N)
        Armature voltage applied during the tick that ends at ``t``, V.
    q_meas : ndarray, shape (n, N)
        Quantised position the controller read at the start of that tick, rad.
    """

    t: np.ndarray
    q: np.ndarray
    w: np.ndarray
    v: np.ndarray
    q_meas: np.ndarray


def _as_param_list(params: ServoParams | Sequence[ServoParams], n: int | None) -> list[ServoParams]:
    if isinstance(params, ServoParams):
        return [params] * (1 if n is None else n)
    plist = list(params)
    if n is not None and n != len(plist):
        raise ValueError(f"n = {n} does not match the {len(plist)} parameter sets given")
    if not plist:
        raise ValueError("at least one servo is needed")
    return plist


class ServoPlant:
    """N simulated AX-12 servos: parameters, commands and state as arrays.

    Parameters
    ----------
    params : ServoParams or sequence of ServoParams
        One set for all servos, or one per servo. All must share
        ``control_rate_hz``.
    n : int, optional
        Number of servos when a single ``params`` is given (default 1).
    quantize : bool
        Quantise position (10 bits), goal and PWM (default True). False gives
        the ideal sampled-data loop, exact to rounding error.
    q0 : float or array_like
        Initial angle, rad (default 150 deg, the centre). Speed starts at 0.

    Notes
    -----
    Command arrays, one entry per servo, may be written at any time and act
    from the next tick: ``mode`` (``MODE_OFF``, ``MODE_POSITION``,
    ``MODE_VOLTAGE``), ``goal`` (rad), ``voltage`` (V, open loop), ``kp``
    (V/rad), ``kd`` (V s/rad), ``torque_limit`` (fraction 0..1 of the
    supply), ``moving_speed`` (rad/s, 0 = no limit), ``margin_cw`` and
    ``margin_ccw`` (deadband on the CW side of the goal, i.e. positions below
    it, and on the CCW side above it, rad), ``punch``
    (minimum drive outside the deadband, V).
    State arrays: ``q`` (rad), ``w`` (rad/s), ``setpoint`` (rad), ``v``
    (last applied voltage, V). ``time`` is the simulated time, s.
    """

    def __init__(
        self,
        params: ServoParams | Sequence[ServoParams],
        n: int | None = None,
        *,
        quantize: bool = True,
        q0: float | Sequence[float] | np.ndarray = CENTER_RAD,
    ) -> None:
        plist = _as_param_list(params, n)
        rates = {p.control_rate_hz for p in plist}
        if len(rates) != 1:
            raise ValueError(f"all servos must share one control rate, got {sorted(rates)} Hz")
        self.params: tuple[ServoParams, ...] = tuple(plist)
        self.n = len(plist)
        self.dt = 1.0 / rates.pop()
        self.quantize = bool(quantize)

        def col(name: str) -> np.ndarray:
            return np.array([float(getattr(p, name)) for p in plist])

        self._A = col("A")
        self._B = col("B")
        self._supply = col("supply_v")
        self._res = np.array([p.position_resolution_rad for p in plist])
        self._max_count = col("position_max_count")
        self._pwm = col("pwm_levels")
        self._fc = col("coulomb_v")
        # Constants of the exact update over one tick: exp(-B/A dt) and
        # (1 - exp(-B/A dt)) / (B/A).
        a = self._B / self._A
        self._e_tick = np.exp(-a * self.dt)
        self._g_tick = -np.expm1(-a * self.dt) / a

        self.mode = np.full(self.n, MODE_POSITION, dtype=np.int64)
        self.voltage = np.zeros(self.n)
        self.kp = col("kp")
        self.kd = col("kd")
        self.torque_limit = np.ones(self.n)
        self.moving_speed = np.zeros(self.n)
        self.margin_cw = np.zeros(self.n)
        self.margin_ccw = np.zeros(self.n)
        self.punch = np.zeros(self.n)

        self.q = np.zeros(self.n)
        self.q[:] = q0
        self.w = np.zeros(self.n)
        self.goal = self.q.copy()
        self.setpoint = self.q.copy()
        self._eprev = np.zeros(self.n)
        self.v = np.zeros(self.n)
        self.ticks = 0
        self._empty = np.zeros((0, self.n))

    @property
    def time(self) -> float:
        """Simulated time since construction, s."""
        return self.ticks * self.dt

    @property
    def position_counts(self) -> np.ndarray:
        """What the potentiometer reads now, counts 0..max (int array)."""
        c = np.floor(self.q / self._res + 0.5)
        return np.clip(c, 0, self._max_count).astype(np.int64)

    @property
    def resolution_rad(self) -> np.ndarray:
        """Angle of one position count per servo, rad."""
        return self._res.copy()

    def step(self, n_ticks: int = 1, *, record: bool = False) -> Trajectory | None:
        """Advance every servo by ``n_ticks`` internal ticks.

        Parameters
        ----------
        n_ticks : int
            Number of controller ticks (``n_ticks * dt`` seconds).
        record : bool
            Return a :class:`Trajectory` of every tick (costs memory).

        Returns
        -------
        Trajectory or None
        """
        if n_ticks < 0:
            raise ValueError(f"n_ticks must be >= 0, got {n_ticks}")
        if n_ticks == 0:
            return None
        if record:
            rq = np.empty((n_ticks, self.n))
            rw = np.empty((n_ticks, self.n))
            rv = np.empty((n_ticks, self.n))
            rm = np.empty((n_ticks, self.n))
        else:
            rq = rw = rv = rm = self._empty
        t0 = self.time
        _advance(
            int(n_ticks),
            self.dt,
            self.quantize,
            self._A,
            self._B,
            self._supply,
            self._res,
            self._max_count,
            self._pwm,
            self._fc,
            self._e_tick,
            self._g_tick,
            self.mode,
            self.goal,
            self.voltage,
            self.kp,
            self.kd,
            self.torque_limit,
            self.moving_speed,
            self.margin_cw,
            self.margin_ccw,
            self.punch,
            self.q,
            self.w,
            self.setpoint,
            self._eprev,
            self.v,
            rq,
            rw,
            rv,
            rm,
            record,
        )
        self.ticks += int(n_ticks)
        if not record:
            return None
        t = t0 + self.dt * np.arange(1, n_ticks + 1)
        return Trajectory(t=t, q=rq, w=rw, v=rv, q_meas=rm)

    def advance_to(self, t: float, *, record: bool = False) -> Trajectory | None:
        """Advance to simulated time ``t`` (s), rounded down to whole ticks."""
        target = math.floor(t / self.dt + 1e-9)
        return self.step(max(0, target - self.ticks), record=record)


def _check_goal(params: ServoParams, target: float) -> None:
    if not 0.0 <= target <= params.position_range_rad:
        raise ValueError(
            f"goal {target!r} rad ({math.degrees(target):.2f} deg) is outside the servo's "
            f"range 0..{params.position_range_rad:.4f} rad (0..300 deg)"
        )


def simulate_voltage_step(
    params: ServoParams,
    voltage: float,
    duration: float,
    *,
    quantize: bool = True,
    q0: float = CENTER_RAD,
) -> Trajectory:
    """Open-loop constant-voltage step from rest (the paper's Fig. 3 experiment).

    Parameters
    ----------
    params : ServoParams
    voltage : float
        Armature voltage, V (rounded to the PWM grid when quantising).
    duration : float
        Length, s.
    quantize, q0
        As for :class:`ServoPlant`.
    """
    plant = ServoPlant(params, quantize=quantize, q0=q0)
    plant.mode[:] = MODE_VOLTAGE
    plant.voltage[:] = voltage
    traj = plant.step(round(duration / plant.dt), record=True)
    assert traj is not None
    return traj


def simulate_position_step(
    params: ServoParams,
    target: float,
    duration: float,
    *,
    quantize: bool = True,
    q0: float = 0.0,
) -> Trajectory:
    """Closed-loop position step from rest at ``q0`` to ``target`` (Fig. 4).

    Parameters
    ----------
    params : ServoParams
    target : float
        Goal position, rad, within 0..300 deg. The goal is written at t = 0.
    duration : float
        Length, s.
    quantize : bool
        As for :class:`ServoPlant`.
    q0 : float
        Start angle, rad (the paper: 0).
    """
    _check_goal(params, target)
    _check_goal(params, q0)
    plant = ServoPlant(params, quantize=quantize, q0=q0)
    plant.goal[:] = target
    traj = plant.step(round(duration / plant.dt), record=True)
    assert traj is not None
    return traj
