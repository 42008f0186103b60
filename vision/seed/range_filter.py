"""Stage 1 of the seed: keep the depth range of the top layer (paper: M = 1 inside [D0 - d1, D0 + d2])."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def range_mask(depth: NDArray[np.uint16], d0_mm: float, below_mm: float, above_mm: float) -> NDArray[np.bool_]:
    """M: True where D0 - below_mm <= depth <= D0 + above_mm and depth is valid (non-zero).

    ``below_mm`` (paper's Delta1) reaches towards the camera, ``above_mm`` (Delta2) away from it.

    Raises:
        ValueError: a negative range or a non-positive D0.
    """
    if below_mm < 0 or above_mm < 0:
        raise ValueError(f"range limits must be >= 0, got {below_mm}, {above_mm}")
    if not d0_mm > 0:
        raise ValueError(f"D0 must be a positive depth in mm, got {d0_mm}")
    return (depth > 0) & (depth >= d0_mm - below_mm) & (depth <= d0_mm + above_mm)


def apply_range(depth: NDArray[np.uint16], mask: NDArray[np.bool_]) -> NDArray[np.uint16]:
    """D' = D * M."""
    return np.where(mask, depth, 0).astype(np.uint16)


def auto_d0(depth: NDArray[np.uint16], bin_mm: float = 5.0, min_fraction: float = 0.03) -> float:
    """A simple automatic D0: the nearest depth-histogram mode holding at least ``min_fraction`` of the
    valid pixels. Works for a camera looking straight down; the default detector does better.

    Raises:
        ValueError: the frame has no valid depth.
    """
    valid = depth[depth > 0].astype(np.float64)
    if valid.size == 0:
        raise ValueError("depth has no valid pixel")
    lo, hi = float(valid.min()), float(valid.max())
    nb = max(1, int(np.ceil((hi - lo) / bin_mm)) + 1)
    hist, edges = np.histogram(valid, bins=nb, range=(lo, lo + nb * bin_mm))
    smooth = np.convolve(hist.astype(float), np.ones(3) / 3.0, mode="same")
    need = min_fraction * valid.size
    for i in range(nb):
        left = smooth[i - 1] if i > 0 else -1.0
        right = smooth[i + 1] if i + 1 < nb else -1.0
        if smooth[i] >= left and smooth[i] >= right and hist[max(0, i - 2): i + 3].sum() >= need:
            return float(0.5 * (edges[i] + edges[i + 1]))
    return float(np.median(valid))
