"""Hand-eye: PARK/DANIILIDIS cross-check, narrow pose sets refused, the paper's known-board method,
the depth option, and the joint refinement."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.board import BoardObservation, BoardSpec
from calibration.hand_eye import (
    HandEyeError,
    PoseSetTooNarrow,
    calibrate_hand_eye,
    hand_eye_from_known_board,
    refine_hand_eye,
    rotation_spread,
    solve_board_pose,
)
from calibration.transforms import invert, make_transform, rot_x, rot_y, rot_z, rotation_angle_deg
from calibration.view_planning import hand_eye_views, plan_flange_poses
from mocks.rig import SimRig

BOARD = BoardSpec()
RIG = SimRig()
X_TRUE = RIG.T_flange_camera
B_TRUE = make_transform(rot_z(np.radians(3.0)), [500.0, -150.0, -550.0])
K, DIST = RIG.intrinsics.K, RIG.intrinsics.dist_coeffs


def _flanges() -> list[np.ndarray]:
    return plan_flange_poses(BOARD, B_TRUE, X_TRUE, RIG.intrinsics, hand_eye_views(), max_distance_mm=950.0)


def _observe(F: np.ndarray, rng: np.random.Generator, noise_px: float) -> BoardObservation:
    T_cb = invert(F @ X_TRUE) @ B_TRUE
    px, _ = cv2.projectPoints(BOARD.corner_points(), cv2.Rodrigues(T_cb[:3, :3])[0], T_cb[:3, 3], K, DIST)
    return BoardObservation(BOARD.corner_points(), px.reshape(-1, 2) + rng.normal(0, noise_px, (BOARD.n_corners, 2)))


def _errors(X: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(X[:3, 3] - X_TRUE[:3, 3])), rotation_angle_deg(X[:3, :3], X_TRUE[:3, :3])


@pytest.fixture(scope="module")
def views() -> tuple[list[np.ndarray], list[BoardObservation], list[np.ndarray]]:
    rng = np.random.default_rng(21)
    flanges = _flanges()
    obs = [_observe(F, rng, 0.05) for F in flanges]
    return flanges, obs, [solve_board_pose(o, RIG.intrinsics) for o in obs]


def test_pose_set_has_good_rotation_spread() -> None:
    flanges = _flanges()
    assert len(flanges) == 9
    spread = rotation_spread(flanges)
    assert spread.max_pair_deg > 30 and spread.second_axis_deg > 5


def test_park_and_daniilidis_agree_and_recover_the_hand_eye(views: tuple) -> None:
    flanges, _, T_cb = views
    result = calibrate_hand_eye(flanges, T_cb)
    assert set(result.candidates) == {"park", "daniilidis"}
    for X in result.candidates.values():
        t_err, r_err = _errors(X)
        assert t_err < 0.5 and r_err < 0.05
    assert result.disagreement_mm < 0.3 and result.disagreement_deg < 0.03
    assert result.warnings == ()
    # Each view's implied board pose agrees: a truth-free consistency figure.
    assert result.board_scatter_mm < 0.3 and result.board_scatter_deg < 0.05
    assert np.linalg.norm(result.T_base_board[:3, 3] - B_TRUE[:3, 3]) < 0.5


def test_refinement_is_within_a_fraction_of_the_targets(views: tuple) -> None:
    flanges, obs, T_cb = views
    start = calibrate_hand_eye(flanges, T_cb)
    refined = refine_hand_eye(start, flanges, obs, RIG.intrinsics)
    t_err, r_err = _errors(refined.T_flange_camera)
    assert t_err < 0.15 and r_err < 0.03
    assert refined.method == "refined" and "refined" in refined.candidates
    assert refined.reprojection_rms_px is not None and refined.reprojection_rms_px < 0.1
    assert np.linalg.norm(refined.T_base_board[:3, 3] - B_TRUE[:3, 3]) < 0.2


def test_a_free_scale_recovers_the_boards_print_scale_from_the_arms_motions() -> None:
    """The board printed 0.2 % large: the arm's metric motions between views pin its scale down."""
    rng = np.random.default_rng(22)
    flanges = _flanges()
    obs = []
    for F in flanges:
        T_cb = invert(F @ X_TRUE) @ B_TRUE
        printed = BOARD.corner_points() * 1.002
        px, _ = cv2.projectPoints(printed, cv2.Rodrigues(T_cb[:3, :3])[0], T_cb[:3, 3], K, DIST)
        noisy = px.reshape(-1, 2) + rng.normal(0, 0.05, (BOARD.n_corners, 2))
        obs.append(BoardObservation(BOARD.corner_points(), noisy))
    start = calibrate_hand_eye(flanges, [solve_board_pose(o, RIG.intrinsics) for o in obs])
    fixed = refine_hand_eye(start, flanges, obs, RIG.intrinsics)
    free = refine_hand_eye(start, flanges, obs, RIG.intrinsics, free_scale=True)
    assert fixed.board_scale == 1.0 and free.board_scale == pytest.approx(1.002, abs=1e-4)
    assert _errors(free.T_flange_camera)[0] < _errors(fixed.T_flange_camera)[0]
    assert free.reprojection_rms_px is not None and free.reprojection_rms_px < 0.1


