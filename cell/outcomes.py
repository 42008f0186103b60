"""What became of each crossing, in one vocabulary for the recording and the report.

The cell knows its own side: the journal's state (tied, failed, skipped with a reason, still planned).
A simulator's evaluation adds what the cell can't see: whether the wire caught the crossing it was aimed
at, and how far off the tie landed. Both are folded into one ``Outcome`` here, so the recording's colours
and the report's legend never disagree.
"""

from __future__ import annotations

from enum import Enum

TIE_ERROR_LIMIT_MM = 2.0
"""A tie whose wire landed further than this from the true tie point is drawn as off (the cell's accuracy
target, as the README's acceptance states it); only a simulator can measure it."""


class Outcome(str, Enum):
    TIED = "tied"
    TIED_OFF = "tied off"  # sim: caught its crossing, but further than TIE_ERROR_LIMIT_MM from the tie point
    OFF_CROSSING = "off-crossing"  # sim: the wire caught no crossing
    FAILED = "failed"
    SKIPPED = "skipped"
    OBSTRUCTED = "obstructed"
    PLANNED = "not tied yet"
    MISSED = "missed"  # sim: a true crossing that no tie caught


COLOURS: dict[Outcome, tuple[int, int, int]] = {
    Outcome.TIED: (40, 180, 60),
    Outcome.TIED_OFF: (240, 160, 0),
    Outcome.OFF_CROSSING: (220, 30, 30),
    Outcome.FAILED: (220, 30, 30),
    Outcome.SKIPPED: (200, 40, 160),
    Outcome.OBSTRUCTED: (230, 90, 20),
    Outcome.PLANNED: (70, 130, 230),
    Outcome.MISSED: (120, 0, 0),
}
"""RGB 0-255. Red family for everything that is not a good tie, as the operator expects."""

GOOD = frozenset({Outcome.TIED})


def is_obstruction(reason: str) -> bool:
    """Whether a skip reason is the clearance check's (``cell.acceptance.obstruction_reason``)."""
    return reason.startswith("obstructed")


def skip_outcome(reason: str) -> Outcome:
    return Outcome.OBSTRUCTED if is_obstruction(reason) else Outcome.SKIPPED


def tie_outcome(gun_ok: bool, on_crossing: bool | None, error_mm: float | None) -> Outcome:
    """A fired tie: the gun's answer, and (sim only, else None) whether the wire caught a crossing and how
    far from its tie point it landed."""
    if not gun_ok:
        return Outcome.FAILED
    if on_crossing is False:
        return Outcome.OFF_CROSSING
    if error_mm is not None and error_mm > TIE_ERROR_LIMIT_MM:
        return Outcome.TIED_OFF
    return Outcome.TIED


def journal_outcome(state: str, note: str) -> Outcome:
    """A crossing from the journal alone (a real cell, or a crossing no tie record covers)."""
    if state == "tied":
        return Outcome.TIED
    if state == "failed":
        return Outcome.FAILED
    if state == "skipped":
        return skip_outcome(note)
    return Outcome.PLANNED
