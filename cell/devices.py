"""A cell ready for a job: its open devices, its clock, its site, and (from a simulator only) evaluation.

``cell.compose`` builds it from the configuration; everything downstream (the job, the runner, the
summary) sees only this, never which kinds of device or whether a simulator is behind them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from cell.config import EnvelopeConfig
from cell.evaluation import EvaluationPort
from drivers.ports import ArmPort, BasePort, CameraPort, GunPort


class TieInspector(Protocol):
    """A person who answers, for a tie left unconfirmed that the camera could not settle, whether wire is
    on that crossing."""

    def has_wire(self, position_mm: NDArray[np.float64], why: str) -> bool: ...


@dataclass(frozen=True)
class JobClock:
    """The job's time (s): simulated time when a simulator keeps it, else the wall clock since start.

    ``wait(s)`` lets time pass on purpose (the arm settling before a frame): a sleep on the wall clock, an
    advance of simulated time. ``charge(s)`` books software time that held up the cell (detection,
    planning, the journal) on a simulated clock, which would otherwise not see it; on the wall clock it
    has passed already."""

    name: Literal["sim", "wall"]
    now: Callable[[], float]
    wait: Callable[[float], None] = time.sleep
    charge: Callable[[float], None] = lambda seconds: None


@dataclass(frozen=True)
class Site:
    """Where the mat lies and where the arm may go: the mat's outline in base XY (N, 2, mm), the height of
    its top (base z, mm), and the safety envelope."""

    mat_outline_base_mm: NDArray[np.float64]
    mat_top_z_mm: float
    envelope: EnvelopeConfig


@dataclass
class CellDevices:
    """The open devices of a job and what the runner needs to know about them.

    ``evaluation`` is a simulator's evaluation port, None on a real cell. ``base`` moves the arm's base
    between placements when something drives it (a simulator's); None when it is fixed or a person at
    the terminal moves it.
    """

    camera: CameraPort
    arm: ArmPort
    gun: GunPort
    clock: JobClock
    site: Site
    reachable: Callable[[NDArray[np.float64]], bool]
    evaluation: EvaluationPort | None = None
    base: BasePort | None = None
