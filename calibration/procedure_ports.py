"""The calibration procedure's boundary: what it needs of the cell (``CalibrationPorts``, the
``CalibrationView`` they return, ``MarkTouchPorts`` for the tool-centre touches), what it gives back
(``CalibrationOutcome``) and what it raises (``ProcedureError``, ``ValidationFailed``).

Kept apart from ``calibration.procedure``'s state machine so that its steps and the cell's adapters can
name them without the orchestration. Frames: base, flange; mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from calibration.calibration_file import CellCalibration
from calibration.gates import CheckResult
from calibration.transforms import Matrix4


class ProcedureError(ValueError):
    """A step was run out of order, or its data cannot be used."""


class ValidationFailed(ProcedureError):
    """A check failed (the probe check exceeded its tolerance, a touch is flagged, ...); the calibration
    should not be used. ``failed`` lists the failed checks."""

    def __init__(self, message: str, failed: tuple[CheckResult, ...] = ()) -> None:
        super().__init__(message)
        self.failed = failed


@dataclass(frozen=True)
class CalibrationView:
    """One camera frame for calibration: BGR (H, W, 3) uint8, optional registered depth (H, W) uint16 mm,
    the camera serial, and the flange pose the ARM REPORTED when the frame was taken (4x4, mm)."""

    rgb: NDArray[np.uint8]
    T_base_flange: Matrix4
    serial: str
    depth: NDArray[np.uint16] | None = None


class CalibrationPorts(Protocol):
    """What the procedure needs of the cell. Poses are T_base_flange (4x4, mm)."""

    def capture_view(self, T_base_flange: Matrix4) -> CalibrationView:
        """Move the flange to ``T_base_flange``, let it settle, take a frame, report the actual pose."""
        ...

    def move_flange(self, T_base_flange: Matrix4) -> None:
        """Move the flange to ``T_base_flange`` (straight line) and return once there."""
        ...

    def flange_pose(self) -> Matrix4:
        """The flange pose the arm reports now."""
        ...

    def probe_touch(self, col: int, row: int, guess_base_mm: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Touch inner corner (col, row) of the board with the probe (guided by ``guess_base_mm`` if
        known) and return the probe TCP position the arm reports, base frame, mm (3,)."""
        ...


class MarkTouchPorts(Protocol):
    """Touches of the fixed touch-off mark with a tool's tip, for the tool-centre calibration."""

    def mark_touch(self, tool: str, R_base_tool: NDArray[np.float64], index: int, total: int) -> Matrix4:
        """Bring ``tool``'s tip ("gun" or "probe") onto the mark with the tool at about orientation
        ``R_base_tool`` (3x3, base frame; tool z points into the mark) and return the flange pose the arm
        reports then (4x4, mm). ``index``/``total`` number the touch for the operator (1-based)."""
        ...


@dataclass(frozen=True)
class CalibrationOutcome:
    calibration: CellCalibration
    metrics: dict[str, Any]


__all__ = ["CalibrationOutcome", "CalibrationPorts", "CalibrationView", "MarkTouchPorts", "ProcedureError",
           "ValidationFailed"]
