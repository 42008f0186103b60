"""The calibration wizard and `validate`, end to end against the simulated cell THROUGH the device ports:
the sim arm and sim camera (chessboard or mat scene), and the sim operator hand-guiding the probe in
teach mode. The cell starts from the deliberately perturbed calibration; results are scored vs truth."""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.console import Console

from calibration.calibration_file import check_matches_camera, load_calibration, save_calibration
from cell.calibrate_command import add_calibrate_parser, add_validate_parser
from cell.summary import JobSummary
from cell.wizard_ports import ArmCameraPorts, TouchRequest, WizardAborted
from cell.wizard_ui import scripted_input
from drivers.errors import ProtectiveStopError
from drivers.ports import Tool
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_calibration import perturbed_calibration
from mocks.sim_clock import SimClock
from mocks.sim_operator import SimOperator
from motion.poses import tool_down_pose

IDEAL_WORLD = str(Path(__file__).with_name("ideal_world.toml"))
"""The wizard's figures here are those of a world without systematic errors."""
SIM = ("--sim", "--config", IDEAL_WORLD)

Calibrated = tuple[Path, dict[str, Any], str]  # the saved file, its --json metrics, the printed text


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="rebar-cell")
    sub = parser.add_subparsers(dest="command", required=True)
    add_calibrate_parser(sub)
    add_validate_parser(sub)
    return parser.parse_args(list(argv))


def _run(*argv: str, answers: list[str] | None = None) -> tuple[int, str, list[str]]:
    """Run a command; returns (exit code, printed text, the answers left unused)."""
    out = io.StringIO()
    args = _parse(*argv)
    remaining = list(answers or [])

    def answer(prompt: str) -> str:
        if not remaining:
            raise EOFError
        return remaining.pop(0)

    code = args.handler(args, input_fn=answer, console=Console(file=out, width=200))
    return code, out.getvalue(), remaining


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> Calibrated:
    """`rebar-cell calibrate --sim --out F --json M`, non-interactive."""
    d = tmp_path_factory.mktemp("calibrate")
    code, text, _ = _run("calibrate", *SIM, "--out", str(d / "cal.json"), "--json", str(d / "metrics.json"))
    assert code == 0, text
    return d / "cal.json", json.loads((d / "metrics.json").read_text()), text


def test_sim_calibrate_json_meets_targets(calibrated: Calibrated) -> None:
    path, m, text = calibrated
    assert m["intrinsics"]["rms_px"] <= 0.1
    assert m["hand_eye"]["translation_error_mm"] <= 0.5
    assert m["hand_eye"]["rotation_error_deg"] <= 0.05
    assert m["frame_alignment"]["error_mm"] <= 0.3
    probe = m["validation"]["probe"]
    assert probe["points"] >= 9 and probe["max_mm"] <= 1.5 and probe["rms_mm"] > 0
    rows = m["validation"]["displacement"]["rows"]
    assert len(rows) == 8 and all(r["inaccuracy_mm"] < 0.5 for r in rows)  # at 8 crossings of the mat
    board = m["validation_board"]
    assert board["probe"]["max_mm"] <= 1.5 and all(r["inaccuracy_mm"] < 0.2 for r in board["displacement"]["rows"])
    assert m["saved"] == str(path) and m["passed"] is True
    # The live figures were shown: coverage grid, per-touch leave-one-out residuals, the Table 3 note.
    assert "coverage" in text and "leave-one-out RMS" in text and "cannot see" in text
    # The starting point was really off: the wizard moved the hand-eye by about the perturbation (3 mm, 1°).
    assert "changed by 3.0" in text or "changed by 2.9" in text


def test_saved_file_is_a_usable_calibration(calibrated: Calibrated) -> None:
    cal = load_calibration(calibrated[0])
    rig = SimRig()
    check_matches_camera(cal, rig.camera_serial)
    assert abs(cal.intrinsics.fx - rig.intrinsics.fx) / rig.intrinsics.fx < 1e-3
    assert np.linalg.norm(cal.T_flange_camera[:3, 3] - rig.T_flange_camera[:3, 3]) < 0.5
    assert calibrated[1]["hand_eye"]["translation_error_mm"] <= 0.5  # scored in the --json metrics
    assert "translation_error_mm" not in cal.metrics["hand_eye"]  # the file holds no simulator truth


