"""The MCU gun's line protocol (docs/gun-mcu-protocol.md): parsing replies, and codes as exceptions.

Lines are ASCII, ``\\n``-terminated, at most 64 bytes. A serial line can corrupt or drop bytes, and an
MCU that resets prints whatever its bootloader prints, so the parser resynchronises: a line is read
as the last complete message it ends with, and whatever came before that (noise without a newline,
half a banner) is dropped. A message can only be misread if noise itself spells a whole valid message
up to the end of the line, sequence number included.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from drivers.errors import (
    DeviceNotConnectedError,
    DeviceTimeoutError,
    GunFault,
    GunJamError,
    GunResetDuringTieError,
    GunTieUnconfirmedError,
)

PROTOCOL_VERSION = 2
SEQ_MAX = 2**31 - 1
COUNTER_MODULUS = 2**32  # the boot id and the fire counter are 32-bit and wrap
MAX_LINE_BYTES = 64
JAM = "JAM"
DISARMED = "DISARMED"
BADCMD = "BADCMD"
READY = "READY"
#: How a tie can end without a conclusive answer (docs/gun-mcu-protocol.md, host rule 4).
NO_ACK, DISARMED_REPLY, LINK_LOST = "no ACK", "DISARMED", "link lost"
#: Every code the MCU documents; others are still passed on as a GunFault carrying the code.
FAULT_CODES = frozenset({JAM, "NOWIRE", "OVERCURRENT", "PULSECAP", "LOWBATT", "BUSY", DISARMED, BADCMD})

_NUMBER = rb"(\d{1,10})"
_REPLY_AT_END = re.compile(
    rb"(?:(ACK) " + _NUMBER + rb"|(DONE) " + _NUMBER + rb" (\d{1,7})|(ERR) " + _NUMBER + rb" ([A-Z_]{1,16})"
    rb"|(PONG) ([A-Z_]{1,16})(?: " + _NUMBER + rb" " + _NUMBER + rb")?|(BOOT) " + _NUMBER + rb" " + _NUMBER
    + rb")\r?$")


@dataclass(frozen=True)
class McuReply:
    """One parsed line from the MCU: ``kind`` is ACK, DONE, ERR, PONG or BOOT.

    ``boot`` and ``fires`` (PONG of protocol 2, and BOOT) are the MCU's boot id and its persistent
    fire counter; None in a protocol-1 PONG. ``noise`` is how many bytes before the message were dropped.
    """

    kind: str
    seq: int = 0
    ms: int = 0
    code: str = ""
    boot: int | None = None
    fires: int | None = None
    noise: int = 0


@dataclass(frozen=True)
class McuStatus:
    """What a PONG says: the MCU's state, and (protocol 2) its boot id and fire counter."""

    state: str
    boot: int | None
    fires: int | None

    @property
    def protocol(self) -> int:
        return PROTOCOL_VERSION if self.boot is not None else 1

    def fired_since(self, before: McuStatus) -> int | None:
        """How many triggers fired between ``before`` and this status; None if the MCU cannot say."""
        if self.fires is None or before.fires is None:
            return None
        return (self.fires - before.fires) % COUNTER_MODULUS

    def reset_since(self, before: McuStatus) -> bool | None:
        """Whether the MCU booted between ``before`` and this status; None if it cannot say."""
        if self.boot is None or before.boot is None:
            return None
        return self.boot != before.boot


def parse_reply(line: bytes) -> McuReply | None:
    """Parse one MCU line (without its newline): the last message it ends with, or None if there is none."""
    m = _REPLY_AT_END.search(line)
    if m is None:
        return None
    g = m.groups()
    noise = m.start()
    if g[0]:
        return McuReply("ACK", seq=int(g[1]), noise=noise)
    if g[2]:
        return McuReply("DONE", seq=int(g[3]), ms=int(g[4]), noise=noise)
    if g[5]:
        return McuReply("ERR", seq=int(g[6]), code=g[7].decode(), noise=noise)
    if g[8]:
        boot, fires = (int(g[10]), int(g[11])) if g[10] is not None else (None, None)
        return McuReply("PONG", code=g[9].decode(), boot=boot, fires=fires, noise=noise)
    return McuReply("BOOT", boot=int(g[13]), fires=int(g[14]), noise=noise)


def fault_for(device: str, code: str, what: str) -> GunFault:
    """The exception for an MCU fault code: GunJamError for JAM, GunFault otherwise."""
    if code == JAM:
        return GunJamError(device, f"{what}: the gun is jammed; clear the nose before the next tie", code)
    return GunFault(device, f"{what}: the gun reported {code}", code)


def judge_unanswered_tie(device: str, seq: int, what: str, baseline: McuStatus, now: McuStatus, kind: str, *,
                         may_retry: bool) -> None:
    """Decide, from the MCU's status before (``baseline``) and after (``now``) an unanswered tie, whether
    it may be sent again: return if it provably did not fire and a retry is allowed, raise otherwise.

    ``kind`` is how the tie ended (NO_ACK, DISARMED_REPLY, LINK_LOST); ``what`` describes it for messages.
    This is the table in docs/gun-mcu-protocol.md (host rule 4).

    Raises:
        GunResetDuringTieError: it fired and the MCU reset, or a protocol-1 MCU cannot tell.
        GunTieUnconfirmedError: it fired but every answer was lost.
        DeviceTimeoutError: no ACK from an MCU that did not reset: it did not fire (not retried).
        DeviceNotConnectedError, GunFault: it did not fire, but this was already the retry, or the MCU
            is not ready.
    """
    fired, reset = now.fired_since(baseline), now.reset_since(baseline)
    if fired is None:
        raise GunResetDuringTieError(
            device, seq, f"{what}; this protocol-1 MCU has no fire counter, so whether the tie fired cannot be "
            "told; TIE STATE UNKNOWN (not re-sent), inspect the crossing", fired=None)
    counter = f"fire counter {baseline.fires} -> {now.fires}"
    if fired:
        if reset:
            raise GunResetDuringTieError(
                device, seq, f"{what}; the MCU reset (boot {baseline.boot} -> {now.boot}) after the tie fired "
                f"({counter}); TIE STATE UNKNOWN (not re-sent), inspect the crossing", fired=True)
        raise GunTieUnconfirmedError(
            device, seq, f"{what}; the tie fired ({counter}) but its answer was lost; TIE STATE UNKNOWN "
            "(not re-sent), inspect the crossing")
    proof = (f"the MCU reset (boot {baseline.boot} -> {now.boot}) and its " if reset else "its ") + \
        f"fire counter is unchanged ({now.fires}): the gun did not fire"
    if kind == NO_ACK and not reset:
        raise DeviceTimeoutError(device, f"{what}; {proof}; is the MCU ignoring ties?")
    if not may_retry:
        if kind == NO_ACK:
            raise DeviceTimeoutError(device, f"{what} again; {proof}")
        if kind == LINK_LOST:
            raise DeviceNotConnectedError(device, f"{what} again; {proof}")
        raise GunFault(device, f"{what} again; {proof}; giving up", DISARMED)
    if now.state != READY:
        raise fault_for(device, now.state, f"{what}; {proof}, and it is not ready")
