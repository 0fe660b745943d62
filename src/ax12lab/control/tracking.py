"""One tracking experiment (the paper's Fig. 6) as a function call.

:func:`run_tracking` opens a channel to a servo (the in-process simulator by
default, or a real port / pty), runs the periodic loop with the chosen
controller on a sine reference, and returns a :class:`TrackingResult`: the
metrics under the ``ax12lab track --json`` keys, the recorded arrays, and
``to_dict()`` for JSON.

Metrics compare each measured position with the reference at the instant it
was sampled (estimated from the link's nominal latency), over the steady
state (after the first second). Simulated runs also carry the same metrics
on the simulator's true shaft angle (``true_metrics``), which hardware
cannot give.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ax12lab.control.channels import Channel, PlantChannel
from ax12lab.control.controllers import CONTROLLER_NAMES, make_controller
from ax12lab.control.loop import LoopResult, run_loop
from ax12lab.control.metrics import DEFAULT_SETTLE_S, tracking_metrics
from ax12lab.control.reference import (
    PAPER_AMPLITUDE_RAD,
    PAPER_FREQ_HZ,
    PAPER_OFFSET_RAD,
    Reference,
    Sine,
)
from ax12lab.model import ServoParams

#: Link names of :func:`open_channel`.
LINK_NAMES = ("zigbee", "dynamixel", "plant")

#: Metric keys, in the order ``ax12lab track --json`` prints them.
METRIC_KEYS = (
    "amplitude_ratio",
    "phase_lag_deg",
    "rms_error_deg",
    "period_mean_s",
    "period_std_s",
    "period_p99_s",
    "period_max_s",
    "samples",
    "missed",
)


@dataclass
class TrackingResult:
    """A tracking run: settings, metrics and the recorded samples.

    Attributes
    ----------
    controller : str
    link : str
    reference : Reference
    metrics : dict
        ``amplitude_ratio``, ``phase_lag_deg`` (deg, positive when the servo
        lags), ``rms_error_deg``, ``period_mean_s``, ``period_std_s``,
        ``period_p99_s``, ``period_max_s``, ``samples``, ``missed``.
    true_metrics : dict or None
        Amplitude ratio, lag and RMS of the simulator's true angle (None on
        hardware).
    loop : LoopResult
        The arrays (``t``, ``t_send``, ``t_reply``, ``t_meas``, ``q_ref``,
        ``goal``, ``q_meas``, ``q_ref_meas``, ``status``, and for simulated
        runs ``t_true``, ``q_true``).
    settings : dict
    """

    controller: str
    link: str
    reference: Reference
    metrics: dict[str, Any]
    true_metrics: dict[str, Any] | None
    loop: LoopResult
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def recording_path(self) -> Path | None:
        """The CSV written, if any."""
        return self.loop.recording_path

    def to_dict(self, *, arrays: bool = False) -> dict[str, Any]:
        """Plain-JSON dictionary: settings, metrics (and the arrays if asked)."""
        out: dict[str, Any] = {
            "controller": self.controller,
            "link": self.link,
            **self.metrics,
            "true_metrics": self.true_metrics,
            "stopped_by": self.loop.stopped_by,
            "recording": None if self.recording_path is None else str(self.recording_path),
            "settings": self.settings,
        }
        if arrays:
            lp = self.loop
            out["arrays"] = {
                name: getattr(lp, name).tolist()
                for name in ("t", "t_send", "t_reply", "t_meas", "q_ref", "goal", "q_meas")
            }
            out["arrays"]["status"] = lp.status.tolist()
            if lp.q_true is not None and lp.t_true is not None:
                out["arrays"]["q_true"] = lp.q_true.tolist()
                out["arrays"]["t_true"] = lp.t_true.tolist()
        return out


def loop_metrics(
    loop: LoopResult, reference: Reference, *, settle_s: float = DEFAULT_SETTLE_S
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """Metrics of a finished loop: measured, and true (simulated runs) or None."""
    m: dict[str, Any] = {
        "amplitude_ratio": math.nan,
        "phase_lag_deg": math.nan,
        "rms_error_deg": math.nan,
    }
    true_m: dict[str, Any] | None = None
    try:
        fit = tracking_metrics(
            loop.t_meas, loop.q_meas, loop.q_ref_meas, reference.freq_hz, settle_s=settle_s, t0=0.0
        )
        m.update({k: fit[k] for k in ("amplitude_ratio", "phase_lag_deg", "rms_error_deg")})
    except ValueError:
        pass
    if loop.q_true is not None and np.isfinite(loop.q_true).any():
        try:
            fit = tracking_metrics(
                loop.t_true,
                loop.q_true,
                reference.q(loop.t_true),
                reference.freq_hz,
                settle_s=settle_s,
                t0=0.0,
            )
            true_m = {k: fit[k] for k in ("amplitude_ratio", "phase_lag_deg", "rms_error_deg")}
        except ValueError:
            true_m = None
    m.update(loop.period_stats())
    m["samples"] = loop.samples
    m["missed"] = loop.missed
    return {k: m[k] for k in METRIC_KEYS}, true_m


def open_channel(
    link: str = "zigbee",
    *,
    params: ServoParams | None = None,
    port: str | None = None,
    baudrate: int | None = None,
    servo_id: int = 1,
    seed: int = 0,
    q0: float = PAPER_OFFSET_RAD,
) -> Channel:
    """Open the loop's channel to one servo.

    Parameters
    ----------
    link : {"zigbee", "dynamixel", "plant"}
        ``zigbee``: RC-100 words through the CM-510 relay (the paper's path);
        ``dynamixel``: the Protocol 1.0 bus directly; ``plant``: the servo
        model with a fixed-latency relay and no bytes (design and tests).
    params : ServoParams, optional
        Parameters of the simulated servo and of the count grid (default:
        the paper's).
    port : str, optional
        Serial device or pty; None uses the in-process simulator on a
        simulated clock.
    baudrate : int, optional
        Line speed for ``port`` (default 1 Mbps for the bus, 57 600 for
        Zigbee).
    servo_id : int
        Servo ID (1).
    seed : int
        Seed of the simulated radio (jitter, loss).
    q0 : float
        Start angle of a simulated servo, rad (at rest).
    """
    p = params if params is not None else ServoParams.paper()
    if link == "plant":
        if port is not None:
            raise ValueError("the 'plant' link is the bare simulator; it takes no port")
        return PlantChannel(
            p, forward_latency_s=0.004, return_latency_s=0.004, jitter_s=0.001, seed=seed, q0=q0
        )
    if link == "dynamixel":
        from ax12lab.control.channels import open_bus_channel

        return open_bus_channel(
            port, params=p, baudrate=baudrate, servo_id=servo_id, seed=seed, q0=q0
        )
    if link == "zigbee":
        from ax12lab.control.channels import open_zigbee_channel

        return open_zigbee_channel(
            port, params=p, baudrate=baudrate, servo_id=servo_id, seed=seed, q0=q0
        )
    raise ValueError(f"unknown link {link!r}; choose one of {', '.join(LINK_NAMES)}")


def run_tracking(
    controller: str,
    *,
    params: ServoParams | None = None,
    link: str = "zigbee",
    freq_hz: float = PAPER_FREQ_HZ,
    amp_rad: float = PAPER_AMPLITUDE_RAD,
    offset_rad: float = PAPER_OFFSET_RAD,
    period_s: float = 0.01,
    duration_s: float = 3.0,
    recording_path: str | Path | None = None,
    seed: int = 0,
    port: str | None = None,
    baudrate: int | None = None,
    servo_id: int = 1,
    settle_s: float = DEFAULT_SETTLE_S,
    reference: Reference | None = None,
    channel: Channel | None = None,
    on_sample: Callable[[int, int], None] | None = None,
    controller_options: dict[str, Any] | None = None,
) -> TrackingResult:
    """Track a sine with one controller and measure how well it went.

    Parameters
    ----------
    controller : {"internal", "feedforward", "preview"}
    params : ServoParams, optional
        The servo model the controllers use and the simulator simulates
        (default: the paper's).
    link : {"zigbee", "dynamixel", "plant"}
        See :func:`open_channel` (ignored when ``channel`` is given).
    freq_hz, amp_rad, offset_rad : float
        The sine reference (Hz, rad, rad): default the paper's 5 Hz, 5 deg
        about 150 deg. Ignored when ``reference`` is given.
    period_s : float
        PC period T, s.
    duration_s : float
        Length of the run, s (metrics over the part after ``settle_s``).
    recording_path : str or Path, optional
        Write the run as CSV (plus JSON sidecar) as it goes.
    seed : int
        Seed of the simulated radio.
    port, baudrate, servo_id
        A real port or pty instead of the in-process simulator.
    settle_s : float
        Transient left out of the metrics, s.
    reference : Reference, optional
        Any single-joint reference instead of the sine.
    channel : Channel, optional
        An already open channel (then ``link``/``port`` are not used; it is
        not closed here). A channel opened here is closed before returning,
        also when the run fails or is interrupted.
    on_sample : callable, optional
        Progress callback ``(k, n)``.
    controller_options : dict, optional
        Extra keyword arguments for the controller.

    Returns
    -------
    TrackingResult
    """
    if controller not in CONTROLLER_NAMES:
        raise ValueError(
            f"unknown controller {controller!r}; choose one of {', '.join(CONTROLLER_NAMES)}"
        )
    p = params if params is not None else ServoParams.paper()
    ref = reference if reference is not None else Sine(freq_hz, amp_rad, offset_rad)
    lo, hi = (
        float(np.min(ref.q(np.linspace(0, 1 / ref.freq_hz, 64)))),
        float(np.max(ref.q(np.linspace(0, 1 / ref.freq_hz, 64)))),
    )
    if lo < 0 or hi > p.position_range_rad:
        raise ValueError(
            f"the reference spans {math.degrees(lo):.1f}..{math.degrees(hi):.1f} deg, outside the "
            f"servo's range 0..{math.degrees(p.position_range_rad):.0f} deg: "
            "change the offset or the amplitude"
        )
    own = channel is None
    ch = (
        channel
        if channel is not None
        else open_channel(
            link,
            params=p,
            port=port,
            baudrate=baudrate,
            servo_id=servo_id,
            seed=seed,
            q0=float(ref.q(0.0)),
        )
    )
    try:
        calibrate = getattr(ch, "calibrate", None)
        if calibrate is not None:
            # Measure the link's latency with goals that hold the start position.
            calibrate(float(ref.q(0.0)))
        options = dict(controller_options or {})
        if controller == "preview":
            # What the channel knows of the servo's compliance settings.
            for key in ("margin_counts", "punch_v"):
                value = getattr(ch, key, None)
                if value is not None:
                    options.setdefault(key, value)
        ctrl = make_controller(
            controller, p, period_s=period_s, lead_s=ch.goal_latency_s, **options
        )
        settings = {
            "freq_hz": ref.freq_hz,
            "amp_rad": getattr(ref, "amplitude_rad", None),
            "offset_rad": getattr(ref, "offset_rad", None),
            "period_s": period_s,
            "duration_s": duration_s,
            "settle_s": settle_s,
            "seed": seed,
            "port": port,
            "servo_id": servo_id,
            "params": p.to_dict(),
            **ctrl.describe(),
        }
        loop = run_loop(
            ch,
            ctrl,
            ref,
            period_s=period_s,
            duration_s=duration_s,
            recording=recording_path,
            metadata={"settings": settings},
            on_sample=on_sample,
        )
    finally:
        # Whatever happened (calibration, a bad option, Ctrl-C), a channel
        # opened here is released here; one passed in stays open.
        close = getattr(ch, "close", None) if own else None
        if close is not None:
            close()
    metrics, true_m = loop_metrics(loop, ref, settle_s=settle_s)
    # What the controller ended with (the preview's learnt corrections).
    settings["controller_final"] = ctrl.describe()
    return TrackingResult(
        controller=controller,
        link=getattr(ch, "name", link),
        reference=ref,
        metrics=metrics,
        true_metrics=true_m,
        loop=loop,
        settings=settings,
    )
