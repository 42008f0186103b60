"""``rebar-cell replay RUN_DIR``: re-detect a run's captures offline, for a post-mortem.

For each station's capture it runs the vision again (the same method as the run, or another), and
sets the result beside what the run recorded: the crossings the journal holds for that station, with
their state and note, and, where the capture came from the simulator, the truth. The question it answers
is "why did that tie miss?": was the crossing not seen, seen badly, skipped, or tied and off?

Two errors are kept apart, because they answer different questions: the *detection* error is how far
the re-detected tie points lie from the true ones (vision), the *tie* error how far the wires the job
fired at that station's crossings landed from theirs (the whole chain: vision, calibration, the arm),
as a simulator measured it when the job ran (the run folder's tie log).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from calibration.transforms import apply
from cell.journal import Journal
from cell.run_sidecars import LoggedTie, read_tie_log
from drivers.errors import DeviceError
from vision import METHODS, detect_capture
from vision.capture import Capture, CaptureError, list_capture_folders, read_capture
from vision.scoring import read_truth, score_frame

_FOLDER = re.compile(r"station_(\d+)_(\d+)$")


def add_replay_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "replay",
        description="Re-detect every capture of a run folder and set it beside the journal (and, for a "
                    "simulated run, the truth): per capture, its station and folder, what was found, the "
                    "detection error and the tie error.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="the job's run folder")
    p.add_argument("--method", choices=METHODS, help="vision method (default: the run's own)")
    p.add_argument("--json", type=Path, metavar="OUT", help="also write the comparison as JSON")
    p.set_defaults(handler=run_replay)
    return p


def run_replay(args: argparse.Namespace) -> int:
    console = Console()
    if not console.is_terminal:  # a log or a pipe: don't squeeze the table into 80 columns
        console = Console(width=150)
    run_dir: Path = args.run_dir
    method = args.method or _run_method(run_dir)
    try:
        journal = Journal(run_dir, create=False)
    except Exception as exc:  # a missing or foreign journal: say so plainly
        _error(exc)
        return 2
    rows: list[dict[str, Any]] = []
    ties = read_tie_log(run_dir)
    try:
        with journal:
            for folder in list_capture_folders(run_dir / "captures"):
                station, _ = _station_of(folder.name)
                rows.append({"station": station, "folder": folder.name,
                             **_compare(read_capture(folder), read_truth(folder), journal, method),
                             **_tie_errors(ties, station)})
    except (DeviceError, CaptureError) as exc:
        _error(exc)
        return 2
    _print(console, rows, method)
    if args.json:
        args.json.write_text(json.dumps({"run_dir": str(run_dir), "method": method, "captures": rows}, indent=1))
    return 0


def _error(exc: BaseException) -> None:
    print(f"rebar-cell replay: error: {' '.join(str(exc).split())}", file=sys.stderr)


def _station_of(folder_name: str) -> tuple[int | None, int | None]:
    """A capture folder's station and its capture number there (``station_03_1``: station 3, second)."""
    match = _FOLDER.search(folder_name)
    return (int(match[1]), int(match[2])) if match else (None, None)


def _tie_errors(ties: list[LoggedTie], station: int | None) -> dict[str, Any]:
    """The simulator's tie errors (mm) of the ties fired at this station's crossings, if it measured any."""
    errors = [t.error_mm for t in ties if t.station == station and t.error_mm is not None]
    off = sum(1 for t in ties if t.station == station and t.on_crossing is False)
    if not errors and not off:
        return {}
    return {"ties_fired": sum(1 for t in ties if t.station == station), "ties_off_crossing": off,
            "tie_error_mm_max": max(errors) if errors else None}


def _run_method(run_dir: Path) -> str:
    try:
        return str(json.loads((run_dir / "run.json").read_text())["config"]["vision"]["method"])
    except (OSError, KeyError, ValueError):
        return "default"


def _compare(capture: Capture, truth: dict[str, Any] | None, journal: Journal, method: str) -> dict[str, Any]:
    t0 = time.perf_counter()
    detection = detect_capture(capture, method)
    elapsed_ms = (time.perf_counter() - t0) * 1000
    row: dict[str, Any] = {"serial": capture.serial, "time_ms": round(elapsed_ms, 1),
                           "detected": len(detection.crossings)}
    if truth is not None and "crossings" in truth:
        # The cell plans only crossings the gun can reach: compare with those (a simulator marks the
        # rest "tieable": false; other truths don't say, and all their crossings count).
        tieable = [c for c in truth["crossings"] if c.get("tieable", True)]
        score = score_frame(detection, {**truth, "crossings": tieable})
        row.update(truth=score.truths, matched=score.true_positives,
                   detection_error_mm_max=float(score.tie_errors_mm.max()) if score.tie_errors_mm.size else None)
    if capture.T_base_camera is not None:
        points = apply(capture.T_base_camera, detection.xyz_camera_mm) if detection.crossings else np.zeros((0, 3))
        journal_rows = []
        for crossing in journal.crossings():
            if len(points) == 0:
                break
            gap = float(np.min(np.linalg.norm(points - crossing.position_mm, axis=1)))
            if gap <= 25.0:
                journal_rows.append({"id": crossing.id, "station": crossing.station, "state": crossing.state.value,
                                     "note": crossing.note, "redetected_offset_mm": round(gap, 2)})
        row["journal"] = journal_rows
    return row


def _print(console: Console, rows: list[dict[str, Any]], method: str) -> None:
    table = Table(title=f"Replay ({method})", caption="detection error: re-detected vs true tie points; tie error: "
                                                      "where the job's wires landed (sim)")
    for column in ("station", "capture folder", "found", "truth", "matched", "detection err max mm",
                   "tie err max mm", "ms", "journal states"):
        table.add_column(column, justify="left" if column in ("capture folder", "journal states") else "right")
    for row in rows:
        states: dict[str, int] = {}
        for j in row.get("journal", []):
            states[j["state"]] = states.get(j["state"], 0) + 1
        table.add_row("—" if row["station"] is None else str(row["station"]), row["folder"], str(row["detected"]),
                      str(row.get("truth", "—")), str(row.get("matched", "—")),
                      _mm(row.get("detection_error_mm_max")), _mm(row.get("tie_error_mm_max")),
                      f"{row['time_ms']:.0f}", ", ".join(f"{k} {v}" for k, v in sorted(states.items())) or "—")
    console.print(table)
    untied = {j["id"]: j for row in rows for j in row.get("journal", []) if j["state"] != "tied"}
    for j in untied.values():
        console.print(f"crossing {j['id']} (station {j['station']}): {j['state']} — {j['note']}")


def _mm(value: float | None) -> str:
    return "—" if value is None else f"{value:.2f}"
