"""The gun's clearance check around a tie point, from the depth image alone."""

from __future__ import annotations

import numpy as np

from vision.capture import CameraIntrinsics
from vision.clearance import ClearanceParams, check_clearance
from vision.types import Crossing

INTR = CameraIntrinsics(640, 480, 600.0, 600.0, 320.0, 240.0)
TIE = np.array([0.0, 0.0, 1000.0])


def _crossing() -> Crossing:
    return Crossing(320.0, 240.0, 1.0, TIE, 0.0, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))


def _depth_with_box(offset_mm: float, height_mm: float) -> np.ndarray:
    """A flat mat top at the tie's depth, with a box ``height_mm`` tall starting ``offset_mm`` to the right."""
    depth = np.full((480, 640), 1000, np.uint16)
    u0 = round(320 + offset_mm * INTR.fx / 1000.0)
    depth[180:300, u0:u0 + 80] = int(1000 - height_mm)
    return depth


def test_an_open_mat_is_clear() -> None:
    assert check_clearance(np.full((480, 640), 1000, np.uint16), INTR, _crossing()).clear


def test_a_box_within_the_gun_radius_blocks_the_tie() -> None:
    result = check_clearance(_depth_with_box(40.0, 80.0), INTR, _crossing())
    assert not result.clear and result.highest_mm > 70.0


def test_the_same_box_beyond_the_radius_does_not() -> None:
    assert check_clearance(_depth_with_box(90.0, 80.0), INTR, _crossing(), ClearanceParams(radius_mm=60.0)).clear


def test_a_few_flying_pixels_do_not_block() -> None:
    depth = np.full((480, 640), 1000, np.uint16)
    depth[240, 330:335] = 700  # five stray returns
    assert check_clearance(depth, INTR, _crossing()).clear


def test_drop_outs_alone_do_not_block() -> None:
    depth = np.full((480, 640), 1000, np.uint16)
    depth[200:280, 300:340] = 0
    assert check_clearance(depth, INTR, _crossing()).clear
