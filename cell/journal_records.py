"""What the journal records of a crossing: its tie state, a crossing as a station found it, and a crossing
as the journal knows it (the rows the runner reads and writes through ``cell.journal.Journal``)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

SEEN_TIED = "the survey saw wire"
"""The note of a crossing the survey saw tied, in a job that keeps its own record: a close look decides."""


class TieState(str, Enum):
    PLANNED = "planned"
    STARTED = "started"
    TIED = "tied"
    FAILED = "failed"
    SKIPPED = "skipped"


@dataclass(frozen=True)
class FoundCrossing:
    """A crossing as a station found it: tie point (base, mm), bar yaw (rad), confidence, why it must not
    be tied (None if it should be), and the station that ties it (None: the one that found it)."""

    position_mm: NDArray[np.float64]
    yaw_rad: float
    confidence: float
    skip_reason: str | None = None
    owner: int | None = None
    already_tied: str | None = None
    """Why the crossing counts as tied before this job tied it (vision saw its wire), or None."""
    note: str = ""
    """What the job should know of a crossing it is to tie (e.g. that the survey saw wire on it)."""


@dataclass(frozen=True)
class JournalCrossing:
    """A crossing the job knows about: tie point (base frame, mm), gun yaw (rad), its tie state, and how
    many times the gun was fired at it (``attempts``)."""

    id: int
    station: int
    position_mm: NDArray[np.float64]
    yaw_rad: float
    confidence: float
    state: TieState
    note: str
    attempts: int = 0
