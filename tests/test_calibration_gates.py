"""The calibration file's version 2 (depth model, local correction, validation record), old files, the
archive of previous versions, and ``check_validated``, which ``run`` asks before a job."""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from calibration.calibration_file import (
    CalibrationFileError,
    CalibrationVersionError,
    CellCalibration,
    calibration_from_known,
    load_calibration,
    previous_versions,
    save_calibration,
)
from calibration.depth_model import DepthModel
from calibration.errors import CalibrationError
from calibration.gates import (
    REQUIRED_CHECKS,
    CalibrationNotValidated,
    CheckResult,
    ValidationRecord,
    check_validated,
)
from calibration.local_correction import LocalCorrection
from mocks.rig import SimRig

NOW = datetime(2026, 12, 14, 12, 0, 0, tzinfo=UTC)


def _record(**figures: float) -> ValidationRecord:
    checks = [CheckResult(name, figures.get(name, 0.1), 1.0, "mm") for name in REQUIRED_CHECKS]
    return ValidationRecord(tuple(checks), NOW)


def _cal(**over: object) -> CellCalibration:
    rig = SimRig()
    args: dict[str, object] = dict(
        camera_serial=rig.camera_serial, intrinsics=rig.intrinsics, T_flange_camera=rig.T_flange_camera,
        T_flange_probe=rig.T_flange_probe, T_flange_gun=rig.T_flange_gun, created_utc=NOW,
        depth_model=DepthModel(line=(4.0, 0.99), tilt=(1e-3, -2e-4), range_mm=(500.0, 1100.0)),
        local_correction=LocalCorrection((0.5, -0.4, 0.1), touches=18, loo_rms_mm=0.6, loo_max_mm=1.2),
        validation=_record())
    args.update(over)
    return calibration_from_known(**args)  # type: ignore[arg-type]


def test_version_2_round_trips_the_depth_model_correction_and_record(tmp_path: Path) -> None:
    cal = _cal()
    loaded = load_calibration(save_calibration(tmp_path / "cal.json", cal))
    assert loaded.approx_equal(cal)
    assert loaded.depth_model is not None and loaded.depth_model.tilt == (1e-3, -2e-4)
    assert loaded.validation is not None and loaded.validation.validated_utc == NOW
    assert np.allclose(loaded.correct_tie_points([[0.0, 0.0, 0.0]]), [[0.5, -0.4, 0.1]])
    data = json.loads((tmp_path / "cal.json").read_text())
    assert data["schema_version"] == 2
    first = data["validation"]["checks"][0]
    assert set(first) == {"name", "figure", "limit", "unit", "passed"} and first["passed"] is True
    check_validated(loaded)


def test_a_version_1_file_still_loads_but_is_not_validated(tmp_path: Path) -> None:
    path = save_calibration(tmp_path / "old.json", _cal(depth_model=None, validation=None, local_correction=None))
    data = json.loads(path.read_text())
    for key in ("depth_model", "validation", "local_correction"):
        del data[key]
    data["schema_version"] = 1
    path.write_text(json.dumps(data))
    old = load_calibration(path)
    assert old.depth_model is None and old.validation is None and old.local_correction is None
    with pytest.raises(CalibrationNotValidated, match="no validation record") as info:
        check_validated(old)
    assert info.value.check is None and isinstance(info.value, CalibrationError)
    data["depth_model"] = None
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFileError, match="a version 1 file has no such field"):
        load_calibration(path)


@pytest.mark.parametrize(("mutate", "error", "match"), [
    (lambda d: d.update(schema_version=3), CalibrationVersionError, "reads versions 1, 2"),
    (lambda d: d["depth_model"].update(line=[0.0, 5.0]), CalibrationFileError, "depth_model: .*not plausible"),
    (lambda d: d["depth_model"].pop("tilt"), CalibrationFileError, "depth_model: missing field"),
    (lambda d: d["local_correction"].update(offset_mm=[0, "x", 0]), CalibrationFileError, "local_correction"),
    (lambda d: d["validation"]["checks"][0].pop("limit"), CalibrationFileError, r"checks\[0\] must have"),
    (lambda d: d["validation"].update(validated_utc="2026-12-14T12:00:00"), CalibrationFileError, "no timezone"),
    (lambda d: d["validation"]["checks"].append(d["validation"]["checks"][0]), CalibrationFileError, "twice"),
])
def test_malformed_version_2_fields_are_named(tmp_path: Path, mutate, error, match) -> None:
    path = save_calibration(tmp_path / "cal.json", _cal())
    data = json.loads(path.read_text())
    mutate(data)
    path.write_text(json.dumps(data))
    with pytest.raises(error, match=match):
        load_calibration(path)


