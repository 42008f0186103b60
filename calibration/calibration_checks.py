"""Whether the cell may run on the calibration it loaded: made for the camera that is connected
(``check_matches_camera``), and not too old nor dated in the future (``check_staleness``). Whether it
passed validation is ``calibration.gates.check_validated``'s question.
"""

from __future__ import annotations

import warnings
from datetime import datetime, timedelta

from calibration.cell_calibration import CellCalibration
from calibration.errors import CalibrationMismatch, CalibrationStale, CalibrationStaleWarning


def check_matches_camera(cal: CellCalibration, serial: str) -> None:
    """Raises CalibrationMismatch if ``cal`` was made for another camera than ``serial``."""
    if cal.camera_serial != serial:
        raise CalibrationMismatch(f"the calibration was made for camera {cal.camera_serial!r} but camera "
                                  f"{serial!r} is connected: recalibrate (or connect the right camera)")


def _describe(age: timedelta) -> str:
    days = age.total_seconds() / 86400
    return f"{days:.1f} days" if days >= 1 else f"{age.total_seconds() / 3600:.1f} hours"


def check_staleness(
    cal: CellCalibration,
    *,
    warn_after: timedelta | None = timedelta(days=7),
    fail_after: timedelta | None = timedelta(days=30),
    now: datetime | None = None,
    future_tolerance: timedelta = timedelta(minutes=5),
) -> timedelta:
    """The calibration's age; warns (``CalibrationStaleWarning``) past ``warn_after``.

    Raises:
        CalibrationStale: older than ``fail_after``, or dated more than ``future_tolerance`` ahead.
    """
    age = cal.age(now)
    if age < -future_tolerance:
        raise CalibrationStale(f"the calibration is dated {_describe(-age)} in the future "
                               f"({cal.created_utc.isoformat()}): check the clock")
    if fail_after is not None and age > fail_after:
        raise CalibrationStale(f"the calibration is {_describe(age)} old (limit {_describe(fail_after)}): recalibrate")
    if warn_after is not None and age > warn_after:
        warnings.warn(f"the calibration is {_describe(age)} old (recalibrate after {_describe(warn_after)})",
                      CalibrationStaleWarning, stacklevel=2)
    return age


__all__ = ["check_matches_camera", "check_staleness"]
