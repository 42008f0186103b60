"""The fault injectors the campaign (bench.faults) relies on: each fault does to the cell what the real one
would, fires when its plan says, and is logged before it acts.

(What the cell makes of each fault is the runner's: tests/test_cell_runner.py; whole jobs under faults:
the campaign.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.errors import (
    DeviceNotConnectedError,
    DeviceTimeoutError,
    GunJamError,
    GunTieUnconfirmedError,
    TieOutcomeUnknownError,
)
from mocks.faults import FaultDice, FaultPlan, FaultyArm, FaultyCamera, FaultyGun, read_fault_log
from mocks.sim_cell import SimCell, SimOptions, build_sim_cell
from motion.poses import tool_down_pose


@pytest.fixture
def cell(tmp_path: Path) -> SimCell:
    sim = build_sim_cell(SimOptions(clutter_count=0), tmp_path)
    assert sim.arm is not None
    sim.arm.__enter__()
    sim.gun.__enter__()
    sim.camera.__enter__()
    return sim


def _dice(tmp_path: Path, **schedule: list[int]) -> FaultDice:
    return FaultDice(FaultPlan.model_validate({"schedule": schedule}), log_dir=tmp_path)


def _gun(cell: SimCell, dice: FaultDice) -> FaultyGun:
    return FaultyGun(cell.gun, dice, cell.gun.land_tie, cell.gun.cycle_without_wire)


def test_a_schedule_fires_at_its_opportunities_and_is_logged(tmp_path: Path) -> None:
    dice = _dice(tmp_path, gun_jam=[2, 4])
    fired = [dice.roll(["gun_jam", "gun_misfire"]) for _ in range(5)]
    assert fired == [None, "gun_jam", None, "gun_jam", None]
    assert read_fault_log(tmp_path) == [{"kind": "gun_jam", "opportunity": 2},
                                        {"kind": "gun_jam", "opportunity": 4}]


def test_rates_are_drawn_from_the_seed_and_each_part_draws_its_own() -> None:
    plan = FaultPlan(seed=3, rates={"camera_timeout": 0.3})

    def draws(stream: tuple[int, ...]) -> list[str | None]:
        dice = FaultDice(plan, stream)
        return [dice.roll(["camera_timeout"]) for _ in range(200)]

    first = draws((0,))
    assert first == draws((0,))
    assert first != draws((1,))
    assert 30 <= first.count("camera_timeout") <= 90  # about 0.3 of 200


def test_a_misfire_says_done_leaves_no_wire_and_the_fire_counter_counts_it(cell: SimCell, tmp_path: Path) -> None:
    gun = _gun(cell, _dice(tmp_path, gun_misfire=[1]))
    before = gun.health().fires
    assert before is not None
    assert gun.tie().ok
    assert cell.world.ties == []
    assert gun.health().fires == before + 1  # as a real MCU counts its cycles, wire or not
    gun.tie()
    assert len(cell.world.ties) == 1 and gun.health().fires == before + 2


def test_a_lost_done_lands_the_wire_but_the_host_hears_nothing(cell: SimCell, tmp_path: Path) -> None:
    gun = _gun(cell, _dice(tmp_path, gun_lost_done=[1]))
    with pytest.raises(GunTieUnconfirmedError):
        gun.tie()
    assert len(cell.world.ties) == 1


def test_a_jam_ties_nothing_and_an_unplugged_gun_stays_gone(cell: SimCell, tmp_path: Path) -> None:
    gun = _gun(cell, _dice(tmp_path, gun_jam=[1], serial_unplug=[2]))
    with pytest.raises(GunJamError):
        gun.tie()
    assert cell.world.ties == []
    with pytest.raises(TieOutcomeUnknownError):  # the link went after the ACK: tied or not, the host can't know
        gun.tie()
    with pytest.raises(DeviceNotConnectedError):
        gun.tie()


def test_a_move_stopped_short_ends_before_its_target(cell: SimCell, tmp_path: Path) -> None:
    assert cell.arm is not None
    arm = FaultyArm(cell.arm, _dice(tmp_path, arm_stop_short=[1]))
    start = arm.tcp_pose()
    target = tool_down_pose(start[:3, 3] + [40.0, 0.0, -30.0], 0.0)
    arm.move_linear(target, 100.0, 500.0)
    gap = np.linalg.norm(arm.tcp_pose()[:3, 3] - target[:3, 3])
    assert gap == pytest.approx(3.0, abs=0.5)


def test_a_blended_path_stopped_short_still_runs(cell: SimCell, tmp_path: Path) -> None:
    from motion.waypoint import Waypoint

    assert cell.arm is not None
    arm = FaultyArm(cell.arm, _dice(tmp_path, arm_stop_short=[1]))
    start = arm.tcp_pose()[:3, 3]
    path = [Waypoint(tool_down_pose(start + [120.0, 0.0, 0.0], 0.0), 200.0, 1000.0, blend_mm=4.9),
            Waypoint(tool_down_pose(start + [120.0, 0.0, -10.0], 0.0), 50.0, 500.0)]  # a short last leg
    arm.move_path(path)
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - path[-1].T_base_tcp[:3, 3]) == pytest.approx(3.0, abs=0.5)


def test_a_lost_rtde_link_fails_every_call_after_it(cell: SimCell, tmp_path: Path) -> None:
    assert cell.arm is not None
    arm = FaultyArm(cell.arm, _dice(tmp_path, rtde_drop=[1]))
    with pytest.raises(DeviceNotConnectedError):
        arm.move_linear(arm.tcp_pose(), 100.0, 500.0)
    with pytest.raises(DeviceNotConnectedError):
        arm.status()


def test_camera_faults_tear_repeat_or_withhold_a_frame(cell: SimCell, tmp_path: Path) -> None:
    camera = FaultyCamera(cell.camera, _dice(tmp_path, camera_half_frame=[1], camera_stale=[2],
                                             camera_timeout=[3]))
    torn = camera.capture()
    rows = torn.depth.shape[0]
    assert not torn.depth[rows // 2:].any() and torn.depth[: rows // 2].any()
    assert camera.capture() is torn
    with pytest.raises(DeviceTimeoutError):
        camera.capture()
    assert camera.capture().depth[rows // 2:].any()


def test_a_part_killed_before_the_clock_moved_does_not_make_the_next_part_draw_the_same(tmp_path: Path) -> None:
    """The world's ties and clock tell a job's parts apart; a part killed at its first device call moves
    neither, so the faults fired so far must (else every later part is killed at the same call)."""
    import contextlib

    from mocks.cell_plugin import SimPlugin, SimWorldSettings

    settings = SimWorldSettings.model_validate({"clutter_count": 0, "faults": {"seed": 5, "rates": {"gun_jam": 0.5}}})
    log = tmp_path / "faults.jsonl"

    def draws() -> list[str | None]:
        with contextlib.ExitStack() as stack:
            dice = SimPlugin(settings, tmp_path, stack).dice
            assert dice is not None
            return [dice.roll(["gun_jam"]) for _ in range(32)]

    first = draws()
    log.unlink()
    assert draws() == first  # the same world and fault log: the same draws
    log.write_text('{"kind": "sigkill", "opportunity": 1}\n')
    assert draws() != first
