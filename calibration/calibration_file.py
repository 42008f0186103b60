"""The cell's calibration file: versioned JSON, written atomically, validated strictly on load.

One file per cell holds everything geometric the cell believes: the camera it was made with (serial,
image size, K, distortion), where the camera, probe and gun sit on the flange, where the board was in
base, the ToF depth correction, the local correction of the vision's tie points, what was validated
(each check's figure, limit and verdict, and when), the calibration's own metrics, and when it was made
(ISO 8601, UTC). The cell refuses to run on a file
made for another camera (``CalibrationMismatch``), warns or refuses when it is old, and refuses one
that has not passed validation (``calibration.gates.check_validated``).

Saving keeps the file it replaces beside it as ``<name>.<n>`` (n = 1, 2, ...; the highest is the newest).

The calibration itself is ``calibration.cell_calibration``'s, its JSON form (the layout, the versions)
``calibration.calibration_json``'s, the camera and age checks ``calibration.calibration_checks``'; this
module saves and loads the file, and every name it had stays importable from here.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from calibration.atomic_file import write_text_atomically
from calibration.calibration_checks import check_matches_camera, check_staleness
from calibration.calibration_json import READABLE_VERSIONS, SCHEMA_VERSION, from_json_dict, to_json_dict
from calibration.cell_calibration import CellCalibration, calibration_from_known, check_rigid
from calibration.depth_model import DepthModel
from calibration.errors import (
    CalibrationError,
    CalibrationFileError,
    CalibrationFileMissing,
    CalibrationMismatch,
    CalibrationNotValidated,
    CalibrationStale,
    CalibrationStaleWarning,
    CalibrationVersionError,
)
from calibration.gates import REQUIRED_CHECKS, CheckResult, ValidationRecord, check_validated


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def save_calibration(path: str | os.PathLike[str], cal: CellCalibration, *, keep_previous: bool = True) -> Path:
    """Write ``cal`` to ``path`` atomically: a temp file in the same folder, fsync, then os.replace.

    With ``keep_previous`` an existing file is kept beside it as ``<name>.<n>`` (the next free n, so
    ``.1`` is the oldest and the highest the newest): a hard link made just before the replace (a copy
    where links are not supported), removed again if the replace fails. An interrupted or failed write
    leaves the existing file untouched and no archive or temp file behind.

    Raises:
        CalibrationFileError: the metrics are not JSON-serialisable (nothing is written).
        OSError: the folder is not writable.
    """
    target = Path(path)
    try:
        text = json.dumps(to_json_dict(cal), indent=2, default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise CalibrationFileError(f"{target}: cannot serialise calibration: {exc}") from None
    archive = _archive_previous(target) if keep_previous and target.exists() else None
    try:
        return write_text_atomically(target, text + "\n")
    except BaseException:
        if archive is not None:
            archive.unlink(missing_ok=True)
        raise


def previous_versions(path: str | os.PathLike[str]) -> list[Path]:
    """The archived versions of the calibration file at ``path``, oldest first."""
    target = Path(path)
    numbered = []
    for p in target.parent.glob(f"{target.name}.*"):
        suffix = p.name[len(target.name) + 1:]
        if suffix.isdigit():
            numbered.append((int(suffix), p))
    return [p for _, p in sorted(numbered)]


def _archive_previous(target: Path) -> Path:
    import shutil

    existing = previous_versions(target)
    n = int(existing[-1].name.rsplit(".", 1)[1]) + 1 if existing else 1
    archive = target.with_name(f"{target.name}.{n}")
    try:
        os.link(target, archive)
    except OSError:
        shutil.copy2(target, archive)
    return archive


def load_calibration(path: str | os.PathLike[str]) -> CellCalibration:
    """Read and strictly validate a calibration file.

    Raises:
        CalibrationFileMissing: no file at ``path``.
        CalibrationVersionError: missing or unsupported schema_version.
        CalibrationFileError: not JSON, or a field missing, unknown, malformed, or non-rigid.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationFileMissing(f"{p}: no calibration file (run the calibration wizard)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationFileError(f"{p}: cannot read: {exc}") from None
    try:
        data = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise CalibrationFileError(f"{p}: not valid JSON: {exc}") from None
    except ValueError as exc:
        raise CalibrationFileError(f"{p}: {exc}") from None
    return from_json_dict(data, str(p))


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} in the file")


__all__ = [
    "READABLE_VERSIONS",
    "REQUIRED_CHECKS",
    "SCHEMA_VERSION",
    "CalibrationError",
    "CalibrationFileError",
    "CalibrationFileMissing",
    "CalibrationMismatch",
    "CalibrationNotValidated",
    "CalibrationStale",
    "CalibrationStaleWarning",
    "CalibrationVersionError",
    "CellCalibration",
    "CheckResult",
    "DepthModel",
    "ValidationRecord",
    "calibration_from_known",
    "check_matches_camera",
    "check_rigid",
    "check_staleness",
    "check_validated",
    "from_json_dict",
    "load_calibration",
    "previous_versions",
    "save_calibration",
    "to_json_dict",
]
