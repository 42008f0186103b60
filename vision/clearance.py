"""Is there room for the gun at a crossing? A check of the depth image around each tie point.

A tying gun's nose needs clear space around the crossing. Anything standing higher than the top bars
within that radius (a toolbox, a boot, a bar end sticking up) would be hit on the way down, so the
crossing must be skipped and reported rather than tied. The check uses only the capture: it back-projects
the depth pixels around the tie point and measures their height above it along the mat's normal
(the cross product of the two bars' directions).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera_model import normalised_grid
from vision.capture import CameraIntrinsics
from vision.types import Crossing


@dataclass(frozen=True)
class Clearance:
    """Result of a clearance check: whether the gun fits, and the highest obstacle found (mm above the
    tie point, along the mat normal; 0 when none) with how many depth pixels stood above the limit."""

    clear: bool
    highest_mm: float
    obstacle_pixels: int


@dataclass(frozen=True)
class ClearanceParams:
    """``radius_mm``: clear space the gun's nose needs around the tie (in the mat plane).
    ``max_height_mm``: how far above the tie point a surface may stand inside that radius.
    ``min_pixels``: how many depth pixels must stand too high before it counts (ToF flying pixels are
    rejected this way)."""

    radius_mm: float = 60.0
    max_height_mm: float = 15.0
    min_pixels: int = 25


def check_clearance(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, crossing: Crossing,
                    params: ClearanceParams = ClearanceParams()) -> Clearance:
    """Whether the gun has room at ``crossing`` in this frame."""
    tie = np.asarray(crossing.xyz_camera_mm, dtype=float)
    normal = np.cross(crossing.upper_dir_camera, crossing.lower_dir_camera)
    norm = float(np.linalg.norm(normal))
    if norm < 1e-6 or tie[2] <= 0:
        return Clearance(False, float("inf"), 0)
    normal = normal / norm
    if normal[2] > 0:  # the mat's "up" points towards the camera (negative camera z)
        normal = -normal
    half = int(np.ceil(1.5 * params.radius_mm * max(intrinsics.fx, intrinsics.fy) / tie[2]))
    centre, _ = cv2.projectPoints(tie[None, :], np.zeros(3), np.zeros(3), intrinsics.K, intrinsics.dist_coeffs)
    u0, v0 = (round(float(c)) for c in centre.reshape(2))
    h, w = depth.shape
    x0, x1, y0, y1 = max(0, u0 - half), min(w, u0 + half + 1), max(0, v0 - half), min(h, v0 + half + 1)
    if x0 >= x1 or y0 >= y1:
        return Clearance(False, float("inf"), 0)
    patch = depth[y0:y1, x0:x1].astype(float)
    valid = patch > 0
    if not np.any(valid):
        return Clearance(True, 0.0, 0)
    xn, yn = normalised_grid(intrinsics)  # the lens's per-pixel table, cached
    z = patch[valid]
    points = np.column_stack([xn[y0:y1, x0:x1][valid] * z, yn[y0:y1, x0:x1][valid] * z, z])
    offset = points - tie
    height = offset @ normal
    lateral = np.linalg.norm(offset - height[:, None] * normal[None, :], axis=1)
    near = lateral <= params.radius_mm
    too_high = near & (height > params.max_height_mm)
    count = int(np.count_nonzero(too_high))
    highest = float(np.max(height[near])) if np.any(near) else 0.0
    return Clearance(count < params.min_pixels, max(0.0, highest), count)
