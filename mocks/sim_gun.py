"""A simulated tying gun: a tie lands wherever the gun's tip really is.

The tip is found from the arm's actual flange pose and the rig's TRUE gun offset, not from what the cell
believes, so calibration errors show up as tie errors exactly as on a real cell.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from typing import Self

import numpy as np
from numpy.typing import NDArray

from drivers.errors import DeviceNotConnectedError, GunJamError
from drivers.ports import GunHealth, TieResult
from mocks.sim_clock import SimClock
from mocks.sim_world import SimWorld

CRASH_AFTER_TIES_ENV = "REBAR_CELL_SIM_CRASH_AFTER_TIES"
"""Fault injection for tests: the process SIGKILLs itself right after this many ties landed, before the
gun's answer reaches the runner, so the journal is left with a tie started but never confirmed."""


class SimGun:
    """Implements ``drivers.ports.GunPort``; ``flange_pose`` reads the arm's actual T_base_flange (mm)."""

    def __init__(self, world: SimWorld, flange_pose: Callable[[], NDArray[np.float64]],
                 arm_steady: Callable[[], bool], clock: SimClock, cycle_s: float = 0.8) -> None:
        self._world = world
        self._flange_pose = flange_pose
        self._arm_steady = arm_steady
        self._clock = clock
        self._cycle_s = cycle_s
        self._connected = False
        self._jam_next = False
        self.fired = 0
        self._die_after_ties = int(os.environ.get(CRASH_AFTER_TIES_ENV, "0") or 0)

    def __enter__(self) -> Self:
        self._connected = True
        return self

    def __exit__(self, *exc: object) -> None:
        self._connected = False

    def health(self) -> GunHealth:
        self._require_connected()
        return GunHealth(ready=not self._jam_next, detail="sim gun", fires=self.fire_count)

    @property
    def fire_count(self) -> int:
        """Every cycle this gun ever ran on this mat, wire or not: its counter in non-volatile memory."""
        return len(self._world.ties) + self._world.cycles_without_wire

    def tie(self) -> TieResult:
        self._require_connected()
        if self._jam_next:
            self._jam_next = False
            raise GunJamError("gun", "wire jammed in the sim gun", code="JAM")
        self.land_tie()
        if self.fired == self._die_after_ties:
            os.kill(os.getpid(), signal.SIGKILL)  # the wire is on the mat; the host never hears back
        return TieResult(ok=True, duration_s=self._cycle_s)

    def land_tie(self) -> None:
        """Put a tie where the gun's tip really is. Also the hook a firmware simulator calls when it fires,
        so that a real gun driver talking to it over a pty ties the same simulated mat."""
        tip = (self._flange_pose() @ self._world.rig.T_flange_gun)[:3, 3]
        self._clock.advance(self._cycle_s)
        self.fired += 1
        self._world.record_tie(tip, self._clock.now(), arm_moving=not self._arm_steady())

    def cycle_without_wire(self) -> None:
        """A misfire: the gun runs its cycle (and counts it) but no wire goes round the bars."""
        self._clock.advance(self._cycle_s)
        self.fired += 1
        self._world.record_cycle_without_wire()

    def inject_jam(self) -> None:
        self._jam_next = True

    def _require_connected(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError("gun", "sim gun used before connecting")
