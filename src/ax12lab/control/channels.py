"""The control loop's view of one servo: send a goal, get the measured position.

A :class:`Channel` hides which link is underneath. Each PC sample the loop
calls :meth:`Channel.send_goal` and then :meth:`Channel.read_position` with
a deadline; the reading comes back as a :class:`Reading` (position, reply
time, estimated instant the position was sampled) or None when the reply
was lost or late. Times are on the channel's clock (``channel.clock``).

* :class:`BusChannel`: over a Dynamixel :class:`ax12lab.bus.Bus` (real port,
  a pty served by ``ax12lab sim serve``, or the in-process simulated bus):
  WRITE goal_position, then READ present_position.
* :class:`ZigbeeChannel`: over the RC-100 / Zigbee link through the CM-510
  relay (:class:`ax12lab.link.zigbee.ZigbeeClient`): one goal word out, one
  present-position word back, as in the paper's Fig. 5.
* :class:`PlantChannel`: straight onto a :class:`~ax12lab.sim.plant.ServoPlant`
  on a simulated clock, with fixed latencies, jitter and loss; no bytes.
  For controller design, tests and benchmarks.

Goals are in rad and rounded to the nearest count at the protocol edge.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ax12lab.clock import Clock, SimClock
from ax12lab.model import ServoParams
from ax12lab.sim.plant import CENTER_RAD, MODE_OFF, ServoPlant


@dataclass(frozen=True)
class Reading:
    """One measured position.

    Attributes
    ----------
    q_rad : float
        Present position, rad (on the 0.29 deg count grid).
    t_reply : float
        When the reply was received, s (channel clock).
    t_sampled : float
        Best estimate of when the servo sampled that position, s (channel
        clock): the request time plus the link's one-way latency of the
        request, minus half an internal tick (the servo refreshes its
        present position once per tick, so the value it sends is on average
        half a tick old). The metrics compare the reference at this instant.
    """

    q_rad: float
    t_reply: float
    t_sampled: float


@runtime_checkable
class Channel(Protocol):
    """One servo as the control loop sees it.

    Each PC sample the loop calls :meth:`measure` (the newest position not
    yet seen), computes the goal and calls :meth:`send_goal`.

    Attributes
    ----------
    clock : Clock
        Time source of the link (simulated for in-process links).
    goal_latency_s : float
        Nominal time from :meth:`send_goal` to the goal acting in the servo,
        s (the preview controller sends that much early).
    name : str
        ``"dynamixel"``, ``"zigbee"`` or ``"plant"``.
    streaming : bool
        True when positions come back on their own after each goal (the
        relay) rather than on request.

    Notes
    -----
    Optional members the loop and ``run_tracking`` use when present:
    ``idle_until(t)`` (wait listening, so streamed words get their arrival
    times), ``calibrate(hold_rad)`` (measure the link latency before a run),
    ``true_position() -> (t, q)`` (simulators: ground truth),
    ``margin_counts`` / ``punch_v`` (the servo's compliance settings, for
    the preview controller) and ``send_errors`` (goal writes whose status
    reply failed).
    """

    clock: Clock
    goal_latency_s: float
    name: str
    streaming: bool

    def measure(self, deadline: float) -> Reading | None:
        """The newest position not yet returned, or None if none came by ``deadline`` (s).

        A request/reply link (the Dynamixel bus) reads now and waits for the
        reply until ``deadline``; a streaming link (the Zigbee relay, which
        answers every goal word with a position word) returns the newest
        word received so far and does not wait for one still in flight.
        """
        ...

    def send_goal(self, goal_rad: float) -> None:
        """Send a goal position, rad (0..300 deg)."""
        ...

    def torque_off(self) -> None:
        """Disable the servo's torque (best effort; never raises on a lost reply)."""
        ...

    def close(self) -> None:
        """Release the link."""
        ...


def goal_to_counts(params: ServoParams, goal_rad: float) -> int:
    """Nearest position count for ``goal_rad``, clipped to 0..max (the protocol edge)."""
    c = math.floor(goal_rad / params.position_resolution_rad + 0.5)
    return int(min(max(c, 0), params.position_max_count))


