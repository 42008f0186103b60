"""The fake UR controller is as strict as a real one, seen through the unmodified ur_rtde client and raw sockets.

Each test here pins one behaviour in which a lenient fake would let a driver pass CI and then fail on a
robot: overlapping blends, URScript the fake cannot run, exact poses, the safety statuses, the RTDE
protocol version and rate, the real-time stream, Local control, and where the fake listens.
"""

from __future__ import annotations

import itertools
import math
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import dashboard_client
import numpy as np
import pytest
import rtde_control
import rtde_receive

from drivers.ur_codes import SafetyMode
from mocks.ur_controller import FakeControllerProcess, launch
from mocks.ur_controller.dashboard import LOCAL_MODE_REFUSAL
from mocks.ur_controller.realtime import unpack_packet
from mocks.ur_controller.safety import INJECTABLE, rule, status_bits

ROOT = Path(__file__).resolve().parents[1]


def _wait(condition: Callable[[], bool], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.01)


@pytest.fixture(scope="module")
def fake() -> Iterator[FakeControllerProcess]:
    with launch(time_scale=20.0, extra_args=["--unlock-delay-s", "0"]) as f:
        yield f


@pytest.fixture(scope="module")
def clients(fake: FakeControllerProcess) -> Iterator[tuple[rtde_receive.RTDEReceiveInterface,
                                                           rtde_control.RTDEControlInterface]]:
    receive = rtde_receive.RTDEReceiveInterface(fake.host)
    control = rtde_control.RTDEControlInterface(fake.host)
    yield receive, control
    control.disconnect()
    receive.disconnect()


def _dashboard_line(host: str, command: str) -> str:
    with socket.create_connection((host, 29999), timeout=2.0) as sock:
        lines = sock.makefile("r")
        lines.readline()  # welcome
        sock.sendall((command + "\n").encode())
        return lines.readline().strip()


def _send_script(host: str, text: str) -> None:
    with socket.create_connection((host, 30003), timeout=2.0) as sock:
        sock.sendall(text.encode())
        time.sleep(0.2)  # let the fake read it before the socket closes


# ----- motion --------------------------------------------------------------------------------------------
def test_overlapping_blends_stop_the_program_before_the_arm_moves(clients: tuple, fake: FakeControllerProcess) -> None:
    receive, control = clients
    start = receive.getActualTCPPose()
    path = []
    for dx, dy in [(0.04, 0.0), (0.04, 0.04), (0.0, 0.04)]:
        p = list(start)
        p[0] += dx
        p[1] += dy
        path.append([*p, 0.25, 1.2, 0.03])  # 30 mm blends on 40 mm segments overlap
    path[-1][8] = 0.0
    assert not control.moveL(path)
    state = fake.state()
    assert "overlapping blends" in state["runtime_error"]
    assert state["runtime_state"] == "STOPPED" and not state["moving"]
    assert math.dist(receive.getActualTCPPose()[:3], start[:3]) < 1e-4  # it never left
    assert control.reuploadScript()  # what a client does after a runtime error
    _wait(control.isProgramRunning)
    for row in path:
        row[8] = 0.01 if row is not path[-1] else 0.0  # 10 mm: within half of each segment
    assert control.moveL(path)


def test_reported_pose_is_noisy_within_repeatability_and_rest_speed_is_not_zero(
        clients: tuple, fake: FakeControllerProcess) -> None:
    receive, control = clients
    target = receive.getActualTCPPose()
    target[2] -= 0.02
    assert control.moveL(target, 0.25, 1.2)
    _wait(control.isSteady)
    commanded = np.asarray(fake.state()["T_base_tcp"])[:3, 3] / 1000.0
    poses, speeds = [], []
    t = receive.getTimestamp()
    while len(poses) < 20:
        if receive.getTimestamp() != t:
            t = receive.getTimestamp()
            poses.append(receive.getActualTCPPose()[:3])
            speeds.append(np.linalg.norm(receive.getActualTCPSpeed()[:3]))
        time.sleep(0.002)
    errors = np.linalg.norm(np.asarray(poses) - commanded, axis=1)
    assert np.all(errors < 0.06e-3)  # within a UR's repeatability (±0.03 mm per axis)
    assert np.all(errors > 0) and len({tuple(p) for p in poses}) > 1  # never exact, never frozen
    assert 0 < max(speeds) < 1e-4  # a small, non-zero speed at rest, below any sane standstill threshold
    assert receive.getTargetTCPPose()[:3] == pytest.approx(commanded.tolist(), abs=1e-9)  # set-points are exact


