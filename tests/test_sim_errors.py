"""One world's systematic errors: the draw, the config that selects it, and what it does to the ToF depth,
the tools and the printed board."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pydantic import ValidationError

from calibration.board import BoardSpec
from calibration.detection import ChessboardDetector
from calibration.transforms import make_transform, rot_z, rotation_angle_deg
from calibration.view_planning import ViewSpec, camera_pose_for_view
from mocks.cell_plugin import SimWorldSettings
from mocks.chessboard import ChessboardScene, pixel_rays
from mocks.rig import SimRig
from mocks.sensor_errors import ToFDepthModel
from mocks.sim_camera import SimCamera
from mocks.sim_errors import DepthErrors, SimErrors
from vision.capture import CameraIntrinsics

SMALL = CameraIntrinsics(width=320, height=240, fx=240.0, fy=240.0, cx=160.0, cy=120.0,
                         distortion=(-0.05, 0.02, 0.0, 0.0, 0.0))


def test_a_seed_draws_one_world_within_the_documented_ranges() -> None:
    assert SimErrors.realistic(7) == SimErrors.realistic(7)
    assert SimErrors.realistic(7) != SimErrors.realistic(8)
    for seed in range(40):
        e = SimErrors.realistic(seed)
        assert abs(e.depth.offset_mm) <= 5.0 and abs(e.depth.scale) <= 0.01
        assert 1.0 <= e.depth.wiggle_amplitude_mm <= 2.0
        assert np.linalg.norm(e.registration_mm) <= 0.5 and np.degrees(np.linalg.norm(e.registration_rotvec_rad)) <= 0.1
        assert 0.5 <= np.linalg.norm(e.gun_tcp_mm) <= 2.0 and np.degrees(np.linalg.norm(e.gun_tcp_rotvec_rad)) <= 1.0
        assert np.linalg.norm(e.probe_tip_mm) <= 0.2 and abs(e.board_scale) <= 0.002
    ideal = SimErrors.ideal()
    assert ideal.depth.is_zero and not ideal.has_kinematic_error and ideal.repeatability_sigma_mm == 0


def test_the_rig_keeps_the_true_tools_beside_their_drawings() -> None:
    ideal = SimRig()
    np.testing.assert_array_equal(ideal.T_flange_gun, ideal.T_flange_gun_drawing)
    np.testing.assert_array_equal(ideal.T_flange_probe, ideal.T_flange_probe_drawing)
    rig = SimRig(errors=SimErrors.realistic(3))
    gun_off = np.linalg.norm(rig.T_flange_gun[:3, 3] - rig.T_flange_gun_drawing[:3, 3])
    assert 0.5 <= gun_off <= 2.0 + 260.0 * np.radians(1.0)  # the rotation error swings the tip too
    assert 0.0 < rotation_angle_deg(rig.T_flange_gun[:3, :3], rig.T_flange_gun_drawing[:3, :3]) <= 1.0
    assert 0.0 < np.linalg.norm(rig.T_flange_probe[:3, 3] - rig.T_flange_probe_drawing[:3, 3]) <= 0.2


def test_sim_config_selects_the_world() -> None:
    assert SimWorldSettings().errors == "realistic"
    a = SimWorldSettings(errors="realistic", error_seed=4)
    assert a.rig().errors == SimErrors.realistic(4) == a.options().errors  # the wizard's world is the job's
    assert SimWorldSettings(errors="ideal", error_seed=4).rig().errors == SimErrors.ideal()
    with pytest.raises(ValidationError):
        SimWorldSettings(errors="perfect")  # type: ignore[arg-type]
    with pytest.raises(ValidationError):
        SimWorldSettings(error_seed="3")  # type: ignore[arg-type]


def _plane(z_mm: float) -> np.ndarray:
    return np.full((SMALL.height, SMALL.width), int(z_mm), dtype=np.uint16)


def test_the_ideal_camera_delivers_the_rendered_depth_untouched() -> None:
    depth = _plane(700)
    assert ToFDepthModel(SimErrors.ideal()).apply(depth, SMALL) is depth


def test_range_errors_follow_the_ray_offset_scale_and_wiggle() -> None:
    d = DepthErrors(offset_mm=3.0, scale=0.005, wiggle_amplitude_mm=1.5, wiggle_period_mm=300.0, wiggle_phase_rad=0.4)
    out = ToFDepthModel(SimErrors(depth=d)).apply(_plane(700), SMALL).astype(float)
    centre = out[120, 160]  # straight ahead: range = z
    assert centre == pytest.approx(700 + float(d.range_error_mm(700.0)), abs=0.5)
    rays = pixel_rays(SMALL)
    length = np.sqrt(1 + rays[0, 0, 0] ** 2 + rays[0, 0, 1] ** 2)  # the corner pixel's ray is longer
    assert out[0, 0] == pytest.approx((700 * length + float(d.range_error_mm(700 * length))) / length, abs=0.5)


def test_multipath_reads_a_concave_corner_long_and_a_plane_not() -> None:
    depth = _plane(700)
    depth[:, 156:164] = 714  # a narrow trench: a lower bar's top beside two nearer upper bars
    e = SimErrors(depth=DepthErrors(multipath_mm=1.5))
    out = ToFDepthModel(e).apply(depth, SMALL).astype(float) - depth
    assert out[120, 160] >= 1.0  # in the corner
    assert np.all(out[:, :100] == 0) and np.all(out[:, 220:] == 0)  # the flat plane, away from it


def test_a_registration_error_moves_the_depth_image_and_the_nearest_surface_wins() -> None:
    depth = _plane(700)
    depth[:, 160:] = 500  # a nearer surface on the right half
    depth[100:110, 40:50] = 0  # a hole stays a hole (it moves with the image)
    T = make_transform(np.eye(3), [4.0, 0.0, 0.0])  # exaggerated: 4 mm along x
    e = SimErrors(registration_mm=(4.0, 0.0, 0.0))
    np.testing.assert_allclose(e.T_registered_tof, T)
    out = ToFDepthModel(e).apply(depth, SMALL)
    row = out[120].astype(int)
    edge = int(np.argmax(row == 500))
    # The near half moves by fx * 4 / 500 ≈ 1.9 px, the far one by 1.4 px: the step moves right by 2 px.
    assert edge == 162
    assert np.all(row[edge:300] == 500) and np.all(row[10:edge] == 700)  # no cracks, no background bleeding in
    assert (out[100:110, 40:52] == 0).sum() >= 90 and out[105, 38] == 700


def test_the_sim_camera_puts_the_errors_on_the_chessboard_scene_too() -> None:
    board = BoardSpec()
    T_base_board = make_transform(rot_z(0.05), [560.0, -140.0, -330.0])
    rig = SimRig()
    T_base_camera = camera_pose_for_view(board, T_base_board, ViewSpec(700.0), rig.intrinsics)
    errors = replace(SimErrors.ideal(), depth=DepthErrors(offset_mm=4.0))
    scene = ChessboardScene(board, T_base_board, depth_noise_mm=0.0)
    plain = SimCamera(scene, lambda: T_base_camera, np.eye(4), rig.intrinsics, seed=0)
    biased = SimCamera(scene, lambda: T_base_camera, np.eye(4), rig.intrinsics, seed=0, errors=errors)
    with plain, biased:
        a, b = plain.capture().depth.astype(float), biased.capture().depth.astype(float)
    both = (a > 0) & (b > 0)
    rays = pixel_rays(rig.intrinsics)
    expected = 4.0 / np.sqrt(1 + rays[..., 0] ** 2 + rays[..., 1] ** 2)  # the offset is along the ray
    assert np.median((b - a)[both] - expected[both]) == pytest.approx(0.0, abs=0.5)


def test_a_real_print_is_larger_bowed_and_its_corners_are_off_the_grid() -> None:
    board = BoardSpec()
    T = np.eye(4)
    scene = ChessboardScene(board, T, print_scale=0.002, bow_mm=0.4, print_jitter_mm=0.05, print_seed=1)
    corners = scene.printed_corners()
    ideal = board.corner_points()
    span = corners[board.corner_index(board.cols - 1, 0), 0] - corners[0, 0]
    assert span == pytest.approx((board.cols - 1) * board.square_mm * 1.002, abs=0.3)
    middle = board.corner_index(board.cols // 2, board.rows // 2)
    assert corners[middle, 2] > corners[0, 2] > 0.0  # the centre stands highest
    residual = corners[:, :2] - ideal[:, :2] * 1.002
    assert 0.02 < np.std(residual) < 0.08


def test_a_real_print_and_lens_put_detected_corners_a_tenth_of_a_pixel_off() -> None:
    board = BoardSpec()
    rig = SimRig()
    T_base_board = make_transform(rot_z(0.05), [560.0, -140.0, -330.0])
    T_base_camera = camera_pose_for_view(board, T_base_board, ViewSpec(700.0, 20.0, 30.0, 10.0), rig.intrinsics)
    rng = np.random.default_rng(0)
    errors = {}
    for name, world in (("ideal", SimErrors.ideal()), ("real", SimErrors.realistic(0))):
        scene = ChessboardScene.for_world(board, T_base_board, world)
        bgr, _, _ = scene.render_arrays(T_base_camera, rig.intrinsics, rng)
        found = ChessboardDetector(board).detect(bgr).image_points
        grid = ChessboardScene(board, T_base_board).project_corners(T_base_camera, rig.intrinsics)
        errors[name] = float(np.sqrt(np.mean(np.sum((found - grid) ** 2, axis=1))))  # what a calibration sees
    assert errors["ideal"] < 0.07
    assert 0.1 <= errors["real"] <= 0.3
