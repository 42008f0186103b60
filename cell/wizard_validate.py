"""``rebar-cell validate``'s checks on the MAT (and the wizard's last step), through the device ports.

1. The paper's displacement test: from the first view pose, detect the crossings; move the tool by the
   commanded shift (+50 mm x, +60 mm y), detect again; at 8 crossings spread over the view, compare
   the displacement the vision measures with the commanded one (both measurements expressed through
   the FIRST camera pose, as if the camera stayed and the mat moved, so the measured displacement is
   minus the tool's). It cannot see a constant offset: both measurements shift alike.
2. The probe check: from each view pose (the job's camera stations, so the arm's pose-dependent errors
   are the job's), a few crossings spread over the view; the vision's tie point (in base, through the
   calibration) against the point the operator touches with the probe in freedrive, at ≥ 9 crossings in
   all.
3. With ``fit_correction`` (the wizard), the local correction of the vision's points is fitted from
   those touches (``calibration.local_correction``) and the probe check is judged on its leave-one-out
   errors (each touch against a correction made without it); otherwise the calibration's own
   correction is applied, as the job applies it.

The calibration's intrinsics replace the camera's own (as the runner does); the camera given is expected
to deliver corrected depth (``drivers.depth_correction``). Frames: base, flange, OpenCV camera; mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from calibration.calibration_file import CellCalibration
from calibration.local_correction import CorrectionFit, fit_local_correction
from calibration.transforms import Matrix4, apply
from calibration.validation import DisplacementReport, ProbeCheck, displacement_test, probe_check
from cell.wizard_ports import ArmCameraPorts, TouchRequest
from motion.stations import Station
from motion.tie_motion import yaw_of
from vision import detect_capture
from vision.capture import Capture
from vision.clearance import ClearanceParams, check_clearance


class MatValidationError(RuntimeError):
    """Too few crossings were seen (or matched across the move) to validate."""


@dataclass(frozen=True)
class MatView:
    """One detection: flange pose (reported), tie points in the camera frame (N, 3) and pixels (N, 2), and
    which crossings the gun has room for (N,; all True without a clearance check)."""

    T_base_flange: NDArray[np.float64]
    xyz_camera_mm: NDArray[np.float64]
    uv: NDArray[np.float64]
    width: int
    height: int
    clear: NDArray[np.bool_] | None = None


@dataclass(frozen=True)
class MatValidation:
    """The checks' results and which crossings were used.

    ``probe``: the vision − probe check at the touches as the vision saw them (with the calibration's own
    correction applied, when not fitting one); ``correction``: the local correction fitted from them
    (None when not fitting), whose leave-one-out errors are judged in ``probe_corrected``.
    ``displacement_uv`` and ``probe_uv`` are the pixels used (the probe's in their own views), ``views``
    how many view poses the touches came from.
    """

    displacement: DisplacementReport
    probe: ProbeCheck
    shift_mm: tuple[float, float, float]
    displacement_uv: NDArray[np.float64]
    probe_uv: NDArray[np.float64]
    correction: CorrectionFit | None = None
    probe_corrected: ProbeCheck | None = None
    views: int = 1

    @property
    def decisive(self) -> ProbeCheck:
        """The check that decides: the corrected leave-one-out one when a correction was fitted."""
        return self.probe_corrected if self.probe_corrected is not None else self.probe

    @property
    def passed(self) -> bool:
        return self.decisive.passed

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"displacement": {**self.displacement.as_dict(), "shift_mm": list(self.shift_mm)},
                               "probe": {**self.probe.as_dict(), "errors_mm": self.probe.errors_mm.tolist()},
                               "views": self.views, "passed": self.passed}
        if self.probe_corrected is not None and self.correction is not None:
            out["probe_corrected"] = {**self.probe_corrected.as_dict(),
                                      "errors_mm": self.probe_corrected.errors_mm.tolist()}
            out["correction"] = self.correction.as_dict()
        return out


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
    """Runs the checks with ``ports`` (arm, camera, operator) and ``calibration``.

    ``views``: the flange poses to look from (the job's stations; None: from where the arm is now, with
    ``probe_points`` touches); ``touches_per_view``: crossings touched from each, at least ``probe_points``
    in all. ``fit_correction``: fit the local correction (the wizard) rather than apply the calibration's.
    ``edge_margin_px``: crossings this close to the image border are not used (their bars leave the
    view); from station views, ``station_margin_px``: the job only ties what a station sees well inside
    its view (its crossing margin, ~100 mm on the mat), so the touches are taken there too.
    ``match_mm``: how close the same crossing must come in base across the move. ``clearance``: touch
    only crossings the job would tie (the gun has room; clutter beside a crossing also disturbs what the
    vision places there), with the job's own clearance check. ``stations``: the job's stations (their
    flange poses are the views): a crossing is touched from the first station whose well-inside area
    holds it, the one the job takes it from, so it is seen from the pose the job sees it from.
    """

    def __init__(self, ports: ArmCameraPorts, calibration: CellCalibration, *, method: str = "default",
                 tolerance_mm: float = 2.0, shift_mm: tuple[float, float, float] = (50.0, 60.0, 0.0),
                 displacement_points: int = 8, probe_points: int = 9, edge_margin_px: float = 60.0,
                 match_mm: float = 15.0, views: Sequence[Matrix4] | None = None, touches_per_view: int = 3,
                 fit_correction: bool = False, station_margin_px: float = 150.0,
                 clearance: ClearanceParams | None = None, stations: Sequence[Station] | None = None) -> None:
        self.ports = ports
        self.calibration = calibration
        self.method = method
        self.tolerance_mm = tolerance_mm
        self.shift_mm = shift_mm
        self.displacement_points = displacement_points
        self.probe_points = probe_points
        self.edge_margin_px = edge_margin_px
        self.match_mm = match_mm
        if stations is not None:
            views = [s.T_base_flange for s in stations]
        self.stations = None if stations is None else list(stations)
        self.views = None if views is None else [np.asarray(v, float) for v in views]
        self.touches_per_view = touches_per_view
        self.fit_correction = fit_correction
        self.station_margin_px = station_margin_px
        self.clearance = clearance

    def _look(self) -> MatView:
        raw: Capture = self.ports.camera.capture()
        T_base_flange = self.ports.flange_pose()
        capture = replace(raw, intrinsics=self.calibration.intrinsics)
        detection = detect_capture(capture, self.method)
        xyz = np.array([c.xyz_camera_mm for c in detection.crossings], float).reshape(-1, 3)
        uv = np.array([[c.u, c.v] for c in detection.crossings], float).reshape(-1, 2)
        clear = None if self.clearance is None else np.array(
            [check_clearance(capture.depth, capture.intrinsics, c, self.clearance).clear for c in detection.crossings],
            dtype=bool).reshape(-1)
        return MatView(T_base_flange, xyz, uv, capture.intrinsics.width, capture.intrinsics.height, clear)

    def _inside(self, view: MatView, margin_px: float | None = None) -> NDArray[np.bool_]:
        m = self.edge_margin_px if margin_px is None else margin_px
        return ((view.uv[:, 0] >= m) & (view.uv[:, 0] <= view.width - 1 - m)
                & (view.uv[:, 1] >= m) & (view.uv[:, 1] <= view.height - 1 - m))

    def _vision_base(self, view: MatView) -> NDArray[np.float64]:
        """The view's tie points in base as the job would aim at them (the calibration's correction applied
        unless one is being fitted)."""
        raw = apply(view.T_base_flange @ self.calibration.T_flange_camera, view.xyz_camera_mm)
        if self.fit_correction:
            return raw
        return self.calibration.correct_tie_points(raw, yaw_of(view.T_base_flange @ self.calibration.T_flange_camera))

    def run(self) -> MatValidation:
        """The checks from the view poses (or from where the arm is now); the arm ends at the first view.

        Raises:
            MatValidationError: too few crossings seen or matched.
            ValidationError: the probe check got too few points.
            LocalCorrectionError: too few touches to fit the correction.
            WizardAborted: the operator aborted a touch.
            DeviceError: a device failed.
        """
        views = self.views if self.views else [self.ports.flange_pose().copy()]
        per_view = self.probe_points if len(views) == 1 else max(self.touches_per_view,
                                                                  -(-self.probe_points // len(views)))
        T0 = views[0]
        self.ports.move_flange(T0)
        first = self._look()
        X = self.calibration.T_flange_camera
        T_base_cam0 = first.T_base_flange @ X
        shifted = T0.copy()
        shifted[:3, 3] += np.asarray(self.shift_mm, float)
        self.ports.move_flange(shifted)
        second = self._look()
        self.ports.move_flange(T0)
        displacement, disp_uv = self._displacement(first, second, apply(T_base_cam0, first.xyz_camera_mm),
                                                   T_base_cam0)

        plan: list[tuple[Matrix4, MatView, NDArray[np.intp]]] = []
        for k, pose in enumerate(views):
            view = first if k == 0 else self._look_from(pose)
            ok = self._inside(view, self.station_margin_px if self.views else None)
            if view.clear is not None:
                ok &= view.clear
            if self.stations is not None:
                points = apply(view.T_base_flange @ self.calibration.T_flange_camera, view.xyz_camera_mm)
                ok &= self.stations[k].well_inside(points)
                for earlier in self.stations[:k]:
                    ok &= ~earlier.well_inside(points)
            inside = np.flatnonzero(ok)
            picks = inside[spread_indices(view.uv[inside], per_view)]
            plan.append((pose, view, picks))
        total = sum(len(p) for _, _, p in plan)
        if total < self.probe_points:
            raise MatValidationError(f"only {total} crossings well inside the views; the probe check needs "
                                     f"{self.probe_points}")
        self.ports.start_series(total)
        vision, probe, uvs, yaws = [], [], [], []
        k = 0
        for pose, view, picks in plan:
            self.ports.move_flange(pose)
            base = self._vision_base(view)
            for i in picks:
                k += 1
                u, v = view.uv[i]
                where = ", ".join(f"{c:.0f}" for c in base[i])
                probe.append(self.ports.touch(TouchRequest(
                    f"the tie point of the crossing at about ({where}) mm", base[i], image_uv=(float(u), float(v)),
                    index=k, total=total)))
                vision.append(base[i])
                uvs.append(view.uv[i])
                yaws.append(yaw_of(view.T_base_flange @ self.calibration.T_flange_camera))
            self.ports.move_flange(pose)
        self.ports.move_flange(T0)
        vision_a, probe_a = np.array(vision), np.array(probe)
        check = probe_check(vision_a, probe_a, tolerance_mm=self.tolerance_mm)
        fit = corrected = None
        if self.fit_correction:
            mean_yaw = float(np.arctan2(np.mean(np.sin(yaws)), np.mean(np.cos(yaws))))
            fit = fit_local_correction(vision_a, probe_a, camera_yaw_rad=mean_yaw)
            corrected = probe_check(probe_a + fit.loo_errors_mm, probe_a, tolerance_mm=self.tolerance_mm)
        return MatValidation(displacement, check, self.shift_mm, disp_uv, np.array(uvs), fit, corrected, len(views))

    def _look_from(self, pose: Matrix4) -> MatView:
        self.ports.move_flange(pose)
        return self._look()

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
