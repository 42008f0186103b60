"""The true geometry of the simulated cell: where the mat lies, where the tools sit on the flange, and how
the arm's kinematics really are.

The sim renders and scores with these TRUE values. The cell itself never reads them: it starts from the
DRAWING values (``T_flange_gun_drawing``, ``T_flange_probe_drawing``, ``T_flange_camera_drawing``), as a
real cell starts from its CAD, and calibrates; or, as an explicit labelled choice, from an oracle
calibration written from the truth (``mocks.sim_calibration.true_calibration``). The world's systematic
errors (``SimErrors``) decide how far the truth is from the drawings and from the arm's nominal model;
with ``SimErrors.ideal()`` the tools are exactly where their drawings say and the arm is the nominal UR10e.

Frames: the rig's base frame is the UR base frame (the shoulder at (0, 0, 181) mm is the UR10e's d1,
180.7 mm). Transforms are 4x4, mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import make_transform, rot_x, rot_y, rot_z
from mocks.arm_kinematics import UR10E_DH, DHTable, ur10e_reachable
from mocks.mat import Mat, MatSpec, build_mat
from mocks.sim_errors import SimErrors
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


def _drawing_T_flange_camera() -> NDArray[np.float64]:
    # The mounting bracket's CAD: the true mounting above is this plus the bracket's misalignment.
    return make_transform(np.eye(3), [0.0, -95.0, 60.0])


def _default_T_base_mat() -> NDArray[np.float64]:
    # The mat's length runs along base y, about 250-1050 mm in front of the arm, 600 mm below its base.
    return make_transform(rot_z(np.radians(91.5)), [1060.0, -600.0, -600.0])


@dataclass(frozen=True)
class SimRig:
    """True sim geometry (4x4 transforms, mm), the drawings a cell starts from, and the world's errors.

    ``T_flange_camera`` is the TRUE camera mounting (the hand-eye calibration finds it); ``T_flange_gun``
    and ``T_flange_probe`` are the TRUE tool offsets, the drawings moved by ``errors``. ``shoulder_mm``,
    ``reach_mm`` and ``min_reach_mm`` bound the arm as a sphere shell (a coarse check the cell's planners
    share); ``reachable`` is the nominal UR10e's own answer.
    """

    intrinsics: CameraIntrinsics = field(default_factory=default_intrinsics)
    T_flange_camera: NDArray[np.float64] = field(default_factory=_default_T_flange_camera)
    T_flange_camera_drawing: NDArray[np.float64] = field(default_factory=_drawing_T_flange_camera)
    T_flange_gun_drawing: NDArray[np.float64] = field(
        default_factory=lambda: make_transform(np.eye(3), [0, 0, 260.0]))
    T_flange_probe_drawing: NDArray[np.float64] = field(
        default_factory=lambda: make_transform(np.eye(3), [0, 30.0, 210.0]))
    T_base_mat: NDArray[np.float64] = field(default_factory=_default_T_base_mat)
    mat_spec: MatSpec = field(default_factory=MatSpec)
    errors: SimErrors = field(default_factory=SimErrors.ideal)
    shoulder_mm: tuple[float, float, float] = (0.0, 0.0, 181.0)
    reach_mm: float = 1300.0
    min_reach_mm: float = 150.0
    camera_serial: str = SIM_CAMERA_SERIAL

    @property
    def T_flange_gun(self) -> NDArray[np.float64]:
        """The gun's TRUE TCP on the flange (4x4, mm): where it ties."""
        return self.T_flange_gun_drawing @ self.errors.T_gun_drawing_true

    @property
    def T_flange_probe(self) -> NDArray[np.float64]:
        """The probe's TRUE tip on the flange (4x4, mm): what it touches."""
        return self.T_flange_probe_drawing @ self.errors.T_probe_drawing_true

    @property
    def nominal_dh(self) -> DHTable:
        """The kinematic model the arm's controller believes: UR's published UR10e table."""
        return UR10E_DH

    @property
    def true_dh(self) -> DHTable:
        """The arm's TRUE kinematics: the nominal table perturbed by the world's DH errors."""
        e = self.errors
        return UR10E_DH.perturbed(e.dh_delta_a_mm, e.dh_delta_d_mm, e.dh_delta_alpha_rad, e.dh_delta_theta_rad)

    @property
    def reach(self) -> ReachSphere:
        return ReachSphere(self.shoulder_mm, self.reach_mm, self.min_reach_mm)

    def reachable(self, T_base_flange: NDArray[np.float64]) -> bool:
        """Whether the nominal UR10e can put its flange at ``T_base_flange`` (4x4, mm) within its joint limits."""
        return ur10e_reachable(T_base_flange)

    def build_mat(self) -> Mat:
        return build_mat(self.mat_spec, self.T_base_mat)