class PlantChannel:
    """A servo plant on a simulated clock, with a modelled relay link but no bytes.

    It behaves like the paper's Zigbee path: each goal acts
    ``forward_latency_s`` after it is sent (plus jitter); the relay samples
    the position at that moment (it reads right after writing the goal) and
    the position reaches the PC ``return_latency_s`` later (plus jitter),
    unless lost (probability ``loss``). :meth:`measure` returns the newest
    position that has arrived, or waits for the next one in flight until
    its deadline. As in the servo's firmware, a goal that arrives during
    an internal tick is taken by the next tick, and the position read is
    the one of the last tick.

    ``margin_counts = 0`` and ``punch_v = 0``: the bare plant has no
    compliance margin and no punch (the preview controller reads these).

    Parameters
    ----------
    params : ServoParams
        The simulated servo.
    forward_latency_s, return_latency_s : float
        One-way latencies, s (>= 0).
    jitter_s : float
        Uniform extra latency in [0, jitter_s] on each way, s.
    loss : float
        Probability that a reply is lost (0..1).
    seed : int
        Seed of the jitter and loss (deterministic runs).
    q0 : float
        Start angle, rad (at rest).
    quantize : bool
        Quantise as the real servo does (default True).
    clock : SimClock, optional
        Shared simulated clock (a new one at 0 by default).
    """

    name = "plant"
    streaming = True
    margin_counts = 0
    punch_v = 0.0

    def __init__(
        self,
        params: ServoParams,
        *,
        forward_latency_s: float = 0.0,
        return_latency_s: float = 0.0,
        jitter_s: float = 0.0,
        loss: float = 0.0,
        seed: int = 0,
        q0: float = CENTER_RAD,
        quantize: bool = True,
        clock: SimClock | None = None,
    ) -> None:
        for fname, value in (
            ("forward_latency_s", forward_latency_s),
            ("return_latency_s", return_latency_s),
            ("jitter_s", jitter_s),
        ):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{fname} must be >= 0 s, got {value!r}")
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"loss must be a probability in 0..1, got {loss!r}")
        self.params = params
        self.clock = clock if clock is not None else SimClock()
        self.plant = ServoPlant(params, quantize=quantize, q0=q0)
        self.forward_latency_s = float(forward_latency_s)
        self.return_latency_s = float(return_latency_s)
        self.jitter_s = float(jitter_s)
        self.loss = float(loss)
        self.goal_latency_s = self.forward_latency_s + 0.5 * self.jitter_s
        self._rng = np.random.default_rng(seed)
        self._t_origin = self.clock.now()
        # Goals in flight: (t_apply, goal, t_arrival of its reply or NaN, t_sampled estimate).
        self._pending: list[tuple[float, float, float, float]] = []
        # Replies in flight: (t_arrival, t_sampled_estimate, q_meas, q_true).
        self._replies: list[tuple[float, float, float, float]] = []
        self.torque_enabled = True

    def _sync(self, t: float) -> None:
        """Advance the plant to clock time ``t``, applying goals and sampling replies."""
        while self._pending and self._pending[0][0] <= t:
            t_apply, goal, t_arrive, est = self._pending.pop(0)
            self.plant.advance_to(t_apply - self._t_origin)
            # The present position register holds the last tick's reading...
            q = float(self.plant.position_counts[0]) * self.params.position_resolution_rad
            if not math.isnan(t_arrive):  # NaN: the reply is lost
                self._replies.append((t_arrive, est, q, float(self.plant.q[0])))
            # ... and a new goal is taken by the next tick, not the one under way.
            nxt = math.ceil((t_apply - self._t_origin) / self.plant.dt - 1e-9)
            self.plant.step(max(0, nxt - self.plant.ticks))
            self.plant.goal[:] = goal
        self.plant.advance_to(t - self._t_origin)

    def _jitter(self) -> float:
        return float(self._rng.uniform(0.0, self.jitter_s)) if self.jitter_s > 0 else 0.0

    def send_goal(self, goal_rad: float) -> None:
        now = self.clock.now()
        counts = goal_to_counts(self.params, goal_rad)
        j = self._jitter()
        t_apply = now + self.forward_latency_s + j
        t_arrive = t_apply + self.return_latency_s + self._jitter()
        if self.loss > 0 and self._rng.random() < self.loss:
            t_arrive = math.nan
        # What the PC can know of the sampling instant: the nominal latency.
        est = now + self.goal_latency_s - 0.5 * self.params.control_period_s
        self._pending.append((t_apply, counts * self.params.position_resolution_rad, t_arrive, est))
        self._pending.sort(key=lambda x: x[0])

    def measure(self, deadline: float) -> Reading | None:
        now = self.clock.now()
        self._sync(now)
        if not any(r[0] <= now for r in self._replies):
            # Nothing new yet: wait for the next reply in flight, up to the deadline.
            due = [r[0] for r in self._replies] + [
                p[2] for p in self._pending if not math.isnan(p[2])
            ]
            first = min(due, default=math.inf)
            if first > deadline:
                return None
            self.clock.sleep_until(first)
            now = self.clock.now()
            self._sync(now)
        arrived = [r for r in self._replies if r[0] <= now]
        if not arrived:
            return None
        newest = max(arrived, key=lambda r: r[0])
        self._replies = [r for r in self._replies if r[0] > now]
        t_arrive, est, q, _ = newest
        return Reading(q_rad=q, t_reply=t_arrive, t_sampled=est)

    def true_position(self) -> tuple[float, float]:
        """Ground truth hardware cannot give: ``(t, q)``.

        The simulated shaft angle q (rad) at the last internal tick t (s,
        channel clock) up to now.
        """
        self._sync(self.clock.now())
        return self._t_origin + self.plant.time, float(self.plant.q[0])

    def torque_off(self) -> None:
        now = self.clock.now()
        self._sync(now)
        # Like a goal: the servo's next tick takes it, not the one under way.
        nxt = math.ceil((now - self._t_origin) / self.plant.dt - 1e-9)
        self.plant.step(max(0, nxt - self.plant.ticks))
        self.plant.mode[:] = MODE_OFF
        self.torque_enabled = False

    def close(self) -> None:
        self._pending.clear()
        self._replies.clear()


