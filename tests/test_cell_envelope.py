"""Nothing outside the safety envelope ever reaches the arm port."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from calibration.transforms import tool_down_pose
from cell.config import parse_config
from cell.guarded_arm import GuardedArm
from cell.job import start_job
from cell.journal import Journal, TieState
from drivers.ports import PathWaypoint, Tool
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_clock import SimClock
from motion.envelope import EnvelopeViolation, SafetyEnvelope

ENVELOPE = SafetyEnvelope((0.0, -800.0, -400.0), (1200.0, 800.0, 800.0), mat_top_z_mm=-332.0,
                          min_height_above_mat_mm=-10.0)


def _guarded() -> tuple[GuardedArm, SimArm]:
    arm = SimArm(SimRig(), SimClock(), tool_down_pose([700.0, 0.0, 300.0]))
    arm.__enter__()
    guarded = GuardedArm(arm, ENVELOPE, flange_points_mm=np.array([[0.0, -95.0, 62.0]]))
    guarded.select_tool(Tool.GUN, SimRig().T_flange_gun)
    return guarded, arm


@pytest.mark.parametrize(
    ("target", "limit"),
    [
        ([700.0, 0.0, -350.0], "minimum height"),
        ([1300.0, 0.0, 0.0], "x max"),
        ([700.0, -900.0, 0.0], "y min"),
    ],
)
def test_a_target_outside_is_refused_before_any_motion(target: list[float], limit: str) -> None:
    guarded, arm = _guarded()
    with pytest.raises(EnvelopeViolation, match=limit):
        guarded.move_linear(tool_down_pose(target), 100.0, 500.0)
    assert arm.commands == []


def test_a_path_with_one_bad_waypoint_sends_nothing() -> None:
    guarded, arm = _guarded()
    good = PathWaypoint(tool_down_pose([700.0, 100.0, 0.0]), 100.0, 500.0, 10.0)
    bad = PathWaypoint(tool_down_pose([700.0, 100.0, -360.0]), 100.0, 500.0, 0.0)
    with pytest.raises(EnvelopeViolation, match="waypoint 1"):
        guarded.move_path([good, bad])
    assert arm.commands == []


def test_the_flange_is_checked_too() -> None:
    guarded, arm = _guarded()
    # The TCP is inside, but the flange, 260 mm above it, would be above the box's top.
    with pytest.raises(EnvelopeViolation, match="tool point"):
        guarded.move_linear(tool_down_pose([700.0, 0.0, 700.0]), 100.0, 500.0)
    assert arm.commands == []


def test_a_run_skips_crossings_outside_and_commands_nothing_outside(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    commanded: list[np.ndarray] = []
    original = SimArm.move_path

    def spy(self: SimArm, waypoints: Sequence[PathWaypoint]) -> None:
        commanded.extend(np.asarray(w.T_base_tcp) for w in waypoints)
        original(self, waypoints)

    monkeypatch.setattr(SimArm, "move_path", spy)
    config = parse_config({"envelope": {"box_max_mm": [1250.0, 420.0, 800.0]}})
    result = start_job(config, tmp_path / "run", rrd_path=None, console=Console(quiet=True))
    assert result.fault is None and result.summary.state == "done"
    with Journal(tmp_path / "run", create=False) as journal:
        skipped = journal.crossings(state=TieState.SKIPPED)
    outside = [c for c in skipped if "safety envelope" in c.note]
    # Only crossings near the cut face are lost: the gun or the camera beside it would cross y = 420 mm.
    assert outside and all(c.position_mm[1] > 300.0 for c in outside)
    envelope = SafetyEnvelope((150.0, -800.0, -420.0), (1250.0, 420.0, 800.0), -332.0, -10.0)
    for T in commanded:
        envelope.check_pose(T, "commanded pose")
    assert result.summary.ties_missed == len(outside)
