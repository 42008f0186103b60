"""Calibrations of the simulated cell: the rig's truth, the truth with the tools' drawings, or a
deliberately wrong one.

The true calibration is an oracle: the world's TRUE intrinsics, camera mounting and tool offsets (a
labelled choice, never what a real cell can have; it knows nothing of the ToF depth errors or the arm's
kinematic error, which no calibration file holds today). The drawing calibration is the oracle's camera
with the tools where their drawings say: what a perfectly calibrated camera on uncalibrated tools gives.
The perturbed calibration is what an uncalibrated cell would believe: about 1 % focal error and 3 mm and
1° of hand-eye error. It exists so that calibrating visibly matters in the sim.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from calibration.calibration_file import CellCalibration, calibration_from_known
from calibration.transforms import make_transform
from mocks.rig import SimRig

FOCAL_ERROR = 0.01
HAND_EYE_TRANSLATION_ERROR_MM = 3.0
HAND_EYE_ROTATION_ERROR_DEG = 1.0


def true_calibration(rig: SimRig) -> CellCalibration:
    return calibration_from_known(rig.camera_serial, rig.intrinsics, rig.T_flange_camera, rig.T_flange_probe,
                                  rig.T_flange_gun, metrics={"source": "sim rig truth"})


def drawing_calibration(rig: SimRig) -> CellCalibration:
    """The true camera (intrinsics, mounting) with the gun and probe at their DRAWING offsets."""
    return calibration_from_known(rig.camera_serial, rig.intrinsics, rig.T_flange_camera, rig.T_flange_probe_drawing,
                                  rig.T_flange_gun_drawing, metrics={"source": "sim truth, tools from drawings"})


def perturbed_calibration(rig: SimRig, seed: int = 3) -> CellCalibration:
    """The rig's truth with a 1 % focal error and a 3 mm, 1° hand-eye error in random directions."""
    rng = np.random.default_rng(seed)
    intr = rig.intrinsics
    wrong_intrinsics = replace(intr, fx=intr.fx * (1 + FOCAL_ERROR), fy=intr.fy * (1 + FOCAL_ERROR))
    direction = rng.normal(size=3)
    axis = rng.normal(size=3)
    delta = make_transform(
        Rotation.from_rotvec(np.radians(HAND_EYE_ROTATION_ERROR_DEG) * axis / np.linalg.norm(axis)).as_matrix(),
        HAND_EYE_TRANSLATION_ERROR_MM * direction / np.linalg.norm(direction))
    return calibration_from_known(rig.camera_serial, wrong_intrinsics, rig.T_flange_camera @ delta,
                                  rig.T_flange_probe, rig.T_flange_gun,
                                  metrics={"source": "sim, deliberately perturbed"})
