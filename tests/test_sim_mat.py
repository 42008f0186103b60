"""The simulated mat: skewed bars cut to the slab, site clutter, and the clutter geometry of the
gun-clearance rule that decides which crossings count."""

from __future__ import annotations

import numpy as np
import pytest

from mocks.mat import GUN_CLEARANCE_MM, ClutterBox, Layer, MatSpec, build_mat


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


def test_skewed_bars_cross_at_the_skew_and_are_cut_to_the_slab() -> None:
    spec = MatSpec(length_x_mm=1200, width_y_mm=800, skew_deg=25.0, clutter_count=0, angle_jitter_deg=0.0,
                   position_jitter_mm=0.0, seed=2)
    mat = build_mat(spec)
    lower = [b for b in mat.bars if b.layer == Layer.TOP_LOWER]
    upper = [b for b in mat.bars if b.layer == Layer.TOP_UPPER]
    for bar in lower:
        angle = np.degrees(np.arccos(abs(bar.direction @ upper[0].direction)))
        assert angle == pytest.approx(90.0 - 25.0, abs=1e-6)
        for end in (bar.start_mm, bar.end_mm):
            assert -spec.overhang_mm - 1e-6 <= end[0] <= spec.length_x_mm + spec.overhang_mm + 1e-6
            assert -spec.overhang_mm - 1e-6 <= end[1] <= spec.width_y_mm + spec.overhang_mm + 1e-6
    # Spaced square to themselves, and the slab's corners are covered too.
    normal = np.array([lower[0].direction[1], -lower[0].direction[0]])
    offsets = sorted(float(b.start_mm[:2] @ normal) for b in lower)
    assert np.allclose(np.diff(offsets), spec.lower_spacing_mm, atol=1e-6)
    xs = [c.tie_point_mm[0] for c in mat.crossings]
    assert min(xs) < 0.15 * spec.length_x_mm and max(xs) > 0.85 * spec.length_x_mm


def test_site_clutter_spans_its_heights() -> None:
    spec = MatSpec(clutter_count=200, clutter_height_mm=(3.0, 400.0), seed=4)
    heights = np.array([box.size_mm[2] for box in build_mat(spec).clutter])
    assert heights.min() >= 3.0 and heights.max() <= 400.0
    assert np.mean(heights < 30.0) > 0.3 and np.mean(heights > 100.0) > 0.15


def test_a_mat_spec_out_of_range_is_refused() -> None:
    with pytest.raises(ValueError, match="skew_deg"):
        MatSpec(skew_deg=60.0)
    with pytest.raises(ValueError, match="clutter_height_mm"):
        MatSpec(clutter_height_mm=(10.0, 5.0))
