"""The vision entry points: detect the top layer's crossings in an RGB-D frame or a capture."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from vision.camera_model import UndistortedView, block_grid, normalised_grid
from vision.capture import CameraIntrinsics, Capture, CaptureError, validate_images
from vision.grid.pipeline import GridParams, detect_grid, sparse_step
from vision.seed.pipeline import SeedParams, detect_seed
from vision.types import Detection

METHODS = ("default", "seed")


def detect_crossings(rgb: NDArray[np.uint8], depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
                     method: str = "default", params: Any = None) -> Detection:
    """Find the crossings of the top layer in one registered RGB-D frame.

    ``method`` "default" (plane-fit top layer, sub-pixel bar axes, parallax-correct ties; params a
    GridParams) or "seed" (the paper's pipeline; params a SeedParams, whose d0_mm is the hand-set D0).
    Both work from depth; ``rgb`` is validated for shape but not used.

    Raises:
        CaptureError: the arrays don't match each other or the intrinsics (dtype, shape, size).
        ValueError: an unknown method, or params of the wrong type.
    """
    validate_images(rgb, depth, intrinsics, source="detect_crossings")
    if method == "default":
        if params is not None and not isinstance(params, GridParams):
            raise ValueError(f"method 'default' takes GridParams, got {type(params).__name__}")
        return detect_grid(depth, intrinsics, params, rgb)
    if method == "seed":
        if params is not None and not isinstance(params, SeedParams):
            raise ValueError(f"method 'seed' takes SeedParams, got {type(params).__name__}")
        return detect_seed(depth, intrinsics, params)
    raise ValueError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")


def prepare_camera(intrinsics: CameraIntrinsics) -> None:
    """Build and cache the per-lens undistortion tables for every working resolution the default
    detector may pick (a few hundred ms once), so no frame pays for them. Call at start-up."""
    for step in (1, 2, 3, 4):
        block_grid(intrinsics, step)
        UndistortedView(intrinsics, step)
        normalised_grid(intrinsics, sparse_step(intrinsics, step))


def detect_capture(capture: Capture, method: str = "default", params: Any = None) -> Detection:
    """``detect_crossings`` on a loaded capture (see vision.capture.read_capture).

    Raises:
        CaptureError: the capture's arrays are inconsistent.
        ValueError: an unknown method.
    """
    if not isinstance(capture, Capture):
        raise CaptureError(f"detect_capture needs a Capture, got {type(capture).__name__}")
    return detect_crossings(capture.rgb, capture.depth, capture.intrinsics, method, params)
