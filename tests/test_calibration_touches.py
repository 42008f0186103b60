"""Touches: the tool's TCP from touches of one mark, flagging a slipped touch, redoing only that one, and
the local correction of the vision's points from touches at the mat's crossings."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.board import BoardSpec
from calibration.frame_alignment import TouchesFlagged, align_touches
from calibration.local_correction import LocalCorrection, LocalCorrectionError, fit_local_correction
from calibration.procedure import CalibrationProcedure, ProcedureError, default_touch_corners
from calibration.tool_tcp import TcpCalibrationError, calibrate_tcp, tcp_touch_orientations
from calibration.touch_flags import flag_touches
from calibration.transforms import apply, make_transform, rot_z

T_TRUE = np.array([1.2, -0.8, 261.5])
MARK = np.array([700.0, 150.0, -290.0])


def _touch_poses(rng: np.random.Generator, sigma: float, orientations: list[np.ndarray],
                 t: np.ndarray = T_TRUE) -> list[np.ndarray]:
    """Flange poses with the tool's tip (offset ``t``) on the mark, ± ``sigma`` per axis."""
    return [make_transform(R, MARK + rng.normal(0, sigma, 3) - R @ t) for R in orientations]


def test_tcp_from_exact_touches_is_exact() -> None:
    fit = calibrate_tcp(_touch_poses(np.random.default_rng(0), 0.0, tcp_touch_orientations(35.0, 6)))
    assert fit.t_flange_mm == pytest.approx(T_TRUE, abs=1e-9) and fit.point_base_mm == pytest.approx(MARK, abs=1e-9)
    assert fit.rms_mm < 1e-9 and not fit.flags.any and fit.tilt_spread_deg > 60


def test_tcp_with_touch_noise_meets_half_a_millimetre() -> None:
    rng = np.random.default_rng(1)
    errors = [np.linalg.norm(calibrate_tcp(_touch_poses(rng, 0.3, tcp_touch_orientations(35.0, 12))).t_flange_mm
                             - T_TRUE) for _ in range(100)]
    assert np.percentile(errors, 95) < 0.45 and np.mean(errors) < 0.25


def test_probe_anchors_pin_the_mark_down() -> None:
    rng = np.random.default_rng(2)
    poses = _touch_poses(rng, 0.0, tcp_touch_orientations(35.0, 12))
    wrong_anchor = MARK + np.array([0.0, 0.0, 1.0])  # the probe says the mark is 1 mm higher
    pulled = calibrate_tcp(poses, anchor_points_base_mm=[wrong_anchor] * 3)
    assert 0.1 < pulled.point_base_mm[2] - MARK[2] < 1.0  # weighed against the tool's own touches


def test_a_narrow_or_short_set_of_touches_is_refused() -> None:
    rng = np.random.default_rng(3)
    with pytest.raises(TcpCalibrationError, match="at least 4 touches"):
        calibrate_tcp(_touch_poses(rng, 0.0, tcp_touch_orientations(35.0, 0)))
    turns_only = [rot_z(np.radians(a)) @ np.diag([1.0, -1.0, -1.0]) for a in (0, 60, 120, 180)]
    with pytest.raises(TcpCalibrationError, match="spread only 0.0°"):
        calibrate_tcp(_touch_poses(rng, 0.0, turns_only))
    with pytest.raises(TcpCalibrationError, match="NaN"):
        calibrate_tcp([np.full((4, 4), np.nan)] * 5)


def test_a_slipped_gun_touch_is_flagged_and_named() -> None:
    rng = np.random.default_rng(4)
    poses = _touch_poses(rng, 0.3, tcp_touch_orientations(35.0, 12))
    poses[6] = poses[6] @ make_transform(np.eye(3), [4.0, 0.0, 0.0])
    fit = calibrate_tcp(poses)
    assert fit.flags.flagged == (6,) and fit.loo_residuals_mm[6] > fit.flags.limit_mm > 1.0
    assert "touch 7" in fit.flags.describe(fit.loo_residuals_mm)


def test_flags_use_a_robust_limit_with_a_floor() -> None:
    quiet = np.full(20, 0.05)
    assert flag_touches(quiet).limit_mm == 1.0 and not flag_touches(quiet).any  # the floor
    r = np.abs(np.random.default_rng(5).normal(0.5, 0.1, 25))
    r[[3, 17]] = [5.0, 2.6]
    flags = flag_touches(r)
    assert flags.flagged == (3, 17) and 1.0 < flags.limit_mm < 2.6  # worst first; the outliers do not inflate it
    assert flag_touches([0.4, float("nan"), 0.5]).flagged == (1,)


class _Probe:
    """Procedure ports for touches only: the probe lands on the true corner ± noise, once far off."""

    def __init__(self, T_base_board: np.ndarray, bad: dict[int, float]) -> None:
        self.T_base_board = T_base_board
        self.rng = np.random.default_rng(6)
        self.bad = dict(bad)
        self.count = 0
        self.board = BoardSpec()

    def probe_touch(self, col: int, row: int, guess: np.ndarray | None) -> np.ndarray:
        self.count += 1
        point = apply(self.T_base_board, self.board.corner_points()[self.board.corner_index(col, row)])
        slip = self.bad.pop(self.count, 0.0)
        return point + self.rng.normal(0, 0.3, 3) + np.array([slip, 0.0, 0.0])


