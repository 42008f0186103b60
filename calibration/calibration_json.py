"""The calibration file's JSON form: ``to_json_dict`` writes schema_version 2; ``from_json_dict`` reads
versions 1 and 2 and validates them strictly.

Layout (schema_version 2)::

    {"schema_version": 2, "created_utc": "2026-12-14T12:00:00Z",
     "camera": {"serial": "...", "width": 1280, "height": 720,
                "K": [[fx,0,cx],[0,fy,cy],[0,0,1]], "distortion": [k1,k2,p1,p2,k3]},
     "T_flange_camera": [[...4x4...]], "T_flange_probe": [[...]], "T_flange_gun": [[...]],
     "T_base_board": [[...]] | null,
     "depth_model": {"line": [a0, a1], "tilt": [gx, gy], "range_mm": [lo, hi],
                     "knots_mm": [...], "coefficients_mm": [...]} | null,
     "local_correction": {"offset_mm": [dx, dy, dz], "gradient": [[..2..] x3], "origin_xy_mm": [x, y],
                          "touches": n, "loo_rms_mm": r, "loo_max_mm": m} | null,
     "validation": {"validated_utc": "...Z", "passed": true,
                    "checks": [{"name": "mat.probe_max_mm", "figure": 0.9, "limit": 2.0, "unit": "mm",
                                "passed": true}, ...]} | null,
     "metrics": {...}}

Version 1 files (no depth model, local correction or validation record) still load: their depth is used uncorrected
and ``check_validated`` refuses them, saying why. Newer versions are refused with the version named.
Transforms are 4x4 row-major, mm. Unknown top-level keys are rejected (a typo must not pass silently).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from calibration.cell_calibration import TRANSFORMS, CellCalibration, check_rigid, json_or_none
from calibration.depth_model import DepthCalibrationError, DepthModel
from calibration.errors import CalibrationFileError, CalibrationVersionError
from calibration.gates import ValidationRecord, parse_utc
from calibration.local_correction import LocalCorrection, LocalCorrectionError
from vision.capture import CameraIntrinsics, CaptureError

Part = TypeVar("Part")

SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)
_KEYS_V1 = {"schema_version", "created_utc", "camera", *TRANSFORMS, "T_base_board", "metrics"}
_KEYS = {*_KEYS_V1, "depth_model", "local_correction", "validation"}
_OPTIONAL = {"T_base_board", "metrics", "depth_model", "local_correction", "validation"}


def to_json_dict(cal: CellCalibration) -> dict[str, Any]:
    intr = cal.intrinsics
    return {
        "schema_version": SCHEMA_VERSION,
        "created_utc": cal.created_utc.strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
        "camera": {"serial": cal.camera_serial, "width": intr.width, "height": intr.height,
                   "K": intr.K.tolist(), "distortion": list(intr.distortion)},
        **{name: np.asarray(getattr(cal, name)).tolist() for name in TRANSFORMS},
        "T_base_board": None if cal.T_base_board is None else cal.T_base_board.tolist(),
        "depth_model": json_or_none(cal.depth_model),
        "local_correction": json_or_none(cal.local_correction),
        "validation": json_or_none(cal.validation),
        "metrics": cal.metrics,
    }


def _optional_part(data: dict[str, Any], key: str, source: str, parse: Callable[[Any, str], Part],
                   error: type[Exception]) -> Part | None:
    """An optional section of the file, parsed; its own error becomes the file's (naming the section)."""
    if data.get(key) is None:
        return None
    try:
        return parse(data[key], f"{source}: {key}")
    except error as exc:
        raise CalibrationFileError(str(exc)) from None


