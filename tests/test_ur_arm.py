"""URArm (drivers/ur_arm.py) driving the real ur_rtde client against the fake controller subprocess.

One fake and one connected arm are shared by the module; every test leaves the arm RUNNING/NORMAL
(the ``arm`` fixture checks). Faults that leave the link down use their own fake.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from calibration.transforms import make_transform, rot_x, rot_z, rotation_angle_deg
from drivers.errors import (
    ArmFault,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    EmergencyStopError,
    ProtectiveStopError,
    ReachError,
)
from drivers.ports import ArmPort, Tool
from drivers.ur_arm import ReachSphere, URArm
from mocks.rig import SimRig
from mocks.ur_controller import FakeControllerProcess, launch
from motion.poses import tool_down_pose
from motion.waypoint import Waypoint

TIME_SCALE = 20.0
RIG = SimRig()
#: The fake settles within ±0.03 mm per axis of each target, as a real arm does (its repeatability),
#: so poses are compared to the driver's own arrival tolerance, never exactly.
POSE_TOL_MM = 0.1


def _wait(condition: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.01)


def _offset_by(T: np.ndarray, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += [dx, dy, dz]
    return out


UNLOCK_DELAY_S = 40.0


@pytest.fixture(scope="module")
def fake() -> Iterator[FakeControllerProcess]:
    """A fake controller subprocess on a free 127.0.0.x, 20x faster than real time. The unlock delay is
    stretched so that "refused too soon" holds for 2 s of wall time, however loaded the machine."""
    with launch(time_scale=TIME_SCALE, extra_args=["--unlock-delay-s", str(UNLOCK_DELAY_S)]) as f:
        yield f


@pytest.fixture(scope="module")
def shared_arm(fake: FakeControllerProcess) -> Iterator[URArm]:
    with URArm(fake.host, connect_timeout_s=2.0, stale_after_s=0.5, reconnect_backoff_s=0.1,
               tcp_offsets={Tool.FLANGE: np.eye(4), Tool.GUN: RIG.T_flange_gun}) as arm:
        yield arm


@pytest.fixture
def arm(shared_arm: URArm, fake: FakeControllerProcess) -> Iterator[URArm]:
    """The shared arm at its home pose with the flange as TCP; checked ready before and after."""
    assert shared_arm.status().ready_for_motion
    shared_arm.select_tool(Tool.FLANGE, np.eye(4))
    shared_arm.move_linear(tool_down_pose([600.0, -100.0, 400.0]), 500.0, 2000.0)
    yield shared_arm
    assert shared_arm.status().ready_for_motion, fake.state()["log"]


def test_urarm_is_an_arm_port(arm: URArm) -> None:
    assert isinstance(arm, ArmPort)


def test_pose_reads_in_mm_and_matches_the_controller(arm: URArm, fake: FakeControllerProcess) -> None:
    T = arm.tcp_pose()
    np.testing.assert_allclose(T, np.asarray(fake.state()["actual_T_base_tcp"]), atol=0.01)  # sample jitter only
    np.testing.assert_allclose(T, tool_down_pose([600.0, -100.0, 400.0]), atol=POSE_TOL_MM)
    assert not np.allclose(T, tool_down_pose([600.0, -100.0, 400.0]), atol=1e-6)  # a real arm is never exact
    assert arm.current_tool == Tool.FLANGE


def test_move_linear_arrives_at_the_target(arm: URArm, fake: FakeControllerProcess) -> None:
    target = make_transform(rot_z(0.3) @ np.diag([1.0, -1.0, -1.0]), [650.0, 20.0, 350.0])
    arm.move_linear(target, 250.0, 1200.0)
    T = arm.tcp_pose()
    assert np.linalg.norm(T[:3, 3] - target[:3, 3]) < POSE_TOL_MM
    assert rotation_angle_deg(T[:3, :3], target[:3, :3]) < 0.05
    assert arm.status().steady
    assert not fake.state()["moving"]


def test_move_path_passes_the_waypoints_and_ends_on_the_last(arm: URArm, fake: FakeControllerProcess) -> None:
    start = arm.tcp_pose()
    corners = [_offset_by(start, 80.0), _offset_by(start, 80.0, 80.0), _offset_by(start, 0.0, 80.0, -40.0)]
    waypoints = [Waypoint(T, 300.0, 1500.0, blend_mm=15.0) for T in corners]
    paths_before = fake.state()["commands"].get("45", 0)
    arm.move_path(waypoints)
    assert fake.state()["commands"]["45"] == paths_before + 1
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - corners[-1][:3, 3]) < POSE_TOL_MM


def test_select_tool_sets_the_tcp_and_flange_pose_stays_exact(arm: URArm, fake: FakeControllerProcess) -> None:
    T_flange_tool = make_transform(rot_x(np.radians(10.0)) @ rot_z(np.radians(30.0)), [12.0, -95.0, 62.0])
    flange_before = arm.flange_pose()
    arm.select_tool(Tool.CAMERA, T_flange_tool)
    state = fake.state()
    np.testing.assert_allclose(np.asarray(state["T_flange_tcp"]), T_flange_tool, atol=1e-9)
    _wait(lambda: np.allclose(arm.tcp_pose(), flange_before @ T_flange_tool, atol=0.02))
    np.testing.assert_allclose(arm.flange_pose(), np.asarray(state["T_base_flange"]), atol=POSE_TOL_MM)
    assert arm.current_tool == Tool.CAMERA


def test_moves_with_a_tool_put_the_tool_on_the_target(arm: URArm, fake: FakeControllerProcess) -> None:
    arm.select_tool(Tool.GUN, RIG.T_flange_gun)
    target = tool_down_pose([700.0, 50.0, 150.0], yaw_rad=0.5)
    arm.move_linear(target, 300.0, 1500.0)
    state = fake.state()
    np.testing.assert_allclose(np.asarray(state["T_base_tcp"]), target, atol=1e-6)  # the commanded pose
    # the flange sits 260 mm above the gun tip, along the tool's (downward) z axis
    np.testing.assert_allclose(arm.flange_pose()[:3, 3], [700.0, 50.0, 410.0], atol=POSE_TOL_MM)
    np.testing.assert_allclose(arm.flange_pose(), np.asarray(state["T_base_flange"]), atol=POSE_TOL_MM)


def test_teach_mode_follows_the_hand_and_refuses_moves(arm: URArm, fake: FakeControllerProcess) -> None:
    before = arm.tcp_pose()
    arm.set_teach_mode(True)
    try:
        assert fake.state()["teach_mode"]
        fake.command("teach_push 0 25 0")
        _wait(lambda: arm.tcp_pose()[1, 3] == pytest.approx(before[1, 3] + 25.0, abs=0.02))
        with pytest.raises(ArmFault, match="teach mode"):
            arm.move_linear(before, 100.0, 500.0)
    finally:
        arm.set_teach_mode(False)
    assert not fake.state()["teach_mode"]
    arm.move_linear(before, 100.0, 500.0)


@pytest.mark.parametrize(("speed", "accel"), [(0.0, 100.0), (-5.0, 100.0), (100.0, 0.0), (5000.0, 100.0)])
def test_bad_motion_parameters_are_refused_before_anything_moves(arm: URArm, speed: float, accel: float) -> None:
    with pytest.raises(ValueError):
        arm.move_linear(arm.tcp_pose(), speed, accel)


def test_bad_targets_and_paths_are_refused(arm: URArm) -> None:
    with pytest.raises(ValueError, match="4x4"):
        arm.move_linear(np.eye(3), 100.0, 500.0)
    with pytest.raises(ValueError, match="at least one"):
        arm.move_path([])
    with pytest.raises(ValueError, match="blend"):
        arm.move_path([Waypoint(arm.tcp_pose(), 100.0, 500.0, blend_mm=-1.0)])


def test_overlapping_blends_are_refused_before_anything_moves(arm: URArm, fake: FakeControllerProcess) -> None:
    start = arm.tcp_pose()
    corners = [_offset_by(start, 40.0), _offset_by(start, 40.0, 40.0), _offset_by(start, 0.0, 40.0)]
    paths_before = fake.state()["commands"].get("45", 0)
    with pytest.raises(ValueError, match="waypoint 0 exceeds half"):
        arm.move_path([Waypoint(T, 200.0, 1000.0, blend_mm=30.0) for T in corners])
    assert fake.state()["commands"].get("45", 0) == paths_before


def test_a_blend_of_half_a_segment_planned_from_the_reported_pose_is_accepted(
        arm: URArm, fake: FakeControllerProcess) -> None:
    """As the cell plans: from where the arm reports it is, each blend capped at exactly half a segment.
    The controller measures from its set-point, up to the repeatability away; the driver fits the blend."""
    for _ in range(20):  # until the arm settled noticeably off its set-point (a fresh offset per move)
        state = fake.state()
        off = np.asarray(state["actual_T_base_tcp"])[:3, 3] - np.asarray(state["T_base_tcp"])[:3, 3]
        if np.linalg.norm(off) > 0.025:
            break
        arm.move_linear(_offset_by(arm.tcp_pose(), 1.0), 200.0, 1000.0)
    start = arm.tcp_pose()
    away = -off / np.linalg.norm(off)  # the first segment, seen from the set-point, is shorter than planned
    first = start.copy()
    first[:3, 3] += 40.0 * away
    second = first.copy()
    second[:3, 3] += 40.0 * np.cross(away, [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(away, [0.0, 0.0, 1.0]))
    arm.move_path([Waypoint(first, 200.0, 1000.0, blend_mm=20.0), Waypoint(second, 200.0, 1000.0)])
    assert fake.state()["runtime_error"] is None
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - second[:3, 3]) < POSE_TOL_MM


def _unlock_when_allowed(arm: URArm, fake: FakeControllerProcess) -> None:
    stopped_at = fake.state()["time_s"]
    _wait(lambda: fake.state()["time_s"] > stopped_at + UNLOCK_DELAY_S, timeout_s=6.0)
    arm.unlock_protective_stop()


def test_protective_stop_raises_and_needs_an_unlock(arm: URArm, fake: FakeControllerProcess) -> None:
    home = arm.tcp_pose()
    fake.fault("protective_stop")
    with pytest.raises(ProtectiveStopError):
        arm.move_linear(_offset_by(home, 30.0), 200.0, 1000.0)
    status = arm.status()
    assert status.protective_stop and status.safety == "PROTECTIVE_STOP" and not status.ready_for_motion
    with pytest.raises(ProtectiveStopError):  # the driver never unlocks by itself
        arm.move_linear(_offset_by(home, 30.0), 200.0, 1000.0)
    with pytest.raises(ArmFault, match=f"refused to unlock.*{UNLOCK_DELAY_S:.0f}s"):
        arm.unlock_protective_stop()
    assert arm.status().protective_stop
    _unlock_when_allowed(arm, fake)
    arm.move_linear(_offset_by(home, 30.0), 200.0, 1000.0)
    assert arm.tcp_pose()[0, 3] == pytest.approx(home[0, 3] + 30.0, abs=POSE_TOL_MM)


def test_protective_stop_during_a_move_raises_at_once(arm: URArm, fake: FakeControllerProcess) -> None:
    home = arm.tcp_pose()
    target = _offset_by(home, 0.0, 400.0)  # 20 s of real time at 1 mm/s * 20
    threading.Timer(0.2, fake.fault, args=("protective_stop",)).start()
    t0 = time.monotonic()
    with pytest.raises(ProtectiveStopError):
        arm.move_linear(target, 1.0, 100.0)
    assert time.monotonic() - t0 < 2.0
    assert 0.0 < arm.tcp_pose()[1, 3] - home[1, 3] < 100.0
    _unlock_when_allowed(arm, fake)


def test_reduced_safety_mode_is_an_operating_mode_not_a_stop(arm: URArm, fake: FakeControllerProcess) -> None:
    home = arm.tcp_pose()
    fake.fault("safety", "REDUCED")  # a safety plane or the reduced-mode input: lower limits, motion allowed
    try:
        _wait(lambda: arm.status().safety == "REDUCED")
        status = arm.status()
        assert status.ready_for_motion and not status.protective_stop
        arm.move_linear(_offset_by(home, 20.0), 200.0, 1000.0)
        arm.move_path([Waypoint(_offset_by(home, 20.0, 20.0), 200.0, 1000.0, blend_mm=5.0),
                       Waypoint(home, 200.0, 1000.0)])
        assert np.linalg.norm(arm.tcp_pose()[:3, 3] - home[:3, 3]) < POSE_TOL_MM
    finally:
        fake.command("clear safety")
    _wait(lambda: arm.status().safety == "NORMAL")


def test_safety_stops_other_than_reduced_refuse_motion_with_their_name(arm: URArm, fake: FakeControllerProcess) -> None:
    fake.fault("safety", "SAFEGUARD_STOP")  # a light curtain: the program pauses until the safeguard resets
    try:
        with pytest.raises(ArmFault, match="SAFEGUARD_STOP") as info:
            arm.move_linear(_offset_by(arm.tcp_pose(), 10.0), 200.0, 1000.0)
        assert info.value.code == "SAFEGUARD_STOP"
    finally:
        fake.command("clear safety")
    _wait(lambda: arm.status().ready_for_motion)
    arm.move_linear(_offset_by(arm.tcp_pose(), 10.0), 200.0, 1000.0)  # the paused script resumed


def test_target_beyond_reach_protective_stops_on_the_controller(arm: URArm, fake: FakeControllerProcess) -> None:
    far = tool_down_pose([1400.0, 0.0, 400.0])
    with pytest.raises(ProtectiveStopError):
        arm.move_linear(far, 250.0, 1200.0)
    assert "beyond reach" in " ".join(fake.state()["log"])
    assert arm.tcp_pose()[0, 3] == pytest.approx(600.0, abs=POSE_TOL_MM)  # it never moved
    _unlock_when_allowed(arm, fake)


def test_target_beyond_reach_is_refused_by_the_driver_when_it_knows_the_reach(fake: FakeControllerProcess,
                                                                              shared_arm: URArm) -> None:
    shared_arm._motion.reach = ReachSphere(RIG.shoulder_mm, RIG.reach_mm)
    try:
        with pytest.raises(ReachError, match="beyond the 1300 mm reach"):
            shared_arm.move_path([Waypoint(tool_down_pose([1400.0, 0.0, 400.0]), 250.0, 1200.0)])
    finally:
        shared_arm._motion.reach = None
    assert fake.state()["safety_mode"] == "NORMAL"


def test_emergency_stop_needs_release_power_on_and_brake_release(arm: URArm, fake: FakeControllerProcess) -> None:
    home = arm.tcp_pose()
    fake.fault("estop")
    with pytest.raises(EmergencyStopError):
        arm.move_linear(_offset_by(home, 20.0), 200.0, 1000.0)
    status = arm.status()
    assert status.emergency_stop and status.mode == "POWER_OFF"
    with pytest.raises(EmergencyStopError):
        arm.power_on()  # the button is still pressed
    fake.clear_estop()
    assert fake.state()["robot_mode"] == "POWER_OFF"  # releasing the button powers nothing
    with pytest.raises(ArmFault, match="POWER_OFF"):
        arm.move_linear(_offset_by(home, 20.0), 200.0, 1000.0)
    arm.power_on()
    assert arm.status().mode == "IDLE"
    arm.release_brakes()
    assert arm.status().ready_for_motion
    arm.move_linear(_offset_by(home, 20.0), 200.0, 1000.0)


def test_script_stopped_from_the_dashboard_is_not_restarted_behind_the_operators_back(
        arm: URArm, fake: FakeControllerProcess) -> None:
    with socket.create_connection((fake.host, 29999), timeout=2.0) as dash:
        lines = dash.makefile("r")
        lines.readline()  # welcome
        dash.sendall(b"stop\n")
        assert lines.readline().strip() == "Stopped"
    _wait(lambda: fake.state()["runtime_state"] == "STOPPED")
    with pytest.raises(ArmFault, match="restart_control_script"):
        arm.move_linear(_offset_by(arm.tcp_pose(), 10.0), 200.0, 1000.0)
    assert fake.state()["runtime_state"] == "STOPPED"
    arm.restart_control_script()
    arm.move_linear(_offset_by(arm.tcp_pose(), 10.0), 200.0, 1000.0)


def test_path_move_whose_script_never_runs_times_out_clearly(arm: URArm, fake: FakeControllerProcess) -> None:
    home = arm.tcp_pose()
    fake.fault("compile_error")  # the controller refuses the next script: ur_rtde would wait for it forever
    arm._motion.path_start_timeout_s = 1.5  # the constructor's path_start_timeout_s, shortened for this arm
    try:
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match="re-uploaded with the path.*not running within 1.5 s"):
            arm.move_path([Waypoint(_offset_by(home, 20.0), 200.0, 1000.0)])
        assert time.monotonic() - t0 < 5.0
    finally:
        arm._motion.path_start_timeout_s = 5.0
    assert "compile error" in fake.state()["runtime_error"]
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - home[:3, 3]) < POSE_TOL_MM  # nothing moved
    arm.move_path([Waypoint(_offset_by(home, 20.0), 200.0, 1000.0)])  # control is reopened on the next move
    assert arm.tcp_pose()[0, 3] == pytest.approx(home[0, 3] + 20.0, abs=POSE_TOL_MM)


def test_short_stream_stall_is_ridden_out(arm: URArm, fake: FakeControllerProcess) -> None:
    reconnects = arm.reconnects
    fake.fault("stall_stream", 0.4)
    assert arm.status().ready_for_motion  # waits out the stall within stale_after_s
    arm.move_linear(_offset_by(arm.tcp_pose(), 10.0), 200.0, 1000.0)
    assert arm.reconnects == reconnects


def test_long_stream_stall_times_out_then_recovers(arm: URArm, fake: FakeControllerProcess) -> None:
    fake.fault("stall_stream", 3.0)  # beyond ur_rtde's 2.5 s read deadline: the client drops the stream
    time.sleep(0.05)
    arm.status()  # may still see the last sample sent before the stall
    time.sleep(0.6)
    with pytest.raises(DeviceTimeoutError, match="no RTDE data"):
        arm.status()
    _wait(lambda: not fake.state()["stalled"])
    assert arm.status().ready_for_motion  # the dropped stream is rebuilt
    arm.move_linear(_offset_by(arm.tcp_pose(), 10.0), 200.0, 1000.0)


def test_stall_during_a_move_raises_and_stops_the_arm(arm: URArm, fake: FakeControllerProcess) -> None:
    start = arm.tcp_pose()
    target = _offset_by(start, 0.0, 400.0)  # 20 s of simulated motion, 1 s in real time
    threading.Timer(0.2, fake.fault, args=("stall_stream", 1.5)).start()
    with pytest.raises(DeviceTimeoutError, match="no RTDE data"):
        arm.move_linear(target, 20.0, 1000.0)
    _wait(lambda: not fake.state()["moving"])
    travelled = fake.state()["tcp_mm"][1] - start[1, 3]
    assert 0.0 < travelled < 350.0  # stopped by the driver, not at the target
    _wait(lambda: not fake.state()["stalled"])
    arm.move_linear(start, 300.0, 1500.0)


def test_dropped_connection_is_rebuilt(arm: URArm, fake: FakeControllerProcess) -> None:
    reconnects = arm.reconnects
    fake.fault("drop")
    _wait(lambda: arm._link.receive is None or not arm._link.receive.isConnected())
    arm.move_linear(_offset_by(arm.tcp_pose(), 15.0), 200.0, 1000.0)
    assert arm.reconnects == reconnects + 1


def test_drop_during_a_linear_move_resumes_it_on_the_line(arm: URArm, fake: FakeControllerProcess) -> None:
    target = _offset_by(arm.tcp_pose(), 0.0, 300.0)
    reconnects = arm.reconnects
    threading.Timer(0.2, fake.fault, args=("drop",)).start()
    arm.move_linear(target, 20.0, 1000.0)  # 15 s of simulated motion, 0.75 s in real time
    assert arm.reconnects == reconnects + 1  # the drop came mid-move
    np.testing.assert_allclose(arm.tcp_pose(), target, atol=POSE_TOL_MM)


def test_failing_dashboard_reconnect_is_a_device_error(arm: URArm, fake: FakeControllerProcess) -> None:
    fake.fault("dashboard_offline", 1.0)  # the dashboard drops and refuses to greet for 1 s
    with pytest.raises(DeviceNotConnectedError, match="dashboard on .*reconnect"):
        arm.release_brakes()  # RUNNING already: it only closes the safety popup, over the dashboard
    time.sleep(1.1)
    arm.release_brakes()  # the dashboard is back: the next call reconnects


def test_lost_controller_raises_not_connected(shared_arm: URArm) -> None:
    with launch(time_scale=TIME_SCALE) as own, URArm(own.host, reconnect_attempts=2,
                                                     reconnect_backoff_s=0.05) as arm:
        home = arm.tcp_pose()
        own.fault("offline", 5.0)
        with pytest.raises(DeviceNotConnectedError, match="reconnect attempts failed"):
            arm.move_linear(_offset_by(home, 10.0), 100.0, 500.0)
        with pytest.raises(DeviceNotConnectedError, match="reconnect attempts failed"):
            arm.status()  # stays failed, with the reason, until the arm is opened again


def test_upper_range_registers_leave_a_fieldbus_its_lower_registers() -> None:
    with launch(time_scale=TIME_SCALE, extra_args=["--fieldbus-registers"]) as own:
        with pytest.raises(DeviceNotConnectedError, match="already in use"), URArm(own.host):
            pass  # the lower input registers belong to the fieldbus
        with URArm(own.host, upper_range_registers=True) as arm:
            assert own.state()["register_offset"] == 24
            home = arm.tcp_pose()
            arm.move_linear(_offset_by(home, 15.0), 200.0, 1000.0)
            arm.move_path([Waypoint(home, 200.0, 1000.0)])
            assert np.linalg.norm(arm.tcp_pose()[:3, 3] - home[:3, 3]) < POSE_TOL_MM


def test_control_flags_match_ur_rtde() -> None:
    import rtde_control

    from drivers.ur_control_process import FLAG_UPLOAD_SCRIPT, FLAG_UPPER_RANGE_REGISTERS

    flags = rtde_control.RTDEControlInterface.Flags
    assert int(flags.FLAG_UPLOAD_SCRIPT) == FLAG_UPLOAD_SCRIPT
    assert int(flags.FLAG_UPPER_RANGE_REGISTERS) == FLAG_UPPER_RANGE_REGISTERS


def test_connecting_to_nothing_fails_fast_and_cleanly() -> None:
    t0 = time.monotonic()
    with pytest.raises(DeviceNotConnectedError, match="cannot reach"), URArm("127.0.0.254", connect_timeout_s=1.0):
        pass
    assert time.monotonic() - t0 < 2.0


def test_failed_connect_releases_what_it_opened() -> None:
    with launch(time_scale=TIME_SCALE, extra_args=["--no-remote-control"]) as own:
        with pytest.raises(DeviceNotConnectedError, match="remote control"), URArm(own.host):
            pass
        _wait(lambda: sum(own.state()["connections"].values()) == 0)


def test_powered_off_arm_connects_and_only_powers_on_when_asked() -> None:
    with launch(time_scale=TIME_SCALE, extra_args=["--start-mode", "power_off"]) as own, URArm(own.host) as arm:
        assert arm.status().mode == "POWER_OFF"
        with pytest.raises(ArmFault, match="POWER_OFF"):
            arm.move_linear(tool_down_pose([600.0, -100.0, 350.0]), 100.0, 500.0)
        assert own.state()["robot_mode"] == "POWER_OFF"  # nothing was powered implicitly
        arm.power_on()
        assert own.state()["robot_mode"] == "IDLE"
        arm.release_brakes()
        arm.move_linear(tool_down_pose([600.0, -100.0, 350.0]), 100.0, 500.0)
        assert own.state()["tcp_mm"] == pytest.approx([600.0, -100.0, 350.0], abs=0.01)


@pytest.mark.hardware
def test_real_arm_reports_its_state() -> None:
    """Against a real controller at $UR_HOST: connect, read state and pose (no motion)."""
    host = os.environ.get("UR_HOST")
    if not host:
        pytest.skip("set UR_HOST to the robot's address")
    with URArm(host) as arm:
        status = arm.status()
        assert status.mode in {"POWER_OFF", "IDLE", "RUNNING"}
        assert arm.tcp_pose().shape == (4, 4)
