"""The fake controller's pieces in-process: trapezoids, blended paths, RTDE packing, script parsing."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from calibration.transforms import make_transform, rot_z
from drivers.ur_codes import RobotMode, RuntimeState, SafetyMode
from mocks.ur_controller.kinematics import ReachLimit, flange_from_joints, joints_from_flange
from mocks.ur_controller.model import ModelConfig, RobotModel, default_flange_pose
from mocks.ur_controller.motion import Trapezoid, linear_motion
from mocks.ur_controller.program import ControlProgram, ScriptError, check_blends, parse_script
from mocks.ur_controller.realtime import pack_packet, unpack_packet
from mocks.ur_controller.rtde_view import NoiseModel
from mocks.ur_controller.wire import Recipe, input_type, output_type
from motion.poses import tool_down_pose


def test_trapezoid_reaches_speed_cruises_and_stops() -> None:
    p = Trapezoid(length=100.0, speed=50.0, accel=100.0)
    # 0.5 s up to 50 mm/s (12.5 mm), 1.5 s cruise (75 mm), 0.5 s down (12.5 mm)
    assert p.duration == pytest.approx(2.5)
    assert p.s(0.5) == pytest.approx(12.5)
    assert p.v(1.0) == pytest.approx(50.0)
    assert p.s(p.duration) == pytest.approx(100.0)
    assert p.v(p.duration) == 0.0


def test_short_trapezoid_is_triangular() -> None:
    p = Trapezoid(length=4.0, speed=100.0, accel=100.0)
    assert p.duration == pytest.approx(0.4)
    assert max(p.v(t) for t in np.linspace(0, 0.4, 81)) == pytest.approx(20.0, rel=1e-3)


def test_linear_motion_is_straight_and_ends_on_target() -> None:
    start = tool_down_pose([600.0, 0.0, 400.0])
    target = tool_down_pose([700.0, 100.0, 300.0], yaw_rad=0.3)
    motion = linear_motion(start, [(target, 250.0, 1200.0, 0.0)], t0=0.0, T_flange_tcp=np.eye(4))
    direction = (target[:3, 3] - start[:3, 3]) / np.linalg.norm(target[:3, 3] - start[:3, 3])
    for t in np.linspace(0.0, motion.t_end, 17):
        offset = motion.tcp_pose(t)[:3, 3] - start[:3, 3]
        assert np.linalg.norm(offset - direction * (offset @ direction)) < 1e-9
    np.testing.assert_allclose(motion.tcp_pose(motion.t_end), target, atol=1e-9)


def test_blended_waypoints_are_passed_without_stopping_at_the_speed_the_corner_allows() -> None:
    start = tool_down_pose([600.0, 0.0, 400.0])
    w1, w2 = tool_down_pose([700.0, 0.0, 400.0]), tool_down_pose([700.0, 100.0, 400.0])
    blended = linear_motion(start, [(w1, 100.0, 500.0, 10.0), (w2, 100.0, 500.0, 0.0)], 0.0, np.eye(4))
    stopping = linear_motion(start, [(w1, 100.0, 500.0, 0.0), (w2, 100.0, 500.0, 0.0)], 0.0, np.eye(4))
    assert blended.t_end < stopping.t_end
    trajectory = blended.legs[0].trajectory  # type: ignore[attr-defined]
    times = np.linspace(0, blended.t_end, 4001)
    corner = min(times, key=lambda t: float(np.linalg.norm(trajectory.position_at(t) - w1[:3, 3])))
    # Through a 90 degree corner of 10 mm radius at 500 mm/s²: sqrt(a r / sin 45°) = 84 mm/s, not 100.
    cap = math.sqrt(500.0 * 10.0 / math.sin(math.pi / 4))
    assert trajectory.speed_at(corner) == pytest.approx(cap * math.cos(math.pi / 4), rel=0.01)  # mid-blend dip
    assert 0.0 < float(np.linalg.norm(trajectory.position_at(corner) - w1[:3, 3])) <= 10.0  # the corner is cut
    np.testing.assert_allclose(blended.tcp_pose(blended.t_end), w2, atol=1e-9)


def test_stopping_decelerates_along_the_same_line() -> None:
    start = tool_down_pose([600.0, 0.0, 400.0])
    target = tool_down_pose([900.0, 0.0, 400.0])
    motion = linear_motion(start, [(target, 200.0, 1000.0, 0.0)], 0.0, np.eye(4))
    stopped = motion.stopped(0.5, 1000.0)  # at 200 mm/s after 0.5 s: 0.2 s and 20 mm more
    assert stopped.t_end == pytest.approx(0.7)
    end = stopped.tcp_pose(stopped.t_end)[:3, 3]
    assert end[1:] == pytest.approx([0.0, 400.0])
    assert end[0] == pytest.approx(600.0 + 20.0 + 60.0 + 20.0)  # accel, cruise 0.3 s, decel


def test_fake_joints_round_trip_through_the_pose() -> None:
    T = make_transform(rot_z(0.4) @ np.diag([1.0, -1.0, -1.0]), [420.0, -310.0, 150.0])
    q = joints_from_flange(T)
    assert q[0] == pytest.approx(math.atan2(-310.0, 420.0))
    np.testing.assert_allclose(flange_from_joints(q), T, atol=1e-9)


def test_reach_limit_is_a_sphere_about_the_shoulder() -> None:
    reach = ReachLimit((0.0, 0.0, 181.0), 1300.0)
    assert reach.contains(tool_down_pose([1299.0, 0.0, 181.0]))
    assert not reach.contains(tool_down_pose([1000.0, 900.0, 181.0]))


def test_recipe_packs_the_sizes_the_client_expects() -> None:
    names = ["timestamp", "actual_TCP_pose", "robot_mode", "joint_mode", "runtime_state", "payload_cog",
             "actual_digital_input_bits"]
    types = [output_type(n) for n in names]
    assert types == ["DOUBLE", "VECTOR6D", "INT32", "VECTOR6INT32", "UINT32", "VECTOR3D", "UINT64"]
    recipe = Recipe.build(1, names, types)  # type: ignore[arg-type]
    values = {"timestamp": 1.5, "actual_TCP_pose": [0.1] * 6, "robot_mode": 7, "joint_mode": [253] * 6,
              "runtime_state": 2, "payload_cog": [0.0, 0.0, 0.1], "actual_digital_input_bits": 5}
    packet = recipe.pack(values)
    size, kind = struct.unpack_from(">HB", packet)
    assert (size, kind) == (len(packet), ord("U"))
    assert len(packet) == 3 + 1 + 8 + 48 + 4 + 24 + 4 + 24 + 8
    assert recipe.unpack(packet[3:]) == values


def test_unknown_names_are_not_served() -> None:
    assert output_type("no_such_variable") is None
    assert output_type("output_int_register_48") is None
    assert input_type("input_double_register_7") == "DOUBLE"
    assert input_type("input_bit_register_64") == "BOOL"


def test_parse_script_finds_offset_and_injected_path() -> None:
    script = ("def rtde_control():\n    global reg_offset_int = # int register offset\n24\n"
              "    def exec_move_path():\n        # inject move path\n"
              "\tsignal_async_progress(0)\n\tmovel(p[0.6,-0.1,0.4,3.14159,0,0],a=1.2,v=0.25,r=0.01)\n"
              "\tsignal_async_progress(1)\n\tmovel(p[0.65,-0.1,0.4,3.14159,0,0],a=1.2,v=0.25,r=0)\n"
              "    end\nend\n")
    offset, path = parse_script(script)
    assert offset == 24
    assert [e.target[0] for e in path] == [0.6, 0.65]
    assert path[0].blend == 0.01 and path[1].blend == 0.0 and path[0].is_pose


def test_parse_script_refuses_what_it_cannot_read_instead_of_dropping_it() -> None:
    head = "def rtde_control():\n    def exec_move_path():\n        # inject move path\n"
    with pytest.raises(ScriptError, match="syntax error in the injected path, line 2"):
        parse_script(head + "\tmovel(p[0.6,-0.1,0.4,3.1,0,0],a=1.2,v=0.25,r=0)\n\tmovel(p[0.6,,0.4],a=1)\n"
                            "    end\nend\n")
    with pytest.raises(ScriptError, match="not ur_rtde's control script"):
        parse_script("def my_program():\n  textmsg(1)\nend\n")
    offset, path = parse_script(head + "\tmovel(p[0.6,-0.1,0.4,3.1,0,0],a=1.2,v=0.25,r=0)\n    end\n    x = 1\nend\n")
    assert offset == 0 and len(path) == 1  # the injection ends at the first line that is not tab-indented


def test_blends_may_use_at_most_half_of_each_adjacent_segment() -> None:
    start = tool_down_pose([600.0, 0.0, 400.0])
    a, b, c = (tool_down_pose(p) for p in ([640.0, 0.0, 400.0], [640.0, 40.0, 400.0], [700.0, 40.0, 400.0]))
    assert check_blends(start, [(a, 100, 500, 20.0), (b, 100, 500, 20.0), (c, 100, 500, 0.0)]) is None
    problem = check_blends(start, [(a, 100, 500, 20.0), (b, 100, 500, 20.5), (c, 100, 500, 0.0)])
    assert problem is not None and "waypoint 1" in problem and "overlapping blends" in problem
    assert check_blends(start, [(a, 100, 500, 0.0), (b, 100, 500, 500.0)]) is None  # the last one ends at rest


def test_path_poses_tolerate_float_error_at_segment_ends() -> None:
    poses = [tool_down_pose([0.6 * 1000, -0.1 * 1000, 400.0]), tool_down_pose([639.999, -99.9986, 400.0]),
             tool_down_pose([599.999, -59.9986, 400.0])]
    motion = linear_motion(poses[0], [(poses[1], 100.0, 500.0, 0.0), (poses[2], 100.0, 500.0, 0.0)], 0.0, np.eye(4))
    for t in np.linspace(0.0, motion.t_end, 1001):  # the old slerp raised on f = 1 + 1e-16
        assert np.all(np.isfinite(motion.tcp_pose(float(t))))


def _model(**kw: object) -> RobotModel:
    return RobotModel(ModelConfig(T_base_flange=default_flange_pose(), **kw))  # type: ignore[arg-type]


def test_reduced_mode_caps_the_speed_of_new_moves_and_allows_programs() -> None:
    far = tool_down_pose([600.0, 200.0, 400.0])  # 300 mm from the start
    durations = {}
    for status in (SafetyMode.NORMAL, SafetyMode.REDUCED):
        model = _model(reduced_tcp_speed_mm_s=100.0)
        program = ControlProgram(model, "def rtde_control():\nend\n")  # not started: its command handlers only
        if status != SafetyMode.NORMAL:
            model.enter_safety(status)
        assert model.ready_for_motion() and model.runtime_state == RuntimeState.PLAYING
        assert program._start_linear(far, 1000.0, 100000.0)
        durations[status] = model._motion.t_end - model._motion.t0  # type: ignore[union-attr]
    assert durations[SafetyMode.REDUCED] == pytest.approx(durations[SafetyMode.NORMAL] * 10.0, rel=0.05)


def test_a_lesser_stop_never_replaces_an_emergency_stop() -> None:
    model = _model()
    model.emergency_stop()
    model.protective_stop()
    model.enter_safety(SafetyMode.SAFEGUARD_STOP)
    assert model.safety_status == SafetyMode.ROBOT_EMERGENCY_STOP and model.robot_mode == RobotMode.POWER_OFF
    assert not model.clear_safety("clear safety") and model.clear_emergency_stop()
    assert model.safety_status == SafetyMode.NORMAL and model.robot_mode == RobotMode.POWER_OFF


def test_settled_pose_offsets_stay_within_the_repeatability() -> None:
    noise = NoiseModel(repeatability_mm=0.03)
    rng = np.random.default_rng(3)
    offsets = np.array([noise.settle_offset(rng) for _ in range(500)])
    assert np.all(np.abs(offsets[:, :3]) <= 0.03) and np.std(offsets[:, :3]) > 0.01


@pytest.mark.parametrize(("major", "size"), [(3, 1108), (5, 1220)])
def test_realtime_packet_sizes_match_the_controller_generation(major: int, size: int) -> None:
    model = _model()
    packet = pack_packet(model.snapshot(), major)
    length, values = unpack_packet(packet)
    assert len(packet) == length == size
    assert values[94] == RobotMode.RUNNING
