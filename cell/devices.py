"""Opening the cell's devices from the configuration: simulated, real, or a mix.

One factory, importing each real SDK only when that device is configured, so a machine without depthai
or ur_rtde drivers installed can still run the simulator. Devices open inside the caller's ExitStack and
close in reverse order; if several fail to connect, the error lists every one of them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from cell.config import CellConfig
from drivers.errors import DevicesNotConnectedError
from drivers.ports import ArmPort, CameraPort, GunPort
from mocks.sim_cell import SimCell, SimOptions, build_sim_cell
from motion.reach import ReachSphere


@dataclass
class CellDevices:
    """The open devices, plus what the runner needs to know about them.

    ``clock`` gives the job's time (s): simulated time in the sim. ``inspector`` answers whether a
    crossing already carries wire: an inspection in the sim; None on a real cell, where the operator
    does. ``sim`` is the simulated world when one is in use.
    """

    camera: CameraPort
    arm: ArmPort
    gun: GunPort
    clock: Callable[[], float]
    inspector: Any
    sim: SimCell | None
    reachable: Callable[[NDArray[np.float64]], bool]

    def last_tie_error(self) -> float | None:
        return self.sim.last_tie_error_mm() if self.sim is not None else None


def arm_reach(config: CellConfig) -> ReachSphere:
    return ReachSphere(config.arm.shoulder_mm, config.arm.reach_mm)


def open_devices(config: CellConfig, run_dir: Path, stack: contextlib.ExitStack) -> CellDevices:
    """Open every configured device inside ``stack``.

    Raises:
        DevicesNotConnectedError: one or more devices failed to connect (each failure listed).
    """
    failures: dict[str, BaseException] = {}
    sim_options = SimOptions(mat_seed=config.sim.mat_seed, clutter_count=config.sim.clutter_count,
                             missing_bar_fraction=config.sim.missing_bar_fraction, artefacts=config.sim.artefacts,
                             render_seed=config.sim.render_seed)
    needs_sim = config.camera.kind == "sim" or config.gun.kind == "sim" or config.arm.kind == "sim"

    arm: ArmPort | None = None
    if config.arm.kind == "ur":
        arm = _open(stack, failures, "arm", lambda: _ur_arm(config))
    sim: SimCell | None = None
    if needs_sim:
        if arm is not None:
            external = arm
            sim = build_sim_cell(sim_options, run_dir, external_flange_pose=external.flange_pose,
                                 external_steady=lambda: external.status().steady)
        elif config.arm.kind == "sim":
            sim = build_sim_cell(sim_options, run_dir)
    if config.arm.kind == "sim" and sim is not None and sim.arm is not None:
        arm = _open(stack, failures, "arm", lambda: sim.arm)

    camera = _open(stack, failures, "camera", lambda: _camera(config, sim))
    gun = _open(stack, failures, "gun", lambda: _gun(config, sim, stack))
    if failures:
        raise DevicesNotConnectedError(failures)
    assert camera is not None and arm is not None and gun is not None
    if sim is not None:
        sim_clock = sim.clock
        clock: Callable[[], float] = sim_clock.now
        if config.arm.kind == "ur":
            arm_start = arm.status().time_s
            ur = arm
            clock = lambda: sim_clock.now() + (ur.status().time_s - arm_start)  # noqa: E731
        inspector: Any = sim
    else:
        clock = _wall_clock()
        inspector = None  # a person at the cell: the job supplies its operator
    return CellDevices(camera, arm, gun, clock, inspector, sim, arm_reach(config).contains)


def _wall_clock() -> Callable[[], float]:
    import time

    start = time.monotonic()
    return lambda: time.monotonic() - start


def _open(stack: contextlib.ExitStack, failures: dict[str, BaseException], name: str,
          make: Callable[[], Any]) -> Any:
    try:
        return stack.enter_context(make())
    except Exception as exc:  # every device's failure is collected and reported together
        failures[name] = exc
        return None


def _ur_arm(config: CellConfig) -> ArmPort:
    from drivers.ur_arm import URArm

    return URArm(config.arm.host, connect_timeout_s=config.arm.connect_timeout_s, reach=arm_reach(config))


def _camera(config: CellConfig, sim: SimCell | None) -> CameraPort:
    kind = config.camera.kind
    if kind == "sim":
        assert sim is not None
        return sim.camera
    if kind == "replay":
        from drivers.replay_camera import ReplayCamera

        assert config.camera.source is not None
        return ReplayCamera(config.camera.source)
    from drivers.oak_camera import OakCamera

    return OakCamera(device_id=config.camera.device_id, fps=config.camera.fps)


def _gun(config: CellConfig, sim: SimCell | None, stack: contextlib.ExitStack) -> GunPort:
    kind = config.gun.kind
    if kind == "sim":
        assert sim is not None
        return sim.gun
    port = config.gun.port
    if config.gun.simulate_firmware:
        if sim is None:
            raise ValueError("gun.simulate_firmware needs the simulated world (a sim arm or camera)")
        from mocks.gun_firmware import McuFirmwareSim, RelayFirmwareSim

        firmware = McuFirmwareSim(sim.gun.land_tie) if kind == "mcu" else RelayFirmwareSim(sim.gun.land_tie)
        port = stack.enter_context(firmware).port
    assert port is not None
    if kind == "mcu":
        from drivers.gun_mcu import McuGun

        return McuGun(port, ack_timeout_s=config.gun.ack_timeout_s,
                      done_timeout_s=config.gun.done_timeout_s)
    from drivers.gun_relay import RelayGun

    return RelayGun(port, pulse_s=config.gun.relay_pulse_s)
