"""Incremental Protocol 1.0 parser: any bytes in, packets and parse errors out.

In the style of h11: the parser holds no I/O and never blocks. Feed it bytes
as they arrive, split anywhere; it returns the complete packets found and a
:class:`ParseError` for every stretch of bytes it had to throw away. It skips
garbage, resynchronises on the next ``FF FF`` after a bad header, reports
checksum errors with the id (and instruction) of the damaged packet, never
raises on any byte string, and keeps at most one unfinished packet
(< :data:`~ax12lab.protocol.packets.MAX_PACKET_SIZE` bytes) buffered.

One parser reads one direction: ``PacketParser("status")`` on the client
side, ``PacketParser("instruction")`` on the servo (simulator) side.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ax12lab.protocol.packets import (
    BROADCAST_ID,
    HEADER,
    MAX_ID,
    MAX_PARAMS,
    InstructionPacket,
    StatusPacket,
)

#: Longest stretch of discarded bytes quoted in a ParseError (the count is exact).
MAX_QUOTED = 64


@dataclass(frozen=True, slots=True)
class ParseError:
    """Bytes the parser discarded, and why.

    Attributes
    ----------
    reason : str
        ``"garbage"`` (bytes outside any packet), ``"checksum"`` (a complete
        packet whose checksum is wrong), ``"length"`` (a header whose LEN
        cannot be right), ``"id"`` (a header with an id that cannot occur
        in this direction, e.g. 0xFE in a status packet) or ``"incomplete"``
        (a header whose packet never completed: a valid packet began inside
        it, or :meth:`flush` gave up on it).
    data : bytes
        The bytes concerned (for garbage, the first :data:`MAX_QUOTED`).
    id : int or None
        The packet's id when a header was seen.
    instruction : int or None
        The instruction code of a damaged instruction packet, when known.
    discarded : int
        How many bytes this event threw away.
    """

    reason: str
    data: bytes
    id: int | None = None
    instruction: int | None = None
    discarded: int = 0


def _incomplete(dropped: bytearray) -> ParseError:
    return ParseError("incomplete", bytes(dropped[:MAX_QUOTED]), None, None, len(dropped))


Packet = StatusPacket | InstructionPacket
Event = StatusPacket | InstructionPacket | ParseError


class PacketParser:
    """Incremental parser for one direction of a Protocol 1.0 bus.

    Parameters
    ----------
    kind : {"status", "instruction"}
        Which packets to expect.
    max_params : int
        Longest parameter field accepted (default 253, the protocol's
        limit). A header announcing more is reported as ``"length"`` and
        skipped at once, instead of waiting for bytes that will not come.

    Attributes
    ----------
    discarded : int
        Total bytes thrown away since creation (or :meth:`reset`).
    packets : int
        Total packets returned.
    """

    def __init__(
        self, kind: Literal["status", "instruction"] = "status", *, max_params: int = MAX_PARAMS
    ) -> None:
        if kind not in ("status", "instruction"):
            raise ValueError(f'kind must be "status" or "instruction", got {kind!r}')
        if not 0 <= max_params <= MAX_PARAMS:
            raise ValueError(f"max_params must be 0..{MAX_PARAMS}, got {max_params!r}")
        self.kind = kind
        self.max_params = max_params
        self._max_id = MAX_ID if kind == "status" else BROADCAST_ID
        self._buf = bytearray()
        self.discarded = 0
        self.packets = 0

    @property
    def buffered(self) -> int:
        """Bytes held back as the start of an unfinished packet."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes and zero the counters."""
        self._buf.clear()
        self.discarded = 0
        self.packets = 0

    def clear(self) -> int:
        """Drop the buffered bytes (e.g. before a new transaction); returns how many."""
        n = len(self._buf)
        self.discarded += n
        self._buf.clear()
        return n

    def feed(self, data: bytes) -> list[Event]:
        """Consume ``data``; return the packets and parse errors it completes.

        Never raises for any ``bytes``-like input. Bytes that may begin a
        packet stay buffered until the next call.
        """
        buf = self._buf
        if not buf and self.kind == "status":
            # Fast path: exactly one whole valid status packet (the usual reply).
            n = len(data)
            if (
                n >= 6
                and data[0] == 0xFF
                and data[1] == 0xFF
                and data[3] + 4 == n
                and data[2] <= MAX_ID
                and data[3] <= self.max_params + 2
                and (~sum(data[2 : n - 1]) & 0xFF) == data[n - 1]
            ):
                self.packets += 1
                return [StatusPacket._trusted(data[2], data[4], bytes(data[5 : n - 1]))]
        buf += data
        events: list[Event] = []
        garbage = bytearray()
        garbage_n = 0
        start = 0  # parse position in buf; the consumed prefix is deleted at the end
        n = len(buf)
        while start < n:
            idx = buf.find(HEADER, start)
            if idx < 0:
                # Keep a trailing FF: it may be the first header byte.
                end = n - 1 if buf[n - 1] == 0xFF else n
                if end > start:
                    garbage_n += end - start
                    if len(garbage) < MAX_QUOTED:
                        garbage += buf[start : min(end, start + MAX_QUOTED - len(garbage))]
                start = end
                break
            if idx > start:
                garbage_n += idx - start
                if len(garbage) < MAX_QUOTED:
                    garbage += buf[start : min(idx, start + MAX_QUOTED - len(garbage))]
                start = idx
            if n - start < 4:
                if n - start == 3 and buf[start + 2] == 0xFF:
                    # FF FF FF: the first FF is noise, the packet may start at the next.
                    garbage_n += 1
                    if len(garbage) < MAX_QUOTED:
                        garbage.append(0xFF)
                    start += 1
                    continue
                break
            pid = buf[start + 2]
            if pid == 0xFF:
                garbage_n += 1
                if len(garbage) < MAX_QUOTED:
                    garbage.append(0xFF)
                start += 1
                continue
            length = buf[start + 3]
            if pid > self._max_id or length < 2 or length > self.max_params + 2:
                self._flush_garbage(events, garbage, garbage_n)
                garbage = bytearray()
                garbage_n = 0
                reason = "id" if pid > self._max_id else "length"
                # Drop only the header: a real packet may begin right after it.
                events.append(ParseError(reason, bytes(buf[start : start + 4]), pid, None, 2))
                self.discarded += 2
                start += 2
                continue
            total = 4 + length
            if n - start < total:
                # Still incomplete. If a complete, valid packet already sits inside
                # the announced span, the header was noise (e.g. a stray FF FF before
                # a real packet): give it up now rather than swallow what follows.
                k = buf.find(HEADER, start + 2)
                while 0 <= k <= n - 6:
                    if self._valid_at(buf, k, n):
                        break
                    k = buf.find(HEADER, k + 1)
                else:
                    break
                self._flush_garbage(events, garbage, garbage_n)
                garbage = bytearray()
                garbage_n = 0
                events.append(
                    ParseError("incomplete", bytes(buf[start:k][:MAX_QUOTED]), pid, None, k - start)
                )
                self.discarded += k - start
                start = k
                continue
            end = start + total
            body = buf[start + 2 : end - 1]
            if (~sum(body) & 0xFF) != buf[end - 1]:
                self._flush_garbage(events, garbage, garbage_n)
                garbage = bytearray()
                garbage_n = 0
                # Resume at a header inside the bad packet only if a complete, valid
                # packet starts there (a real packet behind a false header); a bare
                # FF FF among damaged params must not start a phantom packet.
                cut = end
                k = buf.find(HEADER, start + 1, end)
                while 0 <= k < end:
                    if self._valid_at(buf, k, n):
                        cut = k
                        break
                    k = buf.find(HEADER, k + 1, end)
                instr = buf[start + 4] if self.kind == "instruction" else None
                events.append(
                    ParseError("checksum", bytes(buf[start:end]), pid, instr, cut - start)
                )
                self.discarded += cut - start
                start = cut
                continue
            self._flush_garbage(events, garbage, garbage_n)
            garbage = bytearray()
            garbage_n = 0
            code = buf[start + 4]
            params = bytes(buf[start + 5 : end - 1])
            if self.kind == "status":
                events.append(StatusPacket._trusted(pid, code, params))
            else:
                events.append(InstructionPacket(pid, code, params))
            self.packets += 1
            start = end
        self._flush_garbage(events, garbage, garbage_n)
        del buf[:start]
        return events

    def _valid_at(self, buf: bytearray, k: int, n: int) -> bool:
        if n - k < 6:
            return False
        pid, length = buf[k + 2], buf[k + 3]
        if pid > self._max_id or length < 2 or length > self.max_params + 2 or n - k < 4 + length:
            return False
        return (~sum(buf[k + 2 : k + 3 + length]) & 0xFF) == buf[k + 3 + length]

    def flush(self) -> list[Event]:
        """Give up waiting for the buffered packet and salvage what is inside it.

        Call when no more bytes will come (e.g. at a deadline): a false header
        announcing a long packet may be hiding complete packets behind it.
        Returns the packets and parse errors found; the buffer ends empty.
        """
        events = self.feed(b"")
        dropped = bytearray()
        while self._buf:
            # The buffered packet will never complete: its first byte cannot
            # start a packet; drop it and parse what follows.
            dropped.append(self._buf.pop(0))
            self.discarded += 1
            more = self.feed(b"")
            if more:
                events.append(_incomplete(dropped))
                dropped = bytearray()
                events += more
        if dropped:
            events.append(_incomplete(dropped))
        return events

    def _flush_garbage(self, events: list[Event], garbage: bytearray, count: int) -> None:
        if count:
            events.append(ParseError("garbage", bytes(garbage), None, None, count))
            self.discarded += count
