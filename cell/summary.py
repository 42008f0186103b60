"""The job summary: what the operator sees at the end, and what ``--summary-json`` writes.

It covers the whole job, across resumes: the tie counts come from the journal and, where a simulator
evaluates the job, from its score of the mat; the times are summed over every part of the job. The
job's time is reported under the name of its clock: ``sim_time_s`` when a simulator keeps time,
``wall_time_s`` on a real cell (the other is None).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from calibration.atomic_file import write_json_atomically
from cell.devices import JobClock
from cell.evaluation import EvaluationScore


@dataclass(frozen=True)
class JobSummary:
    """Figures of a job. Fields only a simulator can know (its truth) are None on a real cell."""

    state: str
    stations: int
    placements: int
    crossings_found: int
    crossings_true: int | None
    ties_done: int
    ties_missed: int | None
    ties_lost: int | None
    double_ties: int | None
    ties_off_crossing: int | None
    ties_failed: int
    ties_skipped: int
    tie_error_mm_mean: float | None
    tie_error_mm_p95: float | None
    tie_error_mm_max: float | None
    sim_time_s: float | None
    wall_time_s: float | None
    ties_per_hour: float | None
    cycle_time_per_tie_s: float | None
    software_time_s: float
    software_on_clock_s: float
    """The part of ``software_time_s`` that held the cell up (not overlapped with motion): on the job's clock."""
    detect_time_s: float
    plan_time_s: float
    relocation_time_s: float
    """Job time spent moving the base between placements and measuring where it stood (s)."""
    touch_off_time_s: float
    """Job time the descents' last millimetres took, ending on contact with the bar (s)."""
    motion_planned_s: float
    """The planner's estimate of every arm move (rest to rest), beside ``motion_measured_s``: the same
    moves as the job clock timed them (s)."""
    motion_measured_s: float
    time_by_state_s: dict[str, float]
    """The job's time by the runner's state it passed in (s)."""
    parts: int
    failed_ties: tuple[dict[str, Any], ...] = ()
    """The ties the gun reported failed: journal id, tie point (base, mm), the journal's note."""
    skipped: tuple[dict[str, Any], ...] = ()
    """The crossings not tied on purpose, each with its reason: journal id, tie point (base, mm), note."""
    calibration_note: str | None = None
    """Set when the job ran with a calibration that had not passed its validation (the operator's call)."""
    off_crossing_ties: tuple[dict[str, Any], ...] = ()
    """(A simulator's evaluation only) ties whose wire caught no crossing: where the tip was (base, mm), the
    nearest crossing's distance (mm), and the journal's crossing the cell meant to tie (None if unclear)."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> JobSummary:
        """A summary as ``to_json`` wrote it (``summary.json``). Raises ValueError if it isn't one."""
        try:
            fields = {**data, **{k: tuple(data.get(k, ())) for k in ("failed_ties", "skipped", "off_crossing_ties")}}
            return cls(**fields)
        except TypeError as exc:
            raise ValueError(f"not a job summary: {exc}") from None

    def shortfalls(self) -> list[str]:
        """Why the job is not a success, one reason each (empty: every crossing found was tied once, on its
        crossing, or reported skipped because clutter stands in the gun's way, which a person must clear)."""
        reasons = [] if self.state == "done" else [f"the job ended {self.state}, not done"]
        left = sum(1 for c in self.skipped if not c["note"].startswith("obstructed"))
        for count, what in ((self.ties_failed, "tie(s) the gun reported failed"),
                            (left, "crossing(s) skipped for a reason other than clutter in the gun's way"),
                            (self.ties_off_crossing, "tie(s) off their crossing"),
                            (self.double_ties, "crossing(s) tied twice"),
                            (self.ties_lost, "crossing(s) neither tied nor reported skipped")):
            if count:
                reasons.append(f"{count} {what}")
        return reasons


def summarise(*, state: str, stations: int, placements: int, relocation_time_s: float, touch_off_time_s: float,
              motion_planned_s: float, motion_measured_s: float, time_by_state_s: dict[str, float],
              journal_counts: dict[str, int], score: EvaluationScore | None,
              clock: JobClock, job_time_s: float, software_time_s: float, software_on_clock_s: float,
              detect_time_s: float, plan_time_s: float, parts: int, failed_ties: tuple[dict[str, Any], ...] = (),
              off_crossing_ties: tuple[dict[str, Any], ...] = (), skipped: tuple[dict[str, Any], ...] = (),
              calibration_note: str | None = None) -> JobSummary:
    ties_done = score.ties_done if score is not None else journal_counts.get("tied", 0)
    hours = job_time_s / 3600.0
    return JobSummary(
        state=state,
        stations=stations,
        placements=placements,
        crossings_found=sum(journal_counts.values()),
        crossings_true=score.crossings_true if score else None,
        ties_done=ties_done,
        ties_missed=score.ties_missed if score else None,
        ties_lost=score.ties_lost if score else None,
        double_ties=score.double_ties if score else None,
        ties_off_crossing=score.ties_off_crossing if score else None,
        ties_failed=journal_counts.get("failed", 0),
        ties_skipped=journal_counts.get("skipped", 0),
        tie_error_mm_mean=score.tie_error_mm_mean if score else None,
        tie_error_mm_p95=score.tie_error_mm_p95 if score else None,
        tie_error_mm_max=score.tie_error_mm_max if score else None,
        sim_time_s=job_time_s if clock.name == "sim" else None,
        wall_time_s=job_time_s if clock.name == "wall" else None,
        ties_per_hour=ties_done / hours if hours > 0 else None,
        cycle_time_per_tie_s=job_time_s / ties_done if ties_done else None,
        software_time_s=software_time_s,
        software_on_clock_s=software_on_clock_s,
        detect_time_s=detect_time_s,
        plan_time_s=plan_time_s,
        relocation_time_s=relocation_time_s,
        touch_off_time_s=touch_off_time_s,
        motion_planned_s=motion_planned_s,
        motion_measured_s=motion_measured_s,
        time_by_state_s=time_by_state_s,
        parts=parts,
        failed_ties=failed_ties,
        off_crossing_ties=off_crossing_ties,
        skipped=skipped,
        calibration_note=calibration_note,
    )


def write_summary_json(path: Path, summary: JobSummary) -> None:
    write_json_atomically(Path(path), summary.to_json())


def print_summary(console: Console, summary: JobSummary) -> None:
    table = Table(title=f"Job summary ({summary.state})", show_header=True, header_style="bold")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key, value in summary.to_json().items():
        if key == "state" or (value is None and key in ("sim_time_s", "wall_time_s")):
            continue
        if isinstance(value, tuple):
            value = len(value)
        if isinstance(value, dict):
            continue
        if isinstance(value, float):
            text = f"{value:,.3f}" if abs(value) < 100 else f"{value:,.1f}"
        else:
            text = "—" if value is None else str(value)
        table.add_row(key, text)
    console.print(table)
