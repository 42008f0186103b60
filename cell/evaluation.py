"""The evaluation port: what only a simulator can tell the cell about how a job really went.

A real cell has no such port; the job, the recording and the summary work without one and report only
what the cell itself measured. A simulator provides it to score the job against its ground truth: the
truth beside every capture (a sidecar file, never a field of a product type), where each wire really
landed, and the mat's score. The cell never decides anything from it: it is read for reporting only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class TieEvaluation:
    """Where the last tie's wire really landed (base frame, mm), on which true crossing (None: on none),
    and how far from that crossing's true tie point (mm)."""

    landed_mm: NDArray[np.float64]
    crossing_index: int | None
    error_mm: float | None


@dataclass(frozen=True)
class EvaluationScore:
    """The mat as the simulator sees it. Counts are of the crossings its own gun model can tie; a missed
    crossing is ``lost`` when the cell did not report it skipped with a reason; errors are over every tie
    fired (mm)."""

    crossings_true: int
    ties_done: int
    ties_missed: int
    ties_lost: int
    double_ties: int
    ties_off_crossing: int
    tie_error_mm_mean: float | None
    tie_error_mm_p95: float | None
    tie_error_mm_max: float | None
    off_crossing: tuple[TieEvaluation, ...] = ()
    """Every tie whose wire caught no crossing: where it landed and how far from the nearest one."""


class EvaluationPort(Protocol):
    """Provided by a simulator only."""

    def capture_sidecars(self) -> Mapping[str, Any]:
        """Files to write beside the capture just taken (its ``truth.json``), by file name."""
        ...

    def last_tie(self) -> TieEvaluation | None:
        """Where the most recent tie landed, or None if none was fired."""
        ...

    def true_tie_points(self) -> NDArray[np.float64]:
        """(N, 3) the true tie points of every crossing the simulator counts, base frame, mm (for overlays)."""
        ...

    def score(self, skipped_positions_mm: NDArray[np.float64] | None = None) -> EvaluationScore:
        """The whole mat, across every part of the job; ``skipped_positions_mm`` (N, 3, base, mm) are the
        crossings the cell reported as not tied, with their reasons."""
        ...

    def note_time(self, now_s: float) -> None:
        """The job's clock at the end of a part, kept so that a resumed job continues its timeline."""
        ...