def _setup(fn: Any, *args: Any, tries: int = 3) -> Any:
    """A set-up transaction, tried again after a timeout or a garbled reply.

    Only for the few transactions before a run (a loaded machine or a slow
    adapter can lose one); the loop itself never retries, it keeps time.
    """
    from ax12lab.errors import BusTimeout, CorruptReply

    for attempt in range(tries):
        try:
            return fn(*args)
        except (BusTimeout, CorruptReply):
            if attempt == tries - 1:
                raise
    return None


class BusChannel:
    """A servo on a Dynamixel bus: WRITE goal_position, READ present_position.

    Parameters
    ----------
    bus : ax12lab.bus.Bus
        An open bus (real port, pty, or the in-process simulated bus).
    servo_id : int
        The servo's ID.
    params : ServoParams
        For the count grid (resolution, max count).
    enable_torque : bool
        Write torque_enable = 1 at construction (default True).
    """

    name = "dynamixel"
    streaming = False

    def __init__(
        self, bus: Any, servo_id: int = 1, params: ServoParams | None = None, *, enable_torque=True
    ) -> None:
        self.bus = bus
        self.id = int(servo_id)
        self.params = params if params is not None else ServoParams.paper()
        self.clock: Clock = bus.link.clock
        baud = float(getattr(bus.link, "baudrate", 1_000_000))
        # WRITE goal_position is 9 bytes on the wire; it acts once received.
        self.goal_latency_s = 9 * 10.0 / baud
        self._read_wire_s = 8 * 10.0 / baud
        self.send_errors = 0
        self.margin_counts: int | None = None
        self.punch_v: float | None = None
        try:
            # What the preview controller models: the compliance deadband and punch.
            m_cw = _setup(bus.read, self.id, "cw_compliance_margin")
            m_ccw = _setup(bus.read, self.id, "ccw_compliance_margin")
            self.margin_counts = round(0.5 * (m_cw + m_ccw))
            self.punch_v = _setup(bus.read, self.id, "punch") / 1023 * self.params.supply_v
        except OSError:
            pass
        if enable_torque:
            _setup(bus.write, self.id, "torque_enable", 1)

    def send_goal(self, goal_rad: float) -> None:
        from ax12lab.errors import DynamixelError

        try:
            self.bus.write(self.id, "goal_position", goal_to_counts(self.params, goal_rad))
        except DynamixelError:
            # The packet went out; only its status reply was lost, late or
            # flagged. The loop goes on (a vanished port raises LinkError).
            self.send_errors += 1

    def measure(self, deadline: float) -> Reading | None:
        from ax12lab.errors import DynamixelError

        t_req = self.clock.now()
        try:
            raw = self.bus.read(self.id, "present_position")
        except DynamixelError:
            return None
        t_reply = self.clock.now()
        if t_reply > deadline:
            return None
        return Reading(
            q_rad=float(raw) * self.params.position_resolution_rad,
            t_reply=t_reply,
            t_sampled=t_req + self._read_wire_s - 0.5 * self.params.control_period_s,
        )

    def torque_off(self) -> None:
        with contextlib.suppress(OSError):
            self.bus.write(self.id, "torque_enable", 0)

    def close(self) -> None:
        self.bus.close()


