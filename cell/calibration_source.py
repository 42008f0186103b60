"""Which calibration a run uses, and the checks that refuse a wrong one.

A real run needs a calibration file whose camera serial matches the camera it sees, and that is not
stale. The simulated cell, with no file given, starts from the rig's truth or, when asked, from a
deliberately perturbed calibration (to show what calibrating fixes).
"""

from __future__ import annotations

from datetime import timedelta

from calibration.calibration_file import (
    CalibrationFileMissing,
    CellCalibration,
    check_matches_camera,
    check_staleness,
    load_calibration,
)
from cell.config import CellConfig
from cell.devices import CellDevices
from mocks.sim_calibration import perturbed_calibration, true_calibration


def resolve_calibration(config: CellConfig, devices: CellDevices) -> CellCalibration:
    """The calibration for this run.

    Raises:
        CalibrationFileMissing: a real camera is configured and no calibration file is given.
        CalibrationMismatch: the file was made for another camera.
        CalibrationStale: the file is older than ``calibration.max_age_days``.
    """
    path = config.calibration.path
    if path is not None:
        cal = load_calibration(path)
        check_matches_camera(cal, devices.camera.serial)
        check_staleness(cal, warn_after=None, fail_after=timedelta(days=config.calibration.max_age_days))
        return cal
    if devices.sim is None or config.camera.kind != "sim":
        raise CalibrationFileMissing(
            "a run with a real camera needs a calibration: run `rebar-cell calibrate`, then set "
            "[calibration] path in the configuration")
    rig = devices.sim.rig
    return perturbed_calibration(rig) if config.sim.calibration == "perturbed" else true_calibration(rig)
