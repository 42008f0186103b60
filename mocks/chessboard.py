"""The sim cell as the calibration procedure's ports on a rendered chessboard (``SimCalibrationCell``),
and ``python -m mocks.chessboard``, which runs the procedure's first steps on it and prints its figures.

The board and its rendering are ``mocks.chessboard_scene``'s (``ChessboardScene`` and ``pixel_rays`` are
re-exported here). Frames: base, flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardSpec
from calibration.procedure import CalibrationView
from mocks.chessboard_scene import (
    REAL_BLUR_SIGMA_PX,
    REAL_LIGHT_GRADIENT,
    REAL_READ_NOISE,
    REAL_SHOT_NOISE_AT_WHITE,
    ChessboardScene,
    pixel_rays,
)


class SimCalibrationCell:
    """The sim cell as ``calibration.procedure.CalibrationPorts``: an arm that goes where it is told
    (reporting its pose with ``arm_noise_mm`` σ), the chessboard scene seen through the rig's TRUE
    camera intrinsics and hand-eye, and a probe whose touches land on the true corner with
    ``probe_sigma_mm`` σ per axis. The calibration under test never reads the truth; tests do.
    """

    def __init__(self, rig: Any, scene: ChessboardScene, rng: np.random.Generator, *,
                 probe_sigma_mm: float = 0.3, arm_noise_mm: float = 0.0) -> None:
        self.rig = rig
        self.scene = scene
        self.rng = rng
        self.probe_sigma_mm = probe_sigma_mm
        self.arm_noise_mm = arm_noise_mm
        self._flange = np.eye(4)
        self.touches = 0
        self.captures = 0

    def move_flange(self, T_base_flange: NDArray[np.float64]) -> None:
        self._flange = np.array(T_base_flange, dtype=float)

    def flange_pose(self) -> NDArray[np.float64]:
        reported = self._flange.copy()
        if self.arm_noise_mm > 0:
            reported[:3, 3] += self.rng.normal(0.0, self.arm_noise_mm, 3)
        return reported

    def capture_view(self, T_base_flange: NDArray[np.float64]) -> CalibrationView:
        self.move_flange(T_base_flange)
        bgr, depth, _ = self.scene.render_arrays(self._flange @ self.rig.T_flange_camera, self.rig.intrinsics,
                                                 self.rng)
        self.captures += 1
        return CalibrationView(rgb=bgr, T_base_flange=self.flange_pose(), serial=self.rig.camera_serial,
                               depth=depth)

    def probe_touch(self, col: int, row: int, guess_base_mm: NDArray[np.float64] | None) -> NDArray[np.float64]:
        true_point = self.scene.corners_in_base()[self.scene.board.corner_index(col, row)]
        self.touches += 1
        return true_point + self.rng.normal(0.0, self.probe_sigma_mm, 3)


def _demo(seed: int) -> dict[str, Any]:
    """One sim calibration from guesses off by 1 % focal, 3 mm / 1° hand-eye and ~11 mm / 2° board."""
    from dataclasses import replace

    from calibration.procedure import CalibrationProcedure
    from calibration.transforms import make_transform, rot_x, rot_y, rot_z, rotation_angle_deg
    from calibration.view_planning import ViewSpec, hand_eye_views, intrinsics_views, plan_flange_poses
    from mocks.calibration_scoring import CalibrationTruth, merge_metrics, score_procedure
    from mocks.rig import SimRig

    rig, board = SimRig(), BoardSpec()
    T_base_board = make_transform(rot_z(np.radians(3.0)), [500.0, -150.0, -550.0])
    K_guess = replace(rig.intrinsics, fx=rig.intrinsics.fx * 1.01, fy=rig.intrinsics.fy * 1.01)
    X_guess = rig.T_flange_camera @ make_transform(rot_x(np.radians(0.7)) @ rot_y(np.radians(0.7)), [3.0, 0, 0])
    B_guess = T_base_board @ make_transform(rot_z(np.radians(2.0)), [10.0, -5.0, 3.0])

    def plan(views: list[Any]) -> list[NDArray[np.float64]]:
        return plan_flange_poses(board, B_guess, X_guess, K_guess, views, max_distance_mm=950.0)

    cell = SimCalibrationCell(rig, ChessboardScene(board, T_base_board), np.random.default_rng(seed))
    proc = CalibrationProcedure(cell, board, rig.T_flange_probe, rig.T_flange_gun)
    proc.run_intrinsics(plan(intrinsics_views(K_guess)))
    proc.run_frame_alignment(T_base_board_guess=B_guess)
    he_poses = plan(hand_eye_views())
    proc.run_hand_eye(he_poses)
    proc.run_validation(plan([ViewSpec(700.0)])[0])
    truth = CalibrationTruth(rig.intrinsics, rig.T_flange_camera, T_base_board)
    metrics = merge_metrics(proc.result(allow_failed=True).metrics, score_procedure(proc, truth))
    assert proc.hand_eye is not None
    X = rig.T_flange_camera
    metrics["hand_eye"]["candidates"] = {
        name: (float(np.linalg.norm(T[:3, 3] - X[:3, 3])), rotation_angle_deg(T[:3, :3], X[:3, :3]))
        for name, T in proc.hand_eye.candidates.items()}
    proc.hand_eye_method = "known_board"  # the paper's method, on the hand-eye views only
    paper = proc.run_hand_eye(he_poses).T_flange_camera
    metrics["hand_eye"]["candidates"]["paper_known_board"] = (
        float(np.linalg.norm(paper[:3, 3] - X[:3, 3])), rotation_angle_deg(paper[:3, :3], X[:3, :3]))
    metrics["captures"] = cell.captures
    return metrics


def main(argv: list[str] | None = None) -> None:
    """``python -m mocks.chessboard [--seeds N]``: run the sim calibration and print its figures."""
    import argparse

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args(argv)
    rows = []
    for seed in range(args.seeds):
        m = _demo(seed)
        he, fa, pr = m["hand_eye"], m["frame_alignment"], m["validation"]["probe"]
        rows.append([m["intrinsics"]["rms_px"], m["intrinsics"]["fx_error_pct"], he["translation_error_mm"],
                     he["rotation_error_deg"], fa["error_mm"], fa["error_max_mm"], pr["rms_mm"], pr["max_mm"]])
        cands = ", ".join(f"{k} {t:.3f} mm/{r:.4f}°" for k, (t, r) in he["candidates"].items())
        print(f"seed {seed}: intrinsics rms {rows[-1][0]:.4f} px, fx err {rows[-1][1]:+.4f} %; hand-eye "
              f"{rows[-1][2]:.3f} mm / {rows[-1][3]:.4f}° ({cands}); board fit mean {rows[-1][4]:.3f} mm, "
              f"max {rows[-1][5]:.3f} mm; probe check rms {rows[-1][6]:.3f} mm, max {rows[-1][7]:.3f} mm "
              f"({pr['points']} pts); displacement max inaccuracy "
              f"{m['validation']['displacement']['max_inaccuracy_mm']:.3f} mm; {m['captures']} captures")
    worst = np.max(np.abs(np.array(rows)), axis=0)
    print(f"worst of {args.seeds}: rms {worst[0]:.4f} px, hand-eye {worst[2]:.3f} mm / {worst[3]:.4f}°, "
          f"board fit mean {worst[4]:.3f} mm, probe max {worst[7]:.3f} mm")


__all__ = ["REAL_BLUR_SIGMA_PX", "REAL_LIGHT_GRADIENT", "REAL_READ_NOISE", "REAL_SHOT_NOISE_AT_WHITE",
           "ChessboardScene", "SimCalibrationCell", "main", "pixel_rays"]


if __name__ == "__main__":
    main()
