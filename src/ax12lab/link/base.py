"""The byte link: the boundary below which nothing is known about packets.

Above it, ``Bus`` and the control loop do not know whether the bytes go to a
real USB2Dynamixel / U2D2, a pseudo-terminal served by ``ax12lab sim serve``,
a Zigbee dongle, or straight into an in-process simulator. Every link carries
its :class:`~ax12lab.clock.Clock`, and deadlines are times on that clock, so
an in-process simulated link runs on simulated time.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ax12lab.clock import Clock


class LinkError(OSError):
    """The transport failed (port vanished, closed, I/O error)."""


@runtime_checkable
class Link(Protocol):
    """A half-duplex byte transport with deadlines.

    Attributes
    ----------
    clock : Clock
        The clock that deadlines refer to.
    baudrate : int
        Line speed, bit/s (10 bits per byte on the wire).
    """

    clock: Clock
    baudrate: int

    def write(self, data: bytes) -> None:
        """Send ``data``; returns once it is handed to the transport."""
        ...

    def read(self, size: int, deadline: float) -> bytes:
        """Receive up to ``size`` bytes.

        Blocks until ``size`` bytes have arrived or ``clock.now()`` reaches
        ``deadline``, whichever is first, and returns what arrived (possibly
        fewer bytes, possibly none). Never raises on a timeout.
        """
        ...

    def reset_input_buffer(self) -> None:
        """Discard bytes received and not yet read."""
        ...

    def close(self) -> None:
        """Release the transport; further use raises :class:`LinkError`."""
        ...
