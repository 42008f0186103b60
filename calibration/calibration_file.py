"""The cell's calibration file: versioned JSON, written atomically, validated strictly on load.

One file per cell holds everything geometric the cell believes: the camera it was made with (serial,
image size, K, distortion), where the camera, probe and gun sit on the flange, where the board was in
base, the calibration's own metrics, and when it was made (ISO 8601, UTC). The cell refuses to run on
a file made for another camera (``CalibrationMismatch``) and warns or refuses when it is old.

Layout (schema_version 1)::

    {"schema_version": 1, "created_utc": "2026-12-14T12:00:00Z",
     "camera": {"serial": "...", "width": 1280, "height": 720,
                "K": [[fx,0,cx],[0,fy,cy],[0,0,1]], "distortion": [k1,k2,p1,p2,k3]},
     "T_flange_camera": [[...4x4...]], "T_flange_probe": [[...]], "T_flange_gun": [[...]],
     "T_base_board": [[...]] | null, "metrics": {...}}

Transforms are 4x4 row-major, mm. Unknown top-level keys are rejected (a typo must not pass silently).
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibration.atomic_file import write_text_atomically
from calibration.transforms import Matrix4
from vision.capture import CameraIntrinsics, CaptureError

SCHEMA_VERSION = 1
_TRANSFORMS = ("T_flange_camera", "T_flange_probe", "T_flange_gun")
_KEYS = {"schema_version", "created_utc", "camera", *_TRANSFORMS, "T_base_board", "metrics"}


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


def check_rigid(T: ArrayLike, name: str, tol: float = 1e-6) -> Matrix4:
    """``T`` as a float 4x4 rigid transform.

    Raises:
        CalibrationFileError: wrong shape, non-finite, bottom row not (0,0,0,1), or rotation not
            orthonormal with determinant +1 (within ``tol``).
    """
    try:
        M = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationFileError(f"{name}: not a numeric matrix") from None
    if M.shape != (4, 4):
        raise CalibrationFileError(f"{name}: expected a 4x4 matrix, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise CalibrationFileError(f"{name}: contains NaN or infinite values")
    if not np.allclose(M[3], [0, 0, 0, 1], atol=tol):
        raise CalibrationFileError(f"{name}: bottom row must be [0, 0, 0, 1], got {M[3].tolist()}")
    R = M[:3, :3]
    ortho = float(np.abs(R.T @ R - np.eye(3)).max())
    if ortho > tol:
        raise CalibrationFileError(f"{name}: rotation is not orthonormal (|RᵀR − I| = {ortho:.2e})")
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > tol:
        raise CalibrationFileError(f"{name}: rotation has determinant {det:.6f} (a reflection?), expected +1")
    return M


@dataclass(frozen=True, eq=False)
class CellCalibration:
    """Everything the cell believes about its geometry. Transforms are 4x4, mm (``T_a_b``: b into a).

    ``T_base_board`` is where the calibration board was (None if not measured). ``metrics`` holds the
    calibration's own figures (JSON-serialisable). ``created_utc`` is timezone-aware UTC.
    """

    camera_serial: str
    intrinsics: CameraIntrinsics
    T_flange_camera: Matrix4
    T_flange_probe: Matrix4
    T_flange_gun: Matrix4
    T_base_board: Matrix4 | None = None
    metrics: dict[str, Any] = field(default_factory=dict)
    created_utc: datetime = field(default_factory=lambda: datetime.now(UTC))

    def __post_init__(self) -> None:
        if not isinstance(self.camera_serial, str) or not self.camera_serial:
            raise CalibrationFileError("camera_serial must be a non-empty string")
        for name in _TRANSFORMS:
            M = check_rigid(getattr(self, name), name)
            M.setflags(write=False)
            object.__setattr__(self, name, M)
        if self.T_base_board is not None:
            M = check_rigid(self.T_base_board, "T_base_board")
            M.setflags(write=False)
            object.__setattr__(self, "T_base_board", M)
        if self.created_utc.tzinfo is None:
            raise CalibrationFileError("created_utc must be timezone-aware (UTC)")
        object.__setattr__(self, "created_utc", self.created_utc.astimezone(UTC))

    def approx_equal(self, other: CellCalibration, tol: float = 1e-9) -> bool:
        """Same camera, intrinsics, transforms (within ``tol``), metrics and date (to the second)."""
        def same(a: Matrix4 | None, b: Matrix4 | None) -> bool:
            return (a is None and b is None) or (a is not None and b is not None and np.allclose(a, b, atol=tol))
        return (self.camera_serial == other.camera_serial and self.intrinsics == other.intrinsics
                and all(same(getattr(self, n), getattr(other, n)) for n in (*_TRANSFORMS, "T_base_board"))
                and self.metrics == other.metrics
                and abs((self.created_utc - other.created_utc).total_seconds()) < 1.0)

    def age(self, now: datetime | None = None) -> timedelta:
        return (now or datetime.now(UTC)) - self.created_utc


def calibration_from_known(
    camera_serial: str,
    intrinsics: CameraIntrinsics,
    T_flange_camera: ArrayLike,
    T_flange_probe: ArrayLike,
    T_flange_gun: ArrayLike,
    T_base_board: ArrayLike | None = None,
    metrics: dict[str, Any] | None = None,
    created_utc: datetime | None = None,
) -> CellCalibration:
    """A calibration from values known by other means (the sim rig's truth, a CAD model, a datasheet).

    ``metrics`` defaults to ``{"source": "known"}`` so a file written this way says it was not measured.
    """
    return CellCalibration(
        camera_serial=camera_serial, intrinsics=intrinsics,
        T_flange_camera=np.array(T_flange_camera, dtype=float), T_flange_probe=np.array(T_flange_probe, dtype=float),
        T_flange_gun=np.array(T_flange_gun, dtype=float),
        T_base_board=None if T_base_board is None else np.array(T_base_board, dtype=float),
        metrics=dict(metrics) if metrics is not None else {"source": "known"},
        created_utc=created_utc or datetime.now(UTC),
    )


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def to_json_dict(cal: CellCalibration) -> dict[str, Any]:
    intr = cal.intrinsics
    return {
        "schema_version": SCHEMA_VERSION,
        "created_utc": cal.created_utc.strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
        "camera": {"serial": cal.camera_serial, "width": intr.width, "height": intr.height,
                   "K": intr.K.tolist(), "distortion": list(intr.distortion)},
        **{name: np.asarray(getattr(cal, name)).tolist() for name in _TRANSFORMS},
        "T_base_board": None if cal.T_base_board is None else cal.T_base_board.tolist(),
        "metrics": cal.metrics,
    }


def save_calibration(path: str | os.PathLike[str], cal: CellCalibration) -> Path:
    """Write ``cal`` to ``path`` atomically: a temp file in the same folder, fsync, then os.replace.

    An interrupted or failed write leaves any existing file untouched.

    Raises:
        CalibrationFileError: the metrics are not JSON-serialisable (nothing is written).
        OSError: the folder is not writable.
    """
    target = Path(path)
    try:
        text = json.dumps(to_json_dict(cal), indent=2, default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise CalibrationFileError(f"{target}: cannot serialise calibration: {exc}") from None
    return write_text_atomically(target, text + "\n")


def _parse_time(value: Any, source: str) -> datetime:
    if not isinstance(value, str):
        raise CalibrationFileError(f"{source}: created_utc must be an ISO 8601 string, got {value!r}")
    try:
        t = datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise CalibrationFileError(f"{source}: created_utc {value!r} is not ISO 8601") from None
    if t.tzinfo is None:
        raise CalibrationFileError(f"{source}: created_utc {value!r} has no timezone (must be UTC)")
    return t.astimezone(UTC)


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
    if version != SCHEMA_VERSION or isinstance(version, bool):
        raise CalibrationVersionError(f"{source}: schema_version {version!r} is not supported "
                                      f"(this software reads version {SCHEMA_VERSION})")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise CalibrationFileError(f"{source}: unknown field(s) {', '.join(unknown)}")
    missing = sorted(k for k in _KEYS - {"T_base_board", "metrics"} if k not in data)
    if missing:
        raise CalibrationFileError(f"{source}: missing field(s) {', '.join(missing)}")
    serial, intr = _parse_camera(data["camera"], source)
    transforms = {name: check_rigid(_matrix(data[name], f"{source}: {name}"), f"{source}: {name}")
                  for name in _TRANSFORMS}
    board = data.get("T_base_board")
    T_base_board = None if board is None else check_rigid(_matrix(board, f"{source}: T_base_board"),
                                                          f"{source}: T_base_board")
    metrics = data.get("metrics", {})
    if not isinstance(metrics, dict):
        raise CalibrationFileError(f"{source}: metrics must be an object")
    return CellCalibration(serial, intr, transforms["T_flange_camera"], transforms["T_flange_probe"],
                           transforms["T_flange_gun"], T_base_board, metrics,
                           _parse_time(data["created_utc"], source))


def _matrix(value: Any, name: str) -> NDArray[np.float64]:
    if not isinstance(value, list) or not all(isinstance(row, list) for row in value):
        raise CalibrationFileError(f"{name}: expected a 4x4 list of lists")
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for row in value for x in row):
        raise CalibrationFileError(f"{name}: matrix entries must be numbers")
    try:
        return np.asarray(value, dtype=float)
    except ValueError:
        raise CalibrationFileError(f"{name}: rows have different lengths") from None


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


__all__ = [
    "SCHEMA_VERSION", "CalibrationError", "CalibrationFileError", "CalibrationFileMissing", "CalibrationMismatch",
    "CalibrationStale", "CalibrationStaleWarning", "CalibrationVersionError", "CellCalibration",
    "calibration_from_known", "check_matches_camera", "check_rigid", "check_staleness", "from_json_dict",
    "load_calibration", "save_calibration", "to_json_dict",
]
