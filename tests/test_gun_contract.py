"""The GunPort contract, run against both dialects' real drivers over their pty simulators.

Under @pytest.mark.hardware the link part runs against a real gun named by REBAR_GUN_PORT
(a /dev/serial/by-id/ path) and REBAR_GUN_DIALECT (mcu or relay). It never fires a real gun.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import ExitStack

import pytest

from drivers.errors import DeviceNotConnectedError
from drivers.gun_mcu import McuGun
from drivers.gun_relay import RelayGun
from drivers.ports import GunPort
from mocks.gun_firmware import McuFirmwareSim, RelayFirmwareSim

GunFactory = Callable[[], GunPort]


@pytest.fixture(params=["mcu", "relay"])
def simulated(request: pytest.FixtureRequest) -> Iterator[tuple[GunFactory, list[int]]]:
    fires: list[int] = []
    with ExitStack() as stack:
        if request.param == "mcu":
            mcu = stack.enter_context(McuFirmwareSim(lambda: fires.append(1)))
            yield (lambda: McuGun(mcu.port, ack_timeout_s=0.1, done_timeout_s=0.5)), fires
        else:
            relay = stack.enter_context(RelayFirmwareSim(lambda: fires.append(1)))
            yield (lambda: RelayGun(relay.port, pulse_s=0.05, settle_s=0.0)), fires


def test_contract_ties_once_per_call_and_closes(simulated: tuple[GunFactory, list[int]]) -> None:
    factory, fires = simulated
    gun = factory()
    with gun:
        assert isinstance(gun, GunPort)
        assert gun.health().ready
        results = [gun.tie(), gun.tie()]
    assert all(r.ok and r.duration_s > 0 for r in results)
    assert len(fires) == 2
    with pytest.raises(DeviceNotConnectedError):
        gun.tie()


@pytest.mark.hardware
def test_contract_link_on_real_gun() -> None:
    port = os.environ.get("REBAR_GUN_PORT")
    if not port:
        pytest.skip("set REBAR_GUN_PORT=/dev/serial/by-id/... and REBAR_GUN_DIALECT=mcu|relay")
    gun: GunPort = McuGun(port) if os.environ.get("REBAR_GUN_DIALECT", "mcu") == "mcu" else RelayGun(port)
    with gun:
        health = gun.health()
    assert health.ready, health.detail
