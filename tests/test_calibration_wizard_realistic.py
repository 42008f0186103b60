"""The calibration wizard and ``validate`` in one realistic world (``[sim] error_seed = 1``: ToF depth errors,
arm kinematic error, tools off their drawings, a real print), end to end through the device ports, scored
against the world's truth: the issue's targets. A file of its own, so that its wizard runs beside the
ideal world's ones (``test_calibration_wizard.py``) on another test worker."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from calibration.calibration_file import check_matches_camera, load_calibration, previous_versions, save_calibration
from calibration.gates import REQUIRED_CHECKS, check_validated
from mocks.rig import SimRig
from mocks.sim_calibration import perturbed_calibration
from tests.wizard_cli import run_command

pytestmark = pytest.mark.slow

Calibrated = tuple[Path, dict[str, Any], str, bytes]  # the saved file, its --json metrics, the text, the old file


@pytest.fixture(scope="module")
def realistic(tmp_path_factory: pytest.TempPathFactory) -> Calibrated:
    """`rebar-cell calibrate --sim --config C --out F --json M` in a realistic world, over an older file."""
    d = tmp_path_factory.mktemp("calibrate")
    config = d / "world.toml"
    config.write_text("[sim]\nerrors = 'realistic'\nerror_seed = 1\n")
    out = d / "cal.json"
    save_calibration(out, perturbed_calibration(SimRig()))
    old = out.read_bytes()
    code, text, _ = run_command("calibrate", "--sim", "--config", str(config), "--out", str(out), "--json",
                         str(d / "metrics.json"))
    assert code == 0, text
    return out, json.loads((d / "metrics.json").read_text()), text, old


def test_realistic_world_calibration_meets_the_targets(realistic: Calibrated) -> None:
    path, m, text, _ = realistic
    assert abs(m["depth"]["offset_error_mm"]) <= 0.5 and abs(m["depth"]["scale_error_pct"]) <= 0.1
    assert m["gun_tcp"]["error_mm"] <= 0.5 and m["gun_tcp"]["measured"] is True
    assert m["intrinsics"]["rms_px"] <= 0.3 and abs(m["intrinsics"]["fx_error_pct"]) < 0.1
    mat = m["validation"]
    assert mat["views"] == 6 and mat["probe"]["points"] >= 9 and mat["probe_corrected"]["max_mm"] <= 2.0
    assert len(mat["displacement"]["rows"]) == 8 and mat["passed"] is True
    assert m["validation_board"]["probe_depth"]["max_mm"] <= 2.0  # the depth path at the board's hold-outs
    assert m["saved"] == str(path) and m["passed"] is True
    assert {c["name"] for c in m["checks"]} >= set(REQUIRED_CHECKS) and all(c["passed"] for c in m["checks"])
    # The live figures were shown: coverage, per-touch residuals, the depth model, the gun, the mat.
    for shown in ("coverage", "leave-one-out residual per touch", "depth model", "gun TCP", "local correction",
                  "cannot see", "All checks passed"):
        assert shown in text


def test_the_saved_file_records_what_was_validated_and_keeps_the_old_one(realistic: Calibrated) -> None:
    path, _, _, old = realistic
    cal = load_calibration(path)
    check_matches_camera(cal, SimRig().camera_serial)
    check_validated(cal)
    assert cal.depth_model is not None and cal.local_correction is not None and cal.validation is not None
    assert datetime.now(UTC) - cal.validation.validated_utc < timedelta(hours=1)
    assert {c.name for c in cal.validation.checks} >= set(REQUIRED_CHECKS)
    assert all(c.figure <= c.limit for c in cal.validation.checks)
    assert "translation_error_mm" not in cal.metrics["hand_eye"] and "error_mm" not in cal.metrics["gun_tcp"]
    assert [p.read_bytes() for p in previous_versions(path)] == [old]  # the file it replaced, kept
    assert not np.allclose(cal.T_flange_gun, SimRig().T_flange_gun_drawing)  # the gun was measured


def test_validate_applies_the_files_corrections(realistic: Calibrated, tmp_path: Path) -> None:
    config = realistic[0].parent / "world.toml"
    code, text, _ = run_command("validate", "--sim", "--config", str(config), "--calibration", str(realistic[0]),
                         "--json", str(tmp_path / "after.json"))
    after = json.loads((tmp_path / "after.json").read_text())
    assert code == 0 and after["passed"], text
    assert after["views"] == 6 and after["probe"]["max_mm"] <= 2.0 and "probe_corrected" not in after
    code, text, _ = run_command("validate", "--sim", "--config", str(config), "--json", str(tmp_path / "before.json"))
    before = json.loads((tmp_path / "before.json").read_text())
    assert code == 1 and not before["passed"] and before["probe"]["max_mm"] > 2.0 and "FAIL" in text
