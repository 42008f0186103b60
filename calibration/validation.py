"""Validating a calibration: the paper's displacement test, and the probe-touch accuracy check.

The displacement test (the paper's Table 3) moves by a commanded distance and compares the distance
the vision chain measures. It is a sanity check only: a constant offset in the calibration moves both
measurements equally and cancels, so the test **cannot see** it, and tilt or scale errors show only
faintly over 50-60 mm. Accuracy is proven by the probe check: at ≥ 9 hold-out points spread over the
view, the vision chain's position is compared with the probe's, reporting RMS, p95 and max, with XY and
Z separately (a ToF camera's errors are mostly along its axis, i.e. in Z for a downward camera).

Units: mm; positions in the base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

DISPLACEMENT_NOTE = (
    "The displacement test compares distances, so a constant offset of the whole calibration cancels "
    "out: it cannot see one. It is a sanity check; accuracy comes from the probe check."
)


class ValidationError(ValueError):
    """Validation data are malformed or too few to judge."""


def _points(a: ArrayLike, name: str) -> NDArray[np.float64]:
    p = np.asarray(a, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValidationError(f"{name} must be (N, 3) points in mm, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValidationError(f"{name} contains NaN or infinite values")
    return p


def _xyz(p: NDArray[np.float64]) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


@dataclass(frozen=True)
class DisplacementRow:
    """One row of the paper's Table 3 (mm): where the point was measured before and after the move, the
    commanded and measured displacement lengths, and the inaccuracy |measured − commanded|.
    ``vector_error_mm`` is the length of the difference of the displacement vectors (direction too)."""

    original_mm: tuple[float, float, float]
    moved_mm: tuple[float, float, float]
    commanded_mm: float
    measured_mm: float
    inaccuracy_mm: float
    vector_error_mm: float

    def as_dict(self) -> dict[str, object]:
        return {"original_mm": list(self.original_mm), "moved_mm": list(self.moved_mm),
                "commanded_mm": self.commanded_mm, "measured_mm": self.measured_mm,
                "inaccuracy_mm": self.inaccuracy_mm, "vector_error_mm": self.vector_error_mm}


@dataclass(frozen=True)
class DisplacementReport:
    rows: tuple[DisplacementRow, ...]
    mean_inaccuracy_mm: float
    max_inaccuracy_mm: float
    note: str = DISPLACEMENT_NOTE

    def as_dict(self) -> dict[str, object]:
        return {"rows": [r.as_dict() for r in self.rows], "mean_inaccuracy_mm": self.mean_inaccuracy_mm,
                "max_inaccuracy_mm": self.max_inaccuracy_mm, "note": self.note}


def displacement_test(original_mm: ArrayLike, moved_mm: ArrayLike, commanded_mm: ArrayLike) -> DisplacementReport:
    """Rows of the displacement test. ``commanded_mm`` is (N, 3) commanded displacement vectors.

    Raises:
        ValidationError: shapes disagree, no rows, or a commanded displacement is zero.
    """
    a, b, d = _points(original_mm, "original points"), _points(moved_mm, "moved points"), _points(
        commanded_mm, "commanded displacements")
    if not (a.shape == b.shape == d.shape):
        raise ValidationError(f"displacement test needs equal row counts, got {len(a)}, {len(b)}, {len(d)}")
    if len(a) == 0:
        raise ValidationError("displacement test needs at least one row")
    cmd_len = np.linalg.norm(d, axis=1)
    if np.any(cmd_len < 1e-6):
        raise ValidationError("a commanded displacement is zero; the test needs a real move")
    meas = b - a
    meas_len = np.linalg.norm(meas, axis=1)
    rows = tuple(
        DisplacementRow(_xyz(a[i]), _xyz(b[i]), float(cmd_len[i]), float(meas_len[i]),
                        float(abs(meas_len[i] - cmd_len[i])), float(np.linalg.norm(meas[i] - d[i])))
        for i in range(len(a))
    )
    inacc = np.array([r.inaccuracy_mm for r in rows])
    return DisplacementReport(rows, float(inacc.mean()), float(inacc.max()))


@dataclass(frozen=True)
class ProbeCheck:
    """Vision vs probe at hold-out points (mm): 3D RMS / p95 / max, the XY and Z parts separately, and
    pass/fail against ``tolerance_mm`` (pass = the 3D max is within it). ``errors_mm`` is (N, 3)
    vision − probe, base frame."""

    points: int
    rms_mm: float
    p95_mm: float
    max_mm: float
    xy_rms_mm: float
    xy_max_mm: float
    z_rms_mm: float
    z_max_mm: float
    mean_error_mm: tuple[float, float, float]
    tolerance_mm: float
    passed: bool
    errors_mm: NDArray[np.float64]

    def as_dict(self) -> dict[str, object]:
        return {"points": self.points, "rms_mm": self.rms_mm, "p95_mm": self.p95_mm, "max_mm": self.max_mm,
                "xy_rms_mm": self.xy_rms_mm, "xy_max_mm": self.xy_max_mm, "z_rms_mm": self.z_rms_mm,
                "z_max_mm": self.z_max_mm, "mean_error_mm": list(self.mean_error_mm),
                "tolerance_mm": self.tolerance_mm, "passed": self.passed}


def probe_check(
    vision_mm: ArrayLike, probe_mm: ArrayLike, *, tolerance_mm: float = 2.0, min_points: int = 9
) -> ProbeCheck:
    """Compare vision-measured points with the probe's touches of the same points.

    Raises:
        ValidationError: shapes disagree or fewer than ``min_points`` points.
    """
    v, p = _points(vision_mm, "vision points"), _points(probe_mm, "probe points")
    if v.shape != p.shape:
        raise ValidationError(f"{len(v)} vision points but {len(p)} probe points")
    if len(v) < min_points:
        raise ValidationError(f"the probe check needs at least {min_points} hold-out points, got {len(v)}")
    e = v - p
    d3 = np.linalg.norm(e, axis=1)
    dxy = np.linalg.norm(e[:, :2], axis=1)
    dz = np.abs(e[:, 2])
    max_mm = float(d3.max())
    return ProbeCheck(
        points=len(v), rms_mm=float(np.sqrt(np.mean(d3**2))), p95_mm=float(np.percentile(d3, 95)), max_mm=max_mm,
        xy_rms_mm=float(np.sqrt(np.mean(dxy**2))), xy_max_mm=float(dxy.max()),
        z_rms_mm=float(np.sqrt(np.mean(dz**2))), z_max_mm=float(dz.max()),
        mean_error_mm=tuple(float(x) for x in e.mean(axis=0)),  # type: ignore[arg-type]
        tolerance_mm=tolerance_mm, passed=max_mm <= tolerance_mm, errors_mm=e,
    )
