"""Fill, in the fork server, the caches every part of a campaign job fills on its first frames.

A forked part starts with its parent's memory: the renderer's textures and ray grids, the ToF noise
table and the lens tables a job builds once per process are then built once per campaign instead of
once per part (about 2 s of CPU a part). Only pure caches are filled (keyed by the world's camera and
the calibration, which every campaign job shares); nothing that a job would keep, write or record.
"""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

WARMUP_CONFIG = "[sim]\nmat_size_mm = [650.0, 450.0]\nclutter_count = 1\n"


def calibrate(config_text: str = WARMUP_CONFIG) -> None:
    """Make sure the simulated world's calibration is in the cache (the wizard runs once if it is not).
    Run in a forked child: the wizard may start threads the fork server must not have."""
    from cell.compose import parse_config, sim_wizard_calibration

    sim_wizard_calibration(parse_config(_toml(config_text), source="bench warm-up"))


def warm_caches(config_text: str = WARMUP_CONFIG) -> None:
    """Take, correct and detect one frame of the simulated cell as a job does, with the cached
    calibration, in a scratch folder that is thrown away."""
    from cell.compose import job_calibration, open_cell, parse_config
    from cell.recording_images import encode_undistorted
    from drivers.depth_correction import corrected_camera
    from vision import detect_capture, prepare_camera

    config = parse_config(_toml(config_text), source="bench warm-up")
    with tempfile.TemporaryDirectory(prefix="rebar-warmup-") as tmp, contextlib.ExitStack() as stack:
        devices = open_cell(config, Path(tmp), stack)
        calibration = job_calibration(config, devices)
        prepare_camera(calibration.intrinsics)
        capture = corrected_camera(devices.camera, calibration.depth_model, calibration.intrinsics).capture()
        detect_capture(capture, config.vision.method)
        encode_undistorted(capture)


def _toml(text: str) -> dict[str, object]:
    import tomllib

    return tomllib.loads(text)
