"""``report.png`` from a run folder: every outcome classified and drawn, and ``rebar-cell report``."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from cell.evaluation import TieEvaluation
from cell.journal import Journal
from cell.journal_records import FoundCrossing
from cell.outcomes import COLOURS, Outcome
from cell.report import render_report
from cell.report_data import load_report_data
from cell.run_sidecars import TieLog, write_evaluation, write_layout
from cell.runner_ports import TieRecord
from drivers.ports import TieResult
from motion.poses import tool_down_pose
from tests.cli_in_process import cli_in_process
from tests.runner_stubs import station

POINTS = {  # crossing position (base mm) by what becomes of it
    "tied": (100.0, 0.0), "tied_off": (200.0, 0.0), "off_crossing": (300.0, 0.0), "failed": (400.0, 0.0),
    "envelope": (100.0, 200.0), "obstructed": (200.0, 200.0), "planned": (300.0, 200.0)}
NEVER_FOUND = (500.0, 200.0)


def _fire(log: TieLog, crossing_id: int, xy: tuple[float, float], ok: bool, landed_dx: float | None,
          on_crossing: bool) -> None:
    T = tool_down_pose([*xy, 0.0])
    landed = None if landed_dx is None else TieEvaluation(np.array([xy[0] + landed_dx, xy[1], 0.0]),
                                                          3 if on_crossing else None, abs(landed_dx))
    log.append(TieRecord(crossing_id, 0, T, T, TieResult(ok, 0.8, None if ok else "E7"), landed), 1.0, "sim")


@pytest.fixture()
def run_folder(tmp_path: Path) -> Path:
    with Journal(tmp_path, create=True, job_id="job-report") as journal:
        journal.plan_stations(2)
        ids = dict(zip(POINTS, journal.add_crossings(0, [FoundCrossing(np.array([*xy, 0.0]), 0.0, 0.9)
                                                         for xy in POINTS.values()]), strict=True))
        log = TieLog(tmp_path)
        for name, (ok, dx, caught) in {"tied": (True, 0.4, True), "tied_off": (True, 5.0, True),
                                       "off_crossing": (True, 9.8, False), "failed": (False, None, False)}.items():
            journal.begin_tie(ids[name])
            journal.finish_tie(ids[name], ok=ok, note="" if ok else "E7")
            _fire(log, ids[name], POINTS[name], ok, dx, caught)
        journal.skip(ids["envelope"], "outside the safety envelope: waypoint 3")
        journal.skip(ids["obstructed"], "obstructed: something stands 40 mm above the tie point within 60 mm")
    outline = np.array([[0.0, -100.0], [600.0, -100.0], [600.0, 300.0], [0.0, 300.0]])
    write_layout(tmp_path, outline, [station(0, 150.0, (200.0, 200.0)), station(1, 450.0, (200.0, 200.0))])
    truth = np.array([[*xy, 0.0] for xy in POINTS.values()] + [[*NEVER_FOUND, 0.0]])
    write_evaluation(tmp_path, truth)
    (tmp_path / "summary.json").write_text(json.dumps({"state": "aborted", "crossings_found": 7, "ties_done": 3,
                                                       "tie_error_mm_max": 9.8, "sim_time_s": 42.0, "parts": 1}))
    return tmp_path


def test_every_crossing_gets_its_outcome(run_folder: Path) -> None:
    data = load_report_data(run_folder)
    by_position = {tuple(m.position_mm[:2]): m.outcome for m in data.crossings}
    assert {name: by_position[xy] for name, xy in POINTS.items()} == {
        "tied": Outcome.TIED, "tied_off": Outcome.TIED_OFF, "off_crossing": Outcome.OFF_CROSSING,
        "failed": Outcome.FAILED, "envelope": Outcome.SKIPPED, "obstructed": Outcome.OBSTRUCTED,
        "planned": Outcome.PLANNED}
    assert data.missed_mm is not None and np.allclose(data.missed_mm[:, :2], [NEVER_FOUND])
    assert len(data.tour_mm) == 4 and np.allclose(data.tour_mm[0, :2], POINTS["tied"])


def test_the_picture_is_wide_and_shows_every_outcome(run_folder: Path, tmp_path: Path) -> None:
    out = render_report(run_folder, tmp_path / "pictures" / "report.png")
    image = cv2.imread(str(out))
    assert image.shape[1] >= 1200
    rgb = image[:, :, ::-1].astype(int)
    for outcome in (Outcome.TIED, Outcome.TIED_OFF, Outcome.OFF_CROSSING, Outcome.SKIPPED, Outcome.OBSTRUCTED,
                    Outcome.PLANNED, Outcome.MISSED):
        close = np.all(np.abs(rgb - np.array(COLOURS[outcome])) <= 2, axis=2)
        assert close.sum() > 30, f"{outcome.value} is not drawn"


def test_a_real_cell_run_folder_has_no_sim_outcomes(tmp_path: Path) -> None:
    with Journal(tmp_path, create=True, job_id="job-real") as journal:
        journal.plan_stations(1)
        (cid,) = journal.add_crossings(0, [FoundCrossing(np.array([10.0, 20.0, 0.0]), 0.0, 0.9)])
        journal.begin_tie(cid)
        journal.finish_tie(cid, ok=True)
    data = load_report_data(tmp_path)
    assert [m.outcome for m in data.crossings] == [Outcome.TIED] and data.missed_mm is None
    assert render_report(tmp_path, tmp_path / "report.png").is_file()


def test_report_command_writes_where_asked_and_says_only_that(
        run_folder: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    result = cli_in_process(capfd, "report", str(run_folder), "--out", str(tmp_path / "old.png"))
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(tmp_path / "old.png") and (tmp_path / "old.png").is_file()


def test_report_command_on_a_folder_that_is_no_run(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    result = cli_in_process(capfd, "report", str(tmp_path))
    assert result.returncode == 2 and result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1 and "no journal" in result.stderr
