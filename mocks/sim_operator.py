"""A simulated operator who hand-guides the arm's probe (or the gun's nose) onto the point the wizard names.

On a real cell the wizard puts the arm in teach (freedrive) mode and a person brings the probe tip to a
board corner or a mat crossing, or a tool's tip to the fixed touch-off mark at a given orientation, then
presses Enter. In the sim this class plays that person: it knows the TRUE geometry (the board's true
printed corners, the mat's true tie points, the mark, and the tools' TRUE offsets, not their drawings),
moves the sim arm with ``SimArm.jog_to`` (which, like a real arm, only works in teach mode, and takes the
TRUE flange pose: a person puts the real arm where they mean it) so that the tool's tip lands on the true
point plus N(0, σ²) per axis (``sigma_mm`` for the probe, ``gun_sigma_mm`` for the gun's nose, whose
rounded shoe is harder to centre on a point), held within ``angle_sigma_deg`` of the asked orientation,
and returns, i.e. "presses Enter". The wizard then reads the arm exactly as it would on the real cell.
The TRUE tool offsets are used here and nowhere else on the calibration's side.

Frames: base; mm.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from calibration.transforms import invert, make_transform
from mocks.chessboard import ChessboardScene
from mocks.sim_arm import SimArm
from motion.poses import tool_down_pose


class TouchTarget(Protocol):
    """What the wizard asks for: a board corner (``board_corner`` = (col, row)), or, when that is None,
    the mat crossing nearest ``guess_base_mm`` (the vision's estimate, base frame, mm); or, with ``mark``,
    the touch-off mark with ``tool``'s tip at about ``orientation_base`` (3x3, base)."""

    @property
    def board_corner(self) -> tuple[int, int] | None: ...

    @property
    def guess_base_mm(self) -> NDArray[np.float64] | None: ...

    @property
    def tool(self) -> str: ...

    @property
    def mark(self) -> bool: ...

    @property
    def orientation_base(self) -> NDArray[np.float64] | None: ...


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
        sigma_mm: the probe's touch noise, 1σ per axis (mm).
        max_match_mm: how far from the wizard's guess a crossing may be and still be recognised as the
            one meant (a person sees which crossing is highlighted; 60 mm is under half the bar spacing).
        mark_base_mm: the TRUE touch-off mark (3,), if the sim has one.
        T_flange_gun: the gun's TRUE TCP on the flange (4x4, mm), for touches of the mark with the gun.
        gun_sigma_mm: the gun nose's touch noise, 1σ per axis (mm).
        angle_sigma_deg: how far (1σ, each axis) from the asked orientation a person holds the tool.
    """

    def __init__(self, arm: SimArm, T_flange_probe: NDArray[np.float64], rng: np.random.Generator, *,
                 board_scene: ChessboardScene | None = None,
                 tie_points_base_mm: NDArray[np.float64] | None = None,
                 sigma_mm: float = 0.3, max_match_mm: float = 60.0,
                 mark_base_mm: NDArray[np.float64] | None = None,
                 T_flange_gun: NDArray[np.float64] | None = None,
                 gun_sigma_mm: float = 0.3, angle_sigma_deg: float = 1.0) -> None:
        self.arm = arm
        self.T_flange_probe = np.array(T_flange_probe, dtype=float)
        self.rng = rng
        self.board_scene = board_scene
        self.tie_points = None if tie_points_base_mm is None else np.asarray(tie_points_base_mm, float).reshape(-1, 3)
        self.sigma_mm = sigma_mm
        self.max_match_mm = max_match_mm
        self.mark = None if mark_base_mm is None else np.asarray(mark_base_mm, float).reshape(3)
        self.T_flange_gun = None if T_flange_gun is None else np.array(T_flange_gun, dtype=float)
        self.gun_sigma_mm = gun_sigma_mm
        self.angle_sigma_deg = angle_sigma_deg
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
        """Bring the probe tip onto the true point (+ noise), the way a person would in freedrive; for a
        touch of the mark, the named tool's tip at (about) the named orientation.

        Raises:
            ProtectiveStopError: the arm is not in teach mode, or the pose is out of reach (``SimArm.jog_to``).
            SimOperatorError: see ``true_point``; or a touch of a mark this sim does not have, or with a
                tool it does not know.
        """
        if getattr(target, "mark", False):
            self._touch_mark(target)
            return
        point = self.true_point(target)
        tip = point + self.rng.normal(0.0, self.sigma_mm, 3)
        yaw = float(np.arctan2(self.arm.flange_pose()[1, 0], self.arm.flange_pose()[0, 0]))
        T_base_tip = tool_down_pose(tip, yaw)
        self.arm.jog_to(T_base_tip @ invert(self.T_flange_probe))
        self.touches.append(point)

    def _touch_mark(self, target: TouchTarget) -> None:
        if self.mark is None:
            raise SimOperatorError("asked to touch the touch-off mark, but this sim has none")
        tools = {"probe": (self.T_flange_probe, self.sigma_mm)}
        if self.T_flange_gun is not None:
            tools["gun"] = (self.T_flange_gun, self.gun_sigma_mm)
        if target.tool not in tools:
            raise SimOperatorError(f"asked to touch the mark with the {target.tool!r}, which this sim does not know")
        T_flange_tool, sigma = tools[target.tool]
        R = np.diag([1.0, -1.0, -1.0]) if target.orientation_base is None else np.asarray(target.orientation_base)
        wobble = Rotation.from_rotvec(np.radians(self.rng.normal(0.0, self.angle_sigma_deg, 3))).as_matrix()
        tip = self.mark + self.rng.normal(0.0, sigma, 3)
        self.arm.jog_to(make_transform(wobble @ R, tip) @ invert(T_flange_tool))
        self.touches.append(self.mark.copy())
