"""Files the job leaves in its run folder for the report, beside the journal (which stays the truth of
what was tied).

- ``stations.json``: the mat's outline, every station's footprint and every placement of the arm's base,
  as planned (mat frame: the first placement's base frame, mm).
- ``ties.jsonl``: one line per firing of the gun, appended as it happens (so a killed part keeps its
  lines): the crossing, the job's clock, the gun's answer, the planned and the fired TCP position, and,
  only when a simulator evaluates the job, where the wire really landed.
- ``evaluation.json``: written only when a simulator evaluates the job: the true tie points, so the
  report can show the crossings no tie caught.

Readers take what is there: an old run folder may lack any of these, and a torn last line of the tie
log (a killed process) is skipped.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.atomic_file import write_json_atomically
from cell.runner_ports import TieRecord
from motion.stations import Station

LAYOUT_FILE = "stations.json"
TIE_LOG_FILE = "ties.jsonl"
EVALUATION_FILE = "evaluation.json"


@dataclass(frozen=True)
class Layout:
    """The mat's outline (N, 2, base mm, or None if unknown) and each station's footprint corners (4, 2)."""

    mat_outline_mm: NDArray[np.float64] | None
    footprints_mm: dict[int, NDArray[np.float64]]
    bases_mm: dict[int, NDArray[np.float64]] = field(default_factory=dict)
    """By placement, where its base was planned to stand (4x4, mat frame)."""


@dataclass(frozen=True)
class LoggedTie:
    """One line of the tie log. ``landed_mm``, ``on_crossing`` and ``error_mm`` are a simulator's (None
    on a real cell); ``time_s`` is on the job's clock (``clock``: "sim" or "wall")."""

    crossing_id: int
    station: int
    time_s: float
    clock: str
    gun_ok: bool
    gun_s: float
    fault_code: str | None
    planned_mm: NDArray[np.float64]
    fired_mm: NDArray[np.float64]
    landed_mm: NDArray[np.float64] | None
    on_crossing: bool | None
    error_mm: float | None


def write_layout(run_dir: Path, mat_outline_mm: NDArray[np.float64], stations: Sequence[Station],
                 bases: Sequence[NDArray[np.float64]] = ()) -> None:
    write_json_atomically(Path(run_dir) / LAYOUT_FILE, {
        "mat_outline_base_mm": np.asarray(mat_outline_mm, dtype=float).tolist(),
        "stations": [{"index": s.index, "footprint_base_mm": np.asarray(s.footprint_base_mm).tolist(),
                      "reachable": s.reachable} for s in stations],
        "placements": [{"index": i, "T_mat_base": np.asarray(T, dtype=float).tolist()} for i, T in enumerate(bases)]})


def read_layout(run_dir: Path) -> Layout:
    data = _read_json(Path(run_dir) / LAYOUT_FILE)
    if data is None:
        return Layout(None, {})
    outline = np.asarray(data.get("mat_outline_base_mm", []), dtype=float).reshape(-1, 2)
    return Layout(outline if len(outline) else None,
                  {int(s["index"]): np.asarray(s["footprint_base_mm"], dtype=float).reshape(-1, 2)
                   for s in data.get("stations", [])},
                  {int(p["index"]): np.asarray(p["T_mat_base"], dtype=float).reshape(4, 4)
                   for p in data.get("placements", [])})


def write_evaluation(run_dir: Path, true_tie_points_mm: NDArray[np.float64]) -> None:
    write_json_atomically(Path(run_dir) / EVALUATION_FILE,
                          {"true_tie_points_base_mm": np.asarray(true_tie_points_mm, dtype=float).tolist()})


def read_true_tie_points(run_dir: Path) -> NDArray[np.float64] | None:
    """The simulator's true tie points (N, 3, base mm), or None when the job was not evaluated."""
    data = _read_json(Path(run_dir) / EVALUATION_FILE)
    if data is None:
        return None
    return np.asarray(data.get("true_tie_points_base_mm", []), dtype=float).reshape(-1, 3)


class TieLog:
    """Appends one JSON line per tie to the run folder's tie log."""

    def __init__(self, run_dir: Path) -> None:
        self.path = Path(run_dir) / TIE_LOG_FILE

    def append(self, record: TieRecord, time_s: float, clock: str) -> None:
        line: dict[str, Any] = {
            "crossing_id": record.crossing_id, "station": record.station, "time_s": round(float(time_s), 4),
            "clock": clock, "gun_ok": record.result.ok, "gun_s": record.result.duration_s,
            "fault_code": record.result.fault_code,
            "planned_mm": np.round(record.T_base_tcp_planned[:3, 3], 3).tolist(),
            "fired_mm": np.round(record.T_base_tcp_fired[:3, 3], 3).tolist()}
        if record.landed is not None:
            line["evaluation"] = {"landed_mm": np.round(record.landed.landed_mm, 3).tolist(),
                                  "on_crossing": record.landed.crossing_index is not None,
                                  "error_mm": record.landed.error_mm}
        with self.path.open("a", encoding="utf-8") as fh:
            fh.write(json.dumps(line) + "\n")


def read_tie_log(run_dir: Path) -> list[LoggedTie]:
    path = Path(run_dir) / TIE_LOG_FILE
    if not path.is_file():
        return []
    ties = []
    for text in path.read_text(encoding="utf-8").splitlines():
        try:
            d = json.loads(text)
            ev = d.get("evaluation")
            ties.append(LoggedTie(
                int(d["crossing_id"]), int(d["station"]), float(d["time_s"]), str(d["clock"]), bool(d["gun_ok"]),
                float(d["gun_s"]), d.get("fault_code"), np.asarray(d["planned_mm"], dtype=float),
                np.asarray(d["fired_mm"], dtype=float),
                None if ev is None else np.asarray(ev["landed_mm"], dtype=float),
                None if ev is None else bool(ev["on_crossing"]),
                None if ev is None or ev["error_mm"] is None else float(ev["error_mm"])))
        except (ValueError, KeyError, TypeError):
            continue  # a line torn by a killed process
    return ties


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None
