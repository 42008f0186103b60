"""The calibration file: round trip, atomic writes, strict validation, camera match, staleness."""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from calibration.calibration_file import (
    SCHEMA_VERSION,
    CalibrationFileError,
    CalibrationFileMissing,
    CalibrationMismatch,
    CalibrationStale,
    CalibrationStaleWarning,
    CalibrationVersionError,
    CellCalibration,
    calibration_from_known,
    check_matches_camera,
    check_staleness,
    load_calibration,
    save_calibration,
)
from calibration.transforms import make_transform, rot_x
from mocks.rig import SimRig

NOW = datetime(2026, 12, 14, 12, 0, 0, tzinfo=UTC)


def _cal(**over: object) -> CellCalibration:
    rig = SimRig()
    args = dict(camera_serial=rig.camera_serial, intrinsics=rig.intrinsics, T_flange_camera=rig.T_flange_camera,
                T_flange_probe=rig.T_flange_probe, T_flange_gun=rig.T_flange_gun, T_base_board=rig.T_base_mat,
                metrics={"intrinsics": {"rms_px": 0.04}, "views": np.int64(12), "mean": np.float64(0.5)},
                created_utc=NOW)
    args.update(over)
    return calibration_from_known(**args)  # type: ignore[arg-type]


def test_round_trip_keeps_everything(tmp_path: Path) -> None:
    cal = _cal()
    path = save_calibration(tmp_path / "cell.json", cal)
    loaded = load_calibration(path)
    assert loaded.metrics == {"intrinsics": {"rms_px": 0.04}, "views": 12, "mean": 0.5}
    assert loaded.approx_equal(_cal(metrics=loaded.metrics))
    assert loaded.intrinsics == cal.intrinsics and loaded.created_utc == NOW
    data = json.loads(path.read_text())
    assert data["schema_version"] == SCHEMA_VERSION and data["created_utc"].endswith("Z")
    assert data["camera"]["width"] == 1280 and len(data["camera"]["K"]) == 3
    assert list(tmp_path.iterdir()) == [path]  # no temp file left behind


def test_known_values_helper_marks_its_source(tmp_path: Path) -> None:
    rig = SimRig()
    cal = calibration_from_known(rig.camera_serial, rig.intrinsics, rig.T_flange_camera, rig.T_flange_probe,
                                 rig.T_flange_gun)
    assert cal.metrics == {"source": "known"} and cal.T_base_board is None
    assert cal.created_utc.tzinfo is not None
    assert load_calibration(save_calibration(tmp_path / "c.json", cal)).T_base_board is None


