"""Start-up failures: every unreachable device is named at once, and no half-made run folder remains."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from calibration.calibration_file import calibration_from_known, save_calibration
from cell.cli import main
from mocks.rig import SimRig
from mocks.sim_camera import MatScene, SimCamera
from mocks.tof_artefacts import ToFArtefacts
from motion.poses import tool_down_pose
from vision.capture import write_capture


def test_all_failed_devices_are_listed_and_the_run_folder_is_not_left_behind(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "cell.toml"
    config.write_text('[gun]\nkind = "mcu"\nport = "/dev/serial/by-id/usb-no-such-gun"\n'
                      f'[camera]\nkind = "replay"\nsource = "{tmp_path / "no-captures"}"\n')
    run_dir = tmp_path / "run"
    assert main(["run", "--config", str(config), "--run-dir", str(run_dir)]) == 2
    out = capsys.readouterr().err
    assert "these devices did not connect" in out
    assert "camera: DeviceNotFoundError" in out and "gun: DeviceNotFoundError" in out
    assert "usb-no-such-gun" in out
    assert not run_dir.exists()


def test_a_station_outside_the_envelope_stops_the_job_before_any_motion(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], ideal_world_calibrated: Path) -> None:
    config = tmp_path / "cell.toml"
    # The stations fly higher than this box. The world is the ideal one, whose wizard calibration the suite
    # makes once (the fixture) for every job in it, rather than the default world's just for this check.
    config.write_text(ideal_world_calibrated.read_text()
                      + "[envelope]\nbox_min_mm = [150.0, -800.0, -420.0]\nbox_max_mm = [1250.0, 800.0, 300.0]\n")
    run_dir = tmp_path / "run"
    assert main(["run", "--config", str(config), "--run-dir", str(run_dir)]) == 2
    out = capsys.readouterr().err
    assert "station 0" in out and "z max" in out
    assert not run_dir.exists()


def _replay_config(tmp_path: Path, extra: str = "") -> Path:
    """A config whose camera replays one recorded capture (a 'real' camera: its calibration is checked)."""
    rig = SimRig()
    camera = SimCamera(MatScene(rig.build_mat(), ToFArtefacts.none()), lambda: tool_down_pose([600, 0, 300]),
                       rig.T_flange_camera, rig.intrinsics, rig.camera_serial)
    with camera:
        write_capture(tmp_path / "captures" / "0000", camera.capture())
    config = tmp_path / "cell.toml"
    config.write_text(f'[camera]\nkind = "replay"\nsource = "{tmp_path / "captures"}"\n{extra}')
    return config


def test_a_real_camera_needs_a_calibration_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--config", str(_replay_config(tmp_path)), "--run-dir", str(tmp_path / "run")]) == 2
    assert "needs a calibration" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("serial", "age_days", "message"),
    [("OTHER-CAMERA-7", 1.0, "made for camera 'OTHER-CAMERA-7'"), (SimRig().camera_serial, 400.0, "days old")],
)
def test_a_calibration_for_another_camera_or_too_old_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], serial: str, age_days: float, message: str) -> None:
    rig = SimRig()
    cal = calibration_from_known(serial, rig.intrinsics, rig.T_flange_camera, rig.T_flange_probe, rig.T_flange_gun,
                                 created_utc=datetime.now(UTC) - timedelta(days=age_days))
    path = save_calibration(tmp_path / "calibration.json", cal)
    config = _replay_config(tmp_path, f'[calibration]\npath = "{path}"\n')
    assert main(["run", "--config", str(config), "--run-dir", str(tmp_path / "run")]) == 2
    assert message in " ".join(capsys.readouterr().err.split())
