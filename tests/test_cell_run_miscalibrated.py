"""A job run with a wrong calibration (the sim's deliberately perturbed one, accepted on the operator's word):
the first touch-off catches it before any tie; without touch-off, every tie misses, each miss shows in the
summary, the recording and the report, and the job is not called a success.

The job without touch-off runs once, and each test that checks it reads its folder; it runs on a 600 mm x
500 mm mat (two stations, eight ties fired) rather than the default 1.2 m x 0.8 m one, since what it checks is
how the job scores, records and reports ties fired off their crossings, which any mat shows. The touch-off's
catch stays on the default mat, where the first touch-off meets the drift (on an 800 mm x 600 mm mat two ties
are fired before one does)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.cli_in_process import cli_captured, cli_in_process
from tests.rrd_reading import one, tie_entities

pytestmark = pytest.mark.slow

SMALL_MAT = "[sim]\nmat_size_mm = [600.0, 500.0]\n"
PERTURBED = ("--sim-calibration", "perturbed", "--accept-unvalidated-calibration")

Run = tuple[Path, subprocess.CompletedProcess[str]]  # the run folder (its summary.json beside it too), the command


def _summary(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text())
    return data


@pytest.fixture(scope="module")
def without_touch_off(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """`rebar-cell run` with the perturbed calibration and no touch-off (which would stop the job at its first
    tie), its summary also written with --summary-json. The tests only read its folder."""
    d = tmp_path_factory.mktemp("without-touch-off")
    config = d / "cell.toml"
    config.write_text(SMALL_MAT + "[motion]\ntouch_off = false\n")
    run_dir = d / "run"
    result = cli_captured("run", "--config", str(config), "--run-dir", str(run_dir), *PERTURBED,
                          "--summary-json", str(d / "s.json"))
    return run_dir, result


def test_a_perturbed_calibration_is_caught_by_the_first_touch_off_before_any_tie(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    run = cli_in_process(capfd, "run", "--run-dir", str(tmp_path / "run"), *PERTURBED,
                         "--summary-json", str(tmp_path / "s.json"))
    s = _summary(tmp_path / "s.json")
    assert s["ties_done"] == 0 and s["ties_off_crossing"] == 0  # the gun never fired
    assert run.returncode == 1 and "not a success" in run.stderr and "calibration has drifted" in run.stderr


def test_without_touch_off_a_perturbed_calibration_misses_and_is_not_called_a_success(without_touch_off: Run) -> None:
    run_dir, run = without_touch_off
    s = _summary(run_dir.parent / "s.json")
    # Visibly wrong: most ties land beyond the nose's capture distance, or err by more than 2 mm; every tie
    # fired is scored (no cut-off), so the worst error shows.
    assert s["ties_off_crossing"] >= (s["ties_done"] + s["ties_off_crossing"]) / 2 or s["tie_error_mm_max"] > 2.0
    assert s["tie_error_mm_max"] > 5.0
    assert run.returncode == 1 and "not a success" in run.stderr and "off their crossing" in run.stderr


def test_a_perturbed_calibration_shows_every_miss_in_the_recording_and_the_report(without_touch_off: Run) -> None:
    run_dir, result = without_touch_off
    assert result.returncode == 1 and "off their crossing" in result.stderr
    ties = tie_entities(run_dir / "run.rrd")
    fired = {i: t for i, t in ties.items() if "gun_ok" in t}
    assert fired and all(one(t["outcome"]) in ("off-crossing", "tied off") for t in fired.values())
    assert all(one(t["landing_error_mm"]) > 2.0 for t in fired.values())
    assert all((one(t["Points3D:colors"]) >> 24) >= 200 for t in fired.values())  # red-ish, not green
    summary = _summary(run_dir / "summary.json")
    assert sum(one(t["outcome"]) == "off-crossing" for t in fired.values()) == summary["ties_off_crossing"]
    assert (run_dir / "report.png").is_file()
