"""What the runner believes about the cell's geometry, taken from the calibration.

The runner never reads the simulator's truth: it works only from this, so a wrong calibration shows up
as tie errors in the sim exactly as it would on a real cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vision.capture import CameraIntrinsics


@dataclass(frozen=True)
class CellGeometry:
    """Calibrated intrinsics and the tools' poses on the flange (4x4, mm)."""

    camera_serial: str
    intrinsics: CameraIntrinsics
    T_flange_camera: NDArray[np.float64]
    T_flange_gun: NDArray[np.float64]
    T_flange_probe: NDArray[np.float64]
