"""``rebar-cell validate``'s two checks on the MAT, through the device ports and a calibration.

1. The paper's displacement test: from the view pose, detect the crossings; move the tool by the
   commanded shift (+50 mm x, +60 mm y), detect again; at 8 crossings spread over the view, compare
   the displacement the vision measures with the commanded one (both measurements expressed through
   the FIRST camera pose, as if the camera stayed and the mat moved, so the measured displacement is
   minus the tool's). It cannot see a constant offset: both measurements shift alike.
2. The probe check: at ≥ 9 crossings spread over the view, the vision's tie point (in base, through
   the calibration) against the point the operator touches with the probe in freedrive.

The calibration's intrinsics replace the camera's own (as the runner does). Frames: base, flange,
OpenCV camera; mm.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from calibration.calibration_file import CellCalibration
from calibration.transforms import apply
from calibration.validation import DisplacementReport, ProbeCheck, displacement_test, probe_check
from cell.wizard_ports import ArmCameraPorts, TouchRequest
from vision import detect_capture
from vision.capture import Capture


class MatValidationError(RuntimeError):
    """Too few crossings were seen (or matched across the move) to validate."""


@dataclass(frozen=True)
class MatView:
    """One detection: flange pose (reported), tie points in the camera frame (N, 3) and pixels (N, 2)."""

    T_base_flange: NDArray[np.float64]
    xyz_camera_mm: NDArray[np.float64]
    uv: NDArray[np.float64]
    width: int
    height: int


@dataclass(frozen=True)
class MatValidation:
    """Both checks' results, and which crossings (pixel positions in the first view) were used."""

    displacement: DisplacementReport
    probe: ProbeCheck
    shift_mm: tuple[float, float, float]
    displacement_uv: NDArray[np.float64]
    probe_uv: NDArray[np.float64]

    @property
    def passed(self) -> bool:
        return self.probe.passed

    def as_dict(self) -> dict[str, Any]:
        return {"displacement": {**self.displacement.as_dict(), "shift_mm": list(self.shift_mm)},
                "probe": {**self.probe.as_dict(), "errors_mm": self.probe.errors_mm.tolist()},
                "passed": self.passed}


def spread_indices(uv: NDArray[np.float64], n: int) -> list[int]:
    """``n`` indices of ``uv`` spread over the image (farthest-point sampling from the centroid)."""
    pts = np.asarray(uv, float).reshape(-1, 2)
    if len(pts) == 0:
        return []
    chosen = [int(np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))]
    while len(chosen) < min(n, len(pts)):
        d = np.min(np.linalg.norm(pts[:, None, :] - pts[chosen][None, :, :], axis=2), axis=1)
        chosen.append(int(np.argmax(d)))
    return chosen


