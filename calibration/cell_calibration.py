"""``CellCalibration``: everything geometric the cell believes (the camera it was made with, where the
camera, probe and gun sit on the flange, where the board was, the depth and local corrections, what was
validated, the calibration's own metrics, and when it was made), checked on construction: transforms
rigid, the date timezone-aware UTC. Transforms are 4x4, mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibration.depth_model import DepthModel
from calibration.errors import CalibrationFileError
from calibration.gates import ValidationRecord
from calibration.local_correction import LocalCorrection
from calibration.transforms import Matrix4
from vision.capture import CameraIntrinsics

TRANSFORMS = ("T_flange_camera", "T_flange_probe", "T_flange_gun")
"""The flange transforms every calibration has."""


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
        for name in TRANSFORMS:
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
                and all(same(getattr(self, n), getattr(other, n)) for n in (*TRANSFORMS, "T_base_board"))
                and self.metrics == other.metrics
                and json_or_none(self.depth_model) == json_or_none(other.depth_model)
                and json_or_none(self.validation) == json_or_none(other.validation)
                and json_or_none(self.local_correction) == json_or_none(other.local_correction)
                and abs((self.created_utc - other.created_utc).total_seconds()) < 1.0)

    def correct_tie_points(self, points_base_mm: ArrayLike, camera_yaw_rad: float | None = None
                           ) -> NDArray[np.float64]:
        """The vision's tie points (N, 3) or (3,), base mm, with the local correction applied (if any): where
        the tool must go for them. ``camera_yaw_rad``: the yaw about base z of the camera that saw them."""
        p = np.asarray(points_base_mm, dtype=float)
        return p.copy() if self.local_correction is None else self.local_correction.apply(p, camera_yaw_rad)

    def age(self, now: datetime | None = None) -> timedelta:
        return (now or datetime.now(UTC)) - self.created_utc


def json_or_none(obj: DepthModel | ValidationRecord | LocalCorrection | None) -> Any:
    """A part's JSON form (None for none), as the file holds it and as ``approx_equal`` compares it."""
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


__all__ = ["TRANSFORMS", "CellCalibration", "calibration_from_known", "check_rigid", "json_or_none"]
