"""The motion of a tie: vertical descent on the tool axis, yaw, safe blends, envelope, time estimate."""

from __future__ import annotations

import numpy as np
import pytest

from motion.envelope import SafetyEnvelope
from motion.move_cost import MoveProfile, move_time_s
from motion.path_time import estimate_path_time
from motion.poses import tool_down_pose
from motion.tie_motion import (
    TieMotionParams,
    Waypoint,
    nearest_yaw,
    plan_tie_path,
    split_at_ties,
    yaw_of,
)

MAT_TOP = -332.0
PARAMS = TieMotionParams()


def grid_ties(n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    xy = np.column_stack([np.arange(n) * 130.0 + 400.0, (np.arange(n) % 2) * 160.0 - 200.0])
    pts = np.column_stack([xy, MAT_TOP + rng.normal(0.0, 2.0, n)])
    yaws = np.radians(91.5) + rng.normal(0.0, 0.01, n)
    return pts, yaws


def start_pose() -> np.ndarray:
    return tool_down_pose([300.0, 0.0, MAT_TOP + 250.0], 0.0)


def path() -> tuple[Waypoint, ...]:
    pts, yaws = grid_ties()
    return plan_tie_path(pts, yaws, start_pose(), PARAMS)


def test_structure_per_tie() -> None:
    wps = path()
    assert [w.purpose for w in wps] == ["travel", "approach", "descend", "tie", "retract"] * 6


def test_descent_and_retract_are_straight_along_the_tool_axis() -> None:
    wps = path()
    pts, _ = grid_ties()
    for k, w in enumerate(wps):
        if w.purpose not in ("descend", "retract"):
            continue
        prev = wps[k - 1].T_base_tcp if w.purpose == "descend" else wps[k - 2].T_base_tcp
        step = w.position_mm - prev[:3, 3]
        tool_z = w.T_base_tcp[:3, 2]
        assert np.allclose(tool_z, [0.0, 0.0, -1.0])
        # Parallel to the tool axis, and no turn of the gun during it.
        assert np.linalg.norm(np.cross(step, tool_z)) < 1e-9
        assert np.allclose(w.T_base_tcp[:3, :3], prev[:3, :3])
    ties = [w for w in wps if w.purpose == "tie"]
    assert np.allclose([w.position_mm for w in ties], pts)
    descents = [w for w in wps if w.purpose == "descend"]
    assert all(w.speed_mm_s == PARAMS.descent_speed_mm_s for w in descents)
    approaches = [w for w in wps if w.purpose == "approach"]
    assert np.allclose([w.position_mm - t.position_mm for w, t in zip(approaches, ties, strict=True)],
                       [0.0, 0.0, PARAMS.approach_height_mm])


def test_yaw_applied_modulo_pi_without_wrist_spins() -> None:
    wps = path()
    _, yaws = grid_ties()
    tie_yaws = [yaw_of(w.T_base_tcp) for w in wps if w.purpose == "tie"]
    for got, bar in zip(tie_yaws, yaws, strict=True):
        diff = (got - bar) % np.pi
        assert min(diff, np.pi - diff) < 1e-9  # aligned with the bar, either way round
    # From a start yaw of 0, the bar at ~91.5 deg is reached as ~-88.5 deg: a turn of < 90 deg.
    assert abs(tie_yaws[0]) < np.pi / 2
    assert np.all(np.abs(np.diff(tie_yaws)) < np.pi / 2)


def test_nearest_yaw_picks_the_nearer_half_turn_and_never_winds_up() -> None:
    assert nearest_yaw(np.radians(-85.0), np.radians(80.0)) == pytest.approx(np.radians(95.0))
    assert nearest_yaw(0.1, 3.0) == pytest.approx(0.1 + np.pi)
    # At the window's edge it turns back rather than wind on.
    assert nearest_yaw(0.1, 3.0, window_rad=np.pi) == pytest.approx(0.1)
    yaw, turns = 0.0, []
    for k in range(60):  # a bar direction creeping round and round
        new = nearest_yaw(np.radians(50.0 * k), yaw)
        turns.append(abs(new - yaw))
        yaw = new
        assert -1.5 * np.pi < yaw <= 1.5 * np.pi
    assert np.median(turns) <= np.pi / 2 + 1e-9
    with pytest.raises(ValueError, match="window_rad"):
        nearest_yaw(0.0, 0.0, window_rad=1.0)


def test_blends_only_in_free_space_above_the_approach_height() -> None:
    wps = path()
    pts, _ = grid_ties()
    tie_index = -1
    for w in wps:
        if w.purpose == "travel":
            tie_index += 1
        if w.purpose in ("approach", "descend", "tie"):
            assert w.blend_mm == 0.0
        if w.blend_mm > 0:
            assert w.purpose in ("travel", "retract")
            # The blend starts at most blend_mm before the waypoint: still above the approach height.
            lowest = w.position_mm[2] - w.blend_mm
            assert lowest >= pts[tie_index, 2] + PARAMS.approach_height_mm - 1e-9
    assert wps[-1].blend_mm == 0.0  # the path ends at rest
    assert any(w.blend_mm > 0 for w in wps)


def test_blends_never_exceed_half_a_neighbouring_segment() -> None:
    pts = np.array([[0.0, 0.0, MAT_TOP], [30.0, 0.0, MAT_TOP]])  # ties 30 mm apart
    wps = plan_tie_path(pts, [0.0, 0.0], start_pose(), TieMotionParams(blend_mm=50.0))
    positions = [start_pose()[:3, 3], *(w.position_mm for w in wps)]
    for k, w in enumerate(wps):
        if w.blend_mm > 0:
            before = np.linalg.norm(positions[k + 1] - positions[k])
            after = np.linalg.norm(positions[k + 2] - positions[k + 1])
            assert w.blend_mm <= min(before, after) / 2 + 1e-9


def test_whole_path_passes_the_envelope() -> None:
    env = SafetyEnvelope((-200.0, -800.0, MAT_TOP - 30.0), (1500.0, 800.0, 400.0), MAT_TOP, -10.0,
                         tool_points_tcp_mm=((0.0, 0.0, -260.0), (40.0, 0.0, -50.0)))
    env.check_path(path(), start_pose())


def test_start_below_travel_height_rises_first() -> None:
    pts, yaws = grid_ties(2)
    low = tool_down_pose([300.0, 0.0, MAT_TOP + 20.0], 0.0)
    wps = plan_tie_path(pts, yaws, low, PARAMS)
    assert wps[0].purpose == "retract"
    assert np.allclose(wps[0].position_mm[:2], low[:2, 3])
    assert wps[0].position_mm[2] == pytest.approx(pts[0, 2] + PARAMS.travel_height_mm)


def test_split_at_ties_gives_the_motions_between_firings() -> None:
    chunks = split_at_ties(path())
    assert len(chunks) == 7
    assert all(w.purpose != "tie" for c in chunks for w in c)
    assert [w.purpose for w in chunks[0]] == ["travel", "approach", "descend"]
    assert [w.purpose for w in chunks[-1]] == ["retract"]


def test_time_estimate_blending_shaves_time_and_counts_ties() -> None:
    wps = path()
    start = start_pose()[:3, 3]
    blended = estimate_path_time(wps, start, tie_dwell_s=0.8)
    stops = estimate_path_time(wps, start, blended=False, tie_dwell_s=0.8)
    assert blended.ties == stops.ties == 6
    assert blended.tie_s == pytest.approx(4.8)
    assert blended.motion_s < stops.motion_s
    assert blended.per_tie_s == pytest.approx(blended.total_s / 6)
    # The no-blend estimate is exactly the sum of rest-to-rest trapezoids.
    positions = [start, *(w.position_mm for w in wps)]
    expected = sum(float(move_time_s(np.linalg.norm(b - a), MoveProfile(w.speed_mm_s, w.accel_mm_s2)))
                   for a, b, w in zip(positions, positions[1:], wps, strict=False))
    assert stops.motion_s == pytest.approx(expected)


def test_time_estimate_of_a_straight_blended_run_is_one_long_move() -> None:
    line = [Waypoint(tool_down_pose([x, 0.0, 0.0]), 250.0, 1200.0, 20.0 if x < 600 else 0.0, "travel")
            for x in (200.0, 400.0, 600.0)]
    est = estimate_path_time(line, np.zeros(3))
    assert est.motion_s == pytest.approx(float(move_time_s(600.0, MoveProfile())))
    assert np.isnan(est.per_tie_s)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"approach_height_mm": 0.0}, "approach_height_mm must be positive"),
        ({"travel_height_mm": 40.0}, "travel_height_mm .* at least approach_height_mm"),
        ({"descent_speed_mm_s": -5.0}, "descent_speed_mm_s must be positive"),
        ({"blend_mm": float("nan")}, "blend_mm must be finite"),
        ({"blend_mm": -1.0}, "must not be negative"),
        ({"yaw_window_rad": 1.0}, "yaw_window_rad must be at least"),
    ],
)
def test_params_are_validated(kw: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TieMotionParams(**kw)


def test_bad_inputs_to_the_planner() -> None:
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        plan_tie_path(np.zeros((3, 2)), np.zeros(3), start_pose())
    with pytest.raises(ValueError, match="one yaw per tie point"):
        plan_tie_path(np.zeros((3, 3)), np.zeros(2), start_pose())
    assert plan_tie_path(np.zeros((0, 3)), np.zeros(0), start_pose()) == ()


def test_a_hop_lifts_off_the_bar_passes_over_what_stands_between_and_comes_down() -> None:
    from motion.tie_motion import plan_hop

    start = tool_down_pose([0.0, 0.0, -332.0])
    target = np.array([145.0, 0.0, -332.0])
    low = plan_hop(start, target, 0.0, highest_between_mm=-332.0, end_above_mm=5.0)  # only the bars between
    assert [w.purpose for w in low] == ["retract", "travel", "approach"]
    assert low[0].T_base_tcp[2, 3] == pytest.approx(-332.0 + 15.0)  # the jaws' lift is above 10 mm over the bars
    raised = plan_hop(start, target, 0.0, highest_between_mm=-326.0, end_above_mm=5.0)  # a 6 mm wire coil
    assert raised[0].T_base_tcp[2, 3] == pytest.approx(-326.0 + 10.0)  # 10 mm over it
    dip = plan_hop(start, target, 0.0, highest_between_mm=-360.0, end_above_mm=5.0)  # the ties stand highest
    assert dip[0].T_base_tcp[2, 3] == pytest.approx(-332.0 + 15.0)  # the jaws' lift decides
    assert np.allclose(low[-1].position_mm, target + [0.0, 0.0, 5.0])
    boxed = plan_hop(start, target, 0.0, highest_between_mm=-262.0, end_above_mm=5.0)  # a box 70 mm up
    assert boxed[1].T_base_tcp[2, 3] == pytest.approx(-262.0 + 10.0)
    for path in (low, dip, boxed):  # every blend fits inside half of each segment it joins
        points = [start[:3, 3], *(w.position_mm for w in path)]
        for k, w in enumerate(path[:-1]):
            halves = 0.5 * min(np.linalg.norm(points[k + 1] - points[k]), np.linalg.norm(points[k + 2] - points[k + 1]))
            assert w.blend_mm <= halves
    with pytest.raises(ValueError, match="above the travel height"):
        plan_hop(start, target, 0.0, highest_between_mm=-150.0, end_above_mm=5.0)  # 180 mm of clutter
    with pytest.raises(ValueError):
        plan_hop(start, target, 0.0, highest_between_mm=float("inf"), end_above_mm=5.0)  # unseen ground
    no_touch = plan_hop(start, target, 0.0, highest_between_mm=-332.0, end_above_mm=0.0)
    assert no_touch[-1].purpose == "descend" and no_touch[-1].speed_mm_s == TieMotionParams().descent_speed_mm_s
