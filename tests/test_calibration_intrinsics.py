"""Intrinsic calibration: accuracy on rendered views, uncertainty reporting, outlier rejection, coverage."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from calibration.board import BoardObservation, BoardSpec
from calibration.coverage import image_coverage
from calibration.detection import ChessboardDetector
from calibration.intrinsics import IntrinsicsError, IntrinsicsResult, calibrate_intrinsics
from calibration.transforms import invert, make_transform, rot_z
from calibration.view_planning import intrinsics_views, plan_flange_poses
from mocks.chessboard import ChessboardScene
from mocks.rig import SimRig

BOARD = BoardSpec()
T_BASE_BOARD = make_transform(rot_z(np.radians(3.0)), [500.0, -150.0, -550.0])
RIG = SimRig()
SIZE = (RIG.intrinsics.width, RIG.intrinsics.height)


def _camera_poses() -> list[np.ndarray]:
    flanges = plan_flange_poses(BOARD, T_BASE_BOARD, RIG.T_flange_camera, RIG.intrinsics,
                                intrinsics_views(RIG.intrinsics), max_distance_mm=950.0)
    return [F @ RIG.T_flange_camera for F in flanges]


@pytest.fixture(scope="module")
def rendered() -> tuple[list[BoardObservation], IntrinsicsResult]:
    scene = ChessboardScene(BOARD, T_BASE_BOARD)
    rng = np.random.default_rng(11)
    detector = ChessboardDetector(BOARD)
    obs = [detector.detect(scene.render_arrays(T, RIG.intrinsics, rng)[0]) for T in _camera_poses()[::2]]
    return obs, calibrate_intrinsics(obs, SIZE)


def _synthetic(noise_px: float, seed: int = 0) -> list[BoardObservation]:
    """Exact projections of the board from the planned poses, plus Gaussian pixel noise."""
    rng = np.random.default_rng(seed)
    K, dist = RIG.intrinsics.K, RIG.intrinsics.dist_coeffs
    out = []
    for T_bc in _camera_poses()[::2]:
        T_cb = invert(T_bc) @ T_BASE_BOARD
        px, _ = cv2.projectPoints(BOARD.corner_points(), cv2.Rodrigues(T_cb[:3, :3])[0], T_cb[:3, 3], K, dist)
        out.append(BoardObservation(BOARD.corner_points(), px.reshape(-1, 2) + rng.normal(0, noise_px, (54, 2))))
    return out


def test_rendered_views_calibrate_below_a_tenth_of_a_pixel(rendered: tuple[list, IntrinsicsResult]) -> None:
    obs, result = rendered
    truth = RIG.intrinsics
    assert len(obs) >= 10
    assert result.rms_px <= 0.1
    assert result.rejected == ()
    assert abs(result.intrinsics.fx / truth.fx - 1) < 5e-4
    assert abs(result.intrinsics.fy / truth.fy - 1) < 5e-4
    assert abs(result.intrinsics.cx - truth.cx) < 1.0 and abs(result.intrinsics.cy - truth.cy) < 1.0
    assert abs(result.intrinsics.distortion[0] - truth.distortion[0]) < 3e-3


def test_result_reports_uncertainties_per_coefficient_and_per_view(rendered: tuple[list, IntrinsicsResult]) -> None:
    obs, result = rendered
    assert set(result.coefficients) == {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"}
    fx, fx_std = result.coefficients["fx"]
    assert fx == result.intrinsics.fx and 0 < fx_std < 1.0
    # The truth lies within a few standard deviations (the σ are honest, not decorative).
    assert abs(fx - RIG.intrinsics.fx) < 6 * fx_std
    assert len(result.views) == len(obs) == len(result.T_camera_board)
    for view in result.views:
        assert 0 < view.rms_px < 0.2
        assert all(0 < s < 0.1 for s in view.rotation_std_deg)
        assert all(0 < s < 1.0 for s in view.translation_std_mm)
    mx, my = result.mean_abs_error_px
    assert 0 < mx < result.rms_px and 0 < my < result.rms_px
    assert "fx" in result.table() and "rms" in result.table()


def test_a_corrupted_view_is_rejected_and_named() -> None:
    obs = _synthetic(0.05)
    bad = obs[3]
    rng = np.random.default_rng(5)
    obs[3] = BoardObservation(bad.object_points, bad.image_points + rng.normal(0, 1.5, bad.image_points.shape))
    result = calibrate_intrinsics(obs, SIZE)
    assert [r.index for r in result.rejected] == [3]
    assert result.rejected[0].rms_px > result.rejected[0].threshold_px
    assert 3 not in result.used_indices
    assert result.rms_px < 0.1
    kept = calibrate_intrinsics(obs, SIZE, reject_outliers=False)
    assert kept.rms_px > 0.3  # without rejection the bad view spoils the fit


def test_clean_views_are_all_kept() -> None:
    result = calibrate_intrinsics(_synthetic(0.08, seed=2), SIZE)
    assert result.rejected == ()
    assert 0.05 < result.rms_px < 0.12


def test_too_few_views_is_an_error() -> None:
    with pytest.raises(IntrinsicsError, match="at least 6 board views, got 3"):
        calibrate_intrinsics(_synthetic(0.05)[:3], SIZE)


def test_coverage_grid_counts_corners_per_cell() -> None:
    pts = [np.array([[10.0, 10.0], [1270.0, 10.0], [640.0, 360.0]]), np.array([[10.0, 710.0], [-5.0, 3.0]])]
    cov = image_coverage(pts, SIZE, grid=(4, 3))
    assert cov.counts[0][0] == 1 and cov.counts[0][3] == 1 and cov.counts[2][0] == 1 and cov.counts[1][2] == 1
    assert cov.image_corners_covered == (True, True, True, False)
    assert not cov.complete
    assert cov.fraction == pytest.approx(4 / 12)
    assert cov.as_text().splitlines()[0] == "#..#"
    full = image_coverage([o.image_points for o in _synthetic(0.0)], SIZE)
    assert full.fraction > 0.7


def test_planner_keeps_the_board_in_view_and_honours_reach() -> None:
    views = intrinsics_views(RIG.intrinsics)
    poses = plan_flange_poses(BOARD, T_BASE_BOARD, RIG.T_flange_camera, RIG.intrinsics, views, max_distance_mm=950.0)
    assert len(poses) == len(views) == 21
    near = plan_flange_poses(BOARD, T_BASE_BOARD, RIG.T_flange_camera, RIG.intrinsics, views, max_distance_mm=950.0,
                             reachable=lambda F: bool(np.linalg.norm(F[:3, 3]) < 900.0))
    assert 0 < len(near) < len(poses)
    assert all(np.linalg.norm(F[:3, 3]) < 900.0 for F in near)
