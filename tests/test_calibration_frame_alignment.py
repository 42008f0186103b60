"""Probe frame alignment: Kabsch over many touches (with leave-one-out and scale check) and 3-point."""

from __future__ import annotations

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from calibration.board import BoardSpec
from calibration.frame_alignment import FrameAlignmentError, SquareSizeSuspect, align_three_point, align_touches
from calibration.procedure import default_touch_corners
from calibration.transforms import apply, make_transform, rot_x, rot_z, rotation_angle_deg

BOARD = BoardSpec()
T_TRUE = make_transform(rot_z(np.radians(91.5)) @ rot_x(np.radians(0.7)), [820.0, -310.0, -598.0])


def _touch_points(corners: list[tuple[int, int]]) -> np.ndarray:
    return np.array([BOARD.corner_points()[BOARD.corner_index(c, r)] for c, r in corners])


def _fit_error_at_board_points(T: np.ndarray) -> np.ndarray:
    pts = BOARD.corner_points()
    return np.linalg.norm(apply(T, pts) - apply(T_TRUE, pts), axis=1)


def test_exact_touches_recover_the_frame() -> None:
    board_pts = _touch_points(default_touch_corners(BOARD))
    fa = align_touches(board_pts, apply(T_TRUE, board_pts))
    assert np.allclose(fa.T_base_board, T_TRUE, atol=1e-9)
    assert fa.rms_mm < 1e-9 and fa.loo_rms_mm < 1e-9
    assert fa.scale == pytest.approx(1.0) and not fa.scale_suspect and fa.message == ""


def test_25_spread_touches_at_probe_noise_fit_the_board_within_0_3_mm() -> None:
    rng = np.random.default_rng(3)
    board_pts = _touch_points(default_touch_corners(BOARD))
    assert len(board_pts) == 25
    means, maxes = [], []
    for _ in range(200):
        touched = apply(T_TRUE, board_pts) + rng.normal(0, 0.3, board_pts.shape)
        fa = align_touches(board_pts, touched)
        e = _fit_error_at_board_points(fa.T_base_board)
        means.append(e.mean())
        maxes.append(e.max())
    assert np.mean(means) < 0.15
    assert np.mean(maxes) < 0.3  # the worst board corner, on average over trials
    # Leave-one-out residuals are the honest per-touch error: bigger than the fit residuals.
    assert fa.loo_rms_mm > fa.rms_mm
    assert 0.35 < fa.loo_rms_mm < 0.75


def test_three_point_is_much_worse_than_the_fit() -> None:
    rng = np.random.default_rng(4)
    corners = [(0, 0), (8, 0), (0, 5)]
    board_pts = _touch_points(corners)
    errors = []
    for _ in range(200):
        touched = apply(T_TRUE, board_pts) + rng.normal(0, 0.3, (3, 3))
        fa = align_three_point(*touched)
        errors.append(_fit_error_at_board_points(fa.T_base_board).mean())
        assert fa.method == "three_point"
    exact = align_three_point(*apply(T_TRUE, board_pts))
    assert np.allclose(exact.T_base_board, T_TRUE, atol=1e-9)
    assert np.mean(errors) > 0.3


def test_three_point_with_an_offset_origin_touch() -> None:
    board_pts = _touch_points([(2, 1), (7, 1), (4, 4)])
    fa = align_three_point(*apply(T_TRUE, board_pts), origin_board_mm=(80.0, 40.0))
    assert np.allclose(fa.T_base_board, T_TRUE, atol=1e-9)


def test_wrong_square_size_is_flagged_with_the_measured_scale() -> None:
    rng = np.random.default_rng(5)
    board_pts = _touch_points(default_touch_corners(BOARD))
    touched = apply(T_TRUE, board_pts * 1.01) + rng.normal(0, 0.3, board_pts.shape)  # real squares 40.4 mm
    fa = align_touches(board_pts, touched)
    assert fa.scale_suspect
    assert fa.scale == pytest.approx(1.01, abs=0.002)
    assert "square size looks wrong" in fa.message and "1.01" in fa.message
    with pytest.raises(SquareSizeSuspect, match="measured scale 1.01"):
        align_touches(board_pts, touched, raise_on_scale=True)
    honest = apply(T_TRUE, board_pts) + rng.normal(0, 0.3, board_pts.shape)
    assert not align_touches(board_pts, honest).scale_suspect


def test_bad_touch_sets_give_specific_errors() -> None:
    board_pts = _touch_points(default_touch_corners(BOARD))
    touched = apply(T_TRUE, board_pts)
    with pytest.raises(FrameAlignmentError, match="at least 9 touches, got 5"):
        align_touches(board_pts[:5], touched[:5])
    with pytest.raises(FrameAlignmentError, match="25 board points but 24 touches"):
        align_touches(board_pts, touched[:-1])
    line = _touch_points([(c, 2) for c in range(9)])
    with pytest.raises(FrameAlignmentError, match="collinear"):
        align_touches(line, apply(T_TRUE, line))
    with pytest.raises(FrameAlignmentError, match="coincident"):
        align_touches(np.zeros((9, 3)), np.zeros((9, 3)) + 1.0)
    bad = touched.copy()
    bad[0, 0] = np.nan
    with pytest.raises(FrameAlignmentError, match="NaN"):
        align_touches(board_pts, bad)
    with pytest.raises(FrameAlignmentError, match="collinear"):
        align_three_point([0, 0, 0], [100, 0, 0], [200, 1, 0])
    with pytest.raises(FrameAlignmentError, match="leg"):
        align_three_point([0, 0, 0], [5, 0, 0], [0, 100, 0])


def test_rotation_of_the_fit_is_accurate() -> None:
    rng = np.random.default_rng(6)
    board_pts = _touch_points(default_touch_corners(BOARD))
    fa = align_touches(board_pts, apply(T_TRUE, board_pts) + rng.normal(0, 0.3, board_pts.shape))
    assert rotation_angle_deg(fa.T_base_board[:3, :3], T_TRUE[:3, :3]) < 0.2


@settings(max_examples=40, deadline=None)
@given(rotvec=arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)),
       t=arrays(np.float64, 3, elements=st.floats(-2000.0, 2000.0)))
def test_any_rigid_placement_is_recovered_exactly(rotvec: np.ndarray, t: np.ndarray) -> None:
    T = make_transform(Rotation.from_rotvec(rotvec).as_matrix(), t)
    board_pts = _touch_points(default_touch_corners(BOARD, 3, 3))
    fa = align_touches(board_pts, apply(T, board_pts))
    assert np.allclose(fa.T_base_board, T, atol=1e-6)
    assert abs(fa.scale - 1.0) < 1e-9 and not fa.scale_suspect
