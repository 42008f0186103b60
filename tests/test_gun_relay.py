"""RelayGun driven through real pyserial against the LCUS-1 relay simulator on a pty."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
import serial

from drivers.errors import DeviceNotConnectedError
from drivers.gun_relay import RelayGun, relay_frame
from drivers.ports import GunPort
from mocks.gun_firmware import RelayFirmwareSim
from tests.gun_helpers import Fires

ON = bytes.fromhex("A00101A2")
OFF = bytes.fromhex("A00100A1")
PULSE_S = 0.1


@pytest.fixture
def sim(fires: Fires) -> Iterator[RelayFirmwareSim]:
    with RelayFirmwareSim(fires) as peer:
        yield peer


def settle(sim: RelayFirmwareSim, n_bytes: int) -> None:
    """Wait until the simulator has read ``n_bytes`` from the host (the pty hands them over async)."""
    deadline = time.monotonic() + 1.0
    while len(sim.log.sent_by("host")) < n_bytes and time.monotonic() < deadline:
        time.sleep(0.005)


def test_frames_match_the_lcus_documentation() -> None:
    assert relay_frame(1, True) == ON
    assert relay_frame(1, False) == OFF
    assert relay_frame(2, True) == bytes.fromhex("A00201A3")
    with pytest.raises(ValueError):
        relay_frame(0, True)


def test_tie_pulses_for_pulse_s_with_off_at_start_and_exit(sim: RelayFirmwareSim, fires: Fires) -> None:
    with RelayGun(sim.port, pulse_s=PULSE_S, settle_s=0.0) as gun:
        assert isinstance(gun, GunPort)
        result = gun.tie()
    settle(sim, 16)
    assert sim.log.sent_by("host") == OFF + ON + OFF + OFF  # start-up, pulse, exit
    assert result.ok
    assert result.duration_s == pytest.approx(PULSE_S, abs=0.05)
    assert len(sim.pulses) == 1
    width = sim.pulses[0].width_s
    assert width is not None and PULSE_S - 0.01 <= width <= PULSE_S + 0.15
    assert fires.count == 1
    assert not sim.is_on() and sim.bad_frames == 0
    sim.stop()
    assert sim.left_on is False


def test_off_is_sent_when_an_exception_interrupts_the_pulse(sim: RelayFirmwareSim, fires: Fires) -> None:
    def sleep(seconds: float) -> None:
        if seconds == PULSE_S:
            raise KeyboardInterrupt  # the operator hits Ctrl-C mid-pulse

    gun = RelayGun(sim.port, pulse_s=PULSE_S, settle_s=0.0, sleep=sleep)
    with pytest.raises(KeyboardInterrupt), gun:
        gun.tie()
    settle(sim, 16)
    assert sim.log.sent_by("host") == OFF + ON + OFF + OFF
    assert fires.count == 1
    sim.stop()
    assert sim.left_on is False


def test_off_is_sent_at_exit_when_the_cell_raises(sim: RelayFirmwareSim) -> None:
    with pytest.raises(RuntimeError, match="vision failed"), RelayGun(sim.port, pulse_s=PULSE_S) as gun:
        gun.tie()
        raise RuntimeError("vision failed")
    settle(sim, 16)
    assert sim.log.sent_by("host").endswith(OFF + OFF)
    assert not sim.is_on()


def test_startup_off_clears_a_relay_latched_by_a_dead_host(sim: RelayFirmwareSim) -> None:
    crashed = serial.Serial(sim.port, 9600)  # a previous run that died mid-pulse
    crashed.write(ON)
    crashed.flush()
    crashed.close()
    settle(sim, 4)
    assert sim.is_on()
    with RelayGun(sim.port, settle_s=0.0):
        settle(sim, 8)
        assert not sim.is_on()


def test_simulator_detects_a_relay_left_on(sim: RelayFirmwareSim) -> None:
    raw = serial.Serial(sim.port, 9600)
    raw.write(ON)
    raw.flush()
    settle(sim, 4)
    sim.stop()
    raw.close()
    assert sim.left_on is True
    assert sim.pulses[-1].off_s is None


def test_bad_checksum_frames_are_ignored(sim: RelayFirmwareSim, fires: Fires) -> None:
    raw = serial.Serial(sim.port, 9600)
    raw.write(bytes.fromhex("A00101A3") + b"\x55" + ON)
    raw.flush()
    settle(sim, 9)
    raw.close()
    assert sim.bad_frames == 2 and sim.is_on() and fires.count == 1


def test_a_dropped_link_fails_the_next_tie_cleanly_and_warns_at_exit(sim: RelayFirmwareSim) -> None:
    gun = RelayGun(sim.port, pulse_s=PULSE_S, settle_s=0.0, reopen_attempts=2, reopen_interval_s=0.05)
    with gun:
        assert gun.health().ready
        sim.disconnect()
        deadline = time.monotonic() + 1.0  # the kernel hangs the pty up asynchronously, like a USB unplug
        while gun.health().ready and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not gun.health().ready
        with pytest.raises(DeviceNotConnectedError, match="re-opening it failed 2 times"):
            gun.tie()  # no ON was sent: the port was gone before the pulse
        with pytest.raises(DeviceNotConnectedError, match="at exit.*LATCHED ON"):
            gun.__exit__(None, None, None)


def test_an_off_that_cannot_be_sent_after_a_pulse_says_the_relay_may_be_latched(sim: RelayFirmwareSim) -> None:
    def sleep(seconds: float) -> None:
        if seconds == PULSE_S:
            sim.disconnect()  # the link dies mid-pulse and does not come back
            time.sleep(0.2)  # the kernel hangs the pty up asynchronously

    gun = RelayGun(sim.port, pulse_s=PULSE_S, settle_s=0.0, reopen_attempts=2, reopen_interval_s=0.05, sleep=sleep)
    with pytest.raises(DeviceNotConnectedError, match="OFF after a pulse .*LATCHED ON.*re-opening it failed"), gun:
        gun.tie()


def test_use_before_connect_raises() -> None:
    gun = RelayGun("/dev/null")
    with pytest.raises(DeviceNotConnectedError, match="not open"):
        gun.tie()


def test_health_says_the_relay_cannot_confirm(sim: RelayFirmwareSim) -> None:
    with RelayGun(sim.port, settle_s=0.0) as gun:
        health = gun.health()
    assert health.ready and "cannot report" in health.detail
