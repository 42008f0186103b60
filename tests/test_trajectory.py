"""The trajectory model (mocks/trajectory.py) against closed forms and against its own limits."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibration.transforms import rotation_angle_deg
from mocks.trajectory import (
    OverlappingBlendsError,
    ToolLimits,
    Trajectory,
    duration_s,
    fitted_blends,
    plan_trajectory,
)
from motion.move_cost import MoveProfile, move_time_s
from motion.poses import tool_down_pose
from motion.tie_motion import TieMotionParams, plan_tie_path, split_at_ties
from motion.waypoint import Waypoint

START = tool_down_pose([600.0, 0.0, 300.0])
V, A = 250.0, 1200.0


def _wp(p: list[float], v: float = V, a: float = A, r: float = 0.0, yaw: float = 0.0) -> Waypoint:
    return Waypoint(tool_down_pose(p, yaw), v, a, r)


def _corner(r: float, v: float = V, a: float = A) -> list[Waypoint]:
    """100 mm along x, a 90 degree turn, 100 mm along y."""
    return [_wp([700.0, 0.0, 300.0], v, a, r), _wp([700.0, 100.0, 300.0], v, a)]


def _samples(traj: Trajectory, dt: float = 5e-4) -> tuple[np.ndarray, np.ndarray]:
    times = np.arange(0.0, traj.duration_s + dt, dt)
    return times, np.array([traj.position_at(float(t)) for t in times])


@pytest.mark.parametrize("d", [1.0, 10.0, 52.08, 100.0, 400.0])
def test_a_single_segment_is_the_trapezoid(d: float) -> None:
    traj = plan_trajectory(START, [_wp([600.0 + d, 0.0, 300.0])])
    expected = d / V + V / A if d >= V * V / A else 2.0 * math.sqrt(d / A)
    assert traj.duration_s == pytest.approx(expected, rel=1e-9)
    assert traj.duration_s == pytest.approx(float(move_time_s(d, MoveProfile(V, A))), rel=1e-9)


def test_a_blended_corner_is_slower_than_the_straight_line_and_faster_than_stopping() -> None:
    straight = plan_trajectory(START, [_wp([800.0, 0.0, 300.0])]).duration_s  # the same 200 mm
    stopping = plan_trajectory(START, _corner(0.0)).duration_s
    blended = plan_trajectory(START, _corner(20.0)).duration_s
    assert stopping == pytest.approx(2 * (100 / V + V / A))
    assert straight < blended < stopping
    # The corner's speed is capped by its curvature: sqrt(a r / sin 45°) = 184 mm/s at r = 20 mm.
    traj = plan_trajectory(START, _corner(20.0))
    times = np.linspace(0.0, traj.duration_s, 4001)
    near_corner = [traj.speed_at(float(t)) for t in times
                   if np.linalg.norm(traj.position_at(float(t)) - [700.0, 0.0, 300.0]) < 20.0]
    assert max(near_corner) == pytest.approx(math.sqrt(A * 20.0 / math.sin(math.pi / 4)), rel=1e-3)


def test_the_blend_radius_changes_the_time() -> None:
    times = [plan_trajectory(START, _corner(r)).duration_s for r in (0.0, 5.0, 10.0, 20.0, 30.0)]
    assert all(a > b for a, b in itertools.pairwise(times))
    # Once the corner no longer caps the speed, the parabolic blend takes exactly the time of the two
    # legs it replaces at that speed: the straight line's time, never less.
    straight = plan_trajectory(START, [_wp([800.0, 0.0, 300.0])]).duration_s
    assert plan_trajectory(START, _corner(45.0)).duration_s == pytest.approx(straight, rel=1e-9)


def test_a_tie_path_is_faster_with_a_larger_blend() -> None:
    start = tool_down_pose([600.0, 0.0, 100.0])
    tie_points = np.array([[745.0, 0.0, 0.0], [745.0, 150.0, 0.0]])
    chunk = {}
    for blend in (20.0, 40.0):
        path = plan_tie_path(tie_points, [0.0, 0.3], start, TieMotionParams(blend_mm=blend))
        chunks = split_at_ties(path)
        chunk[blend] = duration_s(chunks[0][-1].T_base_tcp, chunks[1])
    assert chunk[40.0] < chunk[20.0]


def test_an_overlapping_blend_is_refused_as_the_controller_does() -> None:
    # 100 mm then 30 mm: at most 15 mm of blend at the corner.
    waypoints = [_wp([700.0, 0.0, 300.0], r=15.5), _wp([700.0, 30.0, 300.0])]
    with pytest.raises(OverlappingBlendsError, match="waypoint 0") as info:
        plan_trajectory(START, waypoints)
    assert info.value.index == 0 and info.value.after_mm == pytest.approx(30.0)
    assert fitted_blends(START, waypoints, blend_tolerance_mm=1.0) == [15.0, 0.0]  # clamped within tolerance
    # The last waypoint's blend is ignored: the path ends at rest.
    assert fitted_blends(START, [_wp([700.0, 0.0, 300.0], r=500.0)]) == [0.0]


def _tie_path() -> tuple[np.ndarray, list[Waypoint]]:
    start = tool_down_pose([600.0, 0.0, 100.0])
    path = plan_tie_path(np.array([[745.0, 0.0, 0.0], [745.0, 150.0, 0.0], [900.0, 150.0, 0.0]]),
                         [0.0, 0.8, 1.6], start, TieMotionParams(blend_mm=30.0))
    chunks = split_at_ties(path)
    waypoints = [*chunks[1], *chunks[2]]
    return chunks[0][-1].T_base_tcp, waypoints


@pytest.mark.parametrize("limits", [ToolLimits(100.0, 1000.0), ToolLimits(1.0, 2.0)], ids=["linear", "angular"])
def test_speed_acceleration_and_rotation_stay_within_the_limits(limits: ToolLimits) -> None:
    """With generous angular limits the linear ones bind (and are met); with the sim arm's, the yaw
    changes between ties bind (and are met)."""
    T0, waypoints = _tie_path()
    traj = plan_trajectory(T0, waypoints, limits)
    dt = 5e-4
    times, pos = _samples(traj, dt)
    vel = np.diff(pos, axis=0) / dt
    acc = np.linalg.norm(np.diff(vel, axis=0) / dt, axis=1)
    top_speed, top_accel = max(w.speed_mm_s for w in waypoints), max(w.accel_mm_s2 for w in waypoints)
    assert np.max(np.linalg.norm(vel, axis=1)) <= top_speed * 1.001
    # Finite differences smear the steps of a trapezoid, never raise them.
    assert np.max(acc) <= top_accel * 1.01
    rotations = [traj.pose_at(float(t))[:3, :3] for t in times]
    omega = np.array([Rotation.from_matrix(a.T @ b).as_rotvec() / dt
                      for a, b in itertools.pairwise(rotations)])
    alpha = np.linalg.norm(np.diff(omega, axis=0) / dt, axis=1)
    assert np.max(np.linalg.norm(omega, axis=1)) <= limits.angular_speed_rad_s * 1.001
    assert np.max(alpha) <= limits.angular_accel_rad_s2 * 1.01
    if limits.angular_speed_rad_s < 10:  # the binding limit is reached: the model is not merely slow
        assert np.max(alpha) > limits.angular_accel_rad_s2 * 0.95
    else:
        assert np.max(acc) > top_accel * 0.95
    # Positions are continuous (no jumps between pieces) and the end is the last waypoint, exactly.
    assert np.max(np.linalg.norm(np.diff(pos, axis=0), axis=1)) <= top_speed * dt * 1.01
    np.testing.assert_allclose(traj.pose_at(traj.duration_s), waypoints[-1].T_base_tcp, atol=1e-9)


def test_a_corner_the_curvature_limits_uses_the_acceleration_budget_and_no_more() -> None:
    traj = plan_trajectory(START, _corner(20.0))
    dt = 2e-4
    _, pos = _samples(traj, dt)
    acc = np.linalg.norm(np.diff(pos, n=2, axis=0) / dt**2, axis=1)
    assert A * 0.99 <= np.max(acc) <= A * 1.01


def test_exact_stops_are_reached_at_rest_and_blended_waypoints_passed_within_their_radius() -> None:
    T0, waypoints = _tie_path()
    traj = plan_trajectory(T0, waypoints)
    times, pos = _samples(traj, 1e-3)
    for w in waypoints:
        closest = float(np.min(np.linalg.norm(pos - w.position_mm, axis=1)))
        if w.blend_mm == 0.0:
            k = int(np.argmin(np.linalg.norm(pos - w.position_mm, axis=1)))
            assert closest < 0.01
            assert traj.speed_at(float(times[k])) < 5.0  # at rest there (within a sample's ramp)
        else:
            assert 0.0 < closest <= w.blend_mm
    # The orientation follows too: at an exact stop the tool has the waypoint's yaw.
    stop = next(w for w in waypoints if w.purpose == "descend")
    k = int(np.argmin(np.linalg.norm(pos - stop.position_mm, axis=1)))
    assert rotation_angle_deg(traj.pose_at(float(times[k]))[:3, :3], stop.T_base_tcp[:3, :3]) < 0.05


def test_a_pure_rotation_runs_on_the_angular_limits() -> None:
    limits = ToolLimits(angular_speed_rad_s=1.0, angular_accel_rad_s2=2.0)
    traj = plan_trajectory(START, [_wp([600.0, 0.0, 300.0], yaw=1.5)], limits)
    assert traj.duration_s == pytest.approx(1.5 / 1.0 + 1.0 / 2.0)
    np.testing.assert_allclose(traj.pose_at(traj.duration_s / 2)[:3, 3], START[:3, 3])
    half = traj.pose_at(traj.duration_s / 2)
    assert rotation_angle_deg(half[:3, :3], START[:3, :3]) == pytest.approx(np.degrees(0.75), abs=1e-6)


def test_a_rotating_segment_is_slowed_by_the_tool_s_angular_speed() -> None:
    # 50 mm with a 1 rad yaw at 250 mm/s would turn the tool at 5 rad/s; the limit is 1 rad/s.
    limits = ToolLimits(angular_speed_rad_s=1.0, angular_accel_rad_s2=100.0)
    traj = plan_trajectory(START, [_wp([650.0, 0.0, 300.0], a=100000.0, yaw=1.0)], limits)
    assert traj.duration_s == pytest.approx(1.0, rel=0.05)
    assert max(traj.speed_at(float(t)) for t in np.linspace(0, traj.duration_s, 501)) == pytest.approx(50.0, rel=1e-6)


def test_a_stop_decelerates_along_the_path_and_stops_in_the_closed_form_distance() -> None:
    traj = plan_trajectory(START, [_wp([900.0, 0.0, 300.0], v=200.0, a=1000.0)])
    stop = traj.stopped(0.5, 1000.0)  # cruising at 200 mm/s from x = 680: 0.2 s and 20 mm more
    assert stop.duration_s == pytest.approx(0.2)
    np.testing.assert_allclose(stop.pose_at(0.0), traj.pose_at(0.5), atol=1e-9)
    np.testing.assert_allclose(stop.pose_at(stop.duration_s)[:3, 3], [700.0, 0.0, 300.0], atol=1e-6)
    assert stop.speed_at(0.1) == pytest.approx(100.0)


def test_a_stop_never_runs_past_the_next_exact_stop_nor_into_a_corner_too_fast() -> None:
    waypoints = _corner(20.0)
    traj = plan_trajectory(START, waypoints)
    # Gently (100 mm/s²) from full speed, 60 mm before the corner: it must brake for the corner's cap.
    t = next(float(t) for t in np.linspace(0, traj.duration_s, 20001) if traj.position_at(float(t))[0] >= 620.0)
    stop = traj.stopped(t, 100.0)
    times, pos = _samples(stop, 1e-3)
    on_corner = [stop.speed_at(float(s)) for s, p in zip(times, pos, strict=True)
                 if np.linalg.norm(p - [700.0, 0.0, 300.0]) < 20.0]
    cap = math.sqrt(A * 20.0 / math.sin(math.pi / 4))
    assert not on_corner or max(on_corner) <= cap * 1.001
    end = stop.pose_at(stop.duration_s)[:3, 3]
    assert end[1] <= 100.0 + 1e-6 and stop.speed_at(stop.duration_s) == 0.0
    # Every point of the stop lies on the planned path.
    _, planned = _samples(traj, 2e-4)
    assert max(float(np.min(np.linalg.norm(planned - p, axis=1))) for p in pos[::10]) < 0.1


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="speed and acceleration"):
        plan_trajectory(START, [_wp([700.0, 0.0, 300.0], v=0.0)])
    with pytest.raises(ValueError, match="blend radius"):
        plan_trajectory(START, [_wp([700.0, 0.0, 300.0], r=-1.0)])
    assert plan_trajectory(START, []).duration_s == 0.0
