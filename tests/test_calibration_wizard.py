"""The calibration wizard and `validate`, end to end against the simulated cell THROUGH the device ports:
the sim arm and sim camera (chessboard or mat scene), and the sim operator hand-guiding the probe and the
gun in teach mode. The cell starts from factory intrinsics and the drawings; results are scored vs truth.

Here the ideal world carries the interactive paths and the refusals; the realistic world, which carries
the issue's targets, is in ``test_calibration_wizard_realistic.py``."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rich.console import Console

from calibration.calibration_file import load_calibration, previous_versions, save_calibration
from calibration.gates import GateLimits, check_validated
from calibration.transforms import make_transform
from cell.summary import JobSummary
from cell.wizard import WizardSettings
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
from tests.cli_in_process import cli_in_process
from tests.wizard_cli import parse, run_command

pytestmark = pytest.mark.slow

IDEAL_WORLD = str(Path(__file__).with_name("ideal_world.toml"))
"""The interactive paths run in a world without systematic errors."""
SIM = ("--sim", "--config", IDEAL_WORLD)


def _run_answering(*argv: str, replies: list[tuple[str, str]]) -> tuple[int, str, list[tuple[str, str]]]:
    """Run interactively, answering each prompt by what it asks: the first pending (text, answer) pair
    whose text is in the prompt answers it; a touch's "Press Enter" and "Enter: next step" get Enter."""
    out = io.StringIO()
    pending = list(replies)

    def answer(_prompt: str) -> str:
        shown = " ".join(out.getvalue().rstrip().splitlines()[-2:])
        for k, (text, reply) in enumerate(pending):
            if text in shown:
                del pending[k]
                return reply
        if "Press Enter when the tip rests on it" in shown or "Enter: next step" in shown:
            return ""
        raise EOFError(f"no answer for {shown!r}")

    args = parse(*argv)
    code = args.handler(args, input_fn=answer, console=Console(file=out, width=200))
    return code, out.getvalue(), pending


def test_a_failed_check_saves_nothing_and_exits_1(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import cell.calibrate_command as command

    strict = GateLimits(mat_probe_max_mm=0.05)
    monkeypatch.setattr(command, "WizardSettings", lambda **kw: WizardSettings(limits=strict, **kw))
    out = tmp_path / "cal.json"
    save_calibration(out, perturbed_calibration(SimRig()))
    before = out.read_bytes()
    code, text, _ = run_command("calibrate", *SIM, "--out", str(out), "--json", str(tmp_path / "m.json"))
    m = json.loads((tmp_path / "m.json").read_text())
    assert code == 1 and m["passed"] is False and m["saved"] is None
    assert "failed: mat.probe_max_mm" in text and "was not changed" in text
    assert out.read_bytes() == before and previous_versions(out) == []
    failed = [c for c in m["checks"] if not c["passed"]]
    assert [c["name"] for c in failed] == ["mat.probe_max_mm"] and failed[0]["limit"] == 0.05


@pytest.fixture(scope="module")
def interactive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, list[tuple[str, str]]]:
    """The interactive wizard in the ideal world; the probe slips 5 mm on the 7th alignment touch."""
    out = tmp_path_factory.mktemp("interactive") / "cal.json"
    original = SimOperator.guide_probe
    count = {"corner": 0}

    def slipping(self: SimOperator, target: Any) -> None:
        original(self, target)
        if target.board_corner is not None and not target.mark:
            count["corner"] += 1
            if count["corner"] == 7:
                T = self.arm.true_flange_pose()
                T[0, 3] += 5.0
                self.arm.jog_to(T)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SimOperator, "guide_probe", slipping)
        code, text, left = _run_answering("calibrate", *SIM, "--interactive", "--out", str(out), replies=[
            ("Enter: next step; r: redo intrinsics", "x"),   # a wrong key is refused ...
            ("Enter: next step; r: redo intrinsics", ""),    # ... then Enter goes on
            ("t 7 redoes touch 7", "t 7"),                   # the slipped touch, redone alone
            ("s saves to", "s")])
    assert code == 0, text
    return out, text, left


def test_interactive_wizard_redoes_one_flagged_touch_and_saves(
        interactive: tuple[Path, str, list[tuple[str, str]]]) -> None:
    out, text, left = interactive
    assert left == [] and "'x' is not an option" in text
    assert "touch 7 (" in text and "beyond the limit" in text and "redo only the flagged one" in text
    assert text.count("Step 2/7: probe alignment") == 1  # one touch redone, not the step
    for step in ("intrinsics", "hand-eye", "depth", "gun TCP", "board validation", "mat validation"):
        assert f": {step} ==" in text
    cal = load_calibration(out)
    check_validated(cal)
    assert cal.metrics["frame_alignment"]["flagged"] == [] and cal.metrics["frame_alignment"]["touches"] == 25


