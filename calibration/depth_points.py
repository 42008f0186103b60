"""3D points through the depth path: a pixel, the (corrected) depth around it, the ray through it.

This is how the cell's vision places a tie point (pixel + registered depth), so a validation that
compares such points with probe touches checks the depth calibration, not only the colour camera's
PnP. The depth is the median over a small window (the sensor's per-pixel noise is ~1 mm), corrected by
the calibration's depth model when one is given.

Frames: OpenCV camera; mm.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibration.depth_model import DepthModel, undistort_pixels
from vision.capture import CameraIntrinsics


def points_from_depth(pixels: ArrayLike, depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
                      model: DepthModel | None = None, window_px: int = 7, min_valid: int = 5) -> NDArray[np.float64]:
    """(N, 3) camera-frame points (mm) at (N, 2) distorted pixels: z = the median corrected depth in a
    ``window_px`` square around each pixel, x and y along the pixel's undistorted ray. A pixel with
    fewer than ``min_valid`` returns in its window gives NaN."""
    uv = np.asarray(pixels, dtype=float).reshape(-1, 2)
    d = np.asarray(depth)
    h, w = d.shape
    rays = undistort_pixels(uv, intrinsics)
    half = window_px // 2
    out = np.full((len(uv), 3), np.nan)
    for i, (u, v) in enumerate(uv):
        iu, iv = round(float(u)), round(float(v))
        u0, u1, v0, v1 = max(iu - half, 0), min(iu + half + 1, w), max(iv - half, 0), min(iv + half + 1, h)
        if u0 >= u1 or v0 >= v1:
            continue
        patch = d[v0:v1, u0:u1].astype(float)
        valid = patch > 0
        if np.count_nonzero(valid) < min_valid:
            continue
        raw = float(np.median(patch[valid]))
        z = raw if model is None else float(model.correct_mm(raw, rays[i, 0], rays[i, 1]))
        out[i] = [rays[i, 0] * z, rays[i, 1] * z, z]
    return out


__all__ = ["points_from_depth"]
