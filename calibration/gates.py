"""What a calibration must have passed before the cell may tie with it, and the record of it.

The wizard measures; this module judges. Each check is one figure against one limit (pass when
figure ≤ limit), named ``<where>.<figure>`` (``mat.probe_max_mm``: the largest vision-vs-probe error at
the mat's crossings). A ``ValidationRecord`` holds every check the wizard ran, with the time (UTC),
and goes into the calibration file; ``check_validated`` is what ``rebar-cell run`` asks before a job:
every required check present and passed, or ``CalibrationNotValidated`` naming the first that is not.

The required set covers each link of the chain from pixel to tie: the lens (intrinsics), the camera on
the flange (hand-eye reprojection), the depth (its fit against the board plane, and the depth path at
touched board corners), the gun's TCP (no flagged touch, a tight fit), and the whole chain where the
cell works (the probe check at the mat's crossings through the corrected depth).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

from calibration.errors import CalibrationFileError, CalibrationNotValidated

if TYPE_CHECKING:
    from calibration.calibration_file import CellCalibration

REQUIRED_CHECKS: tuple[str, ...] = (
    "intrinsics.rms_px",
    "frame_alignment.flagged_touches",
    "hand_eye.reprojection_rms_px",
    "depth.cv_rms_mm",
    "depth.view_bias_max_mm",
    "gun_tcp.flagged_touches",
    "gun_tcp.std_max_mm",
    "board.probe_max_mm",
    "board.depth_probe_rms_mm",
    "board.depth_probe_max_mm",
    "mat.probe_rms_mm",
    "mat.probe_xy_max_mm",
    "mat.probe_max_mm",
    "mat.correction_mm",
)
"""The checks ``check_validated`` insists on (a file made by the wizard records them all)."""


@dataclass(frozen=True)
class GateLimits:
    """The limits the wizard's checks are judged against (mm, px; counts for flagged touches).

    ``intrinsics_rms_px``: a reprojection RMS above it means bad corners or a wrong lens model.
    ``hand_eye_reprojection_rms_px``: the joint refinement's RMS; above it, arm poses, intrinsics and
    views disagree. ``depth_cv_rms_mm``: the depth correction's held-out error (each board view's
    patches against a model fitted without that view: what an unseen view shows).
    ``depth_view_bias_max_mm``: the largest mean residual of one board view after the correction (a gross
    check: a tilted view carries a registration effect of its own, and the range's ends are looser).
    ``gun_tcp_std_max_mm``: the gun TCP's largest 1σ component from its fit.
    ``board_probe_max_mm``: the largest vision-vs-probe error at the board's hold-out corners through PnP.
    Through the corrected depth, ``board_depth_probe_rms_mm`` (a depth error is systematic and shows in
    the RMS) and ``board_depth_probe_max_mm`` (a gross limit at any one corner). These run before the
    local correction, so they carry the arm's kinematic error at the board (up to about 1 mm by UR's
    figures, and the view pose's orientation error levered over the camera's range) on top of the probe's
    ~0.5 mm and the depth's own residual: a one-corner 2 mm limit there would refuse cells whose corrected
    chain at the mat is well inside its limits. At the mat's crossings, through the
    cell's vision (the checks that matter most): ``mat_probe_rms_mm`` (a calibration error is systematic
    and shows in the RMS over all touches; the probe's own noise gives ~0.5 mm), ``mat_probe_xy_max_mm``
    (the lateral part at any crossing: what no touch-off can fix) and ``mat_probe_max_mm`` (a gross limit
    for any one crossing, whose vision may err on its own). ``mat_displacement_max_mm``:
    the paper's displacement test on the mat (a sanity check: it cannot see an offset).
    ``mat_correction_max_mm``: the largest local correction of the vision's points believed (a larger one
    means a step went wrong, not that the arm is that far off). ``flagged_touches``:
    how many flagged touches a fit may keep (none).
    """

    intrinsics_rms_px: float = 0.3
    hand_eye_reprojection_rms_px: float = 0.5
    depth_cv_rms_mm: float = 0.75
    depth_view_bias_max_mm: float = 1.5
    gun_tcp_std_max_mm: float = 0.25
    board_probe_max_mm: float = 2.0
    board_depth_probe_rms_mm: float = 1.5
    board_depth_probe_max_mm: float = 3.0
    mat_probe_rms_mm: float = 1.0
    mat_probe_xy_max_mm: float = 2.0
    mat_probe_max_mm: float = 3.0
    mat_displacement_max_mm: float = 1.0
    mat_correction_max_mm: float = 3.0
    flagged_touches: int = 0


@dataclass(frozen=True)
class CheckResult:
    """One check: ``figure`` (in ``unit``) against ``limit``; passed when figure ≤ limit (and finite)."""

    name: str
    figure: float
    limit: float
    unit: str

    @property
    def passed(self) -> bool:
        return math.isfinite(self.figure) and self.figure <= self.limit

    def describe(self) -> str:
        verdict = "pass" if self.passed else "FAIL"
        return f"{self.name} = {self.figure:.3g} {self.unit} (limit {self.limit:.3g} {self.unit}): {verdict}"

    def to_json(self) -> dict[str, Any]:
        figure = self.figure if math.isfinite(self.figure) else None
        return {"name": self.name, "figure": figure, "limit": self.limit, "unit": self.unit, "passed": self.passed}


@dataclass(frozen=True)
class ValidationRecord:
    """The checks run on a calibration and when (timezone-aware UTC)."""

    checks: tuple[CheckResult, ...]
    validated_utc: datetime = field(default_factory=lambda: datetime.now(UTC))

    def __post_init__(self) -> None:
        if self.validated_utc.tzinfo is None:
            raise CalibrationFileError("validation.validated_utc must be timezone-aware (UTC)")
        names = [c.name for c in self.checks]
        if len(set(names)) != len(names):
            raise CalibrationFileError(f"validation: a check is recorded twice ({names})")

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> tuple[CheckResult, ...]:
        return tuple(c for c in self.checks if not c.passed)

    def get(self, name: str) -> CheckResult | None:
        return next((c for c in self.checks if c.name == name), None)

    def with_checks(self, more: Iterable[CheckResult]) -> ValidationRecord:
        """A record with ``more`` added (a check of the same name replaced), dated now."""
        extra = list(more)
        names = {c.name for c in extra}
        return ValidationRecord(tuple(c for c in self.checks if c.name not in names) + tuple(extra))

    def to_json(self) -> dict[str, Any]:
        return {"validated_utc": self.validated_utc.strftime("%Y-%m-%dT%H:%M:%S.%fZ"), "passed": self.passed,
                "checks": [c.to_json() for c in self.checks]}

    @classmethod
    def from_json(cls, data: Any, source: str) -> ValidationRecord:
        """Raises CalibrationFileError naming the field when ``data`` is malformed."""
        if not isinstance(data, dict) or not isinstance(data.get("checks"), list):
            raise CalibrationFileError(f"{source}: validation must be an object with a list of checks")
        unknown = sorted(set(data) - {"validated_utc", "passed", "checks"})
        if unknown:
            raise CalibrationFileError(f"{source}: validation has unknown field(s) {', '.join(unknown)}")
        checks = []
        for i, c in enumerate(data["checks"]):
            where = f"{source}: validation.checks[{i}]"
            if not isinstance(c, dict) or set(c) - {"name", "figure", "limit", "unit", "passed"} \
                    or not {"name", "figure", "limit", "unit"} <= set(c):
                raise CalibrationFileError(f"{where} must have name, figure, limit, unit (and passed)")
            if not isinstance(c["name"], str) or not isinstance(c["unit"], str):
                raise CalibrationFileError(f"{where}: name and unit must be strings")
            figure = c["figure"]
            if figure is None:
                figure = float("nan")  # a figure that could not be measured fails its check
            for key, value in (("figure", figure), ("limit", c["limit"])):
                if not isinstance(value, int | float) or isinstance(value, bool):
                    raise CalibrationFileError(f"{where}: {key} must be a number")
            checks.append(CheckResult(c["name"], float(figure), float(c["limit"]), c["unit"]))
        return cls(tuple(checks), parse_utc(data.get("validated_utc"), f"{source}: validation.validated_utc"))


def parse_utc(value: Any, where: str) -> datetime:
    """A calibration file's time stamp: an ISO 8601 string with its timezone, as UTC.

    Raises:
        CalibrationFileError: not a string, not ISO 8601, or without a timezone (``where`` names the field).
    """
    if not isinstance(value, str):
        raise CalibrationFileError(f"{where} must be an ISO 8601 string, got {value!r}")
    try:
        t = datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise CalibrationFileError(f"{where} {value!r} is not ISO 8601") from None
    if t.tzinfo is None:
        raise CalibrationFileError(f"{where} {value!r} has no timezone (must be UTC)")
    return t.astimezone(UTC)


def check_validated(calibration: CellCalibration, required: Sequence[str] = REQUIRED_CHECKS) -> None:
    """Refuse a calibration that has not passed validation.

    Raises:
        CalibrationNotValidated: the calibration holds no validation record (a file from before the
            gates, or one built from known values), a required check is missing, or any recorded check
            failed. ``check`` names it; the message says what to do.
    """
    record = calibration.validation
    if record is None:
        raise CalibrationNotValidated(
            "the calibration holds no validation record (made before validation was recorded, or written "
            "from known values): run `rebar-cell calibrate`", None)
    for check in record.checks:
        if not check.passed:
            raise CalibrationNotValidated(f"the calibration failed its validation: {check.describe()}; "
                                          "recalibrate", check.name)
    for name in required:
        if record.get(name) is None:
            raise CalibrationNotValidated(f"the calibration's validation lacks the check {name!r}: "
                                          "recalibrate with this software's wizard", name)


__all__ = ["REQUIRED_CHECKS", "CalibrationNotValidated", "CheckResult", "GateLimits", "ValidationRecord",
           "check_validated", "parse_utc"]
