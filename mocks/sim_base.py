"""The simulated carrier of the arm's base: a person moving a cart (or setting the base by crane), or a
rail carriage, moving the simulated world's base.

A manual move never lands exactly where it was asked: up to about ±50 mm and ±2° off (uniform, seeded),
and it takes a person a minute or so. A rail carriage lands within its repeatability (a few hundredths
of a mm) after driving at its speed. The cell is told only that the base has arrived: where it really
stands it must measure itself (re-localisation). The world's site frame is the cell's mat frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Self

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from mocks.sim_cell import SimCell


@dataclass(frozen=True)
class BaseMoveModel:
    """How a move of each kind lands and how long it takes: position error (uniform per axis, mm), turn
    error (uniform, deg), a fixed time (s) and a speed (mm/s) over the distance."""

    position_error_mm: float
    turn_error_deg: float
    fixed_s: float
    speed_mm_s: float

    @classmethod
    def of(cls, kind: Literal["manual", "rail"]) -> BaseMoveModel:
        if kind == "manual":
            return cls(position_error_mm=50.0, turn_error_deg=2.0, fixed_s=45.0, speed_mm_s=300.0)
        return cls(position_error_mm=0.05, turn_error_deg=0.005, fixed_s=2.0, speed_mm_s=200.0)


class SimBase:
    """Implements ``drivers.ports.BasePort`` on a simulated cell."""

    def __init__(self, cell: SimCell, kind: Literal["manual", "rail"], seed: int) -> None:
        self._cell = cell
        self._kind = kind
        self._model = BaseMoveModel.of(kind)
        self._rng = np.random.default_rng([seed, len(cell.world.ties), 0xBA5E])
        self.moves = 0

    @property
    def kind(self) -> str:
        return self._kind

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def move_to(self, T_mat_base: NDArray[np.float64], label: str) -> None:
        m = self._model
        error = np.eye(4)
        error[:3, :3] = Rotation.from_euler("z", self._rng.uniform(-m.turn_error_deg, m.turn_error_deg),
                                            degrees=True).as_matrix()
        error[:2, 3] = self._rng.uniform(-m.position_error_mm, m.position_error_mm, 2)
        target = np.asarray(T_mat_base, dtype=float)
        distance = float(np.linalg.norm(target[:3, 3] - self._cell.world.T_site_base[:3, 3]))
        self._cell.clock.advance(m.fixed_s + distance / m.speed_mm_s)
        self._cell.move_base(target @ error)
        self.moves += 1

    def true_pose(self) -> NDArray[np.float64]:
        """Where the base really stands (site frame = the cell's mat frame): for evaluation only."""
        return self._cell.world.T_site_base.copy()
