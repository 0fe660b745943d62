"""``Bus``: Dynamixel Protocol 1.0 transactions over any :class:`~ax12lab.link.base.Link`.

One transaction is: encode, write, and (when a reply will come) read the
status packet with a deadline. Everything else follows from doing that
carefully:

- **Timeouts from physics**, not a fixed ~34 ms as in the official SDK::

      timeout = (bytes out + bytes back) x 10 / baud      (wire time)
              + return delay of that servo                 (register 5, cached)
              + processing (EEPROM writes: ~6 ms per byte)
              + adapter latency (FTDI latency timer)       (latency_s)
              + margin_s                                   (USB frames, OS scheduling)

  Deadlines are times on ``link.clock``, so a simulated link on a simulated
  clock runs faster than real time.
- **No busy wait**: reads block in the link until bytes or the deadline arrive.
- **Status Return Level respected** (cached per id): no waiting for a reply
  that will not come; broadcasts never wait.
- **Typed errors**: :class:`~ax12lab.errors.BusTimeout` (id, instruction),
  :class:`~ax12lab.errors.CorruptReply`, :class:`~ax12lab.errors.ServoError`
  (flags; or a :class:`~ax12lab.errors.ServoWarning` for flags in
  ``warn_on``). Replies from another id are discarded and counted.
- **Thread-safe**: one lock around each transaction.

Values here are raw register values; :class:`ax12lab.servo.AX12` gives SI.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

from ax12lab.errors import BusTimeout, CorruptReply, ServoError, ServoWarning
from ax12lab.link.base import Link, LinkError
from ax12lab.protocol.control_table import Register, decode_block, register
from ax12lab.protocol.packets import (
    BROADCAST_ID,
    MAX_ID,
    ErrorFlags,
    Instruction,
    StatusPacket,
    encode_action,
    encode_bulk_read,
    encode_factory_reset,
    encode_ping,
    encode_read,
    encode_reg_write,
    encode_sync_write,
    encode_write,
)
from ax12lab.protocol.parser import PacketParser, ParseError

#: FTDI latency timer default, s: assumed when the adapter's is unknown.
DEFAULT_ADAPTER_LATENCY_S = 0.016
#: Factory Return Delay Time (250 x 2 us), s: assumed for a servo not yet probed.
DEFAULT_RETURN_DELAY_S = 500e-6
#: Time an EEPROM byte write keeps the servo busy, s (facts file: ~6 ms).
EEPROM_WRITE_S_PER_BYTE = 0.006
#: Servo processing before the return delay starts (measured ~18-30 us), s.
PROCESSING_S = 100e-6
#: Address of the last EEPROM byte.
_EEPROM_END = 24
_ADDR_RETURN_DELAY = 5
_ADDR_SRL = 16
_ADDR_ID = 3
_ADDR_BAUD = 4

Reply = Literal["yes", "no", "maybe"]
_NO_ERROR = ErrorFlags(0)


@dataclass
class BusStats:
    """Counters since the bus was opened."""

    transactions: int = 0
    timeouts: int = 0
    corrupt: int = 0
    retries: int = 0
    wrong_id: int = 0
    #: Replies of the right id but the wrong length: the late answer to an
    #: earlier, timed-out instruction; dropped while the bus waits on.
    stale: int = 0
    discarded_bytes: int = 0
    servo_errors: int = 0


@dataclass(frozen=True)
class ScanResult:
    """One servo found by :meth:`Bus.scan`.

    Attributes
    ----------
    id : int
        Its id.
    model : int or None
        Model number (12 = AX-12); None when it answers PING only
        (Status Return Level 0).
    firmware : int or None
        Firmware version (None as above).
    status_return_level : int or None
        0, 1 or 2 (None when unknown).
    return_delay_s : float or None
        Its Return Delay Time, s.
    error : ErrorFlags
        Error bits in its replies (e.g. OVERHEATING); a scan reports them
        instead of raising.
    note : str
        Anything odd, e.g. a corrupt reply (two servos sharing the id?).
    """

    id: int
    model: int | None
    firmware: int | None = None
    status_return_level: int | None = None
    return_delay_s: float | None = None
    error: ErrorFlags = _NO_ERROR
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON dictionary."""
        return {
            "id": self.id,
            "model": self.model,
            "firmware": self.firmware,
            "status_return_level": self.status_return_level,
            "return_delay_s": self.return_delay_s,
            "error": self.error.describe(),
            "note": self.note,
        }


