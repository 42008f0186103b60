"""Opening a serial port the one way every gun driver should: exclusively, with both timeouts set.

Name real ports by their ``/dev/serial/by-id/...`` path, which survives re-plugging and reboots,
unlike ``/dev/ttyUSB0``. ``exclusive=True`` takes an advisory lock so a second process (a stray
terminal, a second cell instance) cannot talk to the gun at the same time. A ``write_timeout`` makes
a wedged USB adapter raise instead of blocking the cell forever.

pyserial URLs (``loop://``, ``socket://host:port``, ``rfc2217://...``) are accepted as well, through
``serial.serial_for_url``.
"""

from __future__ import annotations

import errno
import logging
import termios
import time
from collections.abc import Callable
from typing import TypeVar

import serial
from serial.tools import list_ports

from drivers.errors import DeviceError, DeviceNotConnectedError, DeviceNotFoundError

log = logging.getLogger(__name__)
T = TypeVar("T")

#: What a read, write, flush or close on an open pyserial port can raise when the device goes away.
#: ``flush()`` calls ``termios.tcdrain`` and lets ``termios.error`` (not an OSError) escape.
SERIAL_IO_ERRORS: tuple[type[Exception], ...] = (serial.SerialException, OSError, termios.error)


def open_serial(
    port: str,
    *,
    device: str,
    baudrate: int,
    timeout_s: float,
    write_timeout_s: float,
) -> serial.SerialBase:
    """Open ``port`` (a device path or a pyserial URL) exclusively, 8N1, without flow control.

    ``device`` names the device in error messages ("gun"). Timeouts are in seconds.

    Raises:
        DeviceNotFoundError: no such port; the message lists the serial ports that do exist.
        DeviceNotConnectedError: the port exists but cannot be opened (held by another process,
            no permission, adapter error).
    """
    try:
        return serial.serial_for_url(
            port,
            baudrate=baudrate,
            bytesize=serial.EIGHTBITS,
            parity=serial.PARITY_NONE,
            stopbits=serial.STOPBITS_ONE,
            timeout=timeout_s,
            write_timeout=write_timeout_s,
            exclusive=True,
        )
    except serial.SerialException as exc:
        code = exc.errno if isinstance(exc.errno, int) else None
        if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
            raise DeviceNotFoundError(
                device, f"no serial port {port!r}; ports present: {_present_ports()}"
            ) from exc
        if code in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EBUSY):
            raise DeviceNotConnectedError(
                device, f"serial port {port!r} is held by another process (exclusive lock refused)"
            ) from exc
        if code == errno.EACCES:
            raise DeviceNotConnectedError(
                device, f"no permission to open {port!r} (is the user in the 'dialout' group?)"
            ) from exc
        raise DeviceNotConnectedError(device, f"cannot open serial port {port!r}: {exc}") from exc
    except (OSError, ValueError) as exc:
        raise DeviceNotConnectedError(device, f"cannot open serial port {port!r}: {exc}") from exc


def _present_ports() -> str:
    """The serial ports on this machine, for a 'not found' message (by-id paths when udev made them)."""
    try:
        names = sorted(info.device for info in list_ports.comports(include_links=True))
    except OSError:
        return "(could not list)"
    return ", ".join(names) if names else "none"


def reopen(connect: Callable[[], T], *, port: str, device: str, why: str, attempts: int,
           interval_s: float) -> T:
    """Call ``connect`` (open the port and greet the device) until it succeeds, at most ``attempts`` times.

    A USB adapter that was unplugged comes back under the same ``/dev/serial/by-id/`` name, once the
    kernel has enumerated it again (typically 0.5-2 s). ``why`` says how the link was lost, for the
    message; ``interval_s`` is the pause between attempts.

    Raises:
        DeviceNotConnectedError: every attempt failed; the message has the first failure and the last.
    """
    started = time.monotonic()
    last: DeviceError | None = None
    for attempt in range(1, attempts + 1):
        try:
            result = connect()
        except DeviceError as exc:
            last = exc
            log.warning("%s: re-opening %s failed (attempt %d/%d): %s", device, port, attempt, attempts, exc)
            if attempt < attempts:
                time.sleep(interval_s)
            continue
        log.warning("%s: re-opened %s (attempt %d) after: %s", device, port, attempt, why)
        return result
    raise DeviceNotConnectedError(
        device, f"link to {port} was lost earlier ({why}) and re-opening it failed {attempts} times over "
        f"{time.monotonic() - started:.1f} s (last: {last.message if last else 'none'}); check the cable and "
        "that the adapter enumerates again")