def test_check_validated_names_the_failed_or_missing_check() -> None:
    with pytest.raises(CalibrationNotValidated, match=r"mat.probe_max_mm = 2.6 mm \(limit 1 mm\): FAIL") as info:
        check_validated(_cal(validation=_record(**{"mat.probe_max_mm": 2.6})))
    assert info.value.check == "mat.probe_max_mm"
    partial = ValidationRecord(tuple(c for c in _record().checks if c.name != "depth.view_bias_max_mm"), NOW)
    with pytest.raises(CalibrationNotValidated, match="lacks the check 'depth.view_bias_max_mm'") as info:
        check_validated(_cal(validation=partial))
    assert info.value.check == "depth.view_bias_max_mm"
    check_validated(_cal(validation=partial), required=())  # a caller may ask for less
    nan = ValidationRecord((*_record().checks, CheckResult("extra.figure_mm", float("nan"), 1.0, "mm")), NOW)
    with pytest.raises(CalibrationNotValidated, match="extra.figure_mm"):
        check_validated(_cal(validation=nan))


def test_saving_keeps_every_previous_version_beside_the_file(tmp_path: Path) -> None:
    path = tmp_path / "calibration.json"
    save_calibration(path, _cal(camera_serial="FIRST"))
    save_calibration(path, _cal(camera_serial="SECOND"))
    save_calibration(path, _cal(camera_serial="THIRD"))
    kept = previous_versions(path)
    assert [p.name for p in kept] == ["calibration.json.1", "calibration.json.2"]
    assert [load_calibration(p).camera_serial for p in kept] == ["FIRST", "SECOND"]
    assert load_calibration(path).camera_serial == "THIRD"
    save_calibration(tmp_path / "other.json", _cal(), keep_previous=False)
    save_calibration(tmp_path / "other.json", _cal(), keep_previous=False)
    assert previous_versions(tmp_path / "other.json") == []


def test_a_failed_save_keeps_the_old_file_and_leaves_no_archive(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                                                 ) -> None:
    path = save_calibration(tmp_path / "calibration.json", _cal(camera_serial="OLD"))

    def boom(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        save_calibration(path, _cal(camera_serial="NEW"))
    assert load_calibration(path).camera_serial == "OLD"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]


def test_a_known_calibration_is_not_validated() -> None:
    rig = SimRig()
    cal = calibration_from_known(rig.camera_serial, rig.intrinsics, rig.T_flange_camera, rig.T_flange_probe,
                                 rig.T_flange_gun)
    with pytest.raises(CalibrationNotValidated):
        check_validated(cal)
    assert np.allclose(cal.correct_tie_points([1.0, 2.0, 3.0]), [1.0, 2.0, 3.0])


def _board_depth_checks(errors_z_mm: list[float]) -> dict[str, bool]:
    from types import SimpleNamespace

    from calibration.gates import GateLimits
    from calibration.procedure_report import procedure_checks
    from calibration.validation import probe_check

    limits = GateLimits()
    probe = np.array([[10.0 * i, 5.0 * i, 0.0] for i in range(len(errors_z_mm))])
    vision = probe + np.array([[0.0, 0.0, z] for z in errors_z_mm])
    depth = probe_check(vision, probe, tolerance_mm=limits.board_depth_probe_max_mm)
    procedure = SimpleNamespace(limits=limits, intrinsics=None, frame_alignment=None, hand_eye=None, depth=None,
                                gun_tcp=None, probe=None, probe_depth=depth)
    return {c.name: c.passed for c in procedure_checks(procedure)}  # type: ignore[arg-type]


def test_the_board_depth_path_is_judged_by_its_rms_with_a_gross_limit_per_corner() -> None:
    # One corner 2.2 mm off among small errors: the arm's kinematic error can do that before the local
    # correction, so only the gross limit applies, and it passes.
    one_corner = _board_depth_checks([0.3, -0.4, 0.5, 0.2, -0.3, 0.4, 0.1, -0.2, 2.2])
    assert one_corner == {"board.depth_probe_rms_mm": True, "board.depth_probe_max_mm": True}
    # A systematic 1.8 mm depth error at every corner is a bad calibration: the RMS refuses it.
    systematic = _board_depth_checks([1.8, 1.7, 1.9, 1.8, 1.6, 1.9, 1.8, 1.7, 1.8])
    assert systematic == {"board.depth_probe_rms_mm": False, "board.depth_probe_max_mm": True}
    # One corner 3.5 mm off is gross: refused whatever the rest.
    gross = _board_depth_checks([0.1, 0.2, -0.1, 0.0, 0.1, -0.2, 0.1, 0.0, 3.5])
    assert gross["board.depth_probe_max_mm"] is False
