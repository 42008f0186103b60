"""A simulated operator who hand-guides the arm's probe onto the point the wizard names.

On a real cell the wizard puts the arm in teach (freedrive) mode and a person brings the probe tip to a
board corner or a mat crossing, then presses Enter. In the sim this class plays that person: it knows the
TRUE geometry (the board's true corners, the mat's true tie points and the probe's true mounting), moves
the sim arm with ``SimArm.jog_to`` (which, like a real arm, only works in teach mode) so that the probe tip
lands on the true point plus N(0, ``sigma_mm``²) per axis, and returns, i.e. "presses Enter". The wizard
then reads the probe TCP from the arm exactly as it would on the real cell.

Frames: base; mm.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import invert
from mocks.chessboard import ChessboardScene
from mocks.sim_arm import SimArm
from motion.poses import tool_down_pose


class TouchTarget(Protocol):
    """What the wizard asks for: a board corner (``board_corner`` = (col, row)), or, when that is None,
    the mat crossing nearest ``guess_base_mm`` (the vision's estimate, base frame, mm)."""

    @property
    def board_corner(self) -> tuple[int, int] | None: ...

    @property
    def guess_base_mm(self) -> NDArray[np.float64] | None: ...


class SimOperatorError(RuntimeError):
    """The simulated operator cannot tell which point is meant (no truth for it, or no crossing near)."""


class SimOperator:
    """Hand-guides ``arm`` so the probe (TRUE mounting ``T_flange_probe``) touches the named TRUE point.

    Args:
        arm: the sim arm; must be in teach mode when ``guide_probe`` is called.
        T_flange_probe: the probe's TRUE pose on the flange (4x4, mm).
        rng: noise source.
        board_scene: the chessboard scene (truth for board-corner requests), if any.
        tie_points_base_mm: (N, 3) true mat tie points (truth for crossing requests), if any.
        sigma_mm: the touch noise, 1σ per axis (mm).
        max_match_mm: how far from the wizard's guess a crossing may be and still be recognised as the
            one meant (a person sees which crossing is highlighted; 60 mm is under half the bar spacing).
    """

    def __init__(self, arm: SimArm, T_flange_probe: NDArray[np.float64], rng: np.random.Generator, *,
                 board_scene: ChessboardScene | None = None,
                 tie_points_base_mm: NDArray[np.float64] | None = None,
                 sigma_mm: float = 0.3, max_match_mm: float = 60.0) -> None:
        self.arm = arm
        self.T_flange_probe = np.array(T_flange_probe, dtype=float)
        self.rng = rng
        self.board_scene = board_scene
        self.tie_points = None if tie_points_base_mm is None else np.asarray(tie_points_base_mm, float).reshape(-1, 3)
        self.sigma_mm = sigma_mm
        self.max_match_mm = max_match_mm
        self.touches: list[NDArray[np.float64]] = []  # the true points touched, for tests

    def true_point(self, target: TouchTarget) -> NDArray[np.float64]:
        """The TRUE base-frame point (mm) the operator would touch for ``target``.

        Raises:
            SimOperatorError: no truth for the request, or no crossing within ``max_match_mm`` of the guess.
        """
        if target.board_corner is not None:
            if self.board_scene is None:
                raise SimOperatorError("asked for a board corner, but there is no board in this sim")
            col, row = target.board_corner
            board = self.board_scene.board
            return self.board_scene.corners_in_base()[board.corner_index(col, row)]
        if self.tie_points is None or len(self.tie_points) == 0 or target.guess_base_mm is None:
            raise SimOperatorError("asked for a crossing, but there is no mat truth or no guess to go by")
        guess = np.asarray(target.guess_base_mm, float).reshape(3)
        d = np.linalg.norm(self.tie_points - guess, axis=1)
        i = int(np.argmin(d))
        if d[i] > self.max_match_mm:
            raise SimOperatorError(f"no crossing within {self.max_match_mm:.0f} mm of {np.round(guess, 1).tolist()}")
        return self.tie_points[i]

    def guide_probe(self, target: TouchTarget) -> None:
        """Bring the probe tip onto the true point (+ noise), the way a person would in freedrive.

        Raises:
            ProtectiveStopError: the arm is not in teach mode (``SimArm.jog_to``).
            SimOperatorError: see ``true_point``.
        """
        point = self.true_point(target)
        tip = point + self.rng.normal(0.0, self.sigma_mm, 3)
        yaw = float(np.arctan2(self.arm.flange_pose()[1, 0], self.arm.flange_pose()[0, 0]))
        T_base_tip = tool_down_pose(tip, yaw)
        self.arm.jog_to(T_base_tip @ invert(self.T_flange_probe))
        self.touches.append(point)
