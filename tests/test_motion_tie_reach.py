"""Reach per tie with the UR10e's kinematics: the whole cycle, either yaw; not the reach sphere."""

from __future__ import annotations

import numpy as np

from calibration.transforms import make_transform
from motion.poses import tool_down_pose
from motion.reach import ReachSphere
from motion.tie_reach import TieReach

GUN = np.eye(4)
GUN[2, 3] = 260.0  # the gun's tip 260 mm down the tool axis


def test_ties_in_front_of_the_base_at_mat_height_are_reached() -> None:
    reach = TieReach(GUN)
    assert reach.reaches([700.0, 0.0, -332.0], 0.0)
    assert reach.reaches_all([[600.0, -300.0, -332.0], [900.0, 400.0, -332.0]], [0.3, 1.2]).all()


def test_beyond_the_arms_reach_or_over_its_own_base_is_refused() -> None:
    reach = TieReach(GUN)
    assert not reach.reaches([1500.0, 0.0, -332.0], 0.0)  # beyond 1.3 m
    assert not reach.reaches([0.0, 0.0, -332.0], 0.0)  # straight under the base


def test_the_sphere_is_not_the_arm_it_accepts_poses_the_arm_cannot_take_and_refuses_some_it_can() -> None:
    """Close to the base at mat height, and high above the shoulder, the flange is inside the 1.3 m sphere
    but the tool-down pose needs more than the joints allow; far out at mat height the arm reaches 1.3 m
    horizontally, beyond the sphere's edge."""
    sphere = ReachSphere((0.0, 0.0, 181.0), 1300.0)
    reach = TieReach(GUN, heights_mm=())
    for tie in ([150.0, 0.0, -332.0], [600.0, 0.0, 900.0]):
        assert sphere.contains(tool_down_pose(np.add(tie, [0.0, 0.0, 260.0]))) and not reach.reaches(tie, 0.0)
    far = [1290.0, 0.0, -332.0]
    assert not sphere.contains(tool_down_pose(np.add(far, [0.0, 0.0, 260.0]))) and reach.reaches(far, 0.0)


def test_a_tie_point_too_near_the_envelopes_side_for_the_camera_beside_the_gun_is_out_of_reach() -> None:
    reach = TieReach(make_transform(np.eye(3), [0.0, 0.0, 260.0]), box_xy_mm=((150.0, -800.0), (1250.0, 800.0)),
                     carried_reach_mm=100.0)
    assert reach.reaches([700.0, 650.0, -330.0], 0.0)
    assert not reach.reaches([700.0, 750.0, -330.0], 0.0)  # the camera, 95 mm beside the gun, may stand outside
    assert reach.inside_box([[700.0, 650.0], [700.0, 750.0]]).tolist() == [True, False]
