"""The working frame of the default detector's coarse stages: which plane-view pixel and depth block
size to work at (about ``PX_PER_BAR`` pixels across a nominal bar), the block-mean depth at that size,
and the depth noise of the frame and of the full-resolution depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera_model import block_grid, block_mean
from vision.capture import CameraIntrinsics
from vision.grid.params import GridParams
from vision.grid.stats import order_statistic


def depth_noise_mm(depth: NDArray[np.uint16] | NDArray[np.float32], stride: int = 8) -> float:
    """Robust per-pixel depth noise (mm): the MAD of differences between horizontal neighbours on a
    sparse set of rows (edges are a minority and don't move a median)."""
    d = depth[::stride].astype(np.float32)
    a, b = d[:, :-1:3], d[:, 1::3]
    ok = (a > 0) & (b > 0)
    diff = (a - b)[ok]
    if diff.size < 100:
        return 0.0
    return float(1.4826 * order_statistic(np.abs(diff), 0.5) / np.sqrt(2.0))


def sparse_step(intrinsics: CameraIntrinsics, step: int) -> int:
    """Stride of the sparse sample the plane fit uses (about 6000 points)."""
    return max(step, int(np.sqrt(intrinsics.width * intrinsics.height / 6000.0)))


PX_PER_BAR = 4.0


def working_resolution(top_depth_mm: float, intrinsics: CameraIntrinsics, params: GridParams) -> tuple[float, int]:
    """The coarse stages' plane-view pixel (mm) and the block size of the depth they read: about
    PX_PER_BAR pixels across a nominal bar, never finer than a captured pixel at the top layer's depth
    (the formwork and the bottom mat lie deeper and don't count); blocks 1 to 4 px."""
    pixel_mm = max(top_depth_mm, 1.0) / intrinsics.fx
    mm_per_px = max(params.nominal_bar_mm / PX_PER_BAR, pixel_mm)
    return mm_per_px, int(np.clip(np.floor(mm_per_px / pixel_mm), 1, 4))


def working_frame(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, params: GridParams,
                   step: int, mm_per_px: float) -> WorkingFrame:
    """Block means of the depth at ``step``, then a 3x3 median: the coarse masks see a fraction of
    the sensor noise, on a fraction of the pixels."""
    gx, gy = block_grid(intrinsics, step)
    zf = np.asarray(cv2.medianBlur(block_mean(depth, step), 3), dtype=np.float32)
    return WorkingFrame(depth, intrinsics, params, step, mm_per_px, zf, zf > 0, gx, gy, depth_noise_mm(zf),
                  depth_noise_mm(depth, stride=16))


@dataclass(frozen=True)
class WorkingFrame:
    """One frame's inputs and its working-resolution depth (see ``vision.grid.pipeline.detect_grid``)."""

    depth: NDArray[np.uint16]
    intrinsics: CameraIntrinsics
    params: GridParams
    step: int
    mm_per_px: float  # the plane view's pixel
    zf: NDArray[np.float32]
    valid: NDArray[np.bool_]
    gx: NDArray[np.float32]
    gy: NDArray[np.float32]
    noise_small_mm: float  # depth noise of zf (mm)
    noise_full_mm: float   # depth noise of the full-resolution depth (mm)


__all__ = ["PX_PER_BAR", "WorkingFrame", "depth_noise_mm", "sparse_step", "working_frame", "working_resolution"]