def test_narrow_pose_set_is_refused_with_the_spread_found_and_needed() -> None:
    base = _flanges()[0]
    narrow = [base @ make_transform(rot_x(np.radians(a)) @ rot_y(np.radians(b)), [10.0 * a, 5.0 * b, 0.0])
              for a, b in ((0, 0), (2, 0), (0, 2), (-2, 1), (1, -2), (2, 2))]
    rng = np.random.default_rng(1)
    T_cb = [solve_board_pose(_observe(F, rng, 0.05), RIG.intrinsics) for F in narrow]
    with pytest.raises(PoseSetTooNarrow, match=r"rotation spread is 4\.\d°, hand-eye needs at least 10\.0°") as info:
        calibrate_hand_eye(narrow, T_cb)
    assert info.value.needed_deg == 10.0 and 4.0 < info.value.spread_deg < 5.0


def test_rotations_about_one_axis_only_are_refused() -> None:
    base = _flanges()[0]
    one_axis = [base @ make_transform(rot_z(np.radians(a)), [a, 0.0, 0.0]) for a in (0, 15, 30, -15, -30, 45)]
    T_cb = [invert(F @ X_TRUE) @ B_TRUE for F in one_axis]
    with pytest.raises(PoseSetTooNarrow, match="second axis"):
        calibrate_hand_eye(one_axis, T_cb)


def test_mismatched_or_too_few_views_are_errors(views: tuple) -> None:
    flanges, obs, T_cb = views
    with pytest.raises(HandEyeError, match="9 flange poses but 8 board poses"):
        calibrate_hand_eye(flanges, T_cb[:-1])
    with pytest.raises(HandEyeError, match="at least 5 views, got 3"):
        calibrate_hand_eye(flanges[:3], T_cb[:3])
    flipped = [BoardObservation(o.object_points, o.image_points, canonical=False) for o in obs]
    with pytest.raises(HandEyeError, match="canonical"):
        refine_hand_eye(calibrate_hand_eye(flanges, T_cb), flanges, flipped, RIG.intrinsics)


def test_disagreement_over_the_limit_is_warned(views: tuple) -> None:
    flanges, _, T_cb = views
    result = calibrate_hand_eye(flanges, T_cb, warn_disagreement_mm=1e-6, warn_disagreement_deg=1e-9)
    assert len(result.warnings) == 1 and "PARK and DANIILIDIS disagree" in result.warnings[0]


def test_known_board_method_is_exact_with_a_perfect_board_and_amplifies_its_tilt(views: tuple) -> None:
    flanges, _, T_cb = views
    exact = [invert(F @ X_TRUE) @ B_TRUE for F in flanges]
    result = hand_eye_from_known_board(B_TRUE, flanges, exact)
    assert max(_errors(result.T_flange_camera)) < 1e-6
    # A 0.05° error in the probed board tilt moves the camera by ~lever arm x angle (~0.6 mm at 700 mm).
    tilted = B_TRUE @ make_transform(rot_x(np.radians(0.05)), [0.0, 0.0, 0.0])
    t_err, r_err = _errors(hand_eye_from_known_board(tilted, flanges, T_cb).T_flange_camera)
    assert 0.3 < t_err < 1.2 and r_err == pytest.approx(0.05, abs=0.01)


def test_depth_replaces_the_pnp_distance() -> None:
    rng = np.random.default_rng(3)
    F = _flanges()[0]
    obs = _observe(F, rng, 0.0)
    T_cb = invert(F @ X_TRUE) @ B_TRUE
    z = (BOARD.corner_points() @ T_cb[:3, :3].T + T_cb[:3, 3])[:, 2]
    depth = np.zeros((720, 1280), np.uint16)
    px = np.rint(obs.image_points).astype(int)
    depth[px[:, 1], px[:, 0]] = np.rint(z * 1.02).astype(np.uint16)  # a depth camera reading 2 % long
    plain = solve_board_pose(obs, RIG.intrinsics)
    with_depth = solve_board_pose(obs, RIG.intrinsics, depth)
    assert np.allclose(plain[:3, 3], T_cb[:3, 3], atol=0.05)
    assert np.allclose(with_depth[:3, 3], 1.02 * plain[:3, 3], rtol=1e-3)
    assert np.allclose(with_depth[:3, :3], plain[:3, :3])
    with pytest.raises(HandEyeError, match="valid returns"):
        solve_board_pose(obs, RIG.intrinsics, np.zeros((720, 1280), np.uint16))
