"""End to end in the sim: the procedure calibrates a cell whose guesses are off by 1 % focal, 3 mm and
1° hand-eye and a few mm of board position, from rendered chessboard views and noisy probe touches."""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from calibration.board import BoardSpec
from calibration.calibration_file import load_calibration, save_calibration
from calibration.hand_eye import PoseSetTooNarrow
from calibration.procedure import (
    CalibrationOutcome,
    CalibrationProcedure,
    ProcedureError,
    ValidationFailed,
)
from calibration.transforms import make_transform, rot_x, rot_y, rot_z
from calibration.view_planning import ViewSpec, hand_eye_views, intrinsics_views, plan_flange_poses
from mocks.calibration_scoring import CalibrationTruth, merge_metrics, score_procedure
from mocks.chessboard import ChessboardScene, SimCalibrationCell
from mocks.rig import SimRig

RIG = SimRig()
BOARD = BoardSpec()
T_BASE_BOARD = make_transform(rot_z(np.radians(3.0)), [500.0, -150.0, -550.0])
TRUTH = CalibrationTruth(RIG.intrinsics, RIG.T_flange_camera, T_BASE_BOARD)
# What the cell believes before calibrating: 1 % focal, 3 mm and 1° of hand-eye, a roughly placed board.
K_GUESS = replace(RIG.intrinsics, fx=RIG.intrinsics.fx * 1.01, fy=RIG.intrinsics.fy * 1.01)
X_GUESS = RIG.T_flange_camera @ make_transform(rot_x(np.radians(0.7)) @ rot_y(np.radians(0.7)), [3.0, 0.0, 0.0])
B_GUESS = T_BASE_BOARD @ make_transform(rot_z(np.radians(2.0)), [10.0, -5.0, 3.0])


def _plan(views: list[ViewSpec]) -> list[np.ndarray]:
    return plan_flange_poses(BOARD, B_GUESS, X_GUESS, K_GUESS, views, max_distance_mm=950.0)


INTRINSIC_POSES = _plan(intrinsics_views(K_GUESS))
HAND_EYE_POSES = _plan(hand_eye_views())
VALIDATION_POSE = _plan([ViewSpec(700.0)])[0]


@dataclass
class Run:
    procedure: CalibrationProcedure
    cell: SimCalibrationCell
    outcome: CalibrationOutcome

    @property
    def scored(self) -> dict:
        """The outcome's metrics with the errors against the sim's truth added."""
        return merge_metrics(self.outcome.metrics, score_procedure(self.procedure, TRUTH))


@pytest.fixture(scope="module")
def run() -> Run:
    cell = SimCalibrationCell(RIG, ChessboardScene(BOARD, T_BASE_BOARD), np.random.default_rng(2026))
    proc = CalibrationProcedure(cell, BOARD, RIG.T_flange_probe, RIG.T_flange_gun)
    seen: list[tuple[int, bool]] = []
    proc.on_view = lambda i, ok, cov: seen.append((i, ok))
    proc.run_intrinsics(INTRINSIC_POSES)
    assert seen == [(i, True) for i in range(len(INTRINSIC_POSES))]
    proc.run_frame_alignment(T_base_board_guess=B_GUESS)
    proc.run_hand_eye(HAND_EYE_POSES)
    proc.run_validation(VALIDATION_POSE)
    return Run(proc, cell, proc.result())


def test_sim_calibration_meets_every_target(run: Run) -> None:
    assert "translation_error_mm" not in run.outcome.metrics["hand_eye"]  # the file's metrics hold no truth
    m = run.scored
    assert m["intrinsics"]["rms_px"] <= 0.1
    assert abs(m["intrinsics"]["fx_error_pct"]) < 0.1  # from 1 % off to better than 0.1 %
    assert m["hand_eye"]["translation_error_mm"] <= 0.5
    assert m["hand_eye"]["rotation_error_deg"] <= 0.05
    assert m["frame_alignment"]["error_mm"] <= 0.3 and m["frame_alignment"]["touches"] == 25
    probe = m["validation"]["probe"]
    assert probe["points"] >= 9 and probe["max_mm"] <= 1.5 and probe["passed"]
    rows = m["validation"]["displacement"]["rows"]
    assert len(rows) == 3 and all(r["inaccuracy_mm"] < 0.2 for r in rows)
    assert [r["commanded_mm"] for r in rows] == pytest.approx([50.0, 60.0, 50.0])


def test_outcome_is_a_loadable_calibration_of_this_camera(run: Run, tmp_path: Path) -> None:
    cal = run.outcome.calibration
    assert cal.camera_serial == RIG.camera_serial
    assert np.allclose(cal.T_flange_probe, RIG.T_flange_probe) and np.allclose(cal.T_flange_gun, RIG.T_flange_gun)
    assert cal.T_base_board is not None and np.linalg.norm(cal.T_base_board[:3, 3] - T_BASE_BOARD[:3, 3]) < 0.5
    loaded = load_calibration(save_calibration(tmp_path / "cell.json", cal))
    assert loaded.approx_equal(cal)
    assert loaded.metrics["hand_eye"]["method"] == "refined"


