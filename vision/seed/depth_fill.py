"""Stage 2 of the seed: bilateral interpolation of missing depth.

A missing pixel gets the weighted mean of its valid neighbours, weights = spatial Gaussian x depth
Gaussian. The depth Gaussian is taken about the nearest valid neighbour's depth, so a hole on a bar's
edge is filled from the bar or from the background, never with a blend of both: edges stay sharp.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def bilateral_fill(depth: NDArray[np.uint16], fill: NDArray[np.bool_] | None = None, radius: int = 3,
                   sigma_space_px: float = 1.5, sigma_depth_mm: float = 10.0) -> NDArray[np.uint16]:
    """Fill pixels that are 0 in ``depth`` (and True in ``fill`` if given) from valid neighbours
    within ``radius`` px. Pixels with no valid neighbour stay 0.

    Raises:
        ValueError: a non-positive radius or sigma.
    """
    if radius < 1 or sigma_space_px <= 0 or sigma_depth_mm <= 0:
        raise ValueError("radius and sigmas must be positive")
    _h, _w = depth.shape
    holes = depth == 0
    if fill is not None:
        holes &= fill
    ys, xs = np.nonzero(holes)
    out = depth.copy()
    if ys.size == 0:
        return out
    padded = np.pad(depth.astype(np.float64), radius)
    offsets = [(dy, dx) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)
               if (dy, dx) != (0, 0) and dy * dy + dx * dx <= radius * radius]
    offsets.sort(key=lambda o: o[0] ** 2 + o[1] ** 2)
    samples = np.stack([padded[ys + radius + dy, xs + radius + dx] for dy, dx in offsets], axis=1)
    dist2 = np.array([dy * dy + dx * dx for dy, dx in offsets], dtype=np.float64)
    valid = samples > 0
    has = valid.any(axis=1)
    first = np.argmax(valid, axis=1)  # offsets are sorted by distance: the nearest valid neighbour
    ref = samples[np.arange(samples.shape[0]), first]
    wgt = np.exp(-dist2 / (2 * sigma_space_px ** 2))[None, :] * np.exp(
        -((samples - ref[:, None]) ** 2) / (2 * sigma_depth_mm ** 2)) * valid
    total = wgt.sum(axis=1)
    value = np.where(total > 0, (wgt * samples).sum(axis=1) / np.where(total > 0, total, 1.0), 0.0)
    out[ys[has], xs[has]] = np.round(value[has]).astype(np.uint16)
    return out