# ----- URScript ----------------------------------------------------------------------------------------
def test_scripts_the_fake_cannot_run_are_reported_not_dropped() -> None:
    with launch(time_scale=20.0) as own:
        receive = rtde_receive.RTDEReceiveInterface(own.host)
        control = rtde_control.RTDEControlInterface(own.host)
        try:
            assert control.isProgramRunning()
            _send_script(own.host, 'set_standard_digital_out(1, True)\n')  # a one-line program replaces the running one
            _wait(lambda: not control.isProgramRunning())
            assert "cannot interpret" in own.state()["runtime_error"]
            assert control.reuploadScript()
            _wait(control.isProgramRunning)
            _send_script(own.host, 'def my_program():\n  textmsg("hi")\nend\n')  # not ur_rtde's control script
            _wait(lambda: not control.isProgramRunning())
            assert "not ur_rtde's control script" in own.state()["runtime_error"]
            _send_script(own.host, "def rtde_control():\n    # inject move path\n\tmovec(p[0.6,0,0.4,0,3.14,0],"
                                   "p[0.7,0,0.4,0,3.14,0],a=1.2,v=0.25,r=0)\n    end\nend\n")
            _wait(lambda: "syntax error in the injected path" in (own.state()["runtime_error"] or ""))
            assert own.state()["runtime_state"] == "STOPPED"
        finally:
            control.disconnect()
            receive.disconnect()


# ----- safety statuses -------------------------------------------------------------------------------------
@pytest.mark.parametrize("status", sorted(INJECTABLE), ids=lambda s: s.name)
def test_every_safety_status_reports_its_code_bits_and_dashboard_name(
        status: SafetyMode, clients: tuple, fake: FakeControllerProcess) -> None:
    receive, control = clients
    fake.fault("safety", status.name)
    try:
        _wait(lambda: receive.getSafetyStatusBits() == status_bits(status))
        assert receive.getSafetyMode() == rule(status).mode  # e-Series-only stops read as SAFEGUARD_STOP
        assert _dashboard_line(fake.host, "safetystatus") == f"Safetystatus: {status.name}"
        assert receive.isProtectiveStopped() == (status == SafetyMode.PROTECTIVE_STOP)
        assert receive.isEmergencyStopped() == (status in (SafetyMode.ROBOT_EMERGENCY_STOP,
                                                           SafetyMode.SYSTEM_EMERGENCY_STOP))
        if status == SafetyMode.REDUCED:
            assert control.isProgramRunning()  # an operating mode, not a stop
        else:
            _wait(lambda: not control.isProgramRunning())
        if rule(status).powers_off:
            assert receive.getRobotMode() == 3  # POWER_OFF
    finally:
        _recover(status, fake, control)
    _wait(lambda: receive.getSafetyMode() == SafetyMode.NORMAL)  # the stream may lag the fault port a sample


def _recover(status: SafetyMode, fake: FakeControllerProcess, control: rtde_control.RTDEControlInterface) -> None:
    """Leave ``status`` the way an operator would, and leave the arm running with the script."""
    cleared_by = rule(status).cleared_by
    if cleared_by == "clear safety":
        fake.command("clear safety")
    elif cleared_by == "clear estop":
        fake.clear_estop()
    elif cleared_by == "unlock protective stop":
        assert _dashboard_line(fake.host, "unlock protective stop") == "Protective stop releasing"
    else:
        assert _dashboard_line(fake.host, "restart safety") == "Restarting safety"
    _wait(lambda: fake.state()["safety_status"] == "NORMAL")
    if fake.state()["robot_mode"] != "RUNNING":
        _dashboard_line(fake.host, "brake release")
        _wait(lambda: fake.state()["robot_mode"] == "RUNNING")
    if not control.isProgramRunning():
        assert control.reuploadScript()
        _wait(control.isProgramRunning)


def test_a_safeguard_stop_pauses_the_program_and_its_reset_resumes_it(clients: tuple,
                                                                     fake: FakeControllerProcess) -> None:
    receive, control = clients
    _wait(lambda: fake.state()["runtime_state"] == "PLAYING")  # the previous test's re-upload has landed
    fake.fault("safety", "SAFEGUARD_STOP")
    _wait(lambda: fake.state()["runtime_state"] == "PAUSED")
    assert _dashboard_line(fake.host, "programState") == "PAUSED rtde_control"
    fake.command("clear safety")
    _wait(control.isProgramRunning)
    target = receive.getActualTCPPose()
    target[0] += 0.005
    assert control.moveL(target, 0.25, 1.2)


def test_violation_needs_restart_safety_not_an_unlock(clients: tuple, fake: FakeControllerProcess) -> None:
    _, control = clients
    fake.fault("safety", "VIOLATION")
    try:
        assert _dashboard_line(fake.host, "unlock protective stop").startswith("Cannot unlock")
        with pytest.raises(Exception, match="not cleared this way"):
            fake.command("clear safety")
        assert fake.state()["safety_status"] == "VIOLATION"
    finally:
        _recover(SafetyMode.VIOLATION, fake, control)


# ----- RTDE protocol ------------------------------------------------------------------------------------------
def _rtde_request(host: str, kind: str, payload: bytes) -> bytes:
    with socket.create_connection((host, 30004), timeout=2.0) as sock:
        sock.sendall(struct.pack(">HB", 3 + len(payload), ord(kind)) + payload)
        size, _ = struct.unpack(">HB", sock.recv(3))
        return sock.recv(size - 3)


