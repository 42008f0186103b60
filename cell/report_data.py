"""A run folder read back for its picture: every crossing with its outcome, the tour, the layout, the
summary. Only the run folder's own files are read (the journal, the tie log, the layout, the summary,
and a simulator's evaluation sidecar when there is one), so an old run folder gives its report too.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cell.journal import Journal, JournalError
from cell.outcomes import Outcome, journal_outcome, tie_outcome
from cell.run_sidecars import Layout, LoggedTie, read_layout, read_tie_log, read_true_tie_points

SUMMARY_FILE = "summary.json"
SAME_CROSSING_MM = 25.0
"""A true tie point this close to a crossing the cell found, or to a wire that caught, is that crossing
(the job's own merge radius)."""


class ReportError(RuntimeError):
    """The folder is not a run folder, or its journal can't be read."""


@dataclass(frozen=True)
class CrossingMark:
    """One crossing of the job: where the cell put it (base mm), what became of it and why; for a fired
    tie in the sim, where the wire landed and how far off (mm)."""

    crossing_id: int
    station: int
    position_mm: NDArray[np.float64]
    outcome: Outcome
    reason: str
    landed_mm: NDArray[np.float64] | None = None
    error_mm: float | None = None


@dataclass(frozen=True)
class ReportData:
    """``missed_mm``: true tie points (sim only, else None) that the cell never found and no wire caught;
    ``tour_mm``: (K, 3) the TCP at each firing, in firing order."""

    run_dir: Path
    crossings: tuple[CrossingMark, ...]
    missed_mm: NDArray[np.float64] | None
    tour_mm: NDArray[np.float64]
    layout: Layout
    summary: dict[str, Any] | None
    bases_measured_mm: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    """By placement, where the base was measured to stand (4x4, mat frame)."""

    def count(self, outcome: Outcome) -> int:
        if outcome is Outcome.MISSED:
            return 0 if self.missed_mm is None else len(self.missed_mm)
        return sum(1 for c in self.crossings if c.outcome is outcome)


def load_report_data(run_dir: Path) -> ReportData:
    """Raises ReportError: no journal, or one that can't be read."""
    run_dir = Path(run_dir)
    try:
        with Journal(run_dir, create=False) as journal:
            crossings = journal.crossings()
            measured = {i: T for i, (_, T, _) in journal.placements().items() if T is not None}
    except JournalError as exc:
        raise ReportError(str(exc)) from None
    ties = read_tie_log(run_dir)
    last: dict[int, LoggedTie] = {t.crossing_id: t for t in ties}
    marks = tuple(_mark(c.id, c.station, c.position_mm, c.state.value, c.note, last.get(c.id)) for c in crossings)
    truth = read_true_tie_points(run_dir)
    missed = None if truth is None else _never_found(truth, marks, ties)
    tour = np.array([t.fired_mm for t in ties], dtype=float).reshape(-1, 3)
    layout = read_layout(run_dir)
    bases = measured if len(layout.bases_mm) > 1 else {}
    return ReportData(run_dir, marks, missed, tour, layout, _read_summary(run_dir), bases)


def _mark(crossing_id: int, station: int, position_mm: NDArray[np.float64], state: str, note: str,
          tie: LoggedTie | None) -> CrossingMark:
    outcome = journal_outcome(state, note)
    if tie is None or state not in ("tied", "failed"):
        return CrossingMark(crossing_id, station, position_mm, outcome, note)
    outcome = tie_outcome(state == "tied", tie.on_crossing, tie.error_mm)
    reason = note
    if outcome is Outcome.OFF_CROSSING:
        reason = "the wire caught no crossing"
    elif outcome is Outcome.TIED_OFF and tie.error_mm is not None:
        reason = f"the wire landed {tie.error_mm:.1f} mm off"
    return CrossingMark(crossing_id, station, position_mm, outcome, reason, tie.landed_mm, tie.error_mm)


def _never_found(truth: NDArray[np.float64], marks: tuple[CrossingMark, ...],
                 ties: list[LoggedTie]) -> NDArray[np.float64]:
    known = [m.position_mm for m in marks] + [t.landed_mm for t in ties if t.on_crossing and t.landed_mm is not None]
    if not known or not len(truth):
        return truth
    points = np.array(known, dtype=float).reshape(-1, 3)
    gaps = np.linalg.norm(truth[:, None, :2] - points[None, :, :2], axis=2).min(axis=1)
    return truth[gaps > SAME_CROSSING_MM]


def _read_summary(run_dir: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((run_dir / SUMMARY_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None
