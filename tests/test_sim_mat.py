"""The simulated mat's clutter geometry: the gun-clearance rule that decides which crossings count."""

from __future__ import annotations

import numpy as np
import pytest

from mocks.mat import GUN_CLEARANCE_MM, ClutterBox


@pytest.fixture
def box() -> ClutterBox:
    # 200 x 100 mm footprint, yawed 30 degrees, centred at (500, 300).
    return ClutterBox(np.array([500.0, 300.0, 0.0]), (200.0, 100.0, 60.0), np.radians(30.0), (0, 0, 0))


def _local_to_mat(box: ClutterBox, local_xy: list[list[float]]) -> np.ndarray:
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    pts = np.asarray(local_xy, dtype=float)
    return box.centre_mm[:2] + np.stack([pts[:, 0] * c - pts[:, 1] * s, pts[:, 0] * s + pts[:, 1] * c], axis=1)


def test_plan_distance_is_zero_inside_and_euclidean_outside(box: ClutterBox) -> None:
    pts = _local_to_mat(box, [[0.0, 0.0], [99.0, 49.0], [130.0, 0.0], [0.0, -80.0], [130.0, 90.0]])
    np.testing.assert_allclose(box.plan_distance_mm(pts), [0.0, 0.0, 30.0, 30.0, 50.0], atol=1e-9)


def test_clearance_zone_has_rounded_corners(box: ClutterBox) -> None:
    """50 mm out along both axes of a corner is 70.7 mm away: the round nose reaches it, although it
    lies inside the footprint grown by a 60 mm square."""
    corner_ish = _local_to_mat(box, [[100.0 + 50.0, 50.0 + 50.0]])
    assert box.plan_distance_mm(corner_ish)[0] == pytest.approx(np.hypot(50.0, 50.0))
    assert box.plan_distance_mm(corner_ish)[0] > GUN_CLEARANCE_MM
