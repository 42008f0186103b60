"""The simulated cell end to end: the default mat tied exactly once, the recording, kill and resume."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader
from rerun.error_utils import RerunWarning

from mocks.sim_gun import CRASH_AFTER_TIES_ENV
from mocks.sim_world import SimWorld
from tests.cli_in_process import cli_captured, cli_in_process
from tests.rrd_reading import entities, latest, one, rows, seconds, tie_entities

pytestmark = pytest.mark.slow

IDEAL_WORLD = str(Path(__file__).with_name("ideal_world.toml"))
"""These jobs run in the world without systematic errors, with what the calibration wizard makes of it (made once
per session, before the first of them: the ``ideal_world_calibrated`` fixture)."""
SMALL_IDEAL_WORLD = '[sim]\nerrors = "ideal"\nmat_size_mm = [800.0, 600.0]\n'
"""The same world with a smaller mat (three stations, 19 crossings), for a job whose point is not the mat's size."""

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


MAX_RECORDING_BYTES_PER_STATION = 1_500_000


@pytest.fixture(scope="module")
def default_run_result(tmp_path_factory: pytest.TempPathFactory,
                       ideal_world_calibrated: Path) -> tuple[Path, subprocess.CompletedProcess[str]]:
    run_dir = tmp_path_factory.mktemp("default") / "run"
    result = cli_captured("run", "--config", IDEAL_WORLD, "--run-dir", str(run_dir), "--summary-json",
                          str(run_dir.parent / "summary.json"))
    assert result.returncode == 0, result.stdout + result.stderr
    return run_dir, result


@pytest.fixture(scope="module")
def default_run(default_run_result: tuple[Path, subprocess.CompletedProcess[str]]) -> Path:
    return default_run_result[0]


def test_default_mat_is_tied_exactly_once_within_2mm(default_run: Path) -> None:
    summary = _summary(default_run.parent / "summary.json")
    _assert_whole_mat_tied_once(summary)
    assert summary["stations"] >= 3  # type: ignore[operator]
    assert summary["crossings_true"] >= 30  # type: ignore[operator]


def test_run_folder_holds_journal_captures_and_recording(default_run: Path) -> None:
    assert (default_run / "journal.sqlite").is_file()
    assert (default_run / "run.json").is_file() and (default_run / "journal.head").is_file()
    captures = sorted((default_run / "captures").iterdir())
    # One frame per station at least (the survey's), more where the tour looked at a crossing again.
    stations = {c.name.rsplit("_", 1)[0] for c in captures}
    assert len(stations) == _summary(default_run / "summary.json")["stations"]
    assert all((c / "truth.json").is_file() and (c / "pose.json").is_file() for c in captures)


def test_recording_reads_back_with_captures_detections_plan_ties_and_transitions(default_run: Path) -> None:
    rrd = default_run / "run.rrd"
    paths = entities(rrd)
    for expected in ("/world/capture", "/world/capture/image", "/world/capture/image/depth",
                     "/world/capture/image/crossings", "/world/capture/image/tie_points", "/world/plan/station_0",
                     "/world/flange", "/world/flange/camera", "/world/flange/gun_tcp", "/world/flange/probe",
                     "/world/truth", "/world/arm/commanded", "/world/arm/tcp_trace/station_0", "/log/transitions",
                     "/log/gun", "/metrics/tie_error_mm"):
        assert expected in paths, f"{expected} missing from the recording"
    summary = _summary(default_run / "summary.json")
    ties = tie_entities(rrd)
    assert len(ties) == summary["crossings_found"]  # one entity per crossing the job added
    assert sum(one(t["outcome"]) == "tied" for t in ties.values()) == summary["ties_done"]
    assert sum(one(t["outcome"]) == "obstructed" for t in ties.values()) == summary["ties_skipped"]
    errors = [one(t["landing_error_mm"]) for t in ties.values() if "landing_error_mm" in t]
    assert max(errors) == pytest.approx(summary["tie_error_mm_max"])
    assert np.mean(errors) == pytest.approx(summary["tie_error_mm_mean"])
    assert len(rows(rrd, "/log/gun")) == 2 * summary["ties_done"]  # each fire, and each answer
    texts = " ".join(one(r["TextLog:text"]) for r in rows(rrd, "/log/transitions"))
    assert "localize --start--> capture" in texts and "--mat_done--> done" in texts
    assert "move --arrived--> tie" in texts
    last = max(seconds(r["sim_time"]) for r in rows(rrd, "/log/transitions"))
    assert last == pytest.approx(summary["sim_time_s"], abs=1.0)  # stamped with the job's own clock