def test_a_biased_probe_fails_validation(run: Run) -> None:
    proc = copy.copy(run.procedure)

    class Biased:
        def __getattr__(self, name: str) -> object:
            return getattr(run.cell, name)

        def probe_touch(self, col: int, row: int, guess: np.ndarray | None) -> np.ndarray:
            return run.cell.probe_touch(col, row, guess) + np.array([0.0, 0.0, 2.5])

    proc.ports = Biased()  # type: ignore[assignment]
    _, probe = proc.run_validation(VALIDATION_POSE)
    assert not probe.passed and probe.z_rms_mm > 2.0
    with pytest.raises(ValidationFailed, match="exceeds 2.00 mm"):
        proc.result()
    assert not proc.result(allow_failed=True).metrics["validation"]["probe"]["passed"]


def test_papers_known_board_method_through_the_procedure(run: Run) -> None:
    proc = copy.copy(run.procedure)
    proc.hand_eye_method = "known_board"
    result = proc.run_hand_eye(HAND_EYE_POSES[:4])
    m = merge_metrics(proc.metrics(), score_procedure(proc, TRUTH))["hand_eye"]
    assert result.method == "known_board"
    # It inherits the probed board's error through the lever arm: within a few mm, worse than "refined".
    assert m["translation_error_mm"] < 3.0
    assert m["translation_error_mm"] > run.scored["hand_eye"]["translation_error_mm"]


def test_steps_out_of_order_are_refused() -> None:
    cell = SimCalibrationCell(RIG, ChessboardScene(BOARD, T_BASE_BOARD), np.random.default_rng(1))
    proc = CalibrationProcedure(cell, BOARD, RIG.T_flange_probe, RIG.T_flange_gun)
    with pytest.raises(ProcedureError, match="run the intrinsics step first"):
        proc.run_hand_eye(HAND_EYE_POSES)
    with pytest.raises(ProcedureError, match="run the intrinsics step first"):
        proc.result()
    with pytest.raises(ProcedureError, match="run the hand-eye step first"):
        proc.run_validation(VALIDATION_POSE)
    with pytest.raises(ProcedureError, match="unknown hand-eye method"):
        CalibrationProcedure(cell, BOARD, RIG.T_flange_probe, RIG.T_flange_gun, hand_eye_method="tsai")
    assert cell.captures == 0


def test_redoing_a_step_discards_the_steps_that_depend_on_it(run: Run) -> None:
    proc = copy.copy(run.procedure)
    proc.reuse_intrinsic_views = False
    narrow = [HAND_EYE_POSES[0] @ make_transform(rot_x(np.radians(a)), [0.0, 0.0, 0.0]) for a in (0, 1, 2, 3, 4)]
    with pytest.raises(PoseSetTooNarrow, match="needs at least 10.0°"):
        proc.run_hand_eye(narrow)
    assert proc.hand_eye is None and proc.probe is None and proc.intrinsics is run.procedure.intrinsics
    proc.run_intrinsics(INTRINSIC_POSES[:6])
    assert proc.intrinsics is not run.procedure.intrinsics and proc.intrinsics is not None
    assert proc.frame_alignment is run.procedure.frame_alignment  # independent of the camera
    with pytest.raises(ProcedureError, match="run the hand-eye step first"):
        proc.result()


def test_a_frame_taken_while_the_arm_moved_is_refused() -> None:
    cell = SimCalibrationCell(RIG, ChessboardScene(BOARD, T_BASE_BOARD), np.random.default_rng(4))

    class Drifting:
        def __getattr__(self, name: str) -> object:
            return getattr(cell, name)

        def flange_pose(self) -> np.ndarray:
            pose = cell.flange_pose()
            pose[:3, 3] += [0.0, 0.8, 0.0]
            return pose

    proc = CalibrationProcedure(Drifting(), BOARD, RIG.T_flange_probe, RIG.T_flange_gun)  # type: ignore[arg-type]
    with pytest.raises(ProcedureError, match=r"arm moved during a capture \(0.80 mm"):
        proc.run_intrinsics(INTRINSIC_POSES)
    assert cell.captures == 1


def test_a_camera_swap_during_calibration_is_refused() -> None:
    cell = SimCalibrationCell(RIG, ChessboardScene(BOARD, T_BASE_BOARD), np.random.default_rng(5))

    class Swapped:
        def __getattr__(self, name: str) -> object:
            return getattr(cell, name)

        def capture_view(self, pose: np.ndarray) -> object:
            view = cell.capture_view(pose)
            return replace(view, serial="OTHER") if cell.captures > 1 else view

    proc = CalibrationProcedure(Swapped(), BOARD, RIG.T_flange_probe, RIG.T_flange_gun)  # type: ignore[arg-type]
    with pytest.raises(ProcedureError, match="camera changed during calibration: 'SIM-TOF-0001' then 'OTHER'"):
        proc.run_intrinsics(INTRINSIC_POSES)