def _parse_camera(data: Any, source: str) -> tuple[str, CameraIntrinsics]:
    if not isinstance(data, dict):
        raise CalibrationFileError(f"{source}: camera must be an object")
    missing = [k for k in ("serial", "width", "height", "K", "distortion") if k not in data]
    if missing:
        raise CalibrationFileError(f"{source}: camera is missing {', '.join(missing)}")
    serial = data["serial"]
    if not isinstance(serial, str) or not serial:
        raise CalibrationFileError(f"{source}: camera.serial must be a non-empty string")
    try:
        K = np.asarray(data["K"], dtype=float)
    except (TypeError, ValueError):
        raise CalibrationFileError(f"{source}: camera.K is not a numeric matrix") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise CalibrationFileError(f"{source}: camera.K must be a finite 3x3 matrix, got shape {K.shape}")
    if not np.allclose([K[0, 1], K[1, 0], K[2, 0], K[2, 1], K[2, 2]], [0, 0, 0, 0, 1]):
        raise CalibrationFileError(f"{source}: camera.K must be [[fx,0,cx],[0,fy,cy],[0,0,1]]")
    dist = data["distortion"]
    if not isinstance(dist, list) or not all(isinstance(d, int | float) and not isinstance(d, bool) for d in dist):
        raise CalibrationFileError(f"{source}: camera.distortion must be a list of numbers")
    try:
        intr = CameraIntrinsics.from_json(
            {"width": data["width"], "height": data["height"], "fx": float(K[0, 0]), "fy": float(K[1, 1]),
             "cx": float(K[0, 2]), "cy": float(K[1, 2]), "distortion": dist}, source=f"{source}: camera")
    except CaptureError as exc:
        raise CalibrationFileError(str(exc)) from None
    return serial, intr


def from_json_dict(data: Any, source: str = "calibration") -> CellCalibration:
    """Validate and build a calibration from its JSON form. Raises CalibrationFileError and subclasses."""
    if not isinstance(data, dict):
        raise CalibrationFileError(f"{source}: expected a JSON object, got {type(data).__name__}")
    if "schema_version" not in data:
        raise CalibrationVersionError(f"{source}: no schema_version (not a calibration file?)")
    version = data["schema_version"]
    if isinstance(version, bool) or version not in READABLE_VERSIONS:
        raise CalibrationVersionError(f"{source}: schema_version {version!r} is not supported "
                                      f"(this software reads versions {', '.join(map(str, READABLE_VERSIONS))}; "
                                      "a newer file needs newer software)")
    keys = _KEYS_V1 if version == 1 else _KEYS
    unknown = sorted(set(data) - keys)
    if unknown:
        raise CalibrationFileError(f"{source}: unknown field(s) {', '.join(unknown)}"
                                   + (" (a version 1 file has no such field)" if version == 1 and set(unknown) & _KEYS
                                      else ""))
    missing = sorted(k for k in keys - _OPTIONAL if k not in data)
    if missing:
        raise CalibrationFileError(f"{source}: missing field(s) {', '.join(missing)}")
    serial, intr = _parse_camera(data["camera"], source)
    transforms = {name: check_rigid(_matrix(data[name], f"{source}: {name}"), f"{source}: {name}")
                  for name in TRANSFORMS}
    board = data.get("T_base_board")
    T_base_board = None if board is None else check_rigid(_matrix(board, f"{source}: T_base_board"),
                                                          f"{source}: T_base_board")
    metrics = data.get("metrics", {})
    if not isinstance(metrics, dict):
        raise CalibrationFileError(f"{source}: metrics must be an object")
    depth_model = _optional_part(data, "depth_model", source, DepthModel.from_json, DepthCalibrationError)
    validation = None
    if data.get("validation") is not None:
        validation = ValidationRecord.from_json(data["validation"], source)
    local = _optional_part(data, "local_correction", source, LocalCorrection.from_json, LocalCorrectionError)
    return CellCalibration(serial, intr, transforms["T_flange_camera"], transforms["T_flange_probe"],
                           transforms["T_flange_gun"], T_base_board, metrics,
                           parse_utc(data["created_utc"], f"{source}: created_utc"), depth_model, validation, local)


def _matrix(value: Any, name: str) -> NDArray[np.float64]:
    if not isinstance(value, list) or not all(isinstance(row, list) for row in value):
        raise CalibrationFileError(f"{name}: expected a 4x4 list of lists")
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for row in value for x in row):
        raise CalibrationFileError(f"{name}: matrix entries must be numbers")
    try:
        return np.asarray(value, dtype=float)
    except ValueError:
        raise CalibrationFileError(f"{name}: rows have different lengths") from None


__all__ = ["READABLE_VERSIONS", "SCHEMA_VERSION", "from_json_dict", "to_json_dict"]