@dataclass
class _ServoInfo:
    status_return_level: int | None = None
    return_delay_s: float | None = None


def _check_target(id: int, *, broadcast: bool) -> int:
    hi = BROADCAST_ID if broadcast else MAX_ID
    if isinstance(id, bool) or not isinstance(id, int) or not 0 <= id <= hi:
        extra = " or 254 (broadcast)" if broadcast else ""
        raise ValueError(f"servo id must be 0..{MAX_ID}{extra}, got {id!r}")
    return id


class Bus:
    """Protocol 1.0 client over a byte link.

    Parameters
    ----------
    link : Link
        The transport (:func:`ax12lab.link.open_link`).
    latency_s : float, optional
        Adapter latency added to every timeout, s. Default: the link's
        ``adapter_latency_s`` (e.g. the FTDI latency timer read from sysfs),
        else 16 ms, the FTDI default.
    margin_s : float
        Extra slack in every timeout, s (USB frames, OS scheduling).
    retries : int
        Extra attempts after a timeout or a corrupt reply (not after a
        ServoError, and never for FACTORY_RESET).
    return_delay_s : float
        Return delay assumed for servos not yet probed, s (factory 500 us).
    status_return_level : int
        Status Return Level assumed for servos not yet probed (factory 2).
    auto_probe : bool
        Before the first instruction to a servo other than PING / READ, read
        its Return Delay Time and Status Return Level once (one READ), so the
        bus neither waits for replies that will not come nor times out early.
    warn_on : ErrorFlags
        Error bits that give a :class:`~ax12lab.errors.ServoWarning` instead
        of raising :class:`~ax12lab.errors.ServoError` (e.g. ``OVERLOAD``).
        The transaction then returns normally.
    owns_link : bool
        Close the link in :meth:`close`.
    echo : bool
        The adapter echoes what it sends (a bare half-duplex circuit, or
        ``loop://``): read back and skip each instruction before its reply.
    """

    def __init__(
        self,
        link: Link,
        *,
        latency_s: float | None = None,
        margin_s: float = 0.002,
        retries: int = 0,
        return_delay_s: float = DEFAULT_RETURN_DELAY_S,
        status_return_level: int = 2,
        auto_probe: bool = True,
        warn_on: ErrorFlags = _NO_ERROR,
        owns_link: bool = True,
        echo: bool = False,
    ) -> None:
        if latency_s is None:
            latency_s = getattr(link, "adapter_latency_s", None)
            if latency_s is None:
                latency_s = DEFAULT_ADAPTER_LATENCY_S
        for name, value in (
            ("latency_s", latency_s),
            ("margin_s", margin_s),
            ("return_delay_s", return_delay_s),
        ):
            if not isinstance(value, int | float) or not 0 <= value < 10:
                raise ValueError(
                    f"{name} must be a time in seconds, 0 <= {name} < 10, got {value!r}"
                )
        if not isinstance(retries, int) or retries < 0:
            raise ValueError(f"retries must be an integer >= 0, got {retries!r}")
        if status_return_level not in (0, 1, 2):
            raise ValueError(f"status_return_level must be 0, 1 or 2, got {status_return_level!r}")
        self.link = link
        self.latency_s = float(latency_s)
        self.margin_s = float(margin_s)
        self.retries = retries
        self.default_return_delay_s = float(return_delay_s)
        self.default_status_return_level = status_return_level
        self.auto_probe = auto_probe
        self.warn_on = ErrorFlags(warn_on)
        self.owns_link = owns_link
        self.echo = echo
        self.stats = BusStats()
        self._servos: dict[int, _ServoInfo] = {}
        self._parser = PacketParser("status")
        self._lock = threading.RLock()
        self._dirty = True  # flush stale input before the first transaction
        self._closed = False
        self._read_packets: dict[tuple[int, int, int], bytes] = {}
        self._busy_until: dict[int, float] = {}
        self._busy_any = 0.0
        self._registers: dict[str, Register] = {}

    @classmethod
    def open(
        cls,
        port: str,
        baudrate: int = 1_000_000,
        *,
        latency_s: float | None = None,
        retries: int = 0,
        link_options: Mapping[str, Any] | None = None,
        **kw: Any,
    ) -> Bus:
        """Open ``port`` (device path, pyserial URL or ``sim:...``) and return a Bus on it.

        Parameters
        ----------
        port : str
            See :func:`ax12lab.link.open_link`.
        baudrate : int
            Line speed, bit/s (AX-12 default 1 000 000).
        latency_s : float, optional
            Adapter latency, s (see the class).
        retries : int
            Extra attempts after a timeout or corrupt reply.
        link_options : Mapping, optional
            Passed to the link's constructor.
        **kw
            Other :class:`Bus` parameters.
        """
        from ax12lab.link import open_link

        link = open_link(port, baudrate, **dict(link_options or {}))
        try:
            return cls(link, latency_s=latency_s, retries=retries, owns_link=True, **kw)
        except BaseException:
            link.close()
            raise

    # ------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Close the bus (and the link if it owns it). Idempotent."""
        with self._lock:
            if not self._closed:
                self._closed = True
                if self.owns_link:
                    self.link.close()

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Bus({self.link!r}, latency_s={self.latency_s:g}, retries={self.retries})"

    # ------------------------------------------------------ per-servo facts
    def assume(
        self,
        id: int,
        *,
        status_return_level: int | None = None,
        return_delay_s: float | None = None,
    ) -> None:
        """Tell the bus a servo's Status Return Level / Return Delay without asking it."""
        _check_target(id, broadcast=False)
        info = self._servos.setdefault(id, _ServoInfo())
        if status_return_level is not None:
            if status_return_level not in (0, 1, 2):
                raise ValueError(
                    f"status_return_level must be 0, 1 or 2, got {status_return_level}"
                )
            info.status_return_level = status_return_level
        if return_delay_s is not None:
            if not 0 <= return_delay_s <= 254 * 2e-6 + 1e-12:
                raise ValueError(f"return_delay_s must be 0..508e-6 s, got {return_delay_s!r}")
            info.return_delay_s = float(return_delay_s)

    def status_return_level(self, id: int) -> int:
        """The Status Return Level the bus assumes for ``id``."""
        info = self._servos.get(id)
        if info is None or info.status_return_level is None:
            return self.default_status_return_level
        return info.status_return_level

    def return_delay_s(self, id: int) -> float:
        """The Return Delay Time the bus assumes for ``id``, s."""
        info = self._servos.get(id)
        if info is None or info.return_delay_s is None:
            return self.default_return_delay_s
        return info.return_delay_s

    def timeout_s(self, id: int, tx_bytes: int, rx_bytes: int, processing_s: float = 0.0) -> float:
        """Deadline budget of one transaction, s (see the module docstring)."""
        return (
            (tx_bytes + rx_bytes) * 10.0 / self.link.baudrate
            + self.return_delay_s(id)
            + PROCESSING_S
            + processing_s
            + self.latency_s
            + self.margin_s
        )

    def probe(self, id: int) -> ScanResult | None:
        """PING ``id``, then read its model, firmware, return delay and status return level.

        Returns None when nothing answers the PING. Caches what it learns.
        """
        _check_target(id, broadcast=False)
        with self._lock:
            try:
                pong = self._transact(
                    id,
                    Instruction.PING,
                    encode_ping(id),
                    0,
                    "yes",
                    check_errors=False,
                )
            except BusTimeout:
                return None
            assert pong is not None
            block = self._read_head(id)
            if block is None:
                return ScanResult(id, None, None, 0, self.return_delay_s(id), pong.error)
            values = decode_block(0, block.params)
            return ScanResult(
                id,
                values["model_number"],
                values["firmware_version"],
                values["status_return_level"],
                values["return_delay_time"] * 2e-6,
                ErrorFlags(pong.error | block.error),
            )

    def _read_head(self, id: int) -> StatusPacket | None:
        """READ addresses 0..16 (model .. status return level) and cache; None at SRL 0."""
        try:
            block = self._transact(
                id,
                Instruction.READ,
                encode_read(id, 0, _ADDR_SRL + 1),
                _ADDR_SRL + 1,
                "yes",
                check_errors=False,
            )
        except BusTimeout:
            # Answers PING but not READ: Status Return Level 0.
            self.assume(id, status_return_level=0)
            return None
        assert block is not None
        self._learn(id, 0, block.params)
        return block

    def _learn(self, id: int, address: int, data: bytes) -> None:
        """Update the per-servo cache from bytes read from / written to ``address``."""
        info = self._servos.setdefault(id, _ServoInfo())
        end = address + len(data)
        if address <= _ADDR_RETURN_DELAY < end:
            info.return_delay_s = data[_ADDR_RETURN_DELAY - address] * 2e-6
        if address <= _ADDR_SRL < end:
            level = data[_ADDR_SRL - address]
            info.status_return_level = level if level <= 2 else 2

    def _ensure_known(self, id: int) -> None:
        if not self.auto_probe or id == BROADCAST_ID:
            return
        info = self._servos.get(id)
        if info is None or info.status_return_level is None:
            self.probe(id)
            self._servos.setdefault(id, _ServoInfo())
            info = self._servos[id]
            if info.status_return_level is None:
                # Nothing answered: keep the defaults, but do not probe again.
                info.status_return_level = self.default_status_return_level

    # ------------------------------------------------------------ transport
    def _transact(
        self,
        id: int,
        instruction: Instruction,
        packet: bytes,
        n_params: int,
        reply: Reply,
        *,
        processing_s: float = 0.0,
        accept_ids: tuple[int, ...] = (),
        retry: bool = True,
        check_errors: bool = True,
        attempts: int | None = None,
    ) -> StatusPacket | None:
        if attempts is None:
            attempts = 1 + (self.retries if retry else 0)
        with self._lock:
            if self._closed:
                raise LinkError("the bus is closed")
            for attempt in range(attempts):
                if attempt:
                    self.stats.retries += 1
                try:
                    return self._once(
                        id,
                        instruction,
                        packet,
                        n_params,
                        reply,
                        processing_s,
                        accept_ids,
                        check_errors,
                    )
                except (BusTimeout, CorruptReply):
                    if attempt == attempts - 1:
                        raise
        raise AssertionError("unreachable")  # pragma: no cover

    def _once(
        self,
        id: int,
        instruction: Instruction,
        packet: bytes,
        n_params: int,
        reply: Reply,
        processing_s: float,
        accept_ids: tuple[int, ...],
        check_errors: bool,
    ) -> StatusPacket | None:
        link = self.link
        parser = self._parser
        if self._dirty:
            link.reset_input_buffer()
            parser.clear()
            self._dirty = False
        if self._busy_any:
            self._wait_not_busy(id)
        self.stats.transactions += 1
        link.write(packet)
        if self.echo:
            self._skip_echo(id, instruction, packet)
        if reply == "no":
            return None
        expected = 6 + n_params
        info = self._servos.get(id)
        delay = info.return_delay_s if info is not None else None
        timeout = (
            (len(packet) + expected) * 10.0 / link.baudrate
            + (self.default_return_delay_s if delay is None else delay)
            + (PROCESSING_S + processing_s + self.latency_s + self.margin_s)
        )
        deadline = link.clock.now() + timeout
        return self._receive(
            id, instruction, n_params, reply, timeout, deadline, accept_ids, check_errors, None
        )

    def _receive(
        self,
        id: int,
        instruction: int,
        n_params: int,
        reply: Reply,
        timeout: float,
        deadline: float,
        accept_ids: tuple[int, ...],
        check_errors: bool,
        data: bytes | None,
    ) -> StatusPacket | None:
        """Read until the reply from ``id`` (``data``: bytes already read, if any)."""
        link = self.link
        parser = self._parser
        expected = 6 + n_params
        received = 0
        stale: tuple[str, bytes] | None = None
        discarded_before = parser.discarded
        try:
            first = data is None
            while True:
                if data is None:
                    data = link.read(max(1, expected - parser.buffered), deadline)
                if first and len(data) == expected and not parser.buffered:
                    # Fast path: the whole reply from the right servo in one read.
                    first = False
                    if (
                        data[2] == id
                        and data[0] == 0xFF
                        and data[1] == 0xFF
                        and data[3] == n_params + 2
                        and (~sum(data[2 : expected - 1]) & 0xFF) == data[expected - 1]
                    ):
                        event = StatusPacket._trusted(id, data[4], data[5 : expected - 1])
                        if event.error and check_errors:
                            self._servo_error(id, instruction, event)
                        return event
                first = False
                if data:
                    received += len(data)
                    events = parser.feed(data)
                    data = None
                else:
                    data = None
                    events = parser.flush()
                    if not events:
                        if stale is not None:
                            # Only answers of the wrong length came: an echoing
                            # adapter, or a servo that answers something else.
                            self.stats.corrupt += 1
                            self._dirty = True
                            raise CorruptReply(id, instruction, stale[0], stale[1])
                        if reply == "maybe":
                            return None
                        self.stats.timeouts += 1
                        self._dirty = True
                        raise BusTimeout(id, instruction, timeout, received)
                for event in events:
                    if isinstance(event, ParseError):
                        if event.reason == "checksum" and event.id in (id, *accept_ids):
                            self.stats.corrupt += 1
                            self._dirty = True
                            raise CorruptReply(id, instruction, "checksum", event.data)
                        continue
                    assert isinstance(event, StatusPacket)
                    if event.id != id and event.id not in accept_ids:
                        self.stats.wrong_id += 1
                        continue
                    if len(event.params) != n_params:
                        # A valid packet of the wrong size is not noise (the
                        # checksum holds): it answers an earlier instruction that
                        # timed out. Drop it and keep waiting for this one's.
                        self.stats.stale += 1
                        stale = (
                            f"length: {len(event.params)} data bytes, expected {n_params} "
                            "(a late reply to an earlier instruction, or an adapter that "
                            "echoes what it sends: try echo=True)",
                            event.encode(),
                        )
                        continue
                    if parser.buffered:
                        self._dirty = True
                    if event.error and check_errors:
                        self._servo_error(id, instruction, event)
                    return event
        finally:
            self.stats.discarded_bytes += parser.discarded - discarded_before

    def _skip_echo(self, id: int, instruction: int, packet: bytes) -> None:
        deadline = (
            self.link.clock.now()
            + len(packet) * 10.0 / self.link.baudrate
            + self.latency_s
            + self.margin_s
        )
        got = b""
        while len(got) < len(packet):
            chunk = self.link.read(len(packet) - len(got), deadline)
            if not chunk:
                break
            got += chunk
        if got != packet:
            self._dirty = True
            raise CorruptReply(id, instruction, "echo differs from what was sent", got)

    def _servo_error(self, id: int, instruction: int, reply: StatusPacket) -> None:
        self.stats.servo_errors += 1
        flags = ErrorFlags(reply.error)
        if flags & ~self.warn_on:
            raise ServoError(id, instruction, flags, reply)
        warnings.warn(
            f"servo {id} reports {flags.describe()} (error byte 0x{int(flags):02X})",
            ServoWarning,
            stacklevel=5,
        )

    def _write_reply(self, id: int) -> Reply:
        if id == BROADCAST_ID:
            return "no"
        return "yes" if self.status_return_level(id) >= 2 else "no"

    # ----------------------------------------------------------- operations
    def ping(self, id: int) -> int | None:
        """PING ``id``; return its model number (12 for an AX-12).

        Returns None when the servo answers PING but not READ (Status
        Return Level 0). Raises :class:`~ax12lab.errors.BusTimeout` when
        nothing answers.
        """
        _check_target(id, broadcast=False)
        with self._lock:
            self._transact(id, Instruction.PING, encode_ping(id), 0, "yes", check_errors=False)
            if self.status_return_level(id) == 0:
                return None
            block = self._read_head(id)
            return None if block is None else int.from_bytes(block.params[0:2], "little")

    def scan(
        self, ids: Iterable[int] = range(MAX_ID + 1), *, progress: Any = None
    ) -> list[ScanResult]:
        """PING every id in ``ids``; return the servos that answer.

        Parameters
        ----------
        ids : iterable of int
            Ids to try (default 0..253). Each absent id costs 1 + retries timeouts.
        progress : callable, optional
            Called with each id after it is tried (for progress bars).
        """
        ids = [_check_target(i, broadcast=False) for i in ids]
        found: list[ScanResult] = []
        for i in ids:
            try:
                result = self.probe(i)
            except CorruptReply as exc:
                result = ScanResult(i, None, note=f"corrupt reply: {exc.reason}")
            if result is not None:
                found.append(result)
            if progress is not None:
                progress(i)
        return found

    def read_bytes(self, id: int, address: int, length: int) -> bytes:
        """READ ``length`` raw bytes from ``address`` of servo ``id``."""
        key = (id, address, length)
        packet = self._read_packets.get(key)
        if packet is None:
            _check_target(id, broadcast=False)
            packet = encode_read(id, address, length)
            if len(self._read_packets) < 4096:
                self._read_packets[key] = packet
        with self._lock:
            info = self._servos.get(id)
            level = None if info is None else info.status_return_level
            if (self.default_status_return_level if level is None else level) == 0:
                raise ValueError(
                    f"servo {id} has Status Return Level 0: it answers PING only, never READ; "
                    "write status_return_level 1 or 2 to read from it"
                )
            if self._dirty or self._busy_any or self.echo or self._closed:
                reply = self._transact(id, Instruction.READ, packet, length, "yes")
            else:
                reply = self._lean_read(id, packet, length, info)
            assert reply is not None
            if address <= _ADDR_SRL:
                self._learn(id, address, reply.params)
            return reply.params

    def _lean_read(
        self, id: int, packet: bytes, length: int, info: _ServoInfo | None
    ) -> StatusPacket | None:
        """The common READ, with as little Python as possible (the CPU per round trip)."""
        link = self.link
        self.stats.transactions += 1
        link.write(packet)
        expected = 6 + length
        delay = None if info is None else info.return_delay_s
        timeout = (
            (len(packet) + expected) * 10.0 / link.baudrate
            + (self.default_return_delay_s if delay is None else delay)
            + (PROCESSING_S + self.latency_s + self.margin_s)
        )
        deadline = link.clock.now() + timeout
        data = link.read(expected, deadline)
        if (
            len(data) == expected
            and data[2] == id
            and data[0] == 0xFF
            and data[1] == 0xFF
            and data[3] == length + 2
            and (~sum(data[2 : expected - 1]) & 0xFF) == data[expected - 1]
            and not self._parser.buffered
        ):
            event = StatusPacket._trusted(id, data[4], data[5 : expected - 1])
            if event.error:
                self._servo_error(id, Instruction.READ, event)
            return event
        try:
            return self._receive(
                id, Instruction.READ, length, "yes", timeout, deadline, (), True, data
            )
        except (BusTimeout, CorruptReply):
            if not self.retries:
                raise
        self.stats.retries += 1
        return self._transact(id, Instruction.READ, packet, length, "yes", attempts=self.retries)

    def read(self, id: int, reg: str | int | Register) -> int:
        """Raw value of register ``reg`` (name, address or Register) of servo ``id``."""
        r = self._registers.get(reg) if type(reg) is str else None
        if r is None:
            r = register(reg)
            if type(reg) is str:
                self._registers[reg] = r
        return int.from_bytes(self.read_bytes(id, r.address, r.size), "little")

    def read_block(
        self, id: int, first: str | int | Register, last: str | int | Register
    ) -> dict[str, int]:
        """Raw values of the registers ``first`` .. ``last`` (inclusive) in one READ.

        Example: ``read_block(1, "present_position", "present_temperature")``.
        """
        a, b = register(first), register(last)
        if b.address < a.address:
            raise ValueError(f"{b.name} (address {b.address}) comes before {a.name}; swap them")
        length = b.address + b.size - a.address
        data = self.read_bytes(id, a.address, length)
        return decode_block(a.address, data)

    def _prepare_write(self, reg: str | int | Register, value: int) -> tuple[Register, bytes]:
        r = register(reg)
        return r, r.encode(r.validate(value))

    def _write_like(
        self, id: int, instruction: Instruction, r: Register, data: bytes, packet: bytes
    ) -> None:
        with self._lock:
            if id != BROADCAST_ID:
                self._ensure_known(id)
            reply = self._write_reply(id)
            accept: tuple[int, ...] = ()
            processing = 0.0
            if instruction == Instruction.WRITE and r.address < _EEPROM_END:
                eeprom_bytes = min(r.address + len(data), _EEPROM_END) - r.address
                processing = EEPROM_WRITE_S_PER_BYTE * eeprom_bytes
            touched = range(r.address, r.address + len(data))
            if instruction == Instruction.WRITE and id != BROADCAST_ID:
                if _ADDR_SRL in touched or _ADDR_BAUD in touched:
                    # Whether the reply follows the old or new level / baud is not documented.
                    reply = "maybe"
                if _ADDR_ID in touched:
                    accept = (data[_ADDR_ID - r.address],)
                if _ADDR_RETURN_DELAY in touched:
                    new = data[_ADDR_RETURN_DELAY - r.address] * 2e-6
                    self.assume(id, return_delay_s=max(new, self.return_delay_s(id)))
            self._transact(
                id, instruction, packet, 0, reply, processing_s=processing, accept_ids=accept
            )
            if instruction == Instruction.WRITE:
                targets = [id] if id != BROADCAST_ID else list(self._servos)
                for t in targets:
                    self._learn(t, r.address, data)
                if _ADDR_ID in touched and id != BROADCAST_ID:
                    new_id = data[_ADDR_ID - r.address]
                    self._servos[new_id] = self._servos.pop(id, _ServoInfo())
                    self._mark_busy(new_id, processing)
                if processing:
                    self._mark_busy(id, processing)

    def _mark_busy(self, id: int, duration_s: float) -> None:
        """The servo writes its EEPROM for ``duration_s`` and ignores the bus meanwhile."""
        until = self.link.clock.now() + duration_s
        self._busy_until[id] = max(until, self._busy_until.get(id, 0.0))
        self._busy_any = max(self._busy_any, until)

    def _wait_not_busy(self, id: int) -> None:
        clock = self.link.clock
        now = clock.now()
        if now >= self._busy_any:
            self._busy_until.clear()
            return
        if id == BROADCAST_ID:
            until = self._busy_any
        else:
            until = max(self._busy_until.get(id, 0.0), self._busy_until.get(BROADCAST_ID, 0.0))
        if until > now:
            clock.sleep_until(until)

    def write(self, id: int, reg: str | int | Register, value: int) -> None:
        """WRITE raw ``value`` to register ``reg`` of servo ``id`` (254 = broadcast).

        The value is validated first (:meth:`Register.validate`): a read-only
        register or an out-of-range value raises ValueError and nothing is sent.
        """
        _check_target(id, broadcast=True)
        r, data = self._prepare_write(reg, value)
        self._write_like(id, Instruction.WRITE, r, data, encode_write(id, r.address, data))

    def write_block(self, id: int, values: Mapping[str | int, int]) -> None:
        """WRITE several contiguous registers in one packet, e.g. goal position + speed.

        Parameters
        ----------
        id : int
            Servo id (254 = broadcast).
        values : Mapping
            ``{register: raw value}``; the registers must be adjacent (no gap).
        """
        _check_target(id, broadcast=True)
        regs = sorted(((register(k), v) for k, v in values.items()), key=lambda kv: kv[0].address)
        if not regs:
            raise ValueError("write_block needs at least one {register: value}")
        data = b""
        for (r, v), nxt in zip(regs, [*regs[1:], None], strict=True):
            data += r.encode(r.validate(v))
            if nxt is not None and nxt[0].address != r.address + r.size:
                raise ValueError(
                    f"write_block registers must be adjacent: {r.name} (address {r.address}) "
                    f"is not followed by {nxt[0].name} (address {nxt[0].address})"
                )
        first = regs[0][0]
        self._write_like(id, Instruction.WRITE, first, data, encode_write(id, first.address, data))

    def reg_write(self, id: int, reg: str | int | Register, value: int) -> None:
        """REG_WRITE: load ``value`` into ``reg``, to take effect at the next ACTION."""
        _check_target(id, broadcast=True)
        r, data = self._prepare_write(reg, value)
        self._write_like(id, Instruction.REG_WRITE, r, data, encode_reg_write(id, r.address, data))

    def action(self, id: int = BROADCAST_ID) -> None:
        """ACTION: execute the registered writes (broadcast by default: no reply)."""
        _check_target(id, broadcast=True)
        with self._lock:
            if id != BROADCAST_ID:
                self._ensure_known(id)
            self._transact(id, Instruction.ACTION, encode_action(id), 0, self._write_reply(id))

    def factory_reset(self, id: int) -> None:
        """FACTORY_RESET servo ``id``: every register to its default, id 1, 1 Mbps.

        Never retried and never broadcast (it would renumber every servo to 1).
        """
        _check_target(id, broadcast=False)
        with self._lock:
            self._ensure_known(id)
            self._transact(
                id,
                Instruction.FACTORY_RESET,
                encode_factory_reset(id),
                0,
                "maybe" if self._write_reply(id) == "yes" else "no",
                processing_s=EEPROM_WRITE_S_PER_BYTE * 20,
                retry=False,
            )
            self._mark_busy(id, EEPROM_WRITE_S_PER_BYTE * 20)
            self._mark_busy(1, EEPROM_WRITE_S_PER_BYTE * 20)
            self._servos.pop(id, None)
            self._servos.pop(1, None)

    def sync_write(self, reg: str | int | Register, values: Mapping[int, int]) -> None:
        """SYNC_WRITE one register of several servos in one broadcast packet (no reply).

        Parameters
        ----------
        reg : str or int or Register
            The register (e.g. ``"goal_position"``).
        values : Mapping[int, int]
            ``{id: raw value}``; each value validated first.
        """
        r = register(reg)
        data = {}
        for i, v in values.items():
            _check_target(i, broadcast=False)
            try:
                data[i] = r.encode(r.validate(v))
            except ValueError as exc:
                raise ValueError(f"servo {i}: {exc}") from None
        packet = encode_sync_write(r.address, r.size, data)
        with self._lock:
            self._transact(BROADCAST_ID, Instruction.SYNC_WRITE, packet, 0, "no")
            for i, chunk in data.items():
                self._learn(i, r.address, chunk)

    def bulk_read(self, *args: Any, **kwargs: Any) -> None:
        """Refused: AX servos do not support BULK_READ; use :meth:`read_block` per id."""
        encode_bulk_read(*args, **kwargs)