@dataclass(frozen=True)
class RelayTiming:
    """Where, inside one CM-510 relay cycle, the goal acts and the position is read.

    Times from the moment the relay has the whole goal word to: the servo
    acting on the goal (``goal_s``), the servo sampling its position for the
    READ (``sample_s``) and the position word leaving the relay
    (``reply_s``), s. The defaults are the ax12lab relay
    (:mod:`ax12lab.sim.cm510`: 100 us poll, WRITE, status, 100 us step,
    READ, status) on a 1 Mbps bus with the factory 500 us Return Delay Time.
    """

    goal_s: float = 0.226e-3
    sample_s: float = 0.99e-3
    reply_s: float = 1.57e-3


class ZigbeeChannel:
    """A servo behind the CM-510 relay, over the RC-100 / Zigbee radio.

    Each goal word goes out; the relay writes it, reads the present position
    and sends it back as a word, about one round trip (~10 ms) later. The
    channel is streaming: :meth:`measure` returns the newest word received,
    waiting until the deadline only when a reply is still in flight.

    The link's one-way latency is not known in advance on real hardware, so
    :meth:`calibrate` measures the round trip with a few goal words that
    hold the servo still, and splits it with the relay's known timing
    (:class:`RelayTiming`) and the UART frame time: that gives
    ``goal_latency_s`` (send -> the goal acts) and the instant each position
    was sampled.

    Parameters
    ----------
    client : ax12lab.link.zigbee.ZigbeeClient
    servo_id : int
    params : ServoParams
    relay : RelayTiming, optional
    """

    name = "zigbee"
    streaming = True

    def __init__(
        self,
        client: Any,
        servo_id: int = 1,
        params: ServoParams | None = None,
        *,
        relay: RelayTiming | None = None,
    ) -> None:
        self.client = client
        self.id = int(servo_id)
        self.params = params if params is not None else ServoParams.paper()
        self.clock: Clock = client.clock
        self.relay = relay or RelayTiming()
        baud = float(getattr(client.link, "baudrate", 57_600) or 57_600)
        self.frame_s = 6 * 10.0 / baud
        self.round_trip_s = math.nan
        self._set_radio(2.15e-3)
        self._in_flight = False
        self._pending_word: tuple[float, float] | None = None
        self._last: float | None = None
        self._res = self.params.position_resolution_rad

    def _set_radio(self, radio_s: float) -> None:
        self.radio_s = max(0.0, radio_s)
        # PC UART -> radio -> robot-side UART -> relay.
        to_relay = 2 * self.frame_s + self.radio_s
        self.goal_latency_s = to_relay + self.relay.goal_s
        self.sample_offset_s = to_relay + self.relay.sample_s
        self.return_latency_s = (
            self.relay.reply_s - self.relay.sample_s + 2 * self.frame_s + self.radio_s
        )

    def calibrate(self, hold_rad: float, n: int = 10, timeout_s: float = 0.05) -> float:
        """Measure the round trip with ``n`` goal words at ``hold_rad`` (rad).

        Returns the median round trip, s, and sets the latency estimates.

        Raises
        ------
        TimeoutError
            No word came back at all (relay off, wrong ID, radio not paired).
        """
        rts = []
        for _ in range(n):
            t0 = self.clock.now()
            q = self.client.transact(self.id, hold_rad, timeout=timeout_s)
            if q is not None:
                rts.append(self.clock.now() - t0)
                self._last = q
        if not rts:
            raise TimeoutError(
                f"no position word came back from servo {self.id} through the CM-510 in "
                f"{n} tries of {timeout_s * 1e3:.0f} ms: "
                "check the relay, the servo ID and the radio"
            )
        self.round_trip_s = float(np.median(rts))
        fixed = 4 * self.frame_s + self.relay.reply_s
        self._set_radio((self.round_trip_s - fixed) / 2)
        return self.round_trip_s

    def _take(self, deadline: float) -> bool:
        """Wait for one word until ``deadline``; keep it with its arrival time."""
        got = self.client.receive_position(deadline)
        if got is None:
            return False
        if got[0] == self.id:
            self._pending_word = (float(got[1]), self.clock.now())
        return True

    def idle_until(self, t: float) -> None:
        """Wait until ``t`` (s) listening, so each word gets its arrival time.

        Without this a word that arrived while the loop slept would be
        stamped when the loop next looked, up to a period late.
        """
        while self.clock.now() < t and self._take(t):
            pass
        self.clock.sleep_until(t)

    def measure(self, deadline: float) -> Reading | None:
        now = self.clock.now()
        # Anything already waiting first (newest wins), then the reply in flight.
        while self._take(now):
            pass
        if self._pending_word is None and self._in_flight:
            while self.clock.now() < deadline and self._pending_word is None:
                if not self._take(deadline):
                    break
        if self._pending_word is None:
            return None
        q, t_reply = self._pending_word
        self._pending_word = None
        self._in_flight = False
        self._last = q
        age = self.return_latency_s + 0.5 * self.params.control_period_s
        return Reading(q_rad=q, t_reply=t_reply, t_sampled=t_reply - age)

    def send_goal(self, goal_rad: float) -> None:
        self.client.send_goal(self.id, goal_to_counts(self.params, goal_rad) * self._res)
        self._in_flight = True

    def torque_off(self, tries: int = 2) -> None:
        """Switch the servo's torque off through the relay; best effort, never raises.

        Sends the relay's torque-off command word (servo ID field 63, see
        :mod:`ax12lab.link.zigbee`) and waits for the relay's answer, the
        servo's position word, up to three round trips; if a goal was still
        unanswered its position word comes first and is waited for too.
        Without an answer (a lost word, or a relay without the command) the
        word is sent again, ``tries`` times in all. Waiting also lets an
        in-process simulation run until the relay has acted.
        """
        client = self.client
        rt = self.round_trip_s if math.isfinite(self.round_trip_s) else 0.02
        # Words still due: the reply to an unanswered goal, then the acknowledgement.
        expect = 2 if self._in_flight and self._pending_word is None else 1
        try:
            for _ in range(tries):
                client.send_torque_off(self.id)
                seen = client.words_received
                deadline = self.clock.now() + 3 * rt
                while client.words_received - seen < expect:
                    if client.receive_word(deadline) is None:
                        break
                if client.words_received - seen >= expect:
                    break
                expect = 1
        except (OSError, ValueError):
            pass
        self._in_flight = False
        self._pending_word = None

    def close(self) -> None:
        self.client.link.close()