def test_validate_sim_fails_with_perturbed_and_passes_with_calibrated(
        calibrated: Calibrated, tmp_path: Path) -> None:
    code, text, _ = _run("validate", *SIM, "--json", str(tmp_path / "before.json"))
    before = json.loads((tmp_path / "before.json").read_text())
    assert code == 1 and not before["passed"]
    assert before["probe"]["max_mm"] > 2.0 and before["probe"]["points"] >= 9
    assert "FAIL" in text and "cannot see" in text

    after_json = tmp_path / "after.json"
    code, text, _ = _run("validate", *SIM, "--calibration", str(calibrated[0]), "--json", str(after_json))
    after = json.loads((tmp_path / "after.json").read_text())
    assert code == 0 and after["passed"], text
    probe = after["probe"]
    assert probe["points"] >= 9 and probe["max_mm"] <= 1.5
    assert {"rms_mm", "p95_mm", "max_mm", "xy_rms_mm", "xy_max_mm", "z_rms_mm", "z_max_mm"} <= probe.keys()
    rows = after["displacement"]["rows"]
    assert len(rows) == 8 and after["displacement"]["shift_mm"] == [50.0, 60.0, 0.0]
    assert all(r["commanded_mm"] == pytest.approx(np.hypot(50, 60)) for r in rows)
    # The displacement test is blind to the perturbed calibration's constant offset: both pass it alike.
    assert max(r["inaccuracy_mm"] for r in rows) < 0.5
    assert max(r["inaccuracy_mm"] for r in before["displacement"]["rows"]) < 1.5


def test_validate_tolerance_sets_the_verdict(calibrated: Calibrated, tmp_path: Path) -> None:
    code, text, _ = _run("validate", *SIM, "--calibration", str(calibrated[0]), "--tolerance-mm", "0.05")
    assert code == 1 and "FAIL against 0.05 mm" in text


def test_interactive_wizard_with_scripted_input_redoes_a_step_and_saves(tmp_path: Path) -> None:
    out = tmp_path / "cal.json"
    answers = ["x", ""]                 # after intrinsics: a wrong key is refused, then Enter goes on
    answers += [""] * 25 + [""]         # 25 probe touches (Enter each), then on to hand-eye
    answers += [""]                     # after hand-eye
    answers += [""] * 9 + [""]          # 9 hold-out touches, then on to saving
    answers += ["2"] + [""] * 25 + [""]  # at the save prompt: redo the probe alignment, then go on
    answers += [""] * 9 + [""]          # the validation it invalidated runs again
    answers += ["s"]
    code, text, left = _run("calibrate", *SIM, "--interactive", "--out", str(out), answers=answers)
    assert code == 0, text
    assert left == []
    assert "'x' is not an option" in text
    assert text.count("Step 2/4: probe alignment") == 2 and text.count("Step 4/4: validation") == 2
    assert text.count("Step 3/4: hand-eye") == 1  # the refined hand-eye does not depend on the touches
    assert text.count("Press Enter when the tip rests on it") == 68
    cal = load_calibration(out)
    assert cal.metrics["validation"]["probe"]["max_mm"] <= 1.5


def test_abort_leaves_the_old_file_untouched(tmp_path: Path) -> None:
    out = tmp_path / "cal.json"
    save_calibration(out, perturbed_calibration(SimRig()))
    before = out.read_bytes()
    # Intrinsics run, Enter, then 'q' at the first probe touch.
    code, text, _ = _run("calibrate", *SIM, "--interactive", "--out", str(out), answers=["", "q"])
    assert code == 1 and "was not changed" in text
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.json"]


