"""The true geometry of the simulated cell: where the mat lies, and where the tools sit on the flange.

The sim renders and scores with these values. The cell itself never reads them: it uses its
calibration file, which for the plain simulated run is written from this rig (a perfect calibration),
and for the calibration demo is deliberately perturbed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import make_transform, rot_x, rot_y, rot_z
from mocks.mat import Mat, MatSpec, build_mat
from motion.reach import ReachSphere
from vision.capture import CameraIntrinsics

SIM_CAMERA_SERIAL = "SIM-TOF-0001"


def default_intrinsics(width: int = 1280, height: int = 720, hfov_deg: float = 70.0) -> CameraIntrinsics:
    """A ToF-like colour camera with mild barrel distortion; the principal point is slightly off-centre."""
    fx = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    return CameraIntrinsics(
        width=width, height=height, fx=float(fx), fy=float(fx * 1.002),
        cx=width / 2 + 3.5, cy=height / 2 - 2.0,
        distortion=(-0.06, 0.045, 0.0004, -0.0003, -0.008),
    )


def _default_T_flange_camera() -> NDArray[np.float64]:
    # Looks along the flange z axis, offset sideways from the gun, with a small mounting misalignment.
    return make_transform(rot_z(np.radians(0.8)) @ rot_x(np.radians(1.2)) @ rot_y(np.radians(-0.6)),
                          [2.0, -95.0, 62.0])


def _default_T_base_mat() -> NDArray[np.float64]:
    # The mat's length runs along base y, about 250-1050 mm in front of the arm, 600 mm below its base.
    return make_transform(rot_z(np.radians(91.5)), [1060.0, -600.0, -600.0])


@dataclass(frozen=True)
class SimRig:
    """True sim geometry. Transforms are 4x4, mm; ``shoulder_mm`` and ``reach_mm`` bound the arm."""

    intrinsics: CameraIntrinsics = field(default_factory=default_intrinsics)
    T_flange_camera: NDArray[np.float64] = field(default_factory=_default_T_flange_camera)
    T_flange_gun: NDArray[np.float64] = field(default_factory=lambda: make_transform(np.eye(3), [0, 0, 260.0]))
    T_flange_probe: NDArray[np.float64] = field(default_factory=lambda: make_transform(np.eye(3), [0, 30.0, 210.0]))
    T_base_mat: NDArray[np.float64] = field(default_factory=_default_T_base_mat)
    mat_spec: MatSpec = field(default_factory=MatSpec)
    shoulder_mm: tuple[float, float, float] = (0.0, 0.0, 181.0)
    reach_mm: float = 1300.0
    min_reach_mm: float = 150.0
    camera_serial: str = SIM_CAMERA_SERIAL

    @property
    def reach(self) -> ReachSphere:
        return ReachSphere(self.shoulder_mm, self.reach_mm, self.min_reach_mm)

    def build_mat(self) -> Mat:
        return build_mat(self.mat_spec, self.T_base_mat)
