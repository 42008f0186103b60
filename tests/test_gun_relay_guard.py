"""A latching relay is never left ON by a dying host: signals mid-pulse, SIGKILL, a hung host.

The relay driver runs in a child process (``python -m tests.gun_helpers relay-pulse``) against the
LCUS-1 simulator in this one, and the test kills or stops the child while the trigger is closed.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from drivers.errors import DeviceNotConnectedError, RelayPulseInterruptedError, TieOutcomeUnknownError
from drivers.gun_relay import RelayGun
from mocks.gun_firmware import RelayFirmwareSim
from tests.gun_helpers import Fires

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def sim(fires: Fires) -> Iterator[RelayFirmwareSim]:
    with RelayFirmwareSim(fires) as peer:
        yield peer


def _wait(condition: Callable[[], bool], timeout_s: float) -> float:
    """Wait for ``condition``; returns how long it took."""
    started = time.monotonic()
    while not condition():
        assert time.monotonic() - started < timeout_s, "condition not met in time"
        time.sleep(0.002)
    return time.monotonic() - started


@contextlib.contextmanager
def _pulsing_child(sim: RelayFirmwareSim, pulse_s: float, *,
                   guard: bool = True) -> Iterator[tuple[subprocess.Popen[str], int]]:
    """A child process holding the relay, in the middle of a ``pulse_s`` pulse: it and its guard's pid."""
    with subprocess.Popen([sys.executable, "-m", "tests.gun_helpers", "relay-pulse", sim.port, str(pulse_s),
                           "1" if guard else "0"], cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                          text=True) as proc:
        try:
            assert proc.stdin is not None and proc.stdout is not None
            opened = proc.stdout.readline().split()
            assert opened[:1] == ["OPEN"], opened
            proc.stdin.write("GO\n")
            proc.stdin.flush()
            _wait(sim.is_on, timeout_s=10.0)
            yield proc, int(opened[1])
        finally:
            if proc.poll() is None:
                proc.kill()


def _hung_up() -> None:
    """Let the kernel finish hanging up a pty whose master was closed (it does so asynchronously)."""
    time.sleep(0.2)


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_polite_signal_mid_pulse_switches_the_relay_off_then_ends_the_process(
        sim: RelayFirmwareSim, signum: int) -> None:
    with _pulsing_child(sim, pulse_s=2.0) as (proc, _):
        os.kill(proc.pid, signum)
        took = _wait(lambda: not sim.is_on(), timeout_s=2.0)
        assert proc.wait(timeout=10.0) == -signum  # the signal's default action, once the relay was OFF
    assert took < 0.5
    width = sim.pulses[-1].width_s
    assert width is not None and width < 1.5  # cut short, not the full 2 s


def test_sigkill_mid_pulse_is_caught_by_the_guard(sim: RelayFirmwareSim) -> None:
    with _pulsing_child(sim, pulse_s=2.0) as (proc, guard_pid):
        proc.kill()
        took = _wait(lambda: not sim.is_on(), timeout_s=2.0)
        proc.wait(timeout=10.0)
    assert took < 0.5  # the guard saw its socket close
    _wait(lambda: _gone(guard_pid), timeout_s=5.0)  # and then it left too
    assert sim.left_on is None or sim.left_on is False


def test_a_hung_host_is_cut_off_at_the_pulse_deadline(sim: RelayFirmwareSim) -> None:
    with _pulsing_child(sim, pulse_s=0.3) as (proc, _):  # the guard cuts it 0.25 s after its planned end
        os.kill(proc.pid, signal.SIGSTOP)  # the host freezes mid-pulse (a debugger, swap, a stuck driver)
        _wait(lambda: not sim.is_on(), timeout_s=3.0)
    width = sim.pulses[-1].width_s
    assert width is not None and 0.3 <= width < 1.0


