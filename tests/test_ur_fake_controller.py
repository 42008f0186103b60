"""The unmodified ur_rtde client against the fake controller, run as its own process.

These tests use ur_rtde directly (no project driver) so they pin down the fake's wire behaviour: if the
real client accepts it here, the driver's tests exercise the real client code path.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import dashboard_client
import numpy as np
import pytest
import rtde_control
import rtde_io
import rtde_receive
from scipy.spatial.transform import Rotation

from mocks.ur_controller import FakeControllerError, FakeControllerProcess, controller_args, launch
from motion.poses import tool_down_pose

UNLOCK_DELAY_S = 40.0
#: The fake reports a real arm's noise: settled poses within ±0.03 mm per axis of the target, and
#: micrometre jitter per sample. Comparisons allow 0.1 mm (1e-4 m), the project driver's tolerance.
POSE_TOL_M = 1e-4
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ur_rtde_plain.py"


@pytest.fixture(scope="module")
def fake() -> Iterator[FakeControllerProcess]:
    """One fake controller on a free 127.0.0.x for this module, 20x faster than real time. The unlock delay
    is stretched so that "refused too soon" holds for 2 s of wall time, however loaded the machine."""
    with launch(time_scale=20.0, extra_args=["--unlock-delay-s", str(UNLOCK_DELAY_S)]) as f:
        yield f


@pytest.fixture(scope="module")
def clients(fake: FakeControllerProcess) -> Iterator[tuple[object, object, object]]:
    receive = rtde_receive.RTDEReceiveInterface(fake.host)
    control = rtde_control.RTDEControlInterface(fake.host)
    dashboard = dashboard_client.DashboardClient(fake.host)
    dashboard.connect()
    yield receive, control, dashboard
    control.disconnect()
    receive.disconnect()
    dashboard.disconnect()


def _wait(condition: object, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():  # type: ignore[operator]
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.01)


def test_acceptance_read_pose_movel_50mm_and_robotmode(clients: tuple) -> None:
    receive, control, dashboard = clients
    before = receive.getActualTCPPose()
    target = list(before)
    target[0] += 0.050
    assert control.moveL(target, 0.25, 1.2)
    _wait(lambda: abs(receive.getActualTCPPose()[0] - target[0]) < POSE_TOL_M and control.isSteady())
    after = receive.getActualTCPPose()
    assert math.dist(before[:3], after[:3]) == pytest.approx(0.050, abs=POSE_TOL_M)
    # Compare rotations, not rotation vectors: tool-down is a half turn, and a noisy half turn's
    # rotation vector flips sign from one sample to the next (on a real UR too).
    turned = Rotation.from_rotvec(after[3:]) * Rotation.from_rotvec(before[3:]).inv()
    assert turned.magnitude() < 1e-3
    assert dashboard.robotmode() == "Robotmode: RUNNING"


def test_plain_example_script_passes_against_the_fake() -> None:
    # Its own fake: the module's control interface owns the input registers of the shared one (IN_USE).
    with launch(time_scale=20.0) as own:
        result = subprocess.run([sys.executable, str(EXAMPLE), own.host], capture_output=True, text=True,
                                timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    moved = re.search(r"moved (\d+\.\d+) mm; dashboard: Robotmode: RUNNING", result.stdout)
    assert moved is not None, result.stdout
    assert float(moved.group(1)) == pytest.approx(50.0, abs=0.1)


def test_receive_interface_serves_its_default_variables(clients: tuple, fake: FakeControllerProcess) -> None:
    receive, _, _ = clients
    assert receive.isConnected()
    assert receive.getRobotMode() == 7 and receive.getSafetyMode() == 1
    assert len(receive.getActualQ()) == 6 and len(receive.getActualToolAccelerometer()) == 3
    assert len(receive.getPayloadCog()) == 3 and len(receive.getJointMode()) == 6
    t0 = receive.getTimestamp()
    _wait(lambda: receive.getTimestamp() > t0)
    state = fake.state()
    actual_mm = np.asarray(state["actual_T_base_tcp"])[:3, 3]
    assert receive.getActualTCPPose()[:3] == pytest.approx((actual_mm / 1000).tolist(), abs=1e-5)  # jitter only


def test_path_moves_with_blends_end_on_the_last_waypoint(clients: tuple, fake: FakeControllerProcess) -> None:
    receive, control, _ = clients
    start = receive.getActualTCPPose()
    path = []
    for dx, dy in [(0.04, 0.0), (0.04, 0.04), (0.0, 0.04)]:
        p = list(start)
        p[0] += dx
        p[1] += dy
        path.append([*p, 0.25, 1.2, 0.01])
    path[-1][8] = 0.0
    before = fake.state()["commands"].get("45", 0)
    assert control.moveL(path)
    assert fake.state()["commands"]["45"] == before + 1
    _wait(lambda: receive.getActualTCPPose()[:2] == pytest.approx([start[0], start[1] + 0.04], abs=POSE_TOL_M))
    assert control.isSteady()


def test_movej_setTcp_and_tcp_offset_read_back(clients: tuple) -> None:
    receive, control, _ = clients
    assert control.moveJ([0.2, 0.7, 0.35, math.pi, 0.0, 0.0], 1.0, 2.0)
    _wait(lambda: receive.getActualQ()[0] == pytest.approx(0.2, abs=1e-3) and control.isSteady())
    flange = receive.getActualTCPPose()
    assert control.setTcp([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    assert control.getTCPOffset() == pytest.approx([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    # the tool points down, so a 200 mm TCP offset along tool z is 200 mm lower in base z
    _wait(lambda: receive.getActualTCPPose()[2] == pytest.approx(flange[2] - 0.2, abs=1e-5))
    assert control.setTcp([0.0] * 6)
    _wait(lambda: receive.getActualTCPPose()[2] == pytest.approx(flange[2], abs=1e-5))


def test_async_move_can_be_stopped_with_stopl(clients: tuple) -> None:
    receive, control, _ = clients
    start = receive.getActualTCPPose()
    target = list(start)
    target[2] -= 0.3
    # 15 s of controller time (0.75 s at the test's time scale): long enough to stop it under CI load.
    assert control.moveL(target, 0.02, 0.5, True)
    _wait(lambda: not control.isSteady())
    control.stopL(2.0)
    assert control.isSteady()
    stopped = receive.getActualTCPPose()[2]
    assert target[2] + 0.01 < stopped < start[2]


def test_teach_mode_start_and_end(clients: tuple, fake: FakeControllerProcess) -> None:
    _, control, _ = clients
    assert control.teachMode()
    assert fake.state()["teach_mode"] is True
    assert control.endTeachMode()
    assert fake.state()["teach_mode"] is False


def test_dashboard_commands(clients: tuple) -> None:
    _, _, dashboard = clients
    assert dashboard.safetystatus() == "Safetystatus: NORMAL"
    assert dashboard.programState().startswith("PLAYING")
    assert dashboard.running()
    assert dashboard.isInRemoteControl()
    assert dashboard.getSerialNumber().isdigit()
    dashboard.closePopup()
    dashboard.closeSafetyPopup()
    assert "5.15" in dashboard.polyscopeVersion()


def test_io_interface_sets_a_digital_output(fake: FakeControllerProcess) -> None:
    io = rtde_io.RTDEIOInterface(fake.host)
    try:
        assert io.setStandardDigitalOut(0, True)
        assert io.setSpeedSlider(0.5)
    finally:
        io.disconnect()


def test_second_control_interface_is_refused_while_the_first_holds_the_inputs(
        clients: tuple, fake: FakeControllerProcess) -> None:
    with pytest.raises(RuntimeError, match="already in use"):
        rtde_control.RTDEControlInterface(fake.host)


def test_unknown_variable_is_refused_by_name(fake: FakeControllerProcess) -> None:
    with pytest.raises(RuntimeError, match="no_such_variable"):
        rtde_receive.RTDEReceiveInterface(fake.host, -1.0, ["timestamp", "no_such_variable"])


def test_fault_port_rejects_unknown_commands(fake: FakeControllerProcess) -> None:
    with pytest.raises(FakeControllerError, match="unknown command"):
        fake.command("fault meteor_strike")


def test_protective_stop_stops_the_script_until_unlocked(clients: tuple, fake: FakeControllerProcess) -> None:
    receive, control, dashboard = clients
    fake.fault("protective_stop")
    _wait(lambda: receive.isProtectiveStopped())
    _wait(lambda: not control.isProgramRunning())
    target = receive.getActualTCPPose()
    target[0] += 0.01
    assert not control.moveL(target, 0.25, 1.2)
    with pytest.raises(RuntimeError, match=f"until {UNLOCK_DELAY_S:.0f}s after"):
        dashboard.unlockProtectiveStop()  # refused within the unlock delay (simulated) of the stop
    stopped_at = fake.state()["time_s"]
    _wait(lambda: fake.state()["time_s"] > stopped_at + UNLOCK_DELAY_S, timeout_s=6.0)
    dashboard.unlockProtectiveStop()  # 1.6.5 returns nothing and raises on refusal
    _wait(lambda: not receive.isProtectiveStopped())
    assert control.reuploadScript()
    _wait(control.isProgramRunning)
    assert control.moveL(target, 0.25, 1.2)


def test_start_pose_and_reach_come_from_the_command_line() -> None:
    start = tool_down_pose([450.0, 120.0, 300.0], yaw_rad=0.7)
    args = controller_args(T_base_flange=start, reach_mm=700.0, shoulder_mm=(0.0, 0.0, 181.0))
    with launch(time_scale=20.0, extra_args=args) as own:
        state = own.state()
        assert state["reach_mm"] == 700.0
        np.testing.assert_allclose(np.asarray(state["T_base_flange"]), start, atol=1e-6)
        receive = rtde_receive.RTDEReceiveInterface(own.host)
        control = rtde_control.RTDEControlInterface(own.host)
        try:
            pose = receive.getActualTCPPose()
            assert pose[:3] == pytest.approx([0.45, 0.12, 0.3], abs=POSE_TOL_M)
            far = list(pose)
            far[0] = 0.75  # 0.77 m from the shoulder: beyond this fake's 700 mm reach
            assert not control.moveL(far, 0.25, 1.2)
            _wait(receive.isProtectiveStopped)  # this stream may lag the control interface's by a sample
            assert receive.getActualTCPPose()[0] == pytest.approx(0.45, abs=POSE_TOL_M)
        finally:
            control.disconnect()
            receive.disconnect()
