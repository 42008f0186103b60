"""The arm's base moved by a person (a cart pushed, a base set by crane) on a real cell: the cell says
where the next placement is and waits for the operator's word that the base stands there.

Where it really stands the cell measures itself afterwards (re-localisation), so the instruction need
only be as good as a person can follow: a position to about 50 mm and a heading to a few degrees.
"""

from __future__ import annotations

from typing import Self

import numpy as np
from numpy.typing import NDArray

from cell.runner_ports import Operator
from drivers.errors import DeviceError


class BaseNotMovedError(DeviceError):
    """Nobody confirmed that the base stands at the next placement: the job stops there (resume later)."""


class PersonMovesBase:
    """Implements ``drivers.ports.BasePort`` by asking the operator."""

    def __init__(self, operator: Operator) -> None:
        self._operator = operator

    @property
    def kind(self) -> str:
        return "manual"

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def move_to(self, T_mat_base: NDArray[np.float64], label: str) -> None:
        instruction = move_instruction(T_mat_base, label)
        if not self._operator.move_base(instruction):
            raise BaseNotMovedError("base", f"{label}: nobody confirmed the base stands there ({instruction}); "
                                            "move it, then resume with --resume")


def move_instruction(T_mat_base: NDArray[np.float64], label: str) -> str:
    """Where a person is to put the base, in the words of the mat's layout: from where the base stood at
    the start of the job, forward (its x) and left (its y) in mm, and the turn (degrees, anticlockwise)."""
    x, y = (float(v) for v in T_mat_base[:2, 3])
    turn = float(np.degrees(np.arctan2(T_mat_base[1, 0], T_mat_base[0, 0])))
    return (f"Move the arm's base to {label}: {x:+.0f} mm forward and {y:+.0f} mm left of where it stood when "
            f"the job started, turned {turn:+.1f}° (anticlockwise)")