def test_a_failed_write_leaves_the_old_file_untouched(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "cell.json"
    save_calibration(path, _cal())
    before = path.read_bytes()

    def boom(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        save_calibration(path, _cal(camera_serial="OTHER"))
    assert path.read_bytes() == before
    assert list(tmp_path.iterdir()) == [path]


def test_unserialisable_metrics_write_nothing(tmp_path: Path) -> None:
    path = tmp_path / "cell.json"
    with pytest.raises(CalibrationFileError, match="cannot serialise"):
        save_calibration(path, _cal(metrics={"bad": object()}))
    with pytest.raises(CalibrationFileError, match="cannot serialise"):
        save_calibration(path, _cal(metrics={"nan": float("nan")}))
    assert not path.exists() and list(tmp_path.iterdir()) == []


def _write(tmp_path: Path, mutate) -> Path:  # type: ignore[no-untyped-def]
    path = save_calibration(tmp_path / "cell.json", _cal())
    data = json.loads(path.read_text())
    mutate(data)
    path.write_text(json.dumps(data))
    return path


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(CalibrationFileMissing, match="no calibration file") as info:
        load_calibration(tmp_path / "nope.json")
    assert isinstance(info.value, FileNotFoundError)


@pytest.mark.parametrize(("mutate", "error", "match"), [
    (lambda d: d.update(schema_version=3), CalibrationVersionError, "schema_version 3 is not supported"),
    (lambda d: d.pop("schema_version"), CalibrationVersionError, "no schema_version"),
    (lambda d: d.pop("T_flange_gun"), CalibrationFileError, "missing field.*T_flange_gun"),
    (lambda d: d.update(extra=1), CalibrationFileError, "unknown field.*extra"),
    (lambda d: d.update(T_flange_camera=[[1, 0, 0], [0, 1, 0]]), CalibrationFileError, "T_flange_camera.*4x4"),
    (lambda d: d["T_flange_probe"][0].__setitem__(0, "x"), CalibrationFileError, "T_flange_probe.*numbers"),
    (lambda d: d["T_flange_camera"][0].__setitem__(1, 0.2), CalibrationFileError, "not orthonormal"),
    (lambda d: d["T_flange_gun"][3].__setitem__(0, 1.0), CalibrationFileError, "bottom row"),
    (lambda d: d["camera"].pop("K"), CalibrationFileError, "camera is missing K"),
    (lambda d: d["camera"].update(K=[[900, 0, 640], [0, 900, 360], [0, 0, 2]]), CalibrationFileError, "camera.K"),
    (lambda d: d["camera"].update(distortion=[0.1, 0.2, 0.3]), CalibrationFileError, "distortion"),
    (lambda d: d["camera"].update(serial=""), CalibrationFileError, "serial"),
    (lambda d: d.update(created_utc="yesterday"), CalibrationFileError, "not ISO 8601"),
    (lambda d: d.update(created_utc="2026-12-14T12:00:00"), CalibrationFileError, "no timezone"),
    (lambda d: d.update(metrics=[1, 2]), CalibrationFileError, "metrics must be an object"),
])
def test_malformed_files_give_specific_errors(tmp_path: Path, mutate, error, match) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(error, match=match):
        load_calibration(_write(tmp_path, mutate))


def test_reflection_is_not_a_rigid_rotation(tmp_path: Path) -> None:
    reflect = np.diag([1.0, 1.0, -1.0, 1.0]).tolist()
    with pytest.raises(CalibrationFileError, match="determinant"):
        load_calibration(_write(tmp_path, lambda d: d.update(T_base_board=reflect)))


def test_not_json_and_non_finite(tmp_path: Path) -> None:
    path = tmp_path / "cell.json"
    path.write_text("{not json")
    with pytest.raises(CalibrationFileError, match="not valid JSON"):
        load_calibration(path)
    good = save_calibration(tmp_path / "ok.json", _cal()).read_text()
    path.write_text(good.replace('"metrics": {', '"metrics": {"x": NaN,', 1))
    with pytest.raises(CalibrationFileError, match="non-finite"):
        load_calibration(path)


def test_building_a_bad_calibration_in_memory_is_refused() -> None:
    with pytest.raises(CalibrationFileError, match="not orthonormal"):
        _cal(T_flange_camera=make_transform(rot_x(0.1) * 1.01, [0, 0, 0]))
    with pytest.raises(CalibrationFileError, match="timezone"):
        _cal(created_utc=datetime(2026, 1, 1))


def test_camera_mismatch() -> None:
    cal = _cal()
    check_matches_camera(cal, SimRig().camera_serial)
    with pytest.raises(CalibrationMismatch, match="made for camera 'SIM-TOF-0001' but camera 'OAK-123'"):
        check_matches_camera(cal, "OAK-123")


def test_staleness_warns_then_fails_with_the_age() -> None:
    cal = _cal()
    assert check_staleness(cal, now=NOW + timedelta(days=2)) == timedelta(days=2)
    with pytest.warns(CalibrationStaleWarning, match="8.0 days old"):
        check_staleness(cal, now=NOW + timedelta(days=8))
    with pytest.raises(CalibrationStale, match=r"31.0 days old \(limit 30.0 days\)"):
        check_staleness(cal, now=NOW + timedelta(days=31))
    with pytest.raises(CalibrationStale, match="in the future"):
        check_staleness(cal, now=NOW - timedelta(hours=2))
    assert check_staleness(cal, warn_after=None, fail_after=None, now=NOW + timedelta(days=400)).days == 400
