"""Byte links: serial ports, ptys, pyserial URLs, and the in-process simulator seam.

``open_link(port, baudrate)`` picks the transport from the string, as
pyserial's ``serial_for_url`` does:

- ``"sim:..."`` -> ``ax12lab.link.inprocess.open_sim_link(port, baudrate, **kw)``,
  the simulator behind the byte boundary, on a simulated clock;
- anything else (``/dev/ttyUSB0``, ``COM3``, ``/dev/pts/5``, ``loop://``) ->
  :class:`~ax12lab.link.serial_link.SerialLink`.
"""

from __future__ import annotations

from typing import Any

from ax12lab.link.base import Link, LinkError

SIM_PREFIX = "sim:"


def open_link(port: str, baudrate: int = 1_000_000, **kw: Any) -> Link:
    """Open the link named by ``port``.

    Parameters
    ----------
    port : str
        ``"sim:..."`` for the in-process simulator, else a device path or a
        pyserial URL.
    baudrate : int
        Line speed, bit/s.
    **kw
        Passed to the link's constructor.

    Raises
    ------
    LinkError
        The port cannot be opened (the message says why and what to do).
    """
    if not isinstance(port, str) or not port:
        raise LinkError(f"a port is a device path, a pyserial URL or 'sim:...', got {port!r}")
    if port.startswith(SIM_PREFIX):
        try:
            from ax12lab.link.inprocess import open_sim_link
        except ImportError as exc:
            raise LinkError(
                f"cannot open {port!r}: the in-process simulator link is not available ({exc})"
            ) from exc
        return open_sim_link(port, baudrate, **kw)
    from ax12lab.link.serial_link import SerialLink

    return SerialLink(port, baudrate, **kw)


__all__ = ["Link", "LinkError", "open_link"]