def test_without_the_guard_sigkill_leaves_the_relay_latched(sim: RelayFirmwareSim) -> None:
    """What the guard is for (and what a hardware timer must cover when the guard dies too)."""
    with _pulsing_child(sim, pulse_s=2.0, guard=False) as (proc, _):
        proc.kill()
        proc.wait(timeout=10.0)
    time.sleep(0.5)
    assert sim.is_on()


def _once_the_relay_is_on(sim: RelayFirmwareSim, action: Callable[[], object]) -> None:
    """Run ``action`` on another thread 0.2 s after the relay closes (not after a fixed time from now: on a
    loaded machine the pulse may start late, and the action would come before it)."""
    def act() -> None:
        _wait(sim.is_on, timeout_s=10.0)
        time.sleep(0.2)
        action()

    threading.Thread(target=act, daemon=True).start()


def test_emergency_off_from_another_thread_cuts_a_pulse(sim: RelayFirmwareSim) -> None:
    with RelayGun(sim.port, pulse_s=1.0, settle_s=0.0) as gun:
        _once_the_relay_is_on(sim, gun.emergency_off)
        gun.tie()  # the pulse runs to its end in this thread; the relay went OFF at 0.2 s
    width = sim.pulses[0].width_s
    assert width is not None and width < 0.5


def test_the_cells_own_handler_runs_after_the_off_and_the_tie_is_reported_unknown(sim: RelayFirmwareSim) -> None:
    seen: list[tuple[int, bool]] = []

    def cell_handler(signum: int, frame: object) -> None:
        deadline = time.monotonic() + 0.5  # the simulator's thread reads the OFF asynchronously
        while sim.is_on() and time.monotonic() < deadline:
            time.sleep(0.002)
        seen.append((signum, sim.is_on()))

    before = signal.signal(signal.SIGTERM, cell_handler)
    try:
        with RelayGun(sim.port, pulse_s=1.0, settle_s=0.0) as gun:
            _once_the_relay_is_on(sim, lambda: os.kill(os.getpid(), signal.SIGTERM))
            with pytest.raises(RelayPulseInterruptedError, match="SIGTERM cut relay pulse 1 short") as info:
                gun.tie()
            assert isinstance(info.value, TieOutcomeUnknownError)
            assert signal.getsignal(signal.SIGTERM) is cell_handler  # restored after the pulse
            _wait(lambda: bool(seen), timeout_s=1.0)
            assert gun.tie().ok  # and the next pulse is a normal one
    finally:
        signal.signal(signal.SIGTERM, before)
    assert seen == [(signal.SIGTERM, False)]  # the cell's handler ran once, with the relay already OFF
    width = sim.pulses[0].width_s
    assert width is not None and width < 0.5


def test_a_vanished_port_is_reopened_with_a_new_guard(sim: RelayFirmwareSim, fires: Fires) -> None:
    with RelayGun(sim.port, pulse_s=0.05, settle_s=0.0, reopen_attempts=3, reopen_interval_s=0.05) as gun:
        first_guard = gun._guard.pid if gun._guard else 0
        sim.unplug()
        with pytest.raises(DeviceNotConnectedError, match="re-opening it failed 3 times"):
            gun.tie()  # nothing was sent: the port was gone before the pulse
        sim.replug()
        assert gun.tie().ok
        assert gun._guard is not None and gun._guard.pid != first_guard
    assert fires.count == 1
    _wait(lambda: _gone(first_guard), timeout_s=5.0)


def test_an_off_lost_mid_pulse_is_sent_again_through_a_reopened_port(sim: RelayFirmwareSim, fires: Fires) -> None:
    def sleep(seconds: float) -> None:
        time.sleep(seconds)
        if seconds == 0.1:  # the pulse: the adapter resets under it (still powered) and comes back
            sim.disconnect()
            _hung_up()
            threading.Timer(0.1, sim.replug).start()

    with RelayGun(sim.port, pulse_s=0.1, settle_s=0.0, reopen_interval_s=0.1, sleep=sleep) as gun:
        assert gun.tie().ok
        assert not sim.is_on()
    assert fires.count == 1