def test_only_rtde_protocol_version_2_is_accepted(fake: FakeControllerProcess) -> None:
    assert _rtde_request(fake.host, "V", struct.pack(">H", 2)) == b"\x01"
    assert _rtde_request(fake.host, "V", struct.pack(">H", 1)) == b"\x00"  # v1 framing is not served
    assert _rtde_request(fake.host, "V", struct.pack(">H", 7)) == b"\x00"


def test_a_cb3_controller_refuses_500_hz_and_serves_125() -> None:
    with launch(time_scale=20.0, extra_args=["--polyscope-version", "3.15.7.106331"]) as cb3:
        try:
            refused = rtde_receive.RTDEReceiveInterface(cb3.host, 500.0)
        except RuntimeError:
            pass  # the client may raise at once ...
        else:
            time.sleep(0.2)
            assert not refused.isConnected()  # ... or come back with a dead stream
        assert any("500 Hz is outside" in line for line in cb3.state()["log"])
        receive = rtde_receive.RTDEReceiveInterface(cb3.host)  # ur_rtde asks a CB3 for 125 Hz by itself
        try:
            t0 = receive.getTimestamp()
            _wait(lambda: receive.getTimestamp() > t0)
        finally:
            receive.disconnect()
        with socket.create_connection((cb3.host, 30003), timeout=2.0) as sock:
            length, _ = unpack_packet(_recv_exactly(sock, 1108))
        assert length == 1108  # CB3's real-time packet


# ----- the real-time port ---------------------------------------------------------------------------------------
def _recv_exactly(sock: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = sock.recv(n - len(data))
        assert chunk, "the stream closed"
        data += chunk
    return data


def test_the_realtime_port_streams_state_packets(clients: tuple, fake: FakeControllerProcess) -> None:
    receive, _ = clients
    with socket.create_connection((fake.host, 30003), timeout=2.0) as sock:
        t_start = time.monotonic()
        packets = [unpack_packet(_recv_exactly(sock, 1220)) for _ in range(25)]
        elapsed = time.monotonic() - t_start
    assert {length for length, _ in packets} == {1220}  # e-Series
    times = [values[0] for _, values in packets]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert elapsed < 1.0  # 500 Hz nominal: 25 packets in well under a second, however loaded the machine
    _, values = packets[-1]
    tool_vector = values[1 + 9 * 6: 1 + 10 * 6]
    assert tool_vector[:3] == pytest.approx(receive.getActualTCPPose()[:3], abs=1e-4)
    assert values[94] == 7  # robot mode RUNNING


# ----- Local control ---------------------------------------------------------------------------------------------
def test_local_control_refuses_programs_and_commands_from_the_network() -> None:
    with launch(time_scale=20.0, extra_args=["--no-remote-control"]) as local:
        dashboard = dashboard_client.DashboardClient(local.host)
        dashboard.connect()
        try:
            assert not dashboard.isInRemoteControl()
            assert dashboard.robotmode() == "Robotmode: RUNNING"  # queries still work
            for command in ("play", "power on", "brake release", "stop", "unlock protective stop"):
                assert _dashboard_line(local.host, command) == LOCAL_MODE_REFUSAL, command
            with pytest.raises(RuntimeError, match="Remote Control mode"):
                dashboard.play()
        finally:
            dashboard.disconnect()
        _send_script(local.host, "def rtde_control():\n  sync()\nend\n")
        state = local.state()
        assert state["runtime_state"] == "STOPPED"
        assert any("Local control" in line for line in state["log"])
        local.command("mode remote")  # the operator turns the pendant's switch
        assert _dashboard_line(local.host, "is in remote control") == "true"
        _send_script(local.host, "def rtde_control():\n  sync()\nend\n")
        _wait(lambda: local.state()["runtime_state"] == "PLAYING")


# ----- where it listens -----------------------------------------------------------------------------------------
def test_a_non_loopback_address_is_refused_without_allow_remote() -> None:
    result = subprocess.run([sys.executable, "-m", "mocks.ur_controller", "--host", "0.0.0.0"], cwd=ROOT,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert "--allow-remote" in result.stderr and "READY" not in result.stdout


def test_the_fault_port_binds_loopback_even_when_the_robot_ports_do_not() -> None:
    from mocks.ur_controller.controller import FakeController, check_bind_host, control_host_for
    from mocks.ur_controller.model import ModelConfig, RobotModel, default_flange_pose

    model = RobotModel(ModelConfig(T_base_flange=default_flange_pose()))
    with pytest.raises(ValueError, match="--allow-remote"):
        FakeController("192.0.2.10", model)
    assert FakeController("192.0.2.10", model, allow_remote=True).control_host == "127.0.0.1"
    assert FakeController("127.0.0.9", model).control_host == "127.0.0.9"  # several fakes side by side
    assert control_host_for("0.0.0.0") == "127.0.0.1"
    check_bind_host("localhost", allow_remote=False)
