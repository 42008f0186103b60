"""The simulated cell set up for calibration: a chessboard on the mat area, a touch-off mark beside it, the
sim arm and sim camera (device ports, so the wizard drives them as it would the real ones), and a sim
operator for touches.

Unlike ``mocks.chessboard.SimCalibrationCell`` (which implements the procedure's ports directly from the
truth), this cell only offers ``ArmPort`` + ``CameraPort`` + an operator. It is the same physical world
as a job given the same ``[sim]`` settings (``SimWorldSettings.rig()``: the world's systematic errors
drawn from ``error_seed``): the arm with its kinematic error (it reports its nominal model), the camera
rendering from the arm's TRUE pose with the rig's TRUE intrinsics and mounting and the world's ToF
errors, the board as the world's print (scale, bow, corner jitter, real optics). The cell starts from
what an uncalibrated cell would believe: the camera's factory intrinsics (~1 % focal error) and the
tools' and the camera bracket's DRAWINGS. The arm starts with the camera about 700 mm above the board,
where an integrator would jog it.

Frames: base, board (``calibration.board``); mm.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from calibration.board import BoardSpec
from calibration.calibration_file import CellCalibration, calibration_from_known
from calibration.procedure import CalibrationProcedure
from calibration.transforms import invert, make_transform, rot_z, rotation_angle_deg
from calibration.view_planning import ViewSpec, camera_pose_for_view
from mocks.calibration_scoring import CalibrationTruth, merge_metrics, score_procedure
from mocks.cell_plugin import SimWorldSettings
from mocks.chessboard import ChessboardScene
from mocks.rig import SimRig
from mocks.sim_arm import MAX_JOINT_STEP_RAD, PATH_CHECK_STEP_MM, SimArm
from mocks.sim_camera import SimCamera
from mocks.sim_clock import SimClock
from mocks.sim_operator import SimOperator
from motion.ur_kinematics import nominal_ik_closest, within_limits

# The board lies flat on the mat area (the mat's top is near z = -332 mm), turned 3° about base z.
SIM_T_BASE_BOARD = make_transform(rot_z(np.radians(3.0)), [560.0, -140.0, -330.0])
# The touch-off mark: the point of a pin standing on the table beside the board, on its +y side.
SIM_MARK_BASE_MM = np.array([700.0, 150.0, -290.0])
MIN_AXIS_DISTANCE_MM = 350.0
"""Views whose flange comes nearer the base's z axis are not planned: a UR's shoulder singularity."""
FACTORY_FOCAL_ERROR = 0.01
"""The camera's factory intrinsics, as the cell first believes them: focal lengths 1 % long."""


@dataclass
class SimCalibrationRig:
    """The parts: TRUE rig, board pose and mark, the device ports (unopened), the sim operator, and the
    calibration the cell starts from. ``truth`` scores a calibration against the rig."""

    rig: SimRig
    board: BoardSpec
    T_base_board: NDArray[np.float64]
    mark_base_mm: NDArray[np.float64]
    scene: ChessboardScene
    clock: SimClock
    arm: SimArm
    camera: SimCamera
    operator: SimOperator
    initial: CellCalibration

    @property
    def truth(self) -> CalibrationTruth:
        return CalibrationTruth(self.rig.intrinsics, self.rig.T_flange_camera, self.T_base_board,
                                T_flange_gun=self.rig.T_flange_gun, depth_errors=self.rig.errors,
                                board_corners_base_mm=self.scene.corners_in_base())

    def evaluate(self, procedure: CalibrationProcedure, measured: dict[str, Any]) -> dict[str, Any]:
        """The procedure's own metrics with its errors against this rig's truth added."""
        return merge_metrics(measured, score_procedure(procedure, self.truth))

    hub_pose: NDArray[np.float64] | None = None
    hub_joints: NDArray[np.float64] | None = None

    def reachable(self, T_base_flange: NDArray[np.float64]) -> bool:
        """Whether the sim arm can reach a flange pose (the nominal UR10e within its joint limits) clear of
        the shoulder singularity (the flange at least ``MIN_AXIS_DISTANCE_MM`` from the base's z axis), by
        straight moves from the hub pose (where the arm starts, as the wizard routes its moves) and back,
        as the sim arm's controller checks them."""
        T = np.asarray(T_base_flange, float)
        if not (np.hypot(T[0, 3], T[1, 3]) >= MIN_AXIS_DISTANCE_MM and self.rig.reachable(T)):
            return False
        if self.hub_pose is None or self.hub_joints is None:
            return True
        q = straight_path_joints(self.hub_pose, T, self.hub_joints)
        return q is not None and straight_path_joints(T, self.hub_pose, q) is not None