def test_abort_leaves_the_old_file_untouched(tmp_path: Path) -> None:
    out = tmp_path / "cal.json"
    save_calibration(out, perturbed_calibration(SimRig()))
    before = out.read_bytes()
    # Intrinsics run, Enter, then 'q' at the first probe touch.
    code, text, _ = run_command("calibrate", *SIM, "--interactive", "--out", str(out), answers=["", "q"])
    assert code == 1 and "was not changed" in text
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.json"]


def test_real_mode_refuses_a_sim_arm(tmp_path: Path) -> None:
    code, text, _ = run_command("calibrate", "--out", str(tmp_path / "c.json"))
    assert code == 2 and "--initial" in text
    cfg = tmp_path / "cell.toml"
    cfg.write_text("[arm]\nkind = 'sim'\n")
    save_calibration(tmp_path / "c.json", perturbed_calibration(SimRig()))
    code, text, _ = run_command("calibrate", "--config", str(cfg), "--out", str(tmp_path / "c.json"))
    assert code == 2 and "needs a UR arm" in text
    code, text, _ = run_command("validate", "--config", str(cfg), "--calibration", str(tmp_path / "c.json"))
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


def test_a_touch_of_the_mark_returns_the_flange_pose_with_the_true_tool_on_the_mark() -> None:
    rig = SimRig()
    arm = SimArm(rig, SimClock(), tool_down_pose([600.0, 0.0, 0.0]))
    mark = np.array([700.0, 150.0, -290.0])
    T_gun = make_transform(np.eye(3), [1.0, -0.5, 261.0])  # the gun's true TCP, off its drawing
    operator = SimOperator(arm, rig.T_flange_probe, np.random.default_rng(0), mark_base_mm=mark, T_flange_gun=T_gun,
                           gun_sigma_mm=0.0, angle_sigma_deg=0.0)
    with arm:
        ports = ArmCameraPorts(arm, camera=None, operator=operator, T_flange_probe=rig.T_flange_probe)  # type: ignore[arg-type]
        R = np.diag([1.0, -1.0, -1.0])
        F = ports.mark_touch("gun", R, 1, 1)
        assert (F @ T_gun)[:3, 3] == pytest.approx(mark, abs=1e-6)  # the arm's ideal here: reported = true
        assert F[:3, :3] == pytest.approx(R, abs=1e-9)
        arm.move_linear(arm.flange_pose(), 100.0, 100.0)  # teach mode was left
        with pytest.raises(Exception, match="does not know"):
            ports.mark_touch("laser", R, 1, 1)
        arm.move_linear(arm.flange_pose(), 100.0, 100.0)  # ... also when the touch failed


def test_scripted_input_ends_with_eof() -> None:
    answer = scripted_input(["a"])
    assert answer("?") == "a"
    with pytest.raises(EOFError):
        answer("?")


def _sim_job(tmp_path: Path, config: dict[str, Any]) -> JobSummary:
    from cell.compose import parse_config
    from cell.job import start_job

    return start_job(parse_config(config), tmp_path / "run", rrd_path=None, console=Console(quiet=True)).summary


def test_sim_run_ties_within_2_mm_with_the_wizards_file(
        interactive: tuple[Path, str, list[tuple[str, str]]], tmp_path: Path) -> None:
    s = _sim_job(tmp_path, {"calibration": {"path": str(interactive[0])},
                            "sim": {"errors": "ideal", "mat_size_mm": [800.0, 600.0]}})
    assert s.state == "done"
    assert s.ties_done is not None and s.ties_done >= 15 and s.ties_missed == 0 and s.ties_off_crossing == 0
    assert s.tie_error_mm_max is not None and s.tie_error_mm_max <= 2.0


def test_an_unvalidated_calibration_is_refused_unless_the_operator_accepts_it(
        tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    refused = cli_in_process(capfd, "run", "--run-dir", str(tmp_path / "run"), "--sim-calibration", "true")
    assert refused.returncode == 2 and "validation" in refused.stderr
    assert "--accept-unvalidated-calibration" in refused.stderr and not (tmp_path / "run").exists()
