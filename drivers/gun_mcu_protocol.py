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

from drivers.errors import GunFault, GunJamError

PROTOCOL_VERSION = 2
SEQ_MAX = 2**31 - 1
COUNTER_MODULUS = 2**32  # the boot id and the fire counter are 32-bit and wrap
MAX_LINE_BYTES = 64
JAM = "JAM"
DISARMED = "DISARMED"
BADCMD = "BADCMD"
READY = "READY"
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
