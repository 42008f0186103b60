"""Is this frame fit to tie from? Checks on a capture before and after detection, as pure functions.

A ToF camera on a site delivers bad frames now and then: a frame left over from before the move (stale),
one torn in transfer (a band of rows with no return), one whose depth jumped by a burst of bias
(sunlight, multipath). Tying from such a frame misses crossings silently or puts ties off their
crossings, so the runner refuses it and takes another. Each check returns the reason it refuses, or None.

Frames: base frame, mm; image rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vision.capture import Capture


@dataclass(frozen=True)
class FrameLimits:
    """``max_no_return_fraction``: of the image with no depth; ``max_dead_band_fraction``: the tallest band
    of rows with (almost) no return, as a fraction of the height; ``max_top_offset_mm``: how far the
    crossings found may lie, in median, from the mat top the site describes; ``retries``: frames taken
    again before the station counts as failed."""

    max_no_return_fraction: float = 0.5
    max_dead_band_fraction: float = 0.2
    max_top_offset_mm: float = 12.0
    retries: int = 2


def stale_reason(capture: Capture, previous: Capture | None) -> str | None:
    """A frame not newer than the one before it, or the very same depth image, is stale."""
    if previous is None:
        return None
    if capture.timestamp_s <= previous.timestamp_s:
        return (f"stale frame: its timestamp {capture.timestamp_s:.3f} s is not after the previous frame's "
                f"{previous.timestamp_s:.3f} s")
    if capture.depth.shape == previous.depth.shape and np.array_equal(capture.depth, previous.depth):
        return "stale frame: the depth image is the previous frame's"
    return None


def torn_reason(depth: NDArray[np.uint16], limits: FrameLimits) -> str | None:
    """Too little return overall, or a tall band of rows without return, is a torn or dropped frame."""
    valid = depth > 0
    missing = 1.0 - float(valid.mean())
    if missing > limits.max_no_return_fraction:
        return f"half frame: {missing:.0%} of the depth image has no return"
    dead_rows = valid.mean(axis=1) < 0.02
    longest = run = 0
    for dead in dead_rows:
        run = run + 1 if dead else 0
        longest = max(longest, run)
    if longest > limits.max_dead_band_fraction * len(dead_rows):
        return f"half frame: {longest} consecutive rows of the depth image have no return"
    return None


def depth_bias_reason(tie_points_mm: NDArray[np.float64], mat_top_z_mm: float,
                      limits: FrameLimits) -> str | None:
    """Crossings found, in median, well above or below the mat's top mean the frame's depth is biased.
    The points and the top are in one frame (the mat's, where its top is level)."""
    points = np.asarray(tie_points_mm, dtype=float).reshape(-1, 3)
    if len(points) == 0:
        return None
    offset = float(np.median(points[:, 2]) - mat_top_z_mm)
    if abs(offset) > limits.max_top_offset_mm:
        return (f"depth bias: the crossings lie {offset:+.1f} mm from the mat's top in median "
                f"(limit ±{limits.max_top_offset_mm:.0f} mm)")
    return None
