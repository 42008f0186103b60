"""McuGun across what a real link does on day one: an MCU that resets when the port opens, a USB
unplug and re-plug, an MCU reset in the middle of a tie, and a noise byte glued to a reply.

The rule under test is the one that prevents a double tie: the driver re-sends a tie only when the
MCU's persistent fire counter proves the first attempt did not fire.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest

from drivers.errors import (
    DeviceNotConnectedError,
    DeviceProtocolError,
    DeviceTimeoutError,
    GunResetDuringTieError,
    TieOutcomeUnknownError,
)
from drivers.gun_mcu import McuGun
from mocks.gun_firmware import McuFirmwareSim
from tests.gun_helpers import Fires

SEQ = 5000


@pytest.fixture
def sim(fires: Fires) -> Iterator[McuFirmwareSim]:
    with McuFirmwareSim(fires, cycle_ms=30) as peer:
        yield peer


def make_gun(sim: McuFirmwareSim, **kw: object) -> McuGun:
    opts: dict[str, object] = {"ack_timeout_s": 0.15, "done_timeout_s": 0.3, "reopen_interval_s": 0.1}
    opts.update(kw)
    return McuGun(sim.port, first_seq=SEQ, **opts)  # type: ignore[arg-type]


def ties_sent(sim: McuFirmwareSim) -> list[str]:
    return [line.removeprefix("> T ") for line in sim.log.transcript() if line.startswith("> T ")]


# ----- an MCU that resets when the port opens (DTR) ---------------------------------------------------------
def test_connect_waits_for_an_mcu_still_booting_after_a_dtr_reset(sim: McuFirmwareSim, fires: Fires) -> None:
    sim.reset(boot_s=1.0)  # what opening the port does to most USB boards: DTR pulses the reset line
    started = time.monotonic()
    with McuGun(sim.port, first_seq=SEQ) as gun:  # defaults: 0.2 s per PING, 3 s boot budget
        assert time.monotonic() - started >= 0.9
        assert gun.tie().ok
    assert fires.count == 1
    assert f"< BOOT {sim.boot_id} 0" in sim.log.transcript()


def test_the_boot_budget_is_a_bound(sim: McuFirmwareSim) -> None:
    sim.reset(boot_s=3.0)
    started = time.monotonic()
    with pytest.raises(DeviceTimeoutError, match=r"no PONG .* within 0.6 s"):
        make_gun(sim, boot_timeout_s=0.6).__enter__()
    assert time.monotonic() - started < 1.5


# ----- USB unplug -----------------------------------------------------------------------------------------
def test_a_port_that_comes_back_is_reopened_within_the_same_tie(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim, reopen_attempts=10) as gun:
        sim.unplug()
        threading.Timer(0.3, sim.replug).start()  # the cable is pushed back in
        assert gun.tie().ok
        assert gun.tie().ok
    assert fires.count == 2 and sim.resets == 1  # the re-plug power-cycled the MCU; the driver re-armed it


def test_health_reports_an_unplugged_gun_and_recovers_once_it_is_back(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim, reopen_attempts=2) as gun:
        sim.unplug()
        health = gun.health()
        assert not health.ready and "re-opening it failed 2 times" in health.detail
        sim.replug()
        assert gun.health().ready
        assert gun.tie().ok
    assert fires.count == 1


def test_a_port_that_stays_gone_is_a_clear_bounded_error(sim: McuFirmwareSim) -> None:
    with make_gun(sim, reopen_attempts=3) as gun:
        sim.unplug()
        started = time.monotonic()
        with pytest.raises(DeviceNotConnectedError, match="re-opening it failed 3 times") as info:
            gun.tie()
        assert time.monotonic() - started < 2.0
        assert "no serial port" in str(info.value)  # the reason of the last attempt


# ----- an MCU reset in the middle of a tie -------------------------------------------------------------------
@pytest.mark.parametrize("boot_s", [0.1, 0.8], ids=["back-before-the-resend", "still-booting"])
def test_a_tie_that_fired_before_a_reset_is_never_sent_again(sim: McuFirmwareSim, fires: Fires,
                                                            boot_s: float) -> None:
    with make_gun(sim, boot_timeout_s=2.0) as gun:
        sim.reset_after_next_fire(boot_s)  # it fires, the ACK is lost, it resets and comes back DISARMED
        with pytest.raises(GunResetDuringTieError) as info:
            gun.tie()
    err = info.value
    assert isinstance(err, TieOutcomeUnknownError) and err.tie_state_known is False
    assert err.seq == SEQ and err.fired is True and "fire counter 0 -> 1" in str(err)
    assert fires.count == 1  # one tie, not two
    assert set(ties_sent(sim)) == {str(SEQ)}  # resends of the same seq only, never a new one


def test_a_reset_before_the_tie_was_heard_is_retried_once_with_a_new_seq(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim, boot_timeout_s=2.0) as gun:
        sim.reset_on_next_tie(boot_s=0.6)
        assert gun.tie().ok  # no ACK; the counter (same value, new boot) proves nothing fired
    assert fires.count == 1 and sim.fired_seqs == [SEQ + 1]


def test_protocol_1_firmware_is_refused_unless_allowed_and_then_cannot_tell(fires: Fires) -> None:
    with McuFirmwareSim(fires, protocol=1) as old:
        with pytest.raises(DeviceProtocolError, match="protocol 1.*flash protocol 2"):
            make_gun(old).__enter__()
        with make_gun(old, allow_protocol_1=True, boot_timeout_s=2.0) as gun:
            assert gun.tie().ok
            old.reset_after_next_fire(0.1)
            with pytest.raises(GunResetDuringTieError, match="cannot be told") as info:
                gun.tie()
    assert info.value.fired is None
    assert fires.count == 2  # never re-sent


# ----- noise glued to a reply -----------------------------------------------------------------------------------
@pytest.mark.parametrize("noise", [b"\xa5", b"~", b"\x00\xff" * 50], ids=["binary-byte", "ascii-byte", "long-run"])
def test_noise_without_a_newline_before_done_does_not_lose_the_tie(sim: McuFirmwareSim, fires: Fires,
                                                                  noise: bytes) -> None:
    with make_gun(sim) as gun:
        sim.garbage_before_next_final(noise)
        result = gun.tie()
    assert result.ok and result.duration_s == pytest.approx(0.030)
    assert fires.count == 1
