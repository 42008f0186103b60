"""What the vision stage hands to the rest of the cell: crossings found in one RGB-D frame.

All positions are in the camera frame (OpenCV: x right, y down, z forward), millimetres; image
positions are pixels of the distorted (as captured) image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Crossing:
    """One crossing of the top layer.

    ``u``, ``v``: where the projected axes of the two bars cross in the distorted image, px.
    ``confidence``: in [0, 1]; how the method rates this detection.
    ``xyz_camera_mm``: (3,) the tie point (top of the upper bar straight above the intersection of the
    two bars' axes), camera frame, mm.
    ``yaw_rad``: direction of the upper bar's axis projected on the camera x-y plane, atan2(dy, dx),
    folded into (-pi/2, pi/2].
    ``upper_dir_camera``, ``lower_dir_camera``: (3,) unit axis directions of the two bars.
    ``tied``: whether the crossing already carries a tie's wire (``tied_confidence >= 0.5``).
    ``tied_confidence``: in [0, 1], how sure the method is that a tie is there; a crossing it can't see
    well enough stays near 0 (untied: taking a missed tie for done is the error to avoid). The seed
    method doesn't classify ties: False, 0.
    """

    u: float
    v: float
    confidence: float
    xyz_camera_mm: NDArray[np.float64]
    yaw_rad: float
    upper_dir_camera: NDArray[np.float64]
    lower_dir_camera: NDArray[np.float64]
    tied: bool = False
    tied_confidence: float = 0.0


@dataclass(frozen=True)
class Detection:
    """All crossings found in one frame, the top-layer depth used (found, or the hand-set D0) and
    which method produced them."""

    crossings: tuple[Crossing, ...]
    top_depth_mm: float | None
    method: str

    @property
    def uv(self) -> NDArray[np.float64]:
        """(N, 2) image positions of the crossings, px."""
        if not self.crossings:
            return np.zeros((0, 2))
        return np.array([[c.u, c.v] for c in self.crossings])

    @property
    def xyz_camera_mm(self) -> NDArray[np.float64]:
        """(N, 3) tie points in the camera frame, mm."""
        if not self.crossings:
            return np.zeros((0, 3))
        return np.array([c.xyz_camera_mm for c in self.crossings])


def fold_yaw(angle_rad: float) -> float:
    """Fold a line direction angle into (-pi/2, pi/2] (a bar has no preferred end)."""
    folded = (angle_rad + np.pi / 2) % np.pi - np.pi / 2
    if folded <= -np.pi / 2 + 1e-12:
        folded += np.pi
    return float(folded)


def unit(vector: NDArray[np.float64]) -> NDArray[np.float64]:
    """The vector scaled to unit length (returned unchanged if it is zero)."""
    norm = float(np.linalg.norm(vector))
    return vector / norm if norm > 0 else vector
