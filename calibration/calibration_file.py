"""The cell's calibration file: versioned JSON, written atomically, validated strictly on load.

One file per cell holds everything geometric the cell believes: the camera it was made with (serial,
image size, K, distortion), where the camera, probe and gun sit on the flange, where the board was in
base, the ToF depth correction, the local correction of the vision's tie points, what was validated
(each check's figure, limit and verdict, and when), the calibration's own metrics, and when it was made
(ISO 8601, UTC). The cell refuses to run on a file
made for another camera (``CalibrationMismatch``), warns or refuses when it is old, and refuses one
that has not passed validation (``calibration.gates.check_validated``).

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
Saving keeps the file it replaces beside it as ``<name>.<n>`` (n = 1, 2, ...; the highest is the newest).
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
from calibration.depth_model import DepthCalibrationError, DepthModel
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
from calibration.local_correction import LocalCorrection, LocalCorrectionError
from calibration.transforms import Matrix4
from vision.capture import CameraIntrinsics, CaptureError

SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)
_TRANSFORMS = ("T_flange_camera", "T_flange_probe", "T_flange_gun")
_KEYS_V1 = {"schema_version", "created_utc", "camera", *_TRANSFORMS, "T_base_board", "metrics"}
_KEYS = {*_KEYS_V1, "depth_model", "local_correction", "validation"}
_OPTIONAL = {"T_base_board", "metrics", "depth_model", "local_correction", "validation"}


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

    ``T_base_board`` is where the calibration board was (None if not measured). ``depth_model`` is the
    ToF depth correction (None: the depth is used as the camera gives it). ``local_correction`` is added
    to every vision tie point in base before the tool goes there (None: none). ``validation`` records the
    checks the calibration passed or failed (None: never validated). ``metrics`` holds the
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
    depth_model: DepthModel | None = None
    validation: ValidationRecord | None = None
    local_correction: LocalCorrection | None = None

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
        """Same camera, intrinsics, transforms (within ``tol``), depth model, validation, metrics and date
        (to the second)."""
        def same(a: Matrix4 | None, b: Matrix4 | None) -> bool:
            return (a is None and b is None) or (a is not None and b is not None and np.allclose(a, b, atol=tol))
        return (self.camera_serial == other.camera_serial and self.intrinsics == other.intrinsics
                and all(same(getattr(self, n), getattr(other, n)) for n in (*_TRANSFORMS, "T_base_board"))
                and self.metrics == other.metrics
                and _json_or_none(self.depth_model) == _json_or_none(other.depth_model)
                and _json_or_none(self.validation) == _json_or_none(other.validation)
                and _json_or_none(self.local_correction) == _json_or_none(other.local_correction)
                and abs((self.created_utc - other.created_utc).total_seconds()) < 1.0)

    def correct_tie_points(self, points_base_mm: ArrayLike) -> NDArray[np.float64]:
        """The vision's tie points (N, 3) or (3,), base mm, with the local correction applied (if any): where
        the tool must go for them."""
        p = np.asarray(points_base_mm, dtype=float)
        return p.copy() if self.local_correction is None else self.local_correction.apply(p)

    def age(self, now: datetime | None = None) -> timedelta:
        return (now or datetime.now(UTC)) - self.created_utc


def _json_or_none(obj: DepthModel | ValidationRecord | LocalCorrection | None) -> Any:
    return None if obj is None else obj.to_json()


def calibration_from_known(
    camera_serial: str,
    intrinsics: CameraIntrinsics,
    T_flange_camera: ArrayLike,
    T_flange_probe: ArrayLike,
    T_flange_gun: ArrayLike,
    T_base_board: ArrayLike | None = None,
    metrics: dict[str, Any] | None = None,
    created_utc: datetime | None = None,
    depth_model: DepthModel | None = None,
    validation: ValidationRecord | None = None,
    local_correction: LocalCorrection | None = None,
) -> CellCalibration:
    """A calibration from values known by other means (the sim rig's truth, a CAD model, a datasheet).

    ``metrics`` defaults to ``{"source": "known"}`` so a file written this way says it was not measured;
    with no ``validation`` it is not validated either (``check_validated`` refuses it).
    """
    return CellCalibration(
        camera_serial=camera_serial, intrinsics=intrinsics,
        T_flange_camera=np.array(T_flange_camera, dtype=float), T_flange_probe=np.array(T_flange_probe, dtype=float),
        T_flange_gun=np.array(T_flange_gun, dtype=float),
        T_base_board=None if T_base_board is None else np.array(T_base_board, dtype=float),
        metrics=dict(metrics) if metrics is not None else {"source": "known"},
        created_utc=created_utc or datetime.now(UTC), depth_model=depth_model, validation=validation,
        local_correction=local_correction,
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
        "depth_model": _json_or_none(cal.depth_model),
        "local_correction": _json_or_none(cal.local_correction),
        "validation": _json_or_none(cal.validation),
        "metrics": cal.metrics,
    }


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
                  for name in _TRANSFORMS}
    board = data.get("T_base_board")
    T_base_board = None if board is None else check_rigid(_matrix(board, f"{source}: T_base_board"),
                                                          f"{source}: T_base_board")
    metrics = data.get("metrics", {})
    if not isinstance(metrics, dict):
        raise CalibrationFileError(f"{source}: metrics must be an object")
    depth_model = None
    if data.get("depth_model") is not None:
        try:
            depth_model = DepthModel.from_json(data["depth_model"], f"{source}: depth_model")
        except DepthCalibrationError as exc:
            raise CalibrationFileError(str(exc)) from None
    validation = None
    if data.get("validation") is not None:
        validation = ValidationRecord.from_json(data["validation"], source)
    local = None
    if data.get("local_correction") is not None:
        try:
            local = LocalCorrection.from_json(data["local_correction"], f"{source}: local_correction")
        except LocalCorrectionError as exc:
            raise CalibrationFileError(str(exc)) from None
    return CellCalibration(serial, intr, transforms["T_flange_camera"], transforms["T_flange_probe"],
                           transforms["T_flange_gun"], T_base_board, metrics,
                           _parse_time(data["created_utc"], source), depth_model, validation, local)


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
