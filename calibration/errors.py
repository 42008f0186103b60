"""The calibration file's errors, in one place so that the file, the gates and their callers share them.

``CalibrationError`` is a ``ValueError``: a calibration that cannot be used is bad input, not a device
fault. ``calibration.calibration_file`` re-exports every class here.
"""

from __future__ import annotations


class CalibrationError(ValueError):
    """Base of the calibration-file errors."""


class CalibrationFileError(CalibrationError):
    """The file is unreadable or malformed; the message names the file and the field."""


class CalibrationFileMissing(CalibrationFileError, FileNotFoundError):
    """There is no calibration file at the path."""


class CalibrationVersionError(CalibrationFileError):
    """The file's schema_version is not one this software reads."""


class CalibrationMismatch(CalibrationError):
    """The calibration was made with another camera than the one connected."""


class CalibrationStale(CalibrationError):
    """The calibration is older than allowed (or dated in the future)."""


class CalibrationStaleWarning(UserWarning):
    """The calibration is older than the warning limit."""


class CalibrationNotValidated(CalibrationError):
    """The calibration has not passed its validation: ``check`` names the check that failed or is
    missing (None when the file holds no validation record at all)."""

    def __init__(self, message: str, check: str | None = None) -> None:
        super().__init__(message)
        self.check = check


__all__ = ["CalibrationError", "CalibrationFileError", "CalibrationFileMissing", "CalibrationMismatch",
           "CalibrationNotValidated", "CalibrationStale", "CalibrationStaleWarning", "CalibrationVersionError"]
