"""drivers.ur_units: mm + rotation matrices <-> metres + rotation vectors, the UR boundary."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from calibration.transforms import make_transform, rot_x, rot_z
from drivers.ur_units import m_to_mm, mm_to_m, pose_from_ur, pose_to_ur
from motion.poses import tool_down_pose

coords = st.floats(-2000.0, 2000.0, allow_nan=False)
quaternions = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 0.1)


def test_known_pose_converts_to_metres_and_rotvec() -> None:
    T = make_transform(rot_z(math.pi / 2), [100.0, -250.0, 400.0])
    assert pose_to_ur(T) == pytest.approx([0.1, -0.25, 0.4, 0.0, 0.0, math.pi / 2], abs=1e-12)


def test_tool_down_pose_is_a_half_turn_about_x() -> None:
    pose = pose_to_ur(tool_down_pose([600.0, 0.0, 300.0]))
    assert pose[:3] == pytest.approx([0.6, 0.0, 0.3])
    assert np.linalg.norm(pose[3:]) == pytest.approx(math.pi)
    assert abs(pose[3]) == pytest.approx(math.pi)


@settings(max_examples=200, deadline=None)
@given(x=coords, y=coords, z=coords, q=quaternions)
def test_round_trip_mm_to_ur_and_back(x: float, y: float, z: float, q: list[float]) -> None:
    T = make_transform(Rotation.from_quat(q).as_matrix(), [x, y, z])
    back = pose_from_ur(pose_to_ur(T))
    np.testing.assert_allclose(back, T, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(p=st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=3, max_size=3),
       r=st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3))
def test_round_trip_ur_to_mm_and_back(p: list[float], r: list[float]) -> None:
    if np.linalg.norm(r) >= math.pi - 1e-6:
        r = list(np.asarray(r) * (3.0 / np.linalg.norm(r)))  # keep the angle below pi: rotvecs are unique there
    back = pose_to_ur(pose_from_ur([*p, *r]))
    assert back == pytest.approx([*p, *r], abs=1e-9)


def test_pose_from_ur_builds_the_matching_rotation() -> None:
    T = pose_from_ur([0.0, 0.0, 0.0, math.pi / 2, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, :3], rot_x(math.pi / 2), atol=1e-12)


def test_scalar_conversions() -> None:
    assert mm_to_m(250.0) == pytest.approx(0.25)
    assert m_to_mm(1.2) == pytest.approx(1200.0)


@pytest.mark.parametrize("bad", [np.eye(3), np.full((4, 4), np.nan), np.diag([1.0, 1.0, -1.0, 1.0]),
                                 np.diag([2.0, 1.0, 1.0, 1.0])])
def test_pose_to_ur_rejects_non_rigid_input(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        pose_to_ur(bad)


@pytest.mark.parametrize("bad", [[0.0] * 5, [0.0, 0.0, 0.0, 0.0, 0.0, math.inf]])
def test_pose_from_ur_rejects_malformed_poses(bad: list[float]) -> None:
    with pytest.raises(ValueError, match="six finite"):
        pose_from_ur(bad)
