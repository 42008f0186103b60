"""McuGun driven through real pyserial against the MCU firmware simulator on a pty."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from drivers.errors import (
    DeviceNotConnectedError,
    DeviceNotFoundError,
    DeviceProtocolError,
    DeviceTimeoutError,
    GunFault,
    GunJamError,
    GunLinkLostDuringTieError,
    GunTieUnconfirmedError,
    TieOutcomeUnknownError,
)
from drivers.gun_mcu import McuGun, parse_reply
from drivers.ports import GunPort
from mocks.gun_firmware import McuFirmwareSim
from tests.gun_helpers import Fires

SEQ = 1000


@pytest.fixture
def sim(fires: Fires) -> Iterator[McuFirmwareSim]:
    with McuFirmwareSim(fires, cycle_ms=30) as peer:
        yield peer


def make_gun(sim: McuFirmwareSim, **kw: float) -> McuGun:
    opts: dict[str, float] = {"ack_timeout_s": 0.15, "done_timeout_s": 0.3, "boot_timeout_s": 1.5,
                              "reopen_attempts": 3, "reopen_interval_s": 0.05}
    opts.update(kw)
    return McuGun(sim.port, first_seq=SEQ, **opts)  # type: ignore[arg-type]


def test_normal_tie_acks_then_done_and_fires_once(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim) as gun:
        assert isinstance(gun, GunPort)
        result = gun.tie()
    assert result.ok and result.duration_s == pytest.approx(0.030)
    assert fires.count == 1
    assert sim.log.transcript() == [
        "> PING", "< PONG READY 1 0",  # connect: the MCU's boot id and fire counter
        "> PING", "< PONG READY 1 0",  # before the tie: the baseline its outcome is checked against
        f"> T {SEQ}", f"< ACK {SEQ}", f"< DONE {SEQ} 30",
    ]
    assert sim.log.sent_by("host") == f"PING\nPING\nT {SEQ}\n".encode()
    assert sim.fire_counter == 1


def test_consecutive_ties_use_increasing_seqs(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim) as gun:
        gun.tie()
        gun.tie()
    assert sim.fired_seqs == [SEQ, SEQ + 1]
    assert fires.count == 2


def test_default_first_seq_is_random() -> None:
    seqs = {McuGun("/dev/null").next_seq for _ in range(5)}
    assert len(seqs) > 1
    assert all(1 <= s < 2**31 for s in seqs)


def test_retry_before_ack_when_the_t_line_was_lost(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim) as gun:
        sim.ignore_next_ties(1)
        assert gun.tie().ok
    assert fires.count == 1
    assert sim.log.transcript()[4:] == [f"> T {SEQ}", f"> T {SEQ}", f"< ACK {SEQ}", f"< DONE {SEQ} 30"]


def test_lost_ack_resend_of_same_seq_never_fires_twice(sim: McuFirmwareSim, fires: Fires) -> None:
    # The MCU fired but its ACK was lost; the host resends the same seq and the MCU answers the repeat.
    with make_gun(sim) as gun:
        sim.lose_next_acks(1)
        assert gun.tie().ok
        time.sleep(0.05)  # let any duplicate final line arrive
        assert gun.tie().ok  # the stale duplicate is skipped, the next seq works
    assert fires.count == 2
    assert sim.fired_seqs == [SEQ, SEQ + 1]


def test_no_ack_after_all_retries_is_a_timeout(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim, retries=2) as gun:
        sim.ignore_next_ties(3)
        with pytest.raises(DeviceTimeoutError, match="no ACK.*fire counter is unchanged") as info:
            gun.tie()
    assert not isinstance(info.value, TieOutcomeUnknownError)  # the counter proves it did not fire
    assert sim.log.sent_by("host").count(f"T {SEQ}\n".encode()) == 3
    assert fires.count == 0


def test_late_done_is_unconfirmed_and_never_retried(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim, done_timeout_s=0.1) as gun:
        sim.delay_next_done(0.2)
        with pytest.raises(GunTieUnconfirmedError) as info:
            gun.tie()
        err = info.value
        assert isinstance(err, DeviceTimeoutError) and isinstance(err, TimeoutError)
        assert err.seq == SEQ and err.tie_state_known is False
        assert "UNKNOWN" in str(err)
        time.sleep(0.25)  # the late DONE arrives now, after the host gave up
        assert gun.tie().ok  # and is skipped as stale by the next tie
    assert fires.count == 2  # once per tie, never a second time for the unconfirmed one
    assert sim.log.sent_by("host").count(f"T {SEQ}\n".encode()) == 1


def test_jam_raises_gun_jam_error_with_code_and_latches(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim) as gun:
        sim.fail_next_tie("JAM")
        with pytest.raises(GunJamError) as info:
            gun.tie()
        assert info.value.code == "JAM"
        assert gun.health().ready is False
        assert gun.health().detail == "PONG JAM"
        with pytest.raises(GunJamError):
            gun.tie()  # the pre-tie PING sees the latched jam; no T is sent
        sim.set_latched_fault(None)
        assert gun.tie().ok
    assert fires.count == 2
    assert sim.log.sent_by("host").count(b"T ") == 2


@pytest.mark.parametrize("code", ["NOWIRE", "OVERCURRENT", "LOWBATT", "SOMETHINGNEW"])
def test_other_fault_codes_are_gun_faults(sim: McuFirmwareSim, code: str) -> None:
    with make_gun(sim) as gun:
        sim.fail_next_tie(code, latch=False)
        with pytest.raises(GunFault) as info:
            gun.tie()
    assert not isinstance(info.value, GunJamError)
    assert info.value.code == code


def test_pulse_cap_is_reported(fires: Fires) -> None:
    with (McuFirmwareSim(fires, cycle_ms=80, pulse_cap_ms=40) as sim, make_gun(sim) as gun,
          pytest.raises(GunFault) as info):
        gun.tie()
    assert info.value.code == "PULSECAP"


def test_garbage_lines_are_skipped(sim: McuFirmwareSim) -> None:
    with make_gun(sim) as gun:
        sim.garbage_before_next_reply(b"\x00\xff\xfe noise\r\nBOOT v1.2\n")
        assert gun.tie().ok
    assert "< BOOT v1.2" in sim.log.transcript()


def test_too_much_garbage_is_a_protocol_error(sim: McuFirmwareSim) -> None:
    with make_gun(sim) as gun:
        sim.garbage_before_next_reply(b"noise\n" * 20)
        with pytest.raises(DeviceProtocolError, match="unparseable"):
            gun.tie()


def test_disconnect_before_tie_is_not_connected(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim) as gun:
        sim.unplug()  # and it stays out
        with pytest.raises(DeviceNotConnectedError, match="re-opening it failed 3 times") as info:
            gun.tie()
        assert not isinstance(info.value, TieOutcomeUnknownError)  # it failed before the T was sent
        with pytest.raises(DeviceNotConnectedError, match="lost earlier"):
            gun.tie()
    assert fires.count == 0


def test_disconnect_after_ack_is_outcome_unknown(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim) as gun:
        sim.disconnect_after_next_ack()
        with pytest.raises(GunLinkLostDuringTieError) as info:
            gun.tie()
    assert isinstance(info.value, DeviceNotConnectedError) and isinstance(info.value, TieOutcomeUnknownError)
    assert info.value.seq == SEQ
    assert fires.count == 1


def test_ping_health(sim: McuFirmwareSim) -> None:
    with make_gun(sim) as gun:
        assert gun.health().ready
        sim.set_latched_fault("NOWIRE")
        health = gun.health()
        assert not health.ready and "NOWIRE" in health.detail
        sim.go_silent()
        health = gun.health()
        assert not health.ready and "PONG" in health.detail


def test_silent_port_fails_to_connect_and_releases_it(sim: McuFirmwareSim) -> None:
    sim.go_silent()
    with pytest.raises(DeviceTimeoutError, match="no PONG"):
        make_gun(sim, boot_timeout_s=0.3).__enter__()
    sim.go_silent(False)
    with make_gun(sim) as gun:  # the failed connect released its exclusive lock
        assert gun.health().ready


def test_a_watchdog_disarm_while_idle_is_healed_by_the_pre_tie_ping(fires: Fires) -> None:
    with McuFirmwareSim(fires, watchdog_s=0.05) as sim, make_gun(sim) as gun:
        time.sleep(0.12)  # host silent longer than the watchdog
        assert not sim.armed
        assert gun.tie().ok
    assert sim.watchdog_trips >= 1
    assert sim.fired_seqs == [SEQ]
    assert sim.log.transcript()[2:] == [
        "> PING", "< PONG READY 1 0", f"> T {SEQ}", f"< ACK {SEQ}", f"< DONE {SEQ} 30"]


def test_disarmed_with_an_unchanged_fire_counter_is_retried_with_a_new_seq(sim: McuFirmwareSim, fires: Fires) -> None:
    with make_gun(sim) as gun:
        sim.disarm_before_next_tie()  # the watchdog trips between the PING and the T
        assert gun.tie().ok
    assert sim.fired_seqs == [SEQ + 1] and fires.count == 1
    assert sim.log.transcript()[4:] == [
        f"> T {SEQ}", f"< ACK {SEQ}", f"< ERR {SEQ} DISARMED",
        "> PING", "< PONG READY 1 0",  # same boot, same counter: it did not fire
        f"> T {SEQ + 1}", f"< ACK {SEQ + 1}", f"< DONE {SEQ + 1} 30",
    ]


def test_exclusive_open_and_missing_port(sim: McuFirmwareSim) -> None:
    with make_gun(sim), pytest.raises(DeviceNotConnectedError, match="another process"):
        make_gun(sim).__enter__()
    with pytest.raises(DeviceNotFoundError, match="no serial port"):
        McuGun("/dev/serial/by-id/usb-no-such-gun").__enter__()


def test_use_before_connect_raises() -> None:
    gun = McuGun("/dev/null")
    with pytest.raises(DeviceNotConnectedError, match="not open"):
        gun.tie()
    with pytest.raises(DeviceNotConnectedError):
        gun.health()


@pytest.mark.parametrize(
    ("line", "kind"),
    [(b"ACK 5", "ACK"), (b"DONE 5 700\r", "DONE"), (b"ERR 5 JAM", "ERR"), (b"PONG READY", "PONG"),
     (b"PONG READY 3 120", "PONG"), (b"BOOT 3 120", "BOOT"), (b"\x00DONE 5 700", "DONE"),
     (b"BOOT v1.2 ok\xffACK 5", "ACK"),
     (b"ACK", None), (b"DONE 5", None), (b"ack 5", None), (b"\xff\xfe", None), (b"ERR 5 jam", None),
     (b"DONE 5 700 junk", None), (b"PONG READY 3", None)],
)
def test_parse_reply(line: bytes, kind: str | None) -> None:
    reply = parse_reply(line)
    assert (reply.kind if reply else None) == kind
