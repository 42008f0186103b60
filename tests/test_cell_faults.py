"""Arm faults during a job: the job stops cleanly, the journal stays true, and resume finishes the mat."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pytest
from rich.console import Console

from calibration.transforms import tool_down_pose
from cell.config import CellConfig
from cell.job import _check_arm_ready, resume_job, start_job
from cell.journal import Journal, TieState
from drivers.errors import EmergencyStopError, ProtectiveStopError
from drivers.ports import PathWaypoint
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_clock import SimClock

pytestmark = pytest.mark.slow


def test_protective_stop_mid_job_then_resume(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    original = SimArm.move_path
    calls = {"n": 0}

    def stop_on_the_tenth_move(self: SimArm, waypoints: Sequence[PathWaypoint]) -> None:
        calls["n"] += 1
        if calls["n"] == 10:
            self.inject_protective_stop()
        original(self, waypoints)

    monkeypatch.setattr(SimArm, "move_path", stop_on_the_tenth_move)
    run_dir = tmp_path / "run"
    first = start_job(CellConfig(), run_dir, rrd_path=None, console=Console(quiet=True))
    assert first.summary.state == "aborted"
    assert first.fault is not None and "ProtectiveStopError" in first.fault
    with Journal(run_dir, create=False) as journal:
        assert journal.crossings(state=TieState.STARTED) == []  # the stop came during a move, not a tie

    monkeypatch.setattr(SimArm, "move_path", original)
    second = resume_job(run_dir, rrd_path=None, console=Console(quiet=True))
    assert second.summary.state == "done"
    assert (second.summary.ties_missed, second.summary.double_ties) == (0, 0)


def _arm() -> SimArm:
    arm = SimArm(SimRig(), SimClock(), tool_down_pose([600.0, 0.0, 300.0]))
    arm.__enter__()
    return arm


def test_a_protective_stop_is_unlocked_only_when_the_operator_confirms() -> None:
    arm = _arm()
    arm.inject_protective_stop()
    with pytest.raises(ProtectiveStopError, match="--unlock-protective-stop"):
        _check_arm_ready(arm, unlock_confirmed=False)
    assert arm.status().protective_stop
    _check_arm_ready(arm, unlock_confirmed=True)
    assert not arm.status().protective_stop


def test_an_emergency_stop_is_never_cleared_by_software() -> None:
    arm = _arm()
    arm.inject_emergency_stop()
    with pytest.raises(EmergencyStopError, match="release it at the cell"):
        _check_arm_ready(arm, unlock_confirmed=True)
    assert arm.status().emergency_stop