def straight_path_joints(start: NDArray[np.float64], end: NDArray[np.float64],
                         q_start: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The nominal joints at ``end`` of a straight flange move from ``start`` (at joints ``q_start``), or
    None where the sim arm would refuse it: the end out of reach, or a joint jumping more than
    ``MAX_JOINT_STEP_RAD`` between path points ``PATH_CHECK_STEP_MM`` (and 5°) apart, i.e. the path leaves
    the reach or crosses a singularity (the rule of ``mocks.sim_arm``)."""
    q_end = nominal_ik_closest(end, q_start)
    if q_end is None or not within_limits(q_end):
        return None
    distance = float(np.linalg.norm(end[:3, 3] - start[:3, 3]))
    angle = rotation_angle_deg(start[:3, :3], end[:3, :3])
    steps = int(max(np.ceil(distance / PATH_CHECK_STEP_MM), np.ceil(angle / 5.0), 1))
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], end[:3, :3]])))
    previous = np.asarray(q_start, float)
    for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
        if s == 1.0:
            q_s = q_end
        else:
            T = np.eye(4)
            T[:3, :3] = slerp([s]).as_matrix()[0]
            T[:3, 3] = (1.0 - s) * start[:3, 3] + s * end[:3, 3]
            found = nominal_ik_closest(T, previous)
            if found is None:
                return None
            q_s = found
        if np.max(np.abs(q_s - previous)) > MAX_JOINT_STEP_RAD:
            return None
        previous = q_s
    return q_end


def starting_calibration(rig: SimRig) -> CellCalibration:
    """What an uncalibrated sim cell believes: factory intrinsics (focal 1 % long) and the drawings of the
    camera bracket, the probe and the gun. Not validated."""
    intr = rig.intrinsics
    factory = replace(intr, fx=intr.fx * (1 + FACTORY_FOCAL_ERROR), fy=intr.fy * (1 + FACTORY_FOCAL_ERROR))
    return calibration_from_known(rig.camera_serial, factory, rig.T_flange_camera_drawing,
                                  rig.T_flange_probe_drawing, rig.T_flange_gun_drawing,
                                  metrics={"source": "sim: factory intrinsics and drawings"})


def build_sim_calibration_cell(settings: SimWorldSettings | None = None, *, seed: int = 0,
                               board: BoardSpec | None = None, T_base_board: NDArray[np.float64] | None = None,
                               probe_sigma_mm: float = 0.3, gun_sigma_mm: float = 0.3) -> SimCalibrationRig:
    """Assemble the calibration sim in the world ``settings`` describes (``[sim]``; None: the defaults).

    ``seed`` drives the camera noise, the arm's repeatability and the operator's touch noise (the world's
    systematic errors come from ``settings.error_seed``).
    """
    settings = settings or SimWorldSettings()
    rig = settings.rig()
    board = board or BoardSpec()
    T_bb = np.array(SIM_T_BASE_BOARD if T_base_board is None else T_base_board, dtype=float)
    scene = ChessboardScene.for_world(board, T_bb, rig.errors)
    T_base_camera = camera_pose_for_view(board, T_bb, ViewSpec(700.0), rig.intrinsics)
    clock = SimClock()
    arm = SimArm(rig, clock, T_base_camera @ invert(rig.T_flange_camera), seed=seed)
    camera = SimCamera(scene, arm.true_flange_pose, rig.T_flange_camera, rig.intrinsics, rig.camera_serial,
                       clock.now, seed=seed, errors=rig.errors)
    operator = SimOperator(arm, rig.T_flange_probe, np.random.default_rng(seed + 1000), board_scene=scene,
                           sigma_mm=probe_sigma_mm, mark_base_mm=SIM_MARK_BASE_MM, T_flange_gun=rig.T_flange_gun,
                           gun_sigma_mm=gun_sigma_mm)
    with arm:
        hub, hub_joints = arm.flange_pose(), arm.joints
    return SimCalibrationRig(rig, board, T_bb, SIM_MARK_BASE_MM.copy(), scene, clock, arm, camera, operator,
                             starting_calibration(rig), hub, hub_joints)