def test_a_slipped_probe_touch_is_flagged_and_redoing_it_alone_clears_it() -> None:
    T_bb = make_transform(rot_z(0.05), [560.0, -140.0, -330.0])
    ports = _Probe(T_bb, bad={7: 5.0})  # the 7th touch lands 5 mm off
    proc = CalibrationProcedure(ports, BoardSpec(), np.eye(4), np.eye(4))  # type: ignore[arg-type]
    fit = proc.run_frame_alignment(default_touch_corners(BoardSpec()))
    assert fit.flags.flagged == (6,) and fit.loo_residuals_mm[6] > 4.0
    with pytest.raises(TouchesFlagged, match=r"touch 7 \(\d\.\d\d mm\) beyond the limit") as info:
        proc.check_touches()
    assert info.value.flagged == (6,)
    before = ports.count
    redone = proc.redo_touch(6)
    assert ports.count == before + 1 and not redone.flags.any  # one touch again, the other 24 kept
    proc.check_touches()
    with pytest.raises(ProcedureError, match="there is no touch 26"):
        proc.redo_touch(25)


def test_the_alignment_reports_each_touchs_leave_one_out_residual() -> None:
    board = BoardSpec()
    pts = board.corner_points()
    rng = np.random.default_rng(7)
    fit = align_touches(pts, pts + rng.normal(0, 0.3, pts.shape))
    assert fit.loo_residuals_mm.shape == (54,) and not fit.flags.any
    assert fit.flags.limit_mm == pytest.approx(max(3 * fit.flags.robust_rms_mm, 1.0))


def _mat_touches(rng: np.random.Generator, n: int, offset: np.ndarray, gradient: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    probe = np.column_stack([rng.uniform(300, 1100, n), rng.uniform(-400, 400, n), np.full(n, -332.0)])
    vision = probe - offset + rng.normal(0, 0.3, (n, 3))
    if gradient is not None:
        vision -= (probe[:, :2] - probe[:, :2].mean(axis=0)) @ gradient.T
    return vision, probe


def test_a_constant_correction_is_found_and_judged_by_leave_one_out() -> None:
    vision, probe = _mat_touches(np.random.default_rng(8), 18, np.array([0.8, -0.7, 0.3]))
    fit = fit_local_correction(vision, probe)
    c = fit.correction
    assert c.is_constant and c.offset_mm == pytest.approx((0.8, -0.7, 0.3), abs=0.2)
    assert np.linalg.norm(c.apply(vision) - probe, axis=1).mean() < 0.6
    assert c.loo_rms_mm > np.sqrt(np.mean(np.sum((c.apply(vision) - probe) ** 2, axis=1)))  # held out is worse
    assert LocalCorrection.from_json(c.to_json()).apply(vision) == pytest.approx(c.apply(vision))


def test_a_correction_fitted_at_one_camera_yaw_turns_with_the_camera() -> None:
    """A residual fixed to the camera (hand-eye, depth) turns with it: the frame of a camera turned by 90°
    carries its bias turned by 90° too, and gets the correction turned so."""
    bias_at_fit = np.array([0.8, 0.7, -0.3])  # vision - truth, base frame, camera at yaw -90°
    vision, probe = _mat_touches(np.random.default_rng(11), 18, -bias_at_fit)
    fit = fit_local_correction(vision, probe, camera_yaw_rad=-np.pi / 2)
    c = LocalCorrection.from_json(fit.correction.to_json())
    assert c.camera_yaw_rad == pytest.approx(-np.pi / 2)
    turned_bias = np.array([-0.7, 0.8, -0.3])  # the same camera-fixed bias, the camera now at yaw 0
    seen = probe + turned_bias
    assert np.linalg.norm(c.apply(seen, camera_yaw_rad=0.0) - probe, axis=1).max() < 0.3
    assert np.linalg.norm(c.apply(seen) - probe, axis=1).min() > 1.2  # unturned, it adds to the error
    assert c.apply(vision, camera_yaw_rad=-np.pi / 2) == pytest.approx(c.apply(vision))


def test_a_gradient_over_the_mat_is_kept_only_when_it_pays() -> None:
    g = np.array([[0.002, 0.0], [0.0, -0.002], [0.001, 0.001]])
    vision, probe = _mat_touches(np.random.default_rng(9), 24, np.array([0.5, 0.5, 0.0]), g)
    fit = fit_local_correction(vision, probe)
    assert not fit.correction.is_constant and fit.affine_loo_rms_mm is not None
    assert fit.affine_loo_rms_mm < fit.constant_loo_rms_mm
    flat = fit_local_correction(*_mat_touches(np.random.default_rng(10), 24, np.array([0.5, 0.5, 0.0])))
    assert flat.correction.is_constant
    with pytest.raises(LocalCorrectionError, match="at least 6 touches"):
        fit_local_correction(vision[:4], probe[:4])
    with pytest.raises(LocalCorrectionError, match="expected the fields"):
        LocalCorrection.from_json({"offset_mm": [0, 0, 0]})