def test_real_mode_refuses_a_sim_arm(tmp_path: Path) -> None:
    code, text, _ = _run("calibrate", "--out", str(tmp_path / "c.json"))
    assert code == 2 and "--initial" in text
    cfg = tmp_path / "cell.toml"
    cfg.write_text("[arm]\nkind = 'sim'\n")
    save_calibration(tmp_path / "c.json", perturbed_calibration(SimRig()))
    code, text, _ = _run("calibrate", "--config", str(cfg), "--out", str(tmp_path / "c.json"))
    assert code == 2 and "needs a UR arm" in text
    code, text, _ = _run("validate", "--config", str(cfg), "--calibration", str(tmp_path / "c.json"))
    assert code == 2 and "needs a UR arm" in text


class _AbortingOperator:
    def guide_probe(self, request: TouchRequest) -> None:
        raise WizardAborted("operator typed q")


def test_touch_reads_the_probe_tcp_in_teach_mode_and_always_leaves_it() -> None:
    rig = SimRig()
    arm = SimArm(rig, SimClock(), tool_down_pose([600.0, 0.0, 0.0]))
    target = np.array([650.0, 20.0, -330.0])
    operator = SimOperator(arm, rig.T_flange_probe, np.random.default_rng(0), tie_points_base_mm=target[None, :],
                           sigma_mm=0.0)
    with arm:
        with pytest.raises(ProtectiveStopError):  # the operator cannot move the arm outside teach mode
            operator.guide_probe(TouchRequest("x", target))
        ports = ArmCameraPorts(arm, camera=None, operator=operator, T_flange_probe=rig.T_flange_probe)  # type: ignore[arg-type]
        point = ports.touch(TouchRequest("the crossing", target + np.array([5.0, 0.0, 0.0])))
        assert point == pytest.approx(target, abs=1e-9)
        assert arm.tool is Tool.FLANGE  # the retract move re-selected the flange
        # Tool down, probe 210 mm along the flange z: the flange sat 210 mm above the tip, then lifted 80 mm.
        assert arm.flange_pose()[2, 3] == pytest.approx(target[2] + 210.0 + 80.0)
        arm.move_linear(arm.flange_pose(), 100.0, 100.0)  # teach mode is off again: motion is allowed
        ports.operator = _AbortingOperator()
        with pytest.raises(WizardAborted):
            ports.touch(TouchRequest("the crossing", target))
        arm.move_linear(arm.flange_pose(), 100.0, 100.0)  # left teach mode despite the abort


def test_scripted_input_ends_with_eof() -> None:
    answer = scripted_input(["a"])
    assert answer("?") == "a"
    with pytest.raises(EOFError):
        answer("?")


def _sim_job(tmp_path: Path, config: dict[str, Any]) -> JobSummary:
    from cell.compose import parse_config
    from cell.job import start_job

    return start_job(parse_config(config), tmp_path / "run", rrd_path=None, console=Console(quiet=True)).summary


def test_sim_run_misses_with_the_perturbed_calibration_and_does_not_call_it_a_success(tmp_path: Path) -> None:
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-m", "cell.cli", "run", "--run-dir", str(tmp_path / "run"),
                          "--sim-calibration", "perturbed", "--summary-json", str(tmp_path / "s.json")],
                         capture_output=True, text=True, timeout=600)
    s = json.loads((tmp_path / "s.json").read_text())
    # Visibly wrong: most ties land beyond the nose's capture distance, or err by more than 2 mm; every tie
    # fired is scored (no cut-off), so the worst error shows.
    assert s["ties_off_crossing"] >= (s["ties_done"] + s["ties_off_crossing"]) / 2 or s["tie_error_mm_max"] > 2.0
    assert s["tie_error_mm_max"] > 5.0
    assert run.returncode == 1 and "not a success" in run.stderr and "off their crossing" in run.stderr


def test_sim_run_ties_within_2_mm_with_the_wizards_file(calibrated: Calibrated, tmp_path: Path) -> None:
    s = _sim_job(tmp_path, {"calibration": {"path": str(calibrated[0])}, "sim": {"errors": "ideal"}})
    assert s.state == "done"
    assert s.ties_done is not None and s.ties_done >= 20 and s.ties_off_crossing == 0
    assert s.tie_error_mm_max is not None and s.tie_error_mm_max <= 2.0
