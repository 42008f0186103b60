"""The simulated cell set up for calibration: a chessboard on the mat area, the sim arm and sim camera
(device ports, so the wizard drives them as it would the real ones), and a sim operator for touches.

Unlike ``mocks.chessboard.SimCalibrationCell`` (which implements the procedure's ports directly from the
truth), this cell only offers ``ArmPort`` + ``CameraPort`` + an operator. The camera renders with the
rig's TRUE intrinsics and mounting; the cell starts from the deliberately perturbed calibration
(``mocks.sim_calibration.perturbed_calibration``: ~1 % focal, 3 mm and 1° hand-eye), as an uncalibrated
cell would. The arm starts with the camera about 700 mm above the board, where an integrator would jog it.

Frames: base, board (``calibration.board``); mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardSpec
from calibration.calibration_file import CellCalibration
from calibration.procedure import CalibrationProcedure
from calibration.transforms import invert, make_transform, rot_z
from calibration.view_planning import ViewSpec, camera_pose_for_view
from mocks.calibration_scoring import CalibrationTruth, merge_metrics, score_procedure
from mocks.chessboard import ChessboardScene
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_calibration import perturbed_calibration
from mocks.sim_camera import SimCamera
from mocks.sim_clock import SimClock
from mocks.sim_operator import SimOperator

# The board lies flat on the mat area (the mat's top is near z = -332 mm), turned 3° about base z.
SIM_T_BASE_BOARD = make_transform(rot_z(np.radians(3.0)), [560.0, -140.0, -330.0])


@dataclass
class SimCalibrationRig:
    """The parts: TRUE rig and board pose, the device ports (unopened), the sim operator, and the
    calibration the cell starts from. ``truth`` scores a calibration against the rig."""

    rig: SimRig
    board: BoardSpec
    T_base_board: NDArray[np.float64]
    clock: SimClock
    arm: SimArm
    camera: SimCamera
    operator: SimOperator
    initial: CellCalibration

    @property
    def truth(self) -> CalibrationTruth:
        return CalibrationTruth(self.rig.intrinsics, self.rig.T_flange_camera, self.T_base_board)

    def evaluate(self, procedure: CalibrationProcedure, measured: dict[str, Any]) -> dict[str, Any]:
        """The procedure's own metrics with its errors against this rig's truth added."""
        return merge_metrics(measured, score_procedure(procedure, self.truth))

    def reachable(self, T_base_flange: NDArray[np.float64]) -> bool:
        """Whether the sim arm can reach a flange pose (the nominal UR10e within its joint limits)."""
        return self.rig.reachable(T_base_flange)


def build_sim_calibration_cell(seed: int = 0, *, rig: SimRig | None = None, board: BoardSpec | None = None,
                               T_base_board: NDArray[np.float64] | None = None,
                               probe_sigma_mm: float = 0.3) -> SimCalibrationRig:
    """Assemble the calibration sim. ``seed`` drives the camera noise and the operator's touch noise."""
    rig = rig or SimRig()
    board = board or BoardSpec()
    T_bb = np.array(SIM_T_BASE_BOARD if T_base_board is None else T_base_board, dtype=float)
    scene = ChessboardScene.for_world(board, T_bb, rig.errors)
    T_base_camera = camera_pose_for_view(board, T_bb, ViewSpec(700.0), rig.intrinsics)
    clock = SimClock()
    arm = SimArm(rig, clock, T_base_camera @ invert(rig.T_flange_camera))
    camera = SimCamera(scene, arm.true_flange_pose, rig.T_flange_camera, rig.intrinsics, rig.camera_serial,
                       clock.now, seed=seed, errors=rig.errors)
    operator = SimOperator(arm, rig.T_flange_probe, np.random.default_rng(seed + 1000), board_scene=scene,
                           sigma_mm=probe_sigma_mm)
    return SimCalibrationRig(rig, board, T_bb, clock, arm, camera, operator, perturbed_calibration(rig))
