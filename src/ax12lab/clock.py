"""One clock abstraction for hardware, the pty server and in-process runs.

:class:`WallClock` is the monotonic wall clock (hardware, ``sim serve``).
:class:`SimClock` is simulated time: sleeping advances it at once, so an
in-process experiment runs faster than real time and gives the same numbers
every run. Everything that waits (``Bus`` deadlines, the control loop's
schedule) asks the clock of its link, never ``time`` directly.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable


@runtime_checkable
class Clock(Protocol):
    """Source of time, in seconds."""

    def now(self) -> float:
        """Current time, s (monotonic; the origin is arbitrary)."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (at once if already past)."""
        ...


class WallClock:
    """The monotonic wall clock (``time.monotonic``)."""

    simulated = False

    def now(self) -> float:
        """Current monotonic time, s."""
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        """Sleep until ``t``; sleeps in one call, then spins the last 200 us.

        ``time.sleep`` on Linux overshoots by 50-100 us; a short spin at the
        end keeps a 1 kHz loop's period jitter low without burning a core.
        """
        remaining = t - time.monotonic()
        if remaining > 2e-4:
            time.sleep(remaining - 2e-4)
        while time.monotonic() < t:
            pass


class SimClock:
    """Simulated time: ``sleep_until`` jumps; nothing ever waits.

    Parameters
    ----------
    start : float
        Initial time, s.
    """

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        """Current simulated time, s."""
        return self._t

    def sleep_until(self, t: float) -> None:
        """Advance to ``t`` if it lies ahead (time never goes back)."""
        if t > self._t:
            self._t = float(t)

    def advance(self, dt: float) -> None:
        """Advance by ``dt`` seconds (>= 0)."""
        if dt < 0:
            raise ValueError(f"a clock cannot go back (dt = {dt})")
        self._t += dt