class MatValidator:
    """Runs the two checks with ``ports`` (arm, camera, operator) and ``calibration``.

    ``edge_margin_px``: crossings this close to the image border are not used (their bars leave the
    view). ``match_mm``: how close the same crossing must come in base across the move.
    """

    def __init__(self, ports: ArmCameraPorts, calibration: CellCalibration, *, method: str = "default",
                 tolerance_mm: float = 2.0, shift_mm: tuple[float, float, float] = (50.0, 60.0, 0.0),
                 displacement_points: int = 8, probe_points: int = 9, edge_margin_px: float = 60.0,
                 match_mm: float = 15.0) -> None:
        self.ports = ports
        self.calibration = calibration
        self.method = method
        self.tolerance_mm = tolerance_mm
        self.shift_mm = shift_mm
        self.displacement_points = displacement_points
        self.probe_points = probe_points
        self.edge_margin_px = edge_margin_px
        self.match_mm = match_mm

    def _look(self) -> MatView:
        raw: Capture = self.ports.camera.capture()
        T_base_flange = self.ports.flange_pose()
        capture = replace(raw, intrinsics=self.calibration.intrinsics)
        detection = detect_capture(capture, self.method)
        xyz = np.array([c.xyz_camera_mm for c in detection.crossings], float).reshape(-1, 3)
        uv = np.array([[c.u, c.v] for c in detection.crossings], float).reshape(-1, 2)
        return MatView(T_base_flange, xyz, uv, capture.intrinsics.width, capture.intrinsics.height)

    def _inside(self, view: MatView) -> NDArray[np.bool_]:
        m = self.edge_margin_px
        return ((view.uv[:, 0] >= m) & (view.uv[:, 0] <= view.width - 1 - m)
                & (view.uv[:, 1] >= m) & (view.uv[:, 1] <= view.height - 1 - m))

    def run(self) -> MatValidation:
        """Both checks from where the arm is now (the view pose); the arm ends back there.

        Raises:
            MatValidationError: too few crossings seen or matched.
            ValidationError: the probe check got too few points.
            WizardAborted: the operator aborted a touch.
            DeviceError: a device failed.
        """
        X = self.calibration.T_flange_camera
        T0 = self.ports.flange_pose().copy()
        first = self._look()
        T_base_cam0 = first.T_base_flange @ X
        base0 = apply(T_base_cam0, first.xyz_camera_mm)
        shifted = T0.copy()
        shifted[:3, 3] += np.asarray(self.shift_mm, float)
        self.ports.move_flange(shifted)
        second = self._look()
        self.ports.move_flange(T0)
        displacement, disp_uv = self._displacement(first, second, base0, T_base_cam0)

        inside = np.flatnonzero(self._inside(first))
        if len(inside) < self.probe_points:
            raise MatValidationError(f"only {len(inside)} crossings well inside the view; the probe check needs "
                                     f"{self.probe_points}")
        picks = inside[spread_indices(first.uv[inside], self.probe_points)]
        self.ports.start_series(len(picks))
        probe = []
        for k, i in enumerate(picks, start=1):
            u, v = first.uv[i]
            where = ", ".join(f"{c:.0f}" for c in base0[i])
            probe.append(self.ports.touch(TouchRequest(
                f"the tie point of the crossing at about ({where}) mm", base0[i], image_uv=(float(u), float(v)),
                index=k, total=len(picks))))
        self.ports.move_flange(T0)
        check = probe_check(base0[picks], np.array(probe), tolerance_mm=self.tolerance_mm)
        return MatValidation(displacement, check, self.shift_mm, disp_uv, first.uv[picks])

    def _displacement(self, first: MatView, second: MatView, base0: NDArray[np.float64],
                      T_base_cam0: NDArray[np.float64]) -> tuple[DisplacementReport, NDArray[np.float64]]:
        X = self.calibration.T_flange_camera
        base1 = apply(second.T_base_flange @ X, second.xyz_camera_mm)
        ok0, ok1 = np.flatnonzero(self._inside(first)), np.flatnonzero(self._inside(second))
        if len(ok0) == 0 or len(ok1) == 0:
            raise MatValidationError("no crossings well inside the view for the displacement test")
        dist, j = cKDTree(base1[ok1]).query(base0[ok0])
        matched = dist <= self.match_mm
        pairs = np.column_stack([ok0[matched], ok1[j[matched]]])
        if len(pairs) < self.displacement_points:
            raise MatValidationError(f"only {len(pairs)} crossings seen before and after the move; the "
                                     f"displacement test needs {self.displacement_points}")
        pick = pairs[spread_indices(first.uv[pairs[:, 0]], self.displacement_points)]
        original = base0[pick[:, 0]]
        moved = apply(T_base_cam0, second.xyz_camera_mm[pick[:, 1]])  # seen through the first camera pose
        tool = second.T_base_flange[:3, 3] - first.T_base_flange[:3, 3]
        commanded = np.repeat(-tool[None, :], len(pick), axis=0)
        return displacement_test(original, moved, commanded), first.uv[pick[:, 0]]
