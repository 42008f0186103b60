"""The job runner on stub ports: every row of the state table and every fault path, in milliseconds.

The last test checks the coverage itself: every (state, event) row of ``TRANSITIONS`` is walked by
at least one of the scenarios here, so a new row without a runner test fails the suite.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from calibration.transforms import make_transform
from cell.acceptance import AcceptanceRules, KnownCrossing
from cell.interlock import InterlockError
from cell.job_plan import JobPlan, PlacementPlan
from cell.journal_records import FoundCrossing, TieState
from cell.run_context import TiesWithoutWireError
from cell.runner import FrameMismatchError, FrameRejectedError, RunnerSettings
from cell.signals import JobTerminated
from cell.state_machine import ACTIVE_STATES, TRANSITIONS, Event, State
from drivers.errors import ArmFault, DeviceTimeoutError, GunJamError, GunTieUnconfirmedError, ProtectiveStopError
from drivers.ports import TieResult
from motion.tie_planner import TouchOff
from tests.runner_stubs import CAMERA_HEIGHT_MM, INTRINSICS, RunnerRig, grid, station
from vision import Detection
from vision.capture import CameraIntrinsics, Capture

CROSSINGS = grid([-250.0, -100.0, 50.0, 200.0, 300.0, 500.0, 650.0, 800.0], [-200.0, 0.0, 200.0])
WALKED: set[tuple[State, Event]] = set()
CALL_IN = {State.MOVE_BASE: "base.move_to", State.LOCALIZE: "detect", State.CAPTURE: "camera.capture",
           State.DETECT: "detect", State.ORDER: "arm.tcp_pose", State.MOVE: "arm.move_path", State.TIE: "gun.tie",
           State.NEXT_GRID: "arm.move_path"}
"""A port call each working state makes, to break it there."""
MOVED_BY = make_transform(np.eye(3), [600.0, 0.0, 0.0])
"""The second placement of a moving base: 600 mm along the mat's x from the first."""


def _rig(tmp_path: Path, crossings: np.ndarray = CROSSINGS, **kwargs: object) -> RunnerRig:
    return RunnerRig(tmp_path, crossings, [station(0, 0.0), station(1, 600.0)], **kwargs)  # type: ignore[arg-type]


def _moving_rig(tmp_path: Path, **kwargs: object) -> RunnerRig:
    """Two placements of one station each; the second re-localises on what the first mapped."""
    plan = JobPlan((PlacementPlan(0, np.eye(4), (station(0, 0.0),), None),
                    PlacementPlan(1, MOVED_BY, (station(1, 0.0),), 1)))
    return RunnerRig(tmp_path, CROSSINGS, list(plan.stations), plan=plan, **kwargs)  # type: ignore[arg-type]


def _rig_for(state: State, tmp_path: Path) -> RunnerRig:
    """A rig whose job passes through ``state`` with a port call there (the base's states need it to move)."""
    return _moving_rig(tmp_path) if state in (State.MOVE_BASE, State.LOCALIZE) else _rig(tmp_path)


def _run(rig: RunnerRig) -> State:
    runner = rig.runner()
    try:
        return runner.run()
    finally:
        WALKED.update((t.source, t.event) for t in runner.machine.history)
        rig.last_runner = runner  # type: ignore[attr-defined]


def _states(rig: RunnerRig) -> dict[str, int]:
    return rig.journal.counts()


def _assert_every_crossing_tied_once(rig: RunnerRig) -> None:
    assert _states(rig)["tied"] == len(CROSSINGS)
    fired = np.array(rig.gun.fired_at)
    assert len(fired) == len(CROSSINGS)
    # Each tie fired at its crossing (the stub arm arrives exactly), and no crossing twice.
    nearest = np.argmin(np.linalg.norm(fired[:, None, :] - CROSSINGS[None, :, :], axis=2), axis=1)
    assert sorted(nearest.tolist()) == list(range(len(CROSSINGS)))
    assert np.max(np.linalg.norm(fired - CROSSINGS[nearest], axis=1)) < 1e-6


# -- the happy path and its variants ---------------------------------------------------------------------
def test_two_stations_tie_every_crossing_once_at_its_pose(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)
    assert rig.journal.station_states() == {0: "done", 1: "done"}
    assert rig.camera.frames == 2
    assert rig.last_runner.fault is None  # type: ignore[attr-defined]


