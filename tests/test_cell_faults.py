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
from drivers.ports import PathWaypoint, TieResult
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


class _ScriptedOperator:
    def __init__(self, unlock: bool, resume: bool) -> None:
        self.unlock, self.resume = unlock, resume
        self.asked: list[str] = []

    def continue_after_pause(self) -> bool:
        self.asked.append("pause")
        return self.resume

    def confirm_unlock(self, reason: str) -> bool:
        self.asked.append(f"unlock: {reason}")
        return self.unlock


def test_an_operator_who_confirms_the_unlock_lets_the_job_finish_in_one_part(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    original = SimArm.move_path
    calls = {"n": 0}

    def stop_once(self: SimArm, waypoints: Sequence[PathWaypoint]) -> None:
        calls["n"] += 1
        if calls["n"] == 10:
            self.inject_protective_stop()
        original(self, waypoints)

    monkeypatch.setattr(SimArm, "move_path", stop_once)
    operator = _ScriptedOperator(unlock=True, resume=True)
    result = start_job(CellConfig(), tmp_path / "run", rrd_path=None, console=Console(quiet=True),
                       operator=operator)
    assert result.fault is None and result.summary.state == "done"
    assert len(operator.asked) == 1 and "protective stop" in operator.asked[0]
    s = result.summary
    assert (s.parts, s.ties_missed, s.double_ties, s.ties_off_crossing) == (1, 0, 0, 0)


def test_ctrl_c_mid_tie_pauses_and_the_unconfirmed_tie_is_settled_before_going_on(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mocks.sim_gun import SimGun

    original = SimGun.tie
    calls = {"n": 0}

    def interrupted_after_the_wire_lands(self: SimGun) -> TieResult:
        calls["n"] += 1
        result = original(self)
        if calls["n"] == 7:
            raise KeyboardInterrupt  # the wire is on the mat, but the runner never heard back
        return result

    monkeypatch.setattr(SimGun, "tie", interrupted_after_the_wire_lands)
    operator = _ScriptedOperator(unlock=False, resume=True)
    result = start_job(CellConfig(), tmp_path / "run", rrd_path=None, console=Console(quiet=True),
                       operator=operator)
    assert result.summary.state == "done" and operator.asked == ["pause"]
    s = result.summary
    assert (s.ties_missed, s.double_ties) == (0, 0) and s.ties_done == s.crossings_true
    with Journal(tmp_path / "run", create=False) as journal:
        notes = [c.note for c in journal.crossings(state=TieState.TIED)]
    assert sum("inspection found wire" in n for n in notes) == 1


def test_a_gun_jam_stops_the_job_and_the_resume_reties_that_crossing_once(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from mocks.sim_gun import SimGun

    original = SimGun.tie
    calls = {"n": 0}

    def jam_on_the_third(self: SimGun) -> TieResult:
        calls["n"] += 1
        if calls["n"] == 3:
            self.inject_jam()
        return original(self)

    monkeypatch.setattr(SimGun, "tie", jam_on_the_third)
    run_dir = tmp_path / "run"
    first = start_job(CellConfig(), run_dir, rrd_path=None, console=Console(quiet=True))
    assert first.summary.state == "aborted" and first.fault is not None and "GunJamError" in first.fault
    with Journal(run_dir, create=False) as journal:
        assert len(journal.crossings(state=TieState.STARTED)) == 1  # outcome unknown until inspected

    monkeypatch.setattr(SimGun, "tie", original)
    second = resume_job(run_dir, rrd_path=None, console=Console(quiet=True))
    s = second.summary
    assert s.state == "done" and (s.ties_missed, s.double_ties) == (0, 0) and s.ties_done == s.crossings_true
    with Journal(run_dir, create=False) as journal:
        notes = [c.note for c in journal.crossings()]
    assert sum("inspection found none" in n for n in notes) == 1  # the jammed tie was re-planned, not assumed