def _attach_bus_truth(channel: Any, sim_bus: Any, servo_id: int) -> None:
    col = list(sim_bus.ids).index(servo_id)

    def true_position() -> tuple[float, float]:
        # The plant stands at the last whole tick; say which instant that is.
        sim_bus.advance_plant()
        return sim_bus.last_tick_time, float(sim_bus.plant.q[col])

    channel.true_position = true_position


def open_bus_channel(
    port: str | None,
    *,
    params: ServoParams,
    baudrate: int | None = None,
    servo_id: int = 1,
    seed: int = 0,
    q0: float = CENTER_RAD,
) -> BusChannel:
    """A :class:`BusChannel` on ``port``, or on the in-process simulated bus when None."""
    from ax12lab.bus import Bus
    from ax12lab.link import open_link

    if port is None:
        link = open_link(f"sim:?ids={servo_id}", params=params, q0=q0)
        bus = Bus(link)
        ch = BusChannel(bus, servo_id, params)
        _attach_bus_truth(ch, link.bus, servo_id)
        return ch
    bus = Bus.open(port, baudrate or 1_000_000)
    try:
        return BusChannel(bus, servo_id, params)
    except BaseException:
        bus.close()
        raise


def open_zigbee_channel(
    port: str | None,
    *,
    params: ServoParams,
    baudrate: int | None = None,
    servo_id: int = 1,
    seed: int = 0,
    q0: float = CENTER_RAD,
) -> ZigbeeChannel:
    """A :class:`ZigbeeChannel` on ``port`` (a ZIG2Serial dongle or a pty), or in-process."""
    from ax12lab.link import open_link
    from ax12lab.link.zigbee import ZigbeeClient

    if port is None:
        link = open_link(f"sim:zigbee?ids={servo_id}&seed={int(seed)}", params=params, q0=q0)
    else:
        link = open_link(port, baudrate or 57_600)
    ch = ZigbeeChannel(ZigbeeClient(link), servo_id, params)
    if port is None:
        _attach_bus_truth(ch, link.bus, servo_id)
    return ch
