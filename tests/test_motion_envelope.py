"""The safety envelope catches every limit, for targets, segments, and carried tool points."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.transforms import make_transform, rot_y
from motion.envelope import EnvelopeViolation, SafetyEnvelope
from motion.poses import tool_down_pose
from motion.tie_motion import TieMotionParams, plan_tie_path

MAT_TOP = -300.0


def envelope(**kw: object) -> SafetyEnvelope:
    args: dict[str, object] = dict(box_min_mm=(-1000.0, -800.0, -400.0), box_max_mm=(1200.0, 900.0, 500.0),
                                   mat_top_z_mm=MAT_TOP, min_height_above_mat_mm=-5.0)
    args.update(kw)
    return SafetyEnvelope(**args)  # type: ignore[arg-type]


def test_inside_passes() -> None:
    env = envelope()
    env.check_pose(tool_down_pose([100.0, 50.0, MAT_TOP + 60.0], 0.3), "tie 3 approach")
    env.check_segment(tool_down_pose([0.0, 0.0, 0.0]), tool_down_pose([800.0, 600.0, MAT_TOP]), "travel")


@pytest.mark.parametrize(
    ("position", "limit", "amount"),
    [
        ((-1010.0, 0.0, 0.0), "box's x min -1000.0", 10.0),
        ((1203.5, 0.0, 0.0), "box's x max 1200.0", 3.5),
        ((0.0, -850.0, 0.0), "box's y min -800.0", 50.0),
        ((0.0, 901.0, 0.0), "box's y max 900.0", 1.0),
        ((0.0, 0.0, 520.0), "box's z max 500.0", 20.0),
        ((0.0, 0.0, MAT_TOP - 12.0), "minimum height -5.0", 7.0),
    ],
)
def test_each_limit_is_caught_and_named(position: tuple[float, float, float], limit: str, amount: float) -> None:
    with pytest.raises(EnvelopeViolation) as err:
        envelope().check_pose(tool_down_pose(position), "tie 7")
    message = str(err.value)
    assert message.startswith("tie 7:")
    assert limit in message
    assert f"{amount:.1f} mm" in message
    assert isinstance(err.value, ValueError)


def test_box_z_min_is_caught_when_the_mat_rule_allows_it() -> None:
    env = envelope(min_height_above_mat_mm=-500.0)
    with pytest.raises(EnvelopeViolation, match="z min -400.0"):
        env.check_pose(tool_down_pose([0.0, 0.0, -410.0]), "probe touch")


def test_a_carried_point_is_checked_too() -> None:
    # The TCP (gun tip) is fine, but the flange 260 mm up the tool axis pokes through the box's ceiling.
    env = envelope(tool_points_tcp_mm=((0.0, 0.0, -260.0),))
    with pytest.raises(EnvelopeViolation, match=r"tool point \(0.0, 0.0, -260.0\).*z max"):
        env.check_pose(tool_down_pose([0.0, 0.0, 300.0]), "station 2")
    envelope().check_pose(tool_down_pose([0.0, 0.0, 300.0]), "station 2")  # without it: passes


def test_segment_endpoint_outside_is_caught() -> None:
    expected = r"travel \(worst at 100% of the move\).*100.0 mm beyond the box's x max"
    with pytest.raises(EnvelopeViolation, match=expected):
        envelope().check_segment(tool_down_pose([0.0, 0.0, 0.0]), tool_down_pose([1300.0, 0.0, 0.0]), "travel")


def test_segment_dipping_below_min_height_mid_move_is_caught() -> None:
    # A point 200 mm along the tool z is swung through the bottom while the tool turns 160 degrees about
    # base y: both ends keep it 115 mm above the mat, but half way it is 50 mm below it.
    tcp = np.array([0.0, 0.0, MAT_TOP + 150.0])
    T_a = make_transform(rot_y(np.radians(100.0)), tcp)
    T_b = make_transform(rot_y(np.radians(-100.0)), tcp)
    env = envelope(min_height_above_mat_mm=0.0, tool_points_tcp_mm=((0.0, 0.0, 200.0),))
    env.check_pose(T_a, "a")
    env.check_pose(T_b, "b")
    expected = r"wrist turn \(worst at 50% of the move\).*50.0 mm under the minimum height"
    with pytest.raises(EnvelopeViolation, match=expected):
        env.check_segment(T_a, T_b, "wrist turn")


def test_tilted_mat_plane_is_used_for_the_height_rule() -> None:
    # The mat rises 1:10 along +x; a point 30 mm over the level plane is 70 mm under the tilted one at x=1000.
    normal = np.array([-0.1, 0.0, 1.0])
    env = envelope(mat_normal=tuple(normal), min_height_above_mat_mm=10.0)
    high = env.height_above_mat_mm([[1000.0, 0.0, MAT_TOP + 30.0]])[0]
    assert high == pytest.approx((30.0 - 100.0) / np.linalg.norm(normal))
    with pytest.raises(EnvelopeViolation, match="under the minimum height"):
        env.check_segment(tool_down_pose([0.0, 0.0, MAT_TOP + 30.0]),
                          tool_down_pose([1000.0, 0.0, MAT_TOP + 30.0]), "sweep")


def _tie_path(tie_z: float, travel: float = 100.0) -> tuple[list, np.ndarray]:
    params = TieMotionParams(travel_height_mm=travel)
    pts = np.array([[100.0, 0.0, tie_z], [250.0, 0.0, tie_z]])
    start = tool_down_pose([0.0, 0.0, MAT_TOP + 200.0])
    return list(plan_tie_path(pts, [0.0, 0.0], start, params)), start


def test_a_tie_path_within_limits_passes() -> None:
    path, start = _tie_path(MAT_TOP)
    envelope(tool_points_tcp_mm=((0.0, 0.0, -260.0),)).check_path(path, start)


def test_descent_below_min_height_is_caught_and_named() -> None:
    path, start = _tie_path(MAT_TOP - 20.0)  # a crossing located 20 mm into the mat
    with pytest.raises(EnvelopeViolation, match=r"path waypoint 2 \(descend\).*15.0 mm under the minimum"):
        envelope().check_path(path, start)


def test_retract_through_the_ceiling_is_caught_and_named() -> None:
    path, start = _tie_path(MAT_TOP, travel=820.0)  # retract to 820 mm above the mat: z = 520 > 500
    with pytest.raises(EnvelopeViolation, match=r"path waypoint 0 \(retract\).*z max 500.0"):
        envelope().check_path(path, start)
    # From the tie pose (inside), the tie marker passes and the retract after it is caught:
    assert [w.purpose for w in path[4:6]] == ["tie", "retract"]
    with pytest.raises(EnvelopeViolation, match=r"path waypoint 1 \(retract\).*20.0 mm beyond the box's z max"):
        envelope().check_path(path[4:], path[3].T_base_tcp)


def test_path_start_is_checked() -> None:
    with pytest.raises(EnvelopeViolation, match="path start"):
        envelope().check_path([], tool_down_pose([0.0, 0.0, 900.0]))


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"box_min_mm": (0.0, 0.0, 0.0), "box_max_mm": (1.0, 0.0, 1.0)}, "y: 0.0 >= 0.0"),
        ({"box_min_mm": (0.0, np.nan, 0.0)}, "3 finite numbers"),
        ({"mat_top_z_mm": float("inf")}, "mat_top_z_mm must be finite"),
        ({"mat_normal": (0.0, 0.0, -1.0)}, "must point up"),
        ({"sample_step_mm": 0.0}, "sample_step_mm must be positive"),
    ],
)
def test_invalid_envelope_is_rejected(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        envelope(**kw)


def test_bad_pose_shape_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="4x4"):
        envelope().check_pose(np.eye(3), "oops")
