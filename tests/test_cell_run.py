"""The simulated cell end to end: the default mat tied exactly once, the recording, kill and resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from mocks.sim_gun import CRASH_AFTER_TIES_ENV
from mocks.sim_world import SimWorld

pytestmark = pytest.mark.slow

IDEAL_WORLD = str(Path(__file__).with_name("ideal_world.toml"))
"""These jobs run with the sim's oracle calibration, which holds only on a world without systematic errors."""

REQUIRED_SUMMARY_KEYS = {"crossings_true", "ties_done", "ties_missed", "double_ties", "tie_error_mm_mean",
                         "tie_error_mm_max", "sim_time_s", "ties_per_hour", "software_time_s"}


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cell.cli", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=600)


def _summary(path: Path) -> dict[str, object]:
    data: dict[str, object] = json.loads(path.read_text())
    return data


def _assert_whole_mat_tied_once(summary: dict[str, object]) -> None:
    assert set(summary) >= REQUIRED_SUMMARY_KEYS
    assert summary["state"] == "done"
    assert summary["crossings_true"] == summary["ties_done"]
    assert summary["ties_missed"] == 0
    assert summary["double_ties"] == 0
    assert summary["ties_off_crossing"] == 0
    assert isinstance(summary["tie_error_mm_max"], float) and summary["tie_error_mm_max"] <= 2.0


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("default") / "run"
    result = _cli("run", "--config", IDEAL_WORLD, "--run-dir", str(run_dir), "--summary-json",
                  str(run_dir.parent / "summary.json"))
    assert result.returncode == 0, result.stdout + result.stderr
    return run_dir


def test_default_mat_is_tied_exactly_once_within_2mm(default_run: Path) -> None:
    summary = _summary(default_run.parent / "summary.json")
    _assert_whole_mat_tied_once(summary)
    assert summary["stations"] >= 3  # type: ignore[operator]
    assert summary["crossings_true"] >= 30  # type: ignore[operator]


def test_run_folder_holds_journal_captures_and_recording(default_run: Path) -> None:
    assert (default_run / "journal.sqlite").is_file()
    assert (default_run / "config.json").is_file()
    captures = sorted((default_run / "captures").iterdir())
    assert len(captures) == _summary(default_run / "summary.json")["stations"]
    assert all((c / "truth.json").is_file() and (c / "pose.json").is_file() for c in captures)


def test_recording_reads_back_with_captures_detections_plan_ties_and_transitions(default_run: Path) -> None:
    chunks = list(RrdReader(str(default_run / "run.rrd")).stream().to_chunks())
    paths = {str(c.entity_path) for c in chunks}
    for expected in ("/world/camera", "/world/camera/image", "/world/camera/image/depth",
                     "/world/camera/image/detections", "/world/plan/station_0", "/world/flange", "/world/truth",
                     "/log/transitions", "/metrics/tie_error_mm"):
        assert expected in paths, f"{expected} missing from the recording"
    tie_entities = [p for p in paths if p.startswith("/world/ties/")]
    assert len(tie_entities) == _summary(default_run / "summary.json")["ties_done"]
    texts = [str(t) for c in chunks if str(c.entity_path) == "/log/transitions"
             for t in c.to_record_batch().column("TextLog:text").to_pylist()]
    flat = " ".join(str(t) for t in texts)
    assert "idle --start--> capture" in flat and "--mat_done--> done" in flat
    assert "move --arrived--> tie" in flat


def test_replay_redetects_every_capture_and_explains_what_was_not_tied(default_run: Path, tmp_path: Path) -> None:
    result = _cli("replay", str(default_run), "--json", str(tmp_path / "replay.json"))
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads((tmp_path / "replay.json").read_text())
    summary = _summary(default_run / "summary.json")
    assert len(report["captures"]) == summary["stations"]
    assert all(row["matched"] >= row["truth"] - 1 for row in report["captures"])
    states = {j["id"]: j["state"] for row in report["captures"] for j in row["journal"]}
    assert list(states.values()).count("tied") == summary["ties_done"]
    if summary["ties_skipped"]:
        assert "skipped" in result.stdout


def test_a_second_run_into_the_same_folder_is_refused(default_run: Path) -> None:
    result = _cli("run", "--run-dir", str(default_run))
    assert result.returncode == 2
    assert "already holds a run" in result.stderr and "already holds a run" not in result.stdout


def _wait_for_ties(state_file: Path, count: int, process: subprocess.Popen[str], timeout_s: float = 300) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"run ended (exit {process.returncode}) before it could be killed")
        try:
            if len(json.loads(state_file.read_text())["ties"]) >= count:
                return
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            pass
        time.sleep(0.05)
    raise AssertionError("no ties appeared in time")


def test_sigkill_part_way_then_resume_ties_each_crossing_once(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    with subprocess.Popen([sys.executable, "-m", "cell.cli", "run", "--config", IDEAL_WORLD, "--run-dir", str(run_dir)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True) as process:
        _wait_for_ties(run_dir / "sim_world.json", 12, process)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    ties_before = len(json.loads((run_dir / "sim_world.json").read_text())["ties"])
    assert ties_before >= 12

    result = _cli("run", "--resume", str(run_dir), "--summary-json", str(tmp_path / "summary.json"))
    assert result.returncode == 0, result.stdout + result.stderr
    summary = _summary(tmp_path / "summary.json")
    _assert_whole_mat_tied_once(summary)
    assert summary["parts"] == 2
    assert (run_dir / "run.part2.rrd").is_file() and (run_dir / "run.rrd").is_file()


def test_a_tie_fired_but_never_confirmed_is_resolved_not_repeated(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    crashed = _cli("run", "--config", IDEAL_WORLD, "--run-dir", str(run_dir), env={CRASH_AFTER_TIES_ENV: "5"})
    assert crashed.returncode == -signal.SIGKILL
    sqlite_rows = subprocess.run(
        [sys.executable, "-c", "import sqlite3,sys; db=sqlite3.connect(sys.argv[1]);"
         "print(db.execute(\"select count(*) from crossings where state='started'\").fetchone()[0])",
         str(run_dir / "journal.sqlite")], capture_output=True, text=True, check=True)
    assert sqlite_rows.stdout.strip() == "1"  # the fifth tie: fired, wire on the mat, never confirmed

    result = _cli("run", "--resume", str(run_dir), "--summary-json", str(tmp_path / "summary.json"))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "inspection found wire" in result.stdout
    _assert_whole_mat_tied_once(_summary(tmp_path / "summary.json"))


def test_world_state_survives_reload(tmp_path: Path) -> None:
    from mocks.rig import SimRig

    rig = SimRig()
    world = SimWorld(rig, tmp_path / "w.json")
    target = world.tie_points_base[0]
    world.record_tie(target, 1.5, arm_moving=False)
    again = SimWorld(rig, tmp_path / "w.json")
    assert again.score().ties_done == 1 and again.sim_time_s == 1.5
    assert again.has_wire_near(target + np.array([3.0, 0.0, 0.0]))
