"""The remote PC control loop (the paper's Fig. 5), over any channel.

Every period T, at the scheduled time ``k T``: read the measured position
(:meth:`Channel.measure`: a READ on the Dynamixel bus, or the newest word
the CM-510 relay sent back over Zigbee), compute the goal from the reference
and that measurement, send it, and record one row. A lost or late reply is
recorded as missing and the loop keeps its schedule (the next sample is
still due at ``(k + 1) T``; a cycle that starts late is recorded with its
real send time). The recording is written row by row (CSV plus JSON
sidecar, :class:`ax12lab.recording.RecordingWriter`), so Ctrl-C or a lost
port keeps every sample taken; on any exit the servo's torque is turned off
and the sidecar is marked complete with the reason the run stopped.

Times in the recording are seconds from the run's start on the channel's
clock, so a simulated channel gives the same file every run.

Columns: ``t`` scheduled time, ``t_send`` when the goal was sent,
``t_reply`` when the position used in this sample arrived, ``t_meas``
estimated instant it was sampled by the servo (the link's nominal
latency after its request), ``q_ref`` reference at ``t``, ``goal`` goal sent (rad),
``q_meas`` measured position (rad, empty when missing), ``q_ref_meas``
reference at ``t_meas``, ``status`` (0 ok, 1 missing: lost or late, 2 no
reply expected yet: the first sample of a streaming link).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from time import perf_counter
from typing import Any

import numpy as np

from ax12lab.control.channels import Channel, Reading
from ax12lab.control.controllers import Controller
from ax12lab.control.metrics import period_stats
from ax12lab.control.reference import Reference
from ax12lab.recording import RecordingWriter

#: Status codes of the ``status`` column.
STATUS_OK = 0
STATUS_MISSING = 1
#: The first sample of a streaming link: no goal has been answered yet.
STATUS_NOT_YET = 2
STATUS_NAMES = {
    STATUS_OK: "ok",
    STATUS_MISSING: "missing (lost or late)",
    STATUS_NOT_YET: "no reply expected yet (first sample of a streaming link)",
}

COLUMNS = (
    "t",
    "t_send",
    "t_reply",
    "t_meas",
    "q_ref",
    "goal",
    "q_meas",
    "q_ref_meas",
    "status",
)


@dataclass
class LoopResult:
    """What one run of :func:`run_loop` produced (arrays, one entry per sample).

    Times are s from the run's start; angles rad; missing values NaN.
    """

    t: np.ndarray
    t_send: np.ndarray
    t_reply: np.ndarray
    t_meas: np.ndarray
    q_ref: np.ndarray
    goal: np.ndarray
    q_meas: np.ndarray
    q_ref_meas: np.ndarray
    status: np.ndarray
    q_true: np.ndarray | None
    t_true: np.ndarray | None
    compute_s: np.ndarray
    stopped_by: str
    period_s: float
    recording_path: Path | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        """Number of samples taken."""
        return int(self.t.size)

    @property
    def missed(self) -> int:
        """Samples whose reply was lost or late."""
        return int(np.count_nonzero(self.status == STATUS_MISSING))

    def period_stats(self) -> dict[str, float]:
        """Achieved period (spacing of the send times): mean, std, p99, max, s."""
        return period_stats(self.t_send)


def run_loop(
    channel: Channel,
    controller: Controller,
    reference: Reference,
    *,
    period_s: float = 0.01,
    duration_s: float = 3.0,
    reply_timeout_s: float | None = None,
    recording: str | Path | None = None,
    metadata: dict[str, Any] | None = None,
    on_sample: Callable[[int, int], None] | None = None,
    record_truth: bool = True,
) -> LoopResult:
    """Run the periodic loop for ``duration_s`` seconds.

    Parameters
    ----------
    channel : Channel
        The servo (its clock drives the schedule).
    controller : Controller
        Reset here with ``reference`` at t = 0.
    reference : Reference
        Single-joint reference, rad.
    period_s : float
        PC period T, s (> 0).
    duration_s : float
        Length of the run, s; ``round(duration_s / period_s)`` samples.
    reply_timeout_s : float, optional
        How long after the scheduled time the loop waits for the position,
        s; a reply later than this is missing (default T / 2 for a
        request/reply bus, T / 4 for a streaming relay, whose reply to the
        previous goal is due about when the next goal is; the goal is sent
        right after, so the schedule never slips by more than this).
    recording : str or Path, optional
        CSV to write as the loop goes (sidecar beside it).
    metadata : dict, optional
        Extra sidecar metadata.
    on_sample : callable, optional
        Called as ``on_sample(k, n)`` after each sample (progress bars).
    record_truth : bool
        When the channel has ``true_position()`` (a simulator), also keep the
        true shaft angle ``q_true`` at the start of each cycle and the instant
        ``t_true`` it belongs to (ground truth; not in the CSV).

    Returns
    -------
    LoopResult
        Also when interrupted (``stopped_by = "KeyboardInterrupt"``); the
        KeyboardInterrupt is then raised again after the torque is off and
        the recording is closed, with the result on ``exc.loop_result``.
    """
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period must be > 0 s, got {period_s!r}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration must be > 0 s, got {duration_s!r}")
    streaming = bool(getattr(channel, "streaming", False))
    if reply_timeout_s is None:
        timeout = (0.25 if streaming else 0.5) * period_s
    else:
        timeout = float(reply_timeout_s)
    if not timeout > 0:
        raise ValueError(f"reply timeout must be > 0 s, got {reply_timeout_s!r}")
    n = max(1, round(duration_s / period_s))
    clock = channel.clock
    truth = getattr(channel, "true_position", None) if record_truth else None
    # A streaming channel listens while the loop waits (arrival times).
    idle = getattr(channel, "idle_until", None)

    rows = np.full((n, len(COLUMNS)), math.nan)
    q_true = np.full(n, math.nan) if truth is not None else None
    t_true = np.full(n, math.nan)
    compute = np.full(n, math.nan)
    meta = {
        "kind": "tracking",
        "units": {"t": "s", "angles": "rad"},
        "status_codes": {str(k): v for k, v in STATUS_NAMES.items()},
        "period_s": period_s,
        "duration_s": duration_s,
        "reply_timeout_s": timeout,
        "link": getattr(channel, "name", type(channel).__name__),
        "clock": "simulated" if getattr(clock, "simulated", False) else "wall",
        **controller.describe(),
        **(metadata or {}),
    }
    writer = RecordingWriter(recording, COLUMNS, meta) if recording is not None else None

    controller.reset(reference, 0.0)
    taken = 0
    stopped_by = "completed"
    interrupt: KeyboardInterrupt | None = None
    t0 = clock.now()
    try:
        for k in range(n):
            t_sched = k * period_s
            if idle is not None:
                idle(t0 + t_sched)
            else:
                clock.sleep_until(t0 + t_sched)
            if q_true is not None and truth is not None:
                t_tr, q_tr = truth()
                t_true[k] = t_tr - t0
                q_true[k] = q_tr
            reading = channel.measure(t0 + t_sched + timeout)
            c0 = perf_counter()
            t_now = clock.now() - t0
            if reading is not None:
                # Onto the run's time axis, where the reference lives.
                reading = Reading(reading.q_rad, reading.t_reply - t0, reading.t_sampled - t0)
            goal = controller.goal(t_now, reading)
            compute[k] = perf_counter() - c0
            t_send = clock.now() - t0
            channel.send_goal(goal)
            row = rows[k]
            row[0] = t_sched
            row[1] = t_send
            row[4] = float(reference.q(t_sched))
            row[5] = goal
            if reading is None:
                row[8] = STATUS_NOT_YET if k == 0 and streaming else STATUS_MISSING
            else:
                row[2] = reading.t_reply
                row[3] = reading.t_sampled
                row[6] = reading.q_rad
                row[7] = float(reference.q(row[3]))
                row[8] = STATUS_OK
            taken = k + 1
            if writer is not None:
                writer.write_row(
                    [
                        int(v) if j == 8 else (None if math.isnan(v) else float(v))
                        for j, v in enumerate(row)
                    ]
                )
            if on_sample is not None:
                on_sample(k, n)
    except KeyboardInterrupt as exc:
        stopped_by = "KeyboardInterrupt"
        interrupt = exc
    except BaseException as exc:
        stopped_by = type(exc).__name__
        raise
    finally:
        channel.torque_off()
        rows = rows[:taken]
        result = LoopResult(
            t=rows[:, 0],
            t_send=rows[:, 1],
            t_reply=rows[:, 2],
            t_meas=rows[:, 3],
            q_ref=rows[:, 4],
            goal=rows[:, 5],
            q_meas=rows[:, 6],
            q_ref_meas=rows[:, 7],
            status=rows[:, 8].astype(int),
            q_true=None if q_true is None else q_true[:taken],
            t_true=None if q_true is None else t_true[:taken],
            compute_s=compute[:taken],
            stopped_by=stopped_by,
            period_s=period_s,
            recording_path=None if writer is None else writer.path,
        )
        if writer is not None:
            stats = {k: (v if math.isfinite(v) else None) for k, v in result.period_stats().items()}
            writer.close(
                stopped_by=stopped_by,
                samples=result.samples,
                missed=result.missed,
                torque_off=True,
                send_errors=int(getattr(channel, "send_errors", 0)),
                **stats,
            )
    if interrupt is not None:
        interrupt.loop_result = result  # type: ignore[attr-defined]
        raise interrupt
    return result
