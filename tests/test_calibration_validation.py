"""Validation maths: the paper's displacement test (blind to offsets) and the probe-touch check."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.validation import DISPLACEMENT_NOTE, ValidationError, displacement_test, probe_check


def test_displacement_rows_like_the_papers_table_3() -> None:
    original = np.array([[100.0, 200.0, -500.0], [150.0, 220.0, -500.0]])
    commanded = np.array([[50.0, 0.0, 0.0], [0.0, 60.0, 0.0]])
    moved = original + commanded + np.array([[0.3, 0.0, 0.0], [0.0, -0.2, 0.1]])
    report = displacement_test(original, moved, commanded)
    assert len(report.rows) == 2
    row = report.rows[0]
    assert row.original_mm == (100.0, 200.0, -500.0) and row.moved_mm == (150.3, 200.0, -500.0)
    assert row.commanded_mm == 50.0 and row.measured_mm == pytest.approx(50.3)
    assert row.inaccuracy_mm == pytest.approx(0.3) and row.vector_error_mm == pytest.approx(0.3)
    assert report.rows[1].measured_mm == pytest.approx(np.hypot(59.8, 0.1))
    assert report.max_inaccuracy_mm == pytest.approx(0.3)
    assert report.as_dict()["rows"][0]["commanded_mm"] == 50.0
    assert "cannot see" in report.note and report.note == DISPLACEMENT_NOTE


def test_displacement_test_cannot_see_a_constant_offset_but_the_probe_check_can() -> None:
    rng = np.random.default_rng(0)
    truth = rng.uniform([-200, -200, -600], [200, 200, -550], (12, 3))
    commanded = np.tile([50.0, 0.0, 0.0], (12, 1))
    offset = np.array([3.0, -2.0, 1.5])  # a calibration that is wrong by a constant 3.9 mm
    report = displacement_test(truth + offset, truth + commanded + offset, commanded)
    assert report.max_inaccuracy_mm < 1e-9  # perfectly "accurate"...
    check = probe_check(truth + offset, truth)
    assert not check.passed and check.max_mm == pytest.approx(np.linalg.norm(offset))  # ...but 3.9 mm off


def test_probe_check_statistics_split_xy_and_z() -> None:
    probe = np.zeros((10, 3))
    errors = np.zeros((10, 3))
    errors[:, 0] = 0.3
    errors[:, 2] = np.linspace(-0.5, 0.5, 10)
    errors[9] = [1.2, 0.0, 0.0]
    check = probe_check(probe + errors, probe, tolerance_mm=2.0)
    d3 = np.linalg.norm(errors, axis=1)
    assert check.points == 10 and check.passed
    assert check.rms_mm == pytest.approx(np.sqrt(np.mean(d3**2)))
    assert check.max_mm == pytest.approx(1.2) and check.p95_mm == pytest.approx(np.percentile(d3, 95))
    assert check.xy_max_mm == pytest.approx(1.2) and check.z_max_mm == pytest.approx(0.5)
    assert check.xy_rms_mm == pytest.approx(np.sqrt((9 * 0.09 + 1.44) / 10))
    assert check.as_dict()["passed"] is True
    assert not probe_check(probe + errors, probe, tolerance_mm=1.0).passed


def test_probe_check_needs_nine_points_and_matching_shapes() -> None:
    with pytest.raises(ValidationError, match="at least 9 hold-out points, got 8"):
        probe_check(np.zeros((8, 3)), np.zeros((8, 3)))
    with pytest.raises(ValidationError, match="10 vision points but 9 probe points"):
        probe_check(np.zeros((10, 3)), np.zeros((9, 3)))
    with pytest.raises(ValidationError, match=r"\(N, 3\)"):
        probe_check(np.zeros((10, 2)), np.zeros((10, 2)))


def test_displacement_test_rejects_bad_input() -> None:
    with pytest.raises(ValidationError, match="zero"):
        displacement_test(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(ValidationError, match="equal row counts"):
        displacement_test(np.zeros((2, 3)), np.zeros((1, 3)), np.ones((1, 3)))
    with pytest.raises(ValidationError, match="NaN"):
        displacement_test(np.full((1, 3), np.nan), np.zeros((1, 3)), np.ones((1, 3)))
