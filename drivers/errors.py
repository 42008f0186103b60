"""One exception hierarchy for every device.

Each leaf also subclasses the builtin that fits, so generic handlers still work: a device that is not
there is a ``ConnectionError``, one that stops answering is a ``TimeoutError``. Faults reported by the
device itself carry the device name and the vendor's code.
"""

from __future__ import annotations

from collections.abc import Mapping


class DeviceError(Exception):
    """Base of all device errors. ``device`` names the device ("arm", "gun", "camera" or a model)."""

    def __init__(self, device: str, message: str) -> None:
        super().__init__(f"{device}: {message}")
        self.device = device
        self.message = message


class DeviceNotFoundError(DeviceError, ConnectionError):
    """No such device could be found (no camera on the bus, no serial port, no host)."""


class DeviceNotConnectedError(DeviceError, ConnectionError):
    """The device was used before connecting, or its connection dropped and could not be restored."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """The device stopped answering within its deadline."""


class DeviceProtocolError(DeviceError):
    """The device answered something the protocol does not allow (garbage, a wrong sequence number)."""


class DeviceFault(DeviceError):
    """The device reported a fault of its own; ``code`` is the vendor's code."""

    def __init__(self, device: str, message: str, code: str | int | None = None) -> None:
        detail = f"{message} (code {code})" if code is not None else message
        super().__init__(device, detail)
        self.code = code


class ArmFault(DeviceFault):
    """The arm refused or aborted a motion."""


class ProtectiveStopError(ArmFault):
    """The arm is in a protective stop. It stays stopped until the operator confirms an unlock."""


class EmergencyStopError(ArmFault):
    """The arm is emergency-stopped. It needs the operator to release the e-stop."""


class ReachError(ArmFault):
    """A target lies beyond the arm's reach; the arm stopped rather than move there."""


class GunFault(DeviceFault):
    """The tying gun reported a fault (jam, wire out, over-current)."""


class GunJamError(GunFault):
    """The gun jammed; a person must clear it before the next tie."""


class TieOutcomeUnknownError(Exception):
    """Marker: the gun acknowledged a tie but its outcome is unknown. Inspect the crossing.

    ``seq`` is the tie's sequence number; ``tie_state_known`` is always False.
    """

    seq: int
    tie_state_known: bool = False


class GunTieUnconfirmedError(TieOutcomeUnknownError, DeviceTimeoutError):
    """The gun acknowledged tie ``seq`` but sent no DONE/ERR in time; it may or may not have tied."""

    def __init__(self, device: str, seq: int, message: str) -> None:
        super().__init__(device, message)
        self.seq = seq


class GunLinkLostDuringTieError(TieOutcomeUnknownError, DeviceNotConnectedError):
    """The serial link dropped after the gun acknowledged tie ``seq``; it may or may not have tied."""

    def __init__(self, device: str, seq: int, message: str) -> None:
        super().__init__(device, message)
        self.seq = seq


class GunResetDuringTieError(TieOutcomeUnknownError, GunFault):
    """The MCU reset (or lost its armed state) while tie ``seq`` was in flight, and its fire counter
    says the tie fired, or cannot say that it did not. It is never re-sent: inspect the crossing.

    ``fired`` is True when the counter shows the tie fired, None when the MCU cannot tell.
    """

    def __init__(self, device: str, seq: int, message: str, *, fired: bool | None) -> None:
        super().__init__(device, message, "RESET")
        self.seq = seq
        self.fired = fired


class RelayPulseInterruptedError(TieOutcomeUnknownError, GunFault):
    """A signal (``signum``: SIGTERM, SIGHUP) cut relay pulse ``seq`` short: the relay was switched OFF at
    once, but the trigger had been closed for part of the pulse, so the tie may be half made."""

    def __init__(self, device: str, seq: int, message: str, signum: int) -> None:
        super().__init__(device, message, "INTERRUPTED")
        self.seq = seq
        self.signum = signum


class DevicesNotConnectedError(ConnectionError):
    """Several devices failed to connect at start-up; the message lists each one's failure."""

    def __init__(self, failures: Mapping[str, BaseException]) -> None:
        self.failures = dict(failures)
        lines = [f"  {name}: {type(exc).__name__}: {exc}" for name, exc in self.failures.items()]
        super().__init__("these devices did not connect:\n" + "\n".join(lines))