def test_a_crossing_seen_by_both_stations_is_merged_and_owned_by_the_first(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    _run(rig)
    owners = {tuple(np.round(c.position_mm)): c.station for c in rig.journal.crossings()}
    assert owners[(300.0, 0.0, 0.0)] == 0 and owners[(500.0, 0.0, 0.0)] == 1
    assert len(owners) == len(CROSSINGS)


def test_a_placement_with_nothing_to_tie_moves_on(tmp_path: Path) -> None:
    rig = RunnerRig(tmp_path, np.zeros((0, 3)), [station(0, 0.0), station(1, 1400.0)])
    assert _run(rig) is State.DONE
    assert ("order --nothing_to_tie--> next_grid" in " ".join(rig.recorder.transitions))


def test_crossings_outside_the_envelope_are_skipped_with_the_reason(tmp_path: Path) -> None:
    # The box ends at x = 700: the two crossings beyond it can't be reached (one is the station's last).
    rig = _rig(tmp_path, envelope_box=((-1000.0, -1000.0, -50.0), (700.0, 1000.0, 1200.0)))
    rig.stations = [station(0, 0.0), station(1, 520.0)]
    assert _run(rig) is State.DONE
    skipped = rig.journal.crossings(state=TieState.SKIPPED)
    assert {round(c.position_mm[0]) for c in skipped} == {800.0}
    assert all("outside the safety envelope" in c.note for c in skipped)
    assert max(w.T_base_tcp[0, 3] for move in rig.arm.moves for w in move) <= 700.0  # nothing commanded beyond


def test_a_tour_whose_last_crossing_is_outside_the_envelope_ends_there(tmp_path: Path) -> None:
    rig = RunnerRig(tmp_path, grid([800.0], [0.0]), [station(0, 500.0)],
                    envelope_box=((-1000.0, -1000.0, -50.0), (700.0, 1000.0, 1200.0)))
    assert _run(rig) is State.DONE
    assert "move --tour_done--> next_grid" in " ".join(rig.recorder.transitions) and rig.gun.fired_at == []


def test_a_crossing_without_room_for_the_nose_is_skipped_with_the_reason(tmp_path: Path) -> None:
    rig = _rig(tmp_path)

    def box_beside_first(depth: np.ndarray) -> None:
        depth[60:80, 40:50] = 600  # 100 mm above the mat, ~40 mm beside the crossing at (-250, 0)

    rig.camera.depth_override = box_beside_first
    assert _run(rig) is State.DONE
    skipped = rig.journal.crossings(state=TieState.SKIPPED)
    assert len(skipped) >= 1 and all("obstructed" in c.note for c in skipped)
    assert tuple(np.round(skipped[0].position_mm)) == (-250.0, 0.0, 0.0)


def test_low_confidence_and_rim_crossings_are_not_taken() -> None:
    from cell.acceptance import SeenCrossings, accept_crossings

    seen = SeenCrossings(uv=np.array([[80.0, 60.0], [5.0, 60.0], [80.0, 60.0], [100.0, 60.0]]),
                         points_base_mm=np.array([[0.0, 0, 0], [-525, 0, 0], [300, 0, 0], [140, 0, 0]]),
                         confidence=np.array([0.9, 0.9, 0.1, 0.9]), yaw_base_rad=np.zeros(4),
                         image_size=(160, 120))
    known = [KnownCrossing(7, np.array([141.0, 0.0, 0.0]), 0, True)]
    verdict = accept_crossings(seen, station(0, 0.0), [], known, AcceptanceRules())
    assert verdict.accepted.tolist() == [True, False, False, True]
    assert verdict.new == ((0, 0),)  # the fourth is the known crossing seen again (within 25 mm) ...
    assert verdict.refined == ((3, 7),)  # ... by its owner, whose sighting refines it


def test_a_crossing_first_seen_early_is_recorded_for_the_station_that_ties_it() -> None:
    """Seen at the rim of station 0 but well inside station 1: recorded now, owned by station 1; a
    crossing no station holds well is taken where it is first seen clear of the wider rim."""
    from cell.acceptance import SeenCrossings, accept_crossings

    seen = SeenCrossings(uv=np.array([[135.0, 60.0], [80.0, 60.0]]),
                         points_base_mm=np.array([[385.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
                         confidence=np.array([0.9, 0.9]), yaw_base_rad=np.zeros(2), image_size=(160, 120))
    verdict = accept_crossings(seen, station(0, 0.0), [station(1, 600.0)], [], AcceptanceRules())
    assert verdict.new == ((0, 1), (1, 0))
    alone = accept_crossings(seen, station(0, 0.0), [], [], AcceptanceRules())
    assert alone.new == ((1, 0),)  # 385 is near the rim (u 135 > 160 - 1 - 3 * 20): nobody holds it well


def test_a_crossing_the_owners_detection_misses_is_still_tied_from_the_early_sighting(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.stations = [station(0, 0.0), station(1, 700.0)]
    seen = rig.detector.__call__
    missed = np.array([390.0, 0.0, 0.0])  # seen by station 0 at its rim; station 1's detection misses it

    def station_1_misses(capture: object) -> object:
        detection = seen(capture)  # type: ignore[arg-type]
        if rig.camera.frames == 2:
            from vision.types import Detection
            return Detection(tuple(c for c in detection.crossings if c.u > 40.0), detection.top_depth_mm, "stub")
        return detection

    rig.detector.crossings = np.vstack([rig.detector.crossings, missed])
    runner = rig.runner()
    runner.ctx.detect = station_1_misses  # type: ignore[assignment]
    try:
        assert runner.run() is State.DONE
    finally:
        WALKED.update((t.source, t.event) for t in runner.machine.history)
    tied = {tuple(np.round(c.position_mm)): c.station for c in rig.journal.crossings(state=TieState.TIED)}
    assert tied[(390.0, 0.0, 0.0)] == 1


def test_crossings_vision_sees_tied_already_are_recorded_tied_and_not_tied_again(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.detector.tied = {(-250.0, 0.0): 0.97, (500.0, 200.0): 0.92, (50.0, 0.0): 0.6}  # the last: not sure enough
    assert _run(rig) is State.DONE
    tied_before = [c for c in rig.journal.crossings(state=TieState.TIED) if "already tied" in c.note]
    assert sorted(tuple(np.round(c.position_mm[:2])) for c in tied_before) == [(-250.0, 0.0), (500.0, 200.0)]
    assert len(rig.gun.fired_at) == len(CROSSINGS) - 2


def test_a_crossing_the_survey_saw_tied_is_tied_when_a_close_look_cannot_confirm_it(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.detector.tied = {(-250.0, 0.0): 0.97}
    rig.detector.close_look_tied = 0.3  # from close above it is no longer plain
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)  # a tie made twice costs wire; one never made fails the mat
    assert rig.inspector.asked == 0


# -- a base that moves ------------------------------------------------------------------------------------
def test_a_moving_base_ties_the_mat_from_two_placements_measured_where_they_landed(tmp_path: Path) -> None:
    rig = _moving_rig(tmp_path)  # the base lands 29 mm and 1.1 degrees off where it was asked to go
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)  # fired within 1e-6 mm of each crossing, in the mat frame
    assert rig.base.moves == ["placement 2 of 2"]
    (state, T, note), = [p for i, p in rig.journal.placements().items() if i == 1]
    assert state == "done" and np.allclose(T, MOVED_BY @ rig.base_error, atol=1e-6)
    assert note.startswith("re-localised on 6 crossings")
    assert rig.arm.T_base_flange[2, 3] > 0.0


def test_a_base_too_far_off_to_be_relocalised_stops_the_job_saying_why(tmp_path: Path) -> None:
    rig = _moving_rig(tmp_path, base_error=make_transform(np.eye(3), [80.0, 75.0, 0.0]))
    assert _run(rig) is State.ABORTED
    assert "RelocalizationError" in rig.recorder.transitions[-2]
    assert all(p[0] < 350.0 for p in rig.gun.fired_at)  # nothing tied from the unmeasured placement


def test_a_base_that_stands_tilted_far_from_the_mat_origin_is_not_taken_for_a_depth_bias(tmp_path: Path) -> None:
    """A crane-set base on uneven ground stands a degree or two tilted: the mat's top lies millimetres higher
    or lower across its view than at the mat's origin 600 mm away. The frames' depth check judges the
    crossings where they are, in the mat frame."""
    tilt = np.radians(2.0)
    error = make_transform(np.array([[np.cos(tilt), 0.0, np.sin(tilt)], [0.0, 1.0, 0.0],
                                     [-np.sin(tilt), 0.0, np.cos(tilt)]]), [20.0, -15.0, 0.0])
    rig = _moving_rig(tmp_path, base_error=error)
    assert _run(rig) is State.DONE
    assert not [e for e in rig.recorder.events if "depth bias" in e]
    _assert_every_crossing_tied_once(rig)


def test_a_stale_frame_at_the_relocalisation_is_taken_again(tmp_path: Path) -> None:
    rig = _moving_rig(tmp_path)
    first = rig.camera.capture
    frames: list[object] = []

    def repeat_the_base_moves_first_frame() -> object:
        frame = frames[-1] if rig.base.moves and len(frames) == 1 else first()
        frames.append(frame)
        return frame

    rig.camera.capture = repeat_the_base_moves_first_frame  # type: ignore[method-assign,assignment]
    assert _run(rig) is State.DONE
    assert "localize --frame_rejected--> localize" in " ".join(rig.recorder.transitions)
    _assert_every_crossing_tied_once(rig)


def test_a_failed_base_move_is_made_again_on_resume_and_the_placement_measured(tmp_path: Path) -> None:
    rig = _moving_rig(tmp_path)
    rig.faults.raise_at("base.move_to", 1, DeviceTimeoutError("base", "nobody confirmed the move"))
    assert _run(rig) is State.ABORTED
    assert _run(rig) is State.DONE
    assert rig.recorder.transitions.count("idle --place_base--> move_base (placement 1)") == 1
    _assert_every_crossing_tied_once(rig)


def test_a_placement_measured_before_a_stop_is_measured_again_on_resume(tmp_path: Path) -> None:
    rig = _moving_rig(tmp_path)
    rig.faults.raise_when("arm.tcp_pose", lambda: bool(rig.base.moves) and rig.in_state(State.ORDER)(),
                          DeviceTimeoutError("arm", "no answer"))
    assert _run(rig) is State.ABORTED
    frames = rig.camera.frames
    assert _run(rig) is State.DONE
    assert rig.camera.frames == frames + 1 and len(rig.base.moves) == 1  # one frame to re-measure, no move
    assert "localize --resume_station--> order" in " ".join(rig.recorder.transitions)
    _assert_every_crossing_tied_once(rig)


def test_a_crossing_out_of_reach_is_handed_on_to_the_placement_that_reaches_it(tmp_path: Path) -> None:
    from motion.tie_reach import TieReach

    rig = _moving_rig(tmp_path)
    runner = rig.runner()
    runner.ctx.tie_reach = TieReach(rig.calibration.T_flange_gun, flange_reachable=lambda T: T[0, 3] < 250.0)
    try:
        assert runner.run() is State.DONE
    finally:
        WALKED.update((t.source, t.event) for t in runner.machine.history)
    _assert_every_crossing_tied_once(rig)
    handed = [c for c in rig.journal.crossings() if "left to placement 1" in c.note]
    assert sorted(round(c.position_mm[0]) for c in handed) == [300.0] * 3 and {c.station for c in handed} == {1}


def test_a_path_the_arm_cannot_follow_straight_goes_through_the_hub(tmp_path: Path) -> None:
    from cell.run_context import HUB_XY_MM

    def only_through_the_hub(start: np.ndarray, waypoints: object, T_flange_tcp: np.ndarray,
                             joints: np.ndarray | None) -> bool:
        return any(np.allclose(w.T_base_tcp[:2, 3], HUB_XY_MM) for w in waypoints)  # type: ignore[attr-defined]

    rig = _rig(tmp_path)
    _run_with_path_check(rig, only_through_the_hub)
    _assert_every_crossing_tied_once(rig)
    assert sum(any(np.allclose(w.T_base_tcp[:2, 3], HUB_XY_MM) for w in move) for move in rig.arm.moves) >= 2


def _run_with_path_check(rig: RunnerRig, check: Callable[..., bool]) -> None:
    """Run the rig's job to done with ``check`` as the arm's path check."""
    runner = rig.runner()
    runner.ctx.path_feasible = check
    try:
        assert runner.run() is State.DONE
    finally:
        WALKED.update((t.source, t.event) for t in runner.machine.history)


def _run_with_no_path_to_the_first_tie(make_rig: Callable[[Path], RunnerRig], tmp_path: Path,
                                       all_reachable: bool = False) -> tuple[RunnerRig, np.ndarray]:
    """A job on which no path leads to where the first tie of a first job was (an approach, not a hop;
    placement 0's base frame is the mat's); that point (mat XY)."""
    from motion.tie_reach import TieReach

    first = make_rig(tmp_path / "first")
    assert _run(first) is State.DONE
    unreachable = first.gun.fired_at[0][:2]
    rig = make_rig(tmp_path / "second")
    runner = rig.runner()
    if all_reachable:
        runner.ctx.tie_reach = TieReach(rig.calibration.T_flange_gun, flange_reachable=lambda T: True)
    runner.ctx.path_feasible = lambda start, waypoints, T, joints: not np.allclose(  # type: ignore[misc]
        waypoints[-1].T_base_tcp[:2, 3], unreachable, atol=1.0)
    try:
        assert runner.run() is State.DONE
    finally:
        WALKED.update((t.source, t.event) for t in runner.machine.history)
    return rig, unreachable


def test_a_tie_the_arm_cannot_get_to_is_skipped_with_its_reason_and_the_job_goes_on(tmp_path: Path) -> None:
    rig, _ = _run_with_no_path_to_the_first_tie(_rig, tmp_path)
    (skipped,) = rig.journal.crossings(state=TieState.SKIPPED)
    assert "no path there from placement 0 nor from any later one" in skipped.note
    assert len(rig.gun.fired_at) == len(CROSSINGS) - 1


def test_a_tie_the_arm_cannot_get_to_from_here_is_handed_on_to_a_later_placement_that_reaches_it(
        tmp_path: Path) -> None:
    rig, unreachable = _run_with_no_path_to_the_first_tie(_moving_rig, tmp_path, all_reachable=True)
    _assert_every_crossing_tied_once(rig)
    (handed,) = [c for c in rig.journal.crossings() if "no path there from placement 0: left to placement 1" in c.note]
    assert np.allclose(handed.position_mm[:2], unreachable, atol=5.0) and handed.state is TieState.TIED


def test_paths_are_judged_from_the_joints_the_arm_reports_where_it_reports_them(tmp_path: Path) -> None:
    from tests.runner_stubs import StubArm

    class JointArm(StubArm):
        @property
        def joints(self) -> np.ndarray:
            return np.array([3.0, -1.5, 1.5, -1.5, -1.5, 0.1])

    seen: list[np.ndarray | None] = []

    def recording(start: np.ndarray, waypoints: object, T: np.ndarray, joints: np.ndarray | None) -> bool:
        seen.append(joints)
        return True

    for arm_kind, name in ((None, "plain"), (JointArm, "joints")):
        rig = _rig(tmp_path / name)
        if arm_kind is not None:
            rig.arm = arm_kind(rig.faults, rig.arm.T_base_flange)
            rig.gun.arm = rig.arm
        runner = rig.runner()
        runner.ctx.path_feasible = recording
        seen.clear()
        assert runner.run() is State.DONE and seen
        if arm_kind is None:
            assert all(q is None for q in seen)
        else:
            assert all(q is not None and np.allclose(q, [3.0, -1.5, 1.5, -1.5, -1.5, 0.1]) for q in seen)


def test_an_arm_whose_wrist_is_wound_turns_the_tool_round_in_place_before_it_goes(tmp_path: Path) -> None:
    from tests.runner_stubs import StubArm

    class JointArm(StubArm):
        joints = np.zeros(6)  # reported, so the cell can judge a path from them

    def only_after_a_turn(start: np.ndarray, waypoints: list, T: np.ndarray, joints: np.ndarray | None) -> bool:
        return len(waypoints) > 3 and all(np.allclose(w.T_base_tcp[:3, 3], start[:3, 3]) for w in waypoints[:3])

    rig = _rig(tmp_path)
    rig.arm = JointArm(rig.faults, rig.arm.T_base_flange)
    rig.gun.arm = rig.arm
    _run_with_path_check(rig, only_after_a_turn)
    _assert_every_crossing_tied_once(rig)


def test_a_tie_at_the_edge_of_reach_folds_up_for_the_base_move_through_the_hub(tmp_path: Path) -> None:
    """Reach shrinks with height: straight up from a tie at its edge leaves it, so the arm rises to the
    travel height, goes in over the hub, and only then up to the transport height."""
    from cell.run_context import HUB_XY_MM

    def no_tall_straight_lift(start: np.ndarray, waypoints: list, T: np.ndarray, joints: np.ndarray | None) -> bool:
        first = waypoints[0].T_base_tcp
        return not (np.allclose(first[:2, 3], start[:2, 3], atol=1.0) and first[2, 3] - start[2, 3] > 200.0)

    rig = _moving_rig(tmp_path)
    _run_with_path_check(rig, no_tall_straight_lift)
    _assert_every_crossing_tied_once(rig)
    moves = rig.arm.moves
    assert any(np.allclose(w.T_base_tcp[:2, 3], HUB_XY_MM) for move in moves for w in move)
    sent_from = [previous[-1].T_base_tcp for previous in moves[:-1]]  # each move starts where the last ended
    assert all(no_tall_straight_lift(start, move, np.eye(4), None) for start, move in zip(sent_from, moves[1:],
                                                                                        strict=True))


def test_a_path_the_arm_cannot_follow_any_way_stops_the_job_before_moving(tmp_path: Path) -> None:
    from cell.run_context import PathUnreachableError

    rig = _rig(tmp_path)
    runner = rig.runner()
    runner.ctx.path_feasible = lambda start, waypoints, T, joints: False
    try:
        assert runner.run() is State.ABORTED
    finally:
        WALKED.update((t.source, t.event) for t in runner.machine.history)
    assert isinstance(runner.fault, PathUnreachableError) and "singularity" in str(runner.fault)
    assert rig.arm.moves == []


# -- resuming ---------------------------------------------------------------------------------------------
def test_a_job_stopped_in_its_survey_resumes_with_the_stations_not_yet_captured(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("camera.capture", 2, DeviceTimeoutError("camera", "no frame"))
    assert _run(rig) is State.ABORTED
    assert _run(rig) is State.DONE
    assert "idle --start--> capture (placement 0, station 1)" in rig.recorder.transitions
    _assert_every_crossing_tied_once(rig)


def test_a_job_stopped_in_its_tour_resumes_by_planning_what_is_left(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("gun.tie", 4, GunJamError("gun", "jammed", code="JAM"))
    assert _run(rig) is State.ABORTED
    assert _run(rig) is State.DONE  # the jammed tie put no wire down: a look at it says so
    assert any(t.startswith("idle --resume_station--> order") for t in rig.recorder.transitions)
    assert rig.camera.frames == 3 and _states(rig)["tied"] == len(CROSSINGS)  # two stations and one look
    assert rig.inspector.asked == 0
    assert sum("unconfirmed tie: a look at it found none" in c.note for c in rig.journal.crossings()) == 1

def test_a_misfire_before_a_stop_is_found_by_the_look_back_of_the_resumed_job(tmp_path: Path) -> None:
    rig = _rig(tmp_path, settings=RunnerSettings(verify_ties=True))
    rig.gun.misfires = {2}  # the gun says ok, no wire; then the job stops before its tour is looked back at
    rig.faults.raise_at("gun.tie", 5, GunJamError("gun", "jammed", code="JAM"))
    assert _run(rig) is State.ABORTED
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)
    assert sum("a look back found no wire on it" in c.note for c in rig.journal.crossings()) == 1


def _first_tie_started_after_station_0(rig: RunnerRig, gun_fires: int | None = None) -> list[FoundCrossing]:
    """A killed run's journal: station 0 surveyed (its crossings up to x = 350 mm), its first tie started
    (with the gun's count noted, if given) and never answered."""
    rig.journal.plan_stations(2)
    found = [FoundCrossing(p, 0.0, 0.9) for p in CROSSINGS if p[0] <= 350.0]
    ids = rig.journal.record_station_detections(0, found)
    rig.journal.begin_tie(ids[0], gun_fires=gun_fires)
    return found


def test_a_resumed_job_settles_unconfirmed_ties_then_replans_the_captured_station(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    found = _first_tie_started_after_station_0(rig)
    first = found[0].position_mm
    rig.detector.tied[(float(first[0]), float(first[1]))] = 0.95  # the killed run's tie did land: its wire shows
    assert _run(rig) is State.DONE
    assert rig.inspector.asked == 0  # the camera settled it
    assert rig.journal.crossings()[0].note == "unconfirmed tie: a look at it found wire"
    assert rig.camera.frames == 2  # station 1, and the look at the unconfirmed tie; station 0 not again
    assert len(rig.gun.fired_at) == len(CROSSINGS) - 1
    assert "localize --start--> capture (placement 0, station 1)" in rig.recorder.transitions


@pytest.mark.parametrize(("fired", "state"), [(True, TieState.TIED), (False, TieState.TIED)])
def test_an_unconfirmed_tie_the_camera_cannot_judge_is_settled_by_the_guns_fire_count(
        tmp_path: Path, fired: bool, state: TieState) -> None:
    rig = _rig(tmp_path)
    found = _first_tie_started_after_station_0(rig, gun_fires=7)
    rig.gun.ties = 8 if fired else 7  # the gun's own count: it fired at that tie, or never did
    first = found[0].position_mm
    rig.detector.tied[(float(first[0]), float(first[1]))] = 0.4  # the picture can't tell
    assert _run(rig) is State.DONE
    settled = rig.journal.crossings()[0]
    assert rig.inspector.asked == 0 and settled.state is state
    assert settled.note.startswith(f"unconfirmed tie: the gun's fire count found {'wire' if fired else 'none'}")
    assert len(rig.gun.fired_at) == len(CROSSINGS) - (1 if fired else 0)  # tied again only if it never fired


def test_an_unconfirmed_tie_the_camera_cannot_judge_is_left_to_the_operator(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    found = _first_tie_started_after_station_0(rig)
    rig.detector.tied[(float(found[0].position_mm[0]), float(found[0].position_mm[1]))] = 0.4  # can't tell
    rig.inspector.wire_at = [found[0].position_mm]  # the operator sees the wire
    assert _run(rig) is State.DONE
    assert rig.inspector.asked == 1 and rig.journal.crossings()[0].note == "unconfirmed tie: the operator found wire"
    assert len(rig.gun.fired_at) == len(CROSSINGS) - 1


def test_an_unconfirmed_tie_without_wire_is_tied_again(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    _first_tie_started_after_station_0(rig)  # the killed run never fired it: the inspection finds no wire
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)


def test_a_finished_job_has_nothing_to_do(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.journal.plan_placements(1)
    rig.journal.set_placement(0, "done", np.eye(4))
    assert _run(rig) is State.DONE
    assert rig.arm.moves == [] and rig.gun.fired_at == []


def test_the_next_station_already_captured_is_replanned_not_recaptured(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.journal.plan_stations(2)
    rig.journal.record_station_detections(0, [])
    rig.journal.record_station_detections(1, [FoundCrossing(CROSSINGS[-1], 0.0, 0.9)])
    assert _run(rig) is State.DONE
    assert rig.camera.frames == 0 and len(rig.gun.fired_at) == 1


# -- pauses -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("state", ACTIVE_STATES)
def test_ctrl_c_pauses_and_the_operator_continues_to_the_end(tmp_path: Path, state: State) -> None:
    rig = _rig_for(state, tmp_path)
    rig.operator.continue_answers = [True]
    rig.faults.raise_when(CALL_IN[state], rig.in_state(state), KeyboardInterrupt())
    assert _run(rig) is State.DONE
    assert rig.operator.asked == ["pause"] and rig.arm.stops >= 1
    _assert_every_crossing_tied_once(rig)


def test_ctrl_c_while_finishing_the_last_station_ends_the_job(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.operator.continue_answers = [True]

    def interrupt_after_last_station() -> None:
        if rig.journal.station_states() == {0: "done", 1: "done"}:
            raise KeyboardInterrupt

    runner = rig.runner()
    runner.ctx.progress.placement_done = interrupt_after_last_station  # type: ignore[method-assign]
    try:
        assert runner.run() is State.DONE
    finally:
        WALKED.update((t.source, t.event) for t in runner.machine.history)
    assert (State.PAUSED, Event.MAT_DONE) in {(t.source, t.event) for t in runner.machine.history}


def test_ctrl_c_and_the_operator_aborts(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("arm.move_path", 3, KeyboardInterrupt())
    assert _run(rig) is State.ABORTED
    assert rig.journal.crossings(state=TieState.STARTED) == []


@pytest.mark.parametrize("state", ACTIVE_STATES)
def test_a_second_ctrl_c_while_stopping_aborts_from_any_working_state(tmp_path: Path, state: State) -> None:
    rig = _rig_for(state, tmp_path)
    rig.faults.raise_when(CALL_IN[state], rig.in_state(state), KeyboardInterrupt())
    rig.faults.raise_at("arm.stop", 1, KeyboardInterrupt())
    assert _run(rig) is State.ABORTED
    history = rig.last_runner.machine.history  # type: ignore[attr-defined]
    assert (history[-1].source, history[-1].event) == (state, Event.ABORT)


def test_ctrl_c_before_the_first_station_aborts(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("arm.select_tool", 1, KeyboardInterrupt())
    assert _run(rig) is State.ABORTED
    assert rig.arm.moves == [] and rig.arm.stops == 1


# -- faults -----------------------------------------------------------------------------------------------
def test_a_protective_stop_is_recovered_when_the_operator_confirms(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.operator.unlock_answers = [True]
    rig.faults.raise_at("arm.move_path", 4, ProtectiveStopError("arm", "collision", code="C153"))
    assert _run(rig) is State.DONE
    assert rig.arm.unlocks == 1 and rig.operator.asked == ["unlock"]
    _assert_every_crossing_tied_once(rig)


def test_a_protective_stop_the_operator_does_not_clear_aborts(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("arm.move_path", 4, ProtectiveStopError("arm", "collision"))
    assert _run(rig) is State.ABORTED
    assert rig.arm.unlocks == 0
    assert isinstance(rig.last_runner.fault, ProtectiveStopError)  # type: ignore[attr-defined]


def test_an_unlock_the_controller_refuses_aborts_cleanly(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.operator.unlock_answers = [True]
    rig.faults.raise_at("arm.move_path", 4, ProtectiveStopError("arm", "collision"))
    rig.faults.raise_at("arm.unlock_protective_stop", 1, ArmFault("arm", "refused within 5 s of the stop"))
    assert _run(rig) is State.ABORTED
    assert "refused" in str(rig.last_runner.fault)  # type: ignore[attr-defined]


def test_a_fault_while_continuing_a_pause_aborts(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.operator.continue_answers = [True]
    rig.faults.raise_at("arm.move_path", 3, KeyboardInterrupt())
    rig.journal.plan_stations(2)
    original = rig.journal.station_states

    def failing_after_pause() -> dict[int, str]:
        if rig.operator.asked:  # the pause was answered: the journal's device (a NAS) is gone
            raise DeviceTimeoutError("journal", "storage stopped answering")
        return original()

    rig.journal.station_states = failing_after_pause  # type: ignore[method-assign]
    assert _run(rig) is State.ABORTED
    assert (State.PAUSED, Event.FAULT) in WALKED


@pytest.mark.parametrize("state", ACTIVE_STATES)
def test_a_device_fault_stops_the_job_in_any_working_state(tmp_path: Path, state: State) -> None:
    rig = _rig_for(state, tmp_path)
    rig.faults.raise_when(CALL_IN[state], rig.in_state(state), DeviceTimeoutError("camera", "no answer"))
    assert _run(rig) is State.ABORTED
    history = rig.last_runner.machine.history  # type: ignore[attr-defined]
    assert (history[-2].source, history[-2].event) == (state, Event.FAULT)
    assert rig.journal.crossings(state=TieState.STARTED) == [] or state is State.TIE


def test_a_fault_during_set_up_stops_before_any_motion(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("arm.select_tool", 1, DeviceTimeoutError("arm", "no answer"))
    assert _run(rig) is State.ABORTED
    assert rig.arm.moves == []


def test_a_gun_jam_stops_the_job_with_the_tie_started(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("gun.tie", 2, GunJamError("gun", "jammed", code="JAM"))
    assert _run(rig) is State.ABORTED
    assert len(rig.journal.crossings(state=TieState.STARTED)) == 1  # the resume inspects it


def test_a_tie_whose_outcome_is_unknown_stops_the_job_and_says_so(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("gun.tie", 1, GunTieUnconfirmedError("gun", 7, "no DONE"))
    assert _run(rig) is State.ABORTED
    assert len(rig.journal.crossings(state=TieState.STARTED)) == 1
    assert any("outcome is unknown" in e for e in rig.recorder.events)


def test_the_interlock_refuses_a_tie_when_the_arm_stopped_short(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.arm.stop_short_mm = 3.0
    assert _run(rig) is State.ABORTED
    assert isinstance(rig.last_runner.fault, InterlockError)  # type: ignore[attr-defined]
    assert rig.gun.fired_at == []


def test_a_camera_whose_frames_do_not_match_the_calibration_is_a_fault(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.camera.intrinsics = CameraIntrinsics(320, 240, 200.0, 200.0, 160.0, 120.0)
    assert _run(rig) is State.ABORTED
    assert isinstance(rig.last_runner.fault, FrameMismatchError)  # type: ignore[attr-defined]
    assert INTRINSICS.width == 160


@pytest.mark.parametrize("bug", [ZeroDivisionError("division by zero"), KeyError("u"), AttributeError("x")])
def test_a_bug_stops_the_arm_and_propagates_with_its_traceback(tmp_path: Path, bug: Exception) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_at("detect", 2, bug)
    runner = rig.runner()
    with pytest.raises(type(bug)):
        runner.run()
    assert rig.arm.stops == 1 and runner.machine.state is State.DETECT
    # The journal holds what every committed step made it: station 0 surveyed, station 1 not yet detected.
    assert rig.journal.station_states() == {0: "captured", 1: "pending"} and rig.gun.fired_at == []
    assert rig.journal.crossings(state=TieState.STARTED) == []


def test_settings_reach_the_policy(tmp_path: Path) -> None:
    rig = _rig(tmp_path, settings=RunnerSettings(acceptance=AcceptanceRules(min_confidence=0.95)))
    assert _run(rig) is State.DONE
    assert rig.journal.crossings() == [] and rig.gun.fired_at == []


# -- stopping safely, the interlock, failed ties ------------------------------------------------------------
def test_a_termination_signal_stops_the_arm_switches_the_gun_off_and_aborts(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.faults.raise_when("arm.move_path", rig.in_state(State.MOVE), JobTerminated("SIGTERM"))
    assert _run(rig) is State.ABORTED
    assert rig.arm.stops == 1 and rig.gun.switched_off == 1 and rig.operator.asked == []
    assert "terminated by SIGTERM" in str(rig.last_runner.fault)  # type: ignore[attr-defined]
    assert rig.journal.crossings(state=TieState.STARTED) == []


def test_the_interlock_is_checked_again_immediately_before_the_fire(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    arrived = rig.arm.tcp_pose

    def displaced_after_arrival() -> np.ndarray:
        pose = arrived()
        if rig.current is not None and rig.current.machine.state is State.TIE:
            pose = pose.copy()
            pose[0, 3] += 20.0  # someone pushed the arm 20 mm between the arrival and the fire
        return pose

    rig.arm.tcp_pose = displaced_after_arrival  # type: ignore[method-assign]
    assert _run(rig) is State.ABORTED
    assert isinstance(rig.last_runner.fault, InterlockError) and rig.gun.fired_at == []  # type: ignore[attr-defined]


def test_an_arm_that_moves_during_the_tie_fails_the_tie_and_stops(tmp_path: Path) -> None:
    rig = _rig(tmp_path)

    def push() -> None:
        rig.arm.T_base_flange[1, 3] += 5.0

    rig.gun.during_tie = push
    assert _run(rig) is State.ABORTED
    failed = rig.journal.crossings(state=TieState.FAILED)
    assert len(failed) == 1 and "moved 5.00 mm during the tie" in failed[0].note
    assert isinstance(rig.last_runner.fault, InterlockError)  # type: ignore[attr-defined]


def test_a_failed_tie_is_tied_again_once(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    rig.gun.results = [TieResult(ok=False, duration_s=0.8, fault_code="NOWIRE")]
    assert _run(rig) is State.DONE
    assert _states(rig)["tied"] == len(CROSSINGS) and _states(rig)["failed"] == 0
    retried = [c for c in rig.journal.crossings() if c.attempts == 2]
    assert len(retried) == 1 and "retried after: NOWIRE" in retried[0].note
    assert len(rig.gun.fired_at) == len(CROSSINGS) + 1


def test_a_tie_that_fails_twice_is_reported_not_tied_a_third_time(tmp_path: Path) -> None:
    rig = _rig(tmp_path, crossings=grid([0.0], [0.0]))
    rig.gun.results = [TieResult(ok=False, duration_s=0.8, fault_code="NOWIRE")] * 2
    assert _run(rig) is State.DONE
    (crossing,) = rig.journal.crossings()
    assert (crossing.state, crossing.attempts) == (TieState.FAILED, 2) and len(rig.gun.fired_at) == 2


def test_a_resume_offers_a_failed_tie_again_and_reopens_its_placement(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    assert _run(rig) is State.DONE
    (cid,) = rig.journal.add_crossings(0, [FoundCrossing(np.array([-400.0, 0.0, 0.0]), 0.0, 0.9)])
    rig.journal.begin_tie(cid)
    rig.journal.finish_tie(cid, ok=False, note="JAM")  # as if a run had failed it (its placement is done)
    assert _run(rig) is State.DONE
    again = next(c for c in rig.journal.crossings() if c.id == cid)
    assert again.state is TieState.TIED and again.attempts == 2 and "offered again on resume" in again.note


def test_a_misfire_the_gun_did_not_report_is_found_by_the_look_back_and_tied_again(tmp_path: Path) -> None:
    rig = _rig(tmp_path, settings=RunnerSettings(verify_ties=True))
    rig.gun.misfires = {5}  # the gun says ok, but no wire went round the bars
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)
    (retied,) = [c for c in rig.journal.crossings() if c.attempts == 2]
    assert retied.state is TieState.TIED and "a look back found no wire on it" in retied.note
    assert "next_grid --retie--> order" in " ".join(rig.recorder.transitions)


def test_a_tie_the_look_back_is_unsure_of_stands_rather_than_be_tied_twice(tmp_path: Path) -> None:
    rig = _rig(tmp_path, settings=RunnerSettings(verify_ties=True))
    rig.detector.tied = {(float(x), float(y)): 0.2 for x, y, _ in CROSSINGS}
    rig.detector.wire_at = []  # blind to the gun's wire: every call is unsure, tied or not
    assert _run(rig) is State.DONE
    assert all(c.attempts == 1 for c in rig.journal.crossings())  # nothing tied twice on an unsure call
    unsure = [e for e in rig.recorder.events if "can't tell whether its wire is there" in e]
    assert len(unsure) == len(CROSSINGS)  # each said once


def test_a_tie_a_close_look_finds_tied_stands_without_a_word(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cell.runner_inspection import TieChecks

    looked: list[int] = []

    def close_look(self: TieChecks, crossing: object) -> float:
        looked.append(crossing.id)  # type: ignore[attr-defined]
        return 0.7  # each crossing's own close look finds it tied

    monkeypatch.setattr(TieChecks, "_tied_confidence_at", close_look)
    rig = _rig(tmp_path, settings=RunnerSettings(verify_ties=True))
    rig.detector.tied = {(float(x), float(y)): 0.2 for x, y, _ in CROSSINGS}
    rig.detector.wire_at = []  # the look back's frames are unsure of every tie
    assert _run(rig) is State.DONE
    assert len(looked) == len(CROSSINGS)
    assert all(c.attempts == 1 for c in rig.journal.crossings())
    assert not [e for e in rig.recorder.events if "can't tell" in e or "no look could see it" in e]


def test_a_plain_misfire_the_close_look_cannot_see_is_tied_again_on_the_look_back_call(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from cell.runner_inspection import TieChecks

    monkeypatch.setattr(TieChecks, "_tied_confidence_at", lambda self, crossing: None)  # no close frame
    rig = _rig(tmp_path, settings=RunnerSettings(verify_ties=True))
    rig.gun.misfires = {5}
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)
    (retied,) = [c for c in rig.journal.crossings() if c.attempts == 2]
    assert retied.state is TieState.TIED and "a look back found no wire on it" in retied.note


@pytest.mark.parametrize("sides", [(-1, 1), (1,)])
def test_a_crossing_vision_puts_beside_the_tie_close_above_it_is_not_judged_nor_tied_twice(
        tmp_path: Path, sides: tuple[int, ...]) -> None:
    """Close above a bar vision may see a crossing at both sides of the bar (split in two, 14 mm apart) or
    at one (9 mm off the tie), with "no wire" where the wire isn't (beside it). That call is not about the
    tie: the tie stands, with a warning, instead of being tied a second time."""
    rig = _rig(tmp_path, settings=RunnerSettings(verify_ties=True))
    projecting = rig.detector
    offset_mm = 7.0 if len(sides) == 2 else 9.0

    def beside(capture: Capture) -> Detection:
        found = projecting(capture)
        assert capture.T_base_camera is not None
        if capture.T_base_camera[2, 3] > CAMERA_HEIGHT_MM - 100.0:
            return found  # the stations' frames see each crossing where it is
        moved = [dataclasses.replace(c, u=c.u + side * 2 * offset_mm, tied=False, tied_confidence=0.0,
                                     xyz_camera_mm=c.xyz_camera_mm + [side * offset_mm, 0.0, 0.0])
                 for c in found.crossings for side in sides]
        return Detection(tuple(moved), found.top_depth_mm, found.method)

    rig.detector = beside  # type: ignore[assignment]
    assert _run(rig) is State.DONE
    assert all(c.attempts == 1 and c.state is TieState.TIED for c in rig.journal.crossings())  # none twice
    assert len(rig.gun.fired_at) == len(CROSSINGS)
    assert sum("no look could see it" in e for e in rig.recorder.events) == len(CROSSINGS)


def test_a_tie_the_look_back_finds_without_wire_twice_is_reported_failed(tmp_path: Path) -> None:
    rig = _rig(tmp_path, crossings=grid([0.0, 150.0], [0.0]), settings=RunnerSettings(verify_ties=True))
    rig.gun.misfires = {1, 3}  # the first crossing, and its second tie
    assert _run(rig) is State.DONE
    (failed,) = rig.journal.crossings(state=TieState.FAILED)
    assert failed.attempts == 2 and "a look back found no wire on it" in failed.note
    assert len(rig.journal.crossings(state=TieState.TIED)) == 1


def test_many_ties_without_wire_stop_the_job_rather_than_tie_them_again(tmp_path: Path) -> None:
    rig = _rig(tmp_path, settings=RunnerSettings(verify_ties=True))
    rig.gun.misfires = set(range(1, 100))  # as if every wire landed off its crossing
    assert _run(rig) is State.ABORTED
    fault = rig.last_runner.fault  # type: ignore[attr-defined]
    assert isinstance(fault, TiesWithoutWireError) and "show no wire on a second look" in str(fault)
    assert rig.gun.ties == len(rig.journal.crossings())  # none tied twice
    assert all(c.state is TieState.FAILED and c.attempts == 1 for c in rig.journal.crossings())


def test_the_look_back_leaves_good_ties_alone(tmp_path: Path) -> None:
    rig = _rig(tmp_path, settings=RunnerSettings(verify_ties=True))
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)
    assert rig.camera.frames > 2 and all(c.attempts == 1 for c in rig.journal.crossings())


# -- touch-off ---------------------------------------------------------------------------------------------
def _touch_rig(tmp_path: Path, surface_z_mm: float) -> RunnerRig:
    from tests.runner_stubs import ContactStubArm

    rig = _rig(tmp_path, settings=RunnerSettings(touch_off=TouchOff()))
    rig.arm = ContactStubArm(rig.faults, rig.arm.T_base_flange, surface_z_mm)
    rig.gun.arm = rig.arm
    return rig


def test_touch_off_ties_at_the_height_where_the_nose_met_the_bar(tmp_path: Path) -> None:
    rig = _touch_rig(tmp_path, surface_z_mm=1.5)  # the bars are 1.5 mm higher than the depth said
    assert _run(rig) is State.DONE
    assert rig.arm.contacts == len(CROSSINGS)  # type: ignore[attr-defined]
    fired = np.array(rig.gun.fired_at)
    assert np.allclose(fired[:, 2], 1.5)
    assert all("contact +1.50 mm from the predicted height" in c.note for c in rig.journal.crossings())


@pytest.mark.parametrize(("surface_z_mm", "message"), [(-5.0, "met the bar -5.0 mm from the predicted height"),
                                                        (-20.0, "met no bar down to 8 mm")])
def test_a_contact_far_from_the_prediction_pauses_the_job(tmp_path: Path, surface_z_mm: float, message: str) -> None:
    rig = _touch_rig(tmp_path, surface_z_mm)
    assert _run(rig) is State.ABORTED  # nobody at the terminal: the job stops for a recalibration
    assert message in str(rig.last_runner.fault) and rig.gun.fired_at == []  # type: ignore[attr-defined]
    rig2 = _touch_rig(tmp_path / "attended", surface_z_mm)
    rig2.operator.continue_answers = [True] * 100  # the operator says go on: each such crossing is skipped
    assert _run(rig2) is State.DONE
    skipped = rig2.journal.crossings(state=TieState.SKIPPED)
    assert len(skipped) == len(CROSSINGS) and all("skipped on the operator's word" in c.note for c in skipped)


def test_frames_wait_for_the_arm_to_settle_and_software_time_is_on_the_clock(tmp_path: Path) -> None:
    rig = _rig(tmp_path, settings=RunnerSettings(settle_s=0.3))
    assert _run(rig) is State.DONE
    assert rig.clock.waited == pytest.approx(0.3 * rig.camera.frames)
    assert 0.0 < rig.clock.charged < rig.last_runner.stats.wall_s  # type: ignore[attr-defined]


# -- frames unfit to tie from ------------------------------------------------------------------------------
def test_a_stale_frame_is_taken_again(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    first = rig.camera.capture
    frames: list[object] = []

    def repeat_the_first_frame_once() -> object:
        frame = first() if len(frames) != 1 else frames[0]
        frames.append(frame)
        return frame

    rig.camera.capture = repeat_the_first_frame_once  # type: ignore[method-assign,assignment]
    assert _run(rig) is State.DONE
    _assert_every_crossing_tied_once(rig)
    assert any("stale frame" in e for e in rig.recorder.events)


def test_a_torn_frame_is_taken_again_and_a_camera_that_keeps_tearing_stops_the_job(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    torn = {"left": 1}

    def tear(depth: np.ndarray) -> None:
        if torn["left"]:
            torn["left"] -= 1
            depth[40:100, :] = 0

    rig.camera.depth_override = tear
    assert _run(rig) is State.DONE
    assert any("half frame" in e for e in rig.recorder.events)
    rig2 = _rig(tmp_path / "again")
    rig2.camera.depth_override = lambda depth: depth.__setitem__((slice(0, 90), slice(None)), 0)
    assert _run(rig2) is State.ABORTED
    assert isinstance(rig2.last_runner.fault, FrameRejectedError)  # type: ignore[attr-defined]
    assert rig2.camera.frames == 3 and rig2.gun.fired_at == []


def test_a_depth_bias_burst_is_refused_not_tied_from(tmp_path: Path) -> None:
    rig = _rig(tmp_path)
    true_points = rig.detector.crossings.copy()
    rig.detector.crossings = true_points + [0.0, 0.0, 25.0]  # the first frame's depth reads 25 mm short
    seen = rig.detector.__call__

    def biased_once(capture: object) -> object:
        detection = seen(capture)  # type: ignore[arg-type]
        rig.detector.crossings = true_points
        return detection

    rig.detector.__call__ = biased_once  # type: ignore[method-assign]
    rig.current = None
    runner = rig.runner()
    runner.ctx.detect = biased_once  # type: ignore[assignment]
    try:
        assert runner.run() is State.DONE
    finally:
        WALKED.update((t.source, t.event) for t in runner.machine.history)
    assert any("depth bias" in e for e in rig.recorder.events)
    _assert_every_crossing_tied_once(rig)


# -- the table, walked ----------------------------------------------------------------------------------
def test_every_row_of_the_table_is_walked_by_a_runner_test(request: pytest.FixtureRequest) -> None:
    """Runs last in this module (pytest keeps file order): every row must have been walked above."""
    if request.config.getoption("keyword") or any("::" in arg for arg in request.config.args):
        pytest.skip("only a run of the whole module walks the whole table")
    missing = sorted(f"{s.value} --{e.value}-->" for (s, e) in TRANSITIONS if (s, e) not in WALKED)
    assert not missing, f"rows of the state table no runner test walks: {missing}"