def test_recording_images_line_up_and_stay_small(default_run: Path) -> None:
    rrd = default_run / "run.rrd"
    summary = _summary(default_run / "summary.json")
    frames = len(list((default_run / "captures").iterdir()))
    assert frames > summary["stations"]  # type: ignore[operator]  # the survey's, and the looks at ties
    assert rrd.stat().st_size <= MAX_RECORDING_BYTES_PER_STATION * summary["stations"]  # type: ignore[operator]
    depth = [r for r in rows(rrd, "/world/capture/image/depth") if "EncodedDepthImage:blob" in r]
    assert len(depth) == summary["stations"]  # a look is recorded in colour only (its folder keeps the depth)
    assert {one(r["EncodedDepthImage:meter"]) for r in depth} == {1.0}  # one depth unit (mm) is one world unit
    camera = json.loads((default_run / "captures" / "station_00_0" / "camera.json").read_text())
    K = np.asarray(one(latest(rrd, "/world/capture/image")["Pinhole:image_from_camera"])).reshape(3, 3).T
    assert np.allclose(K, [[camera["fx"], 0, camera["cx"]], [0, camera["fy"], camera["cy"]], [0, 0, 1]])
    assert one(latest(rrd, "/world/capture/image")["EncodedImage:media_type"]) == "image/jpeg"


