"""Base placements: the fewest that reach the whole mat, each overlapping the earlier ones."""

from __future__ import annotations

import numpy as np
import pytest

from motion.placements import (
    PlacementError,
    around_candidates,
    mat_samples,
    over_candidates,
    plan_placements,
    rail_candidates,
)
from motion.poses import inverse, transform_points


def annulus(inner_mm: float = 300.0, outer_mm: float = 1150.0, behind: bool = False):
    """A reach like a UR10e's at mat height: a ring about the base (its back half too, if ``behind``)."""
    def reach(points_base: np.ndarray) -> np.ndarray:
        r = np.hypot(points_base[:, 0], points_base[:, 1])
        return (r >= inner_mm) & (r <= outer_mm) & (behind | (points_base[:, 0] > -100.0))
    return reach


OUTLINE_3X2 = np.array([[0.0, 0.0], [3000.0, 0.0], [3000.0, 2000.0], [0.0, 2000.0]])


def test_a_mat_within_reach_needs_one_placement() -> None:
    outline = np.array([[0.0, 0.0], [1200.0, 0.0], [1200.0, 800.0], [0.0, 800.0]])
    samples = mat_samples(outline, -330.0)
    candidates = around_candidates(outline, standoff_mm=250.0, base_z_mm=0.0)
    (only,) = plan_placements(samples, candidates, annulus(inner_mm=150.0, outer_mm=1400.0))
    assert only.covers_fraction == pytest.approx(1.0)


def test_a_mat_too_wide_for_its_sides_is_refused_from_the_sides_and_covered_from_above() -> None:
    samples = mat_samples(OUTLINE_3X2, -330.0)
    around = around_candidates(OUTLINE_3X2, standoff_mm=250.0, base_z_mm=0.0)
    with pytest.raises(PlacementError, match=r"out of every placement's reach, e.g. around \(\d+, 9\d\d\)"):
        plan_placements(samples, around, annulus())  # the middle, 1.25 m from either long side
    candidates = around + over_candidates(OUTLINE_3X2, base_z_mm=0.0)
    reach = annulus(behind=True)  # set over the mat, the arm reaches all round
    plan = plan_placements(samples, candidates, reach, min_overlap_fraction=0.15)
    reached = np.zeros(len(samples), dtype=bool)
    for k, placement in enumerate(plan):
        mine = reach(transform_points(inverse(placement.T_mat_base), samples))
        if k:
            assert (mine & reached).sum() / mine.sum() >= 0.15  # re-localisable on what is mapped
        reached |= mine
    assert reached.all()
    assert 2 <= len(plan) <= 4  # 6 m² with a reach of about 4 m² each, and the overlap


def test_a_rail_along_the_mat_carries_the_base_and_a_short_rail_is_refused() -> None:
    outline = np.array([[0.0, 0.0], [3000.0, 0.0], [3000.0, 900.0], [0.0, 900.0]])
    samples = mat_samples(outline, -330.0)
    rail = rail_candidates([0.0, 1150.0, 0.0], [3000.0, 1150.0, 0.0], yaw_rad=-np.pi / 2)
    plan = plan_placements(samples, rail, annulus())
    xs = sorted(float(p.T_mat_base[0, 3]) for p in plan)
    assert len(plan) >= 2 and xs[0] < 1000.0 and xs[-1] > 2000.0
    short = rail_candidates([0.0, 1150.0, 0.0], [1000.0, 1150.0, 0.0], yaw_rad=-np.pi / 2)
    with pytest.raises(PlacementError, match="out of every placement's reach"):
        plan_placements(samples, short, annulus())


def test_placements_that_cannot_overlap_are_refused() -> None:
    outline = np.array([[0.0, 0.0], [3000.0, 0.0], [3000.0, 900.0], [0.0, 900.0]])
    samples = mat_samples(outline, -330.0)
    far_apart = rail_candidates([500.0, 1150.0, 0.0], [2500.0, 1150.0, 0.0], yaw_rad=-np.pi / 2, step_mm=2000.0)
    with pytest.raises(PlacementError, match="out of every placement's reach|overlap"):
        plan_placements(samples, far_apart, annulus(outer_mm=1300.0), min_overlap_fraction=0.3)
