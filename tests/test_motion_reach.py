"""The reach shell about the shoulder."""

from __future__ import annotations

import pytest

from motion.poses import tool_down_pose
from motion.reach import ReachSphere


def test_inside_between_the_two_spheres_only() -> None:
    reach = ReachSphere((0.0, 0.0, 100.0), reach_mm=1000.0, min_reach_mm=200.0)
    assert reach.contains(tool_down_pose([600.0, 0.0, 100.0]))
    assert not reach.contains(tool_down_pose([1000.5, 0.0, 100.0]))
    assert not reach.contains(tool_down_pose([100.0, 0.0, 100.0]))
    assert reach.distance_mm(tool_down_pose([300.0, 400.0, 100.0])) == pytest.approx(500.0)


def test_an_empty_shell_is_refused() -> None:
    with pytest.raises(ValueError, match="min_reach_mm < reach_mm"):
        ReachSphere(reach_mm=100.0, min_reach_mm=100.0)