def test_the_run_folder_has_its_report_and_the_hints_work(
        default_run_result: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    run_dir, result = default_run_result
    report = cv2.imread(str(run_dir / "report.png"))
    assert report is not None and report.shape[1] >= 1200
    assert f"report: {run_dir / 'report.png'}" in result.stdout
    (hint,) = [line for line in result.stdout.splitlines() if line.startswith("open it with: ")]
    viewer, recording = hint.removeprefix("open it with: ").split()
    assert Path(recording) == run_dir / "run.rrd" and Path(viewer).is_file() and os.access(viewer, os.X_OK)
    done = _summary(run_dir / "summary.json")["ties_done"]
    assert f"ties {done}/{done} " in result.stderr  # the job-wide count, on stderr with the other progress
    assert not re.search(r"ties \d+/", result.stdout) and "warning" not in result.stdout


def test_resuming_a_finished_job_does_nothing(default_run: Path, capfd: pytest.CaptureFixture[str]) -> None:
    before = {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in default_run.rglob("*")}
    result = cli_in_process(capfd, "run", "--resume", str(default_run))
    assert result.returncode == 0, result.stderr
    assert "nothing to do" in result.stdout
    assert {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in default_run.rglob("*")} == before


def test_resuming_a_finished_job_that_fell_short_is_still_not_a_success(
        default_run: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    """A resume that finds nothing to do repeats why a finished job fell short and exits 1: a second call
    must not turn a job with a tie off its crossing into a success (bench.faults counted such a job's
    three ties lost after the resume exited 0)."""
    run_dir = tmp_path / "run"
    shutil.copytree(default_run, run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    (run_dir / "summary.json").write_text(json.dumps({**summary, "ties_off_crossing": 1}))
    result = cli_in_process(capfd, "run", "--resume", str(run_dir))
    assert result.returncode == 1 and "nothing to do" in result.stdout
    assert "not a success: 1 tie(s) off their crossing" in " ".join(result.stderr.split())


def test_resume_never_overwrites_the_recording(default_run: Path, capfd: pytest.CaptureFixture[str]) -> None:
    before = (default_run / "run.rrd").read_bytes()
    result = cli_in_process(capfd, "run", "--resume", str(default_run), "--rrd", str(default_run / "run.rrd"))
    assert result.returncode == 2 and "never overwritten" in result.stderr
    assert (default_run / "run.rrd").read_bytes() == before


def test_replay_redetects_every_capture_and_explains_what_was_not_tied(
        default_run: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    result = cli_in_process(capfd, "replay", str(default_run), "--json", str(tmp_path / "replay.json"))
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads((tmp_path / "replay.json").read_text())
    summary = _summary(default_run / "summary.json")
    assert len(report["captures"]) == len(list((default_run / "captures").iterdir()))
    assert all(row["matched"] >= row["truth"] - 1 for row in report["captures"])
    states = {j["id"]: j["state"] for row in report["captures"] for j in row["journal"]}
    assert list(states.values()).count("tied") == summary["ties_done"]
    if summary["ties_skipped"]:
        assert "skipped" in result.stdout


def test_a_second_run_into_the_same_folder_is_refused(default_run: Path, capfd: pytest.CaptureFixture[str]) -> None:
    result = cli_in_process(capfd, "run", "--run-dir", str(default_run))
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


def test_sigkill_part_way_then_resume_ties_each_crossing_once(
        tmp_path: Path, ideal_world_calibrated: Path, capfd: pytest.CaptureFixture[str]) -> None:
    run_dir = tmp_path / "run"
    with subprocess.Popen([sys.executable, "-m", "cell.cli", "run", "--config", IDEAL_WORLD, "--run-dir", str(run_dir)],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True) as process:
        _wait_for_ties(run_dir / "sim_world.json", 12, process)
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=30)
    ties_before = len(json.loads((run_dir / "sim_world.json").read_text())["ties"])
    assert ties_before >= 12

    result = cli_in_process(capfd, "run", "--resume", str(run_dir), "--summary-json", str(tmp_path / "summary.json"))
    assert result.returncode == 0, result.stdout + result.stderr
    summary = _summary(tmp_path / "summary.json")
    _assert_whole_mat_tied_once(summary)
    assert summary["parts"] == 2
    assert (run_dir / "run.part2.rrd").is_file() and (run_dir / "run.rrd").is_file()
    with warnings.catch_warnings():  # the killed part's file has no footer: read it by scanning, as rerun does
        warnings.filterwarnings("ignore", message="RRD file has no footer", category=RerunWarning)
        first_id = RrdReader(str(run_dir / "run.rrd")).recordings()[0].recording_id
        part1 = [seconds(r["sim_time"]) for r in rows(run_dir / "run.rrd", "/log/gun")]
    assert first_id == RrdReader(str(run_dir / "run.part2.rrd")).recordings()[0].recording_id  # one recording
    part2 = [seconds(r["sim_time"]) for r in rows(run_dir / "run.part2.rrd", "/log/gun")]
    assert part1 and part2 and min(part2) >= max(part1)  # the resumed part continues the timeline
    assert f"run.rrd {run_dir / 'run.part2.rrd'}" in result.stdout  # the hint opens both parts


def test_a_tie_fired_but_never_confirmed_is_resolved_not_repeated(
        tmp_path: Path, ideal_world_calibrated: Path, capfd: pytest.CaptureFixture[str]) -> None:
    run_dir = tmp_path / "run"
    config = tmp_path / "cell.toml"
    config.write_text(SMALL_IDEAL_WORLD)
    crashed = _cli("run", "--config", str(config), "--run-dir", str(run_dir), env={CRASH_AFTER_TIES_ENV: "5"})
    assert crashed.returncode == -signal.SIGKILL
    sqlite_rows = subprocess.run(
        [sys.executable, "-c", "import sqlite3,sys; db=sqlite3.connect(sys.argv[1]);"
         "print(db.execute(\"select count(*) from crossings where state='started'\").fetchone()[0])",
         str(run_dir / "journal.sqlite")], capture_output=True, text=True, check=True)
    assert sqlite_rows.stdout.strip() == "1"  # the fifth tie: fired, wire on the mat, never confirmed

    result = cli_in_process(capfd, "run", "--resume", str(run_dir), "--summary-json", str(tmp_path / "summary.json"))
    assert result.returncode == 0, result.stdout + result.stderr
    # The camera over it, or where the picture can't tell, the gun's own fire count, finds the wire.
    assert re.search(r"unconfirmed tie: (a look at it|the gun's fire count) found wire", result.stderr)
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


def test_a_resume_refuses_a_journal_it_cannot_trust_and_offers_a_survey(
        default_run: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    import shutil
    import sqlite3

    copy = tmp_path / "copy"
    shutil.copytree(default_run, copy)
    db = sqlite3.connect(copy / "journal.sqlite")
    db.execute("UPDATE crossings SET state = 'planned' WHERE id = 3")  # someone "fixed" a tie by hand
    db.commit()
    db.close()
    result = cli_in_process(capfd, "run", "--resume", str(copy))
    assert result.returncode == 2
    assert "can't be trusted" in result.stderr and f"rebar-cell run --resume {copy} --survey" in result.stderr
    assert not list(copy.glob("run.part*.rrd"))  # nothing was started

    surveyed = cli_in_process(capfd, "run", "--resume", str(copy), "--survey", "--summary-json",
                              str(tmp_path / "summary.json"))
    summary = _summary(tmp_path / "summary.json")
    assert summary["double_ties"] == 0 and summary["ties_lost"] == 0, surveyed.stderr  # nothing tied twice
    assert list(copy.glob("untrusted-*/journal.sqlite"))  # the old journal is kept, not deleted
    import sqlite3 as db

    notes = [n for (n,) in db.connect(copy / "journal.sqlite").execute("SELECT note FROM crossings")]
    assert sum(n.startswith("already tied:") for n in notes) >= 30, notes  # found tied, so not tied again
