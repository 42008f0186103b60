"""The calibration procedure's ports, built from the cell's device ports (arm, camera) and an operator.

``calibration.procedure`` talks to the cell only through ``CalibrationPorts``; this adapter implements it
over ``drivers.ports.ArmPort`` and ``CameraPort``, so the wizard runs the same code against the real UR
and OAK camera as against the sim arm and sim camera. A probe touch is done the way the issue describes:
the arm goes into teach (freedrive) mode, the operator (a person at the terminal, or the sim operator)
brings the probe to the named point and confirms, the wizard reads the PROBE TCP from the arm
(``select_tool(Tool.PROBE, T_flange_probe)``, ``tcp_pose()``), teach mode is left, and the arm lifts
the probe clear before anything else moves. A touch of the touch-off mark (for a tool's TCP) is the same
with the tool and its orientation named, and returns the flange pose the arm reports.

Frames: base, flange; mm.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from calibration.procedure import CalibrationView
from calibration.transforms import Matrix4, rotation_angle_deg
from drivers.ports import ArmPort, CameraPort, Tool
from vision.capture import Capture


class WizardAborted(Exception):
    """The operator chose to abort; nothing has been saved."""


@dataclass(frozen=True)
class TouchRequest:
    """One point the operator must touch with the probe.

    ``label`` names it for a person; ``board_corner`` is (col, row) for a board corner (None for a mat
    crossing); ``guess_base_mm`` where the wizard expects it (base, mm; None if unknown); ``image_uv``
    where the camera saw it (px), if it did; ``index``/``total`` its place in the current series.
    ``mark``: the point is the fixed touch-off mark (for a tool's TCP), touched with ``tool`` ("probe" or
    "gun") held at about ``orientation_base`` (3x3, base frame; tool z into the mark).
    """

    label: str
    guess_base_mm: NDArray[np.float64] | None
    board_corner: tuple[int, int] | None = None
    image_uv: tuple[float, float] | None = None
    index: int = 0
    total: int = 0
    tool: str = "probe"
    mark: bool = False
    orientation_base: NDArray[np.float64] | None = None


class ProbeOperator(Protocol):
    """Someone who brings the probe tip to a requested point while the arm is in teach mode."""

    def guide_probe(self, request: TouchRequest) -> None:
        """Return once the tip of ``request.tool`` (the probe, or the gun's nose on the mark) rests on the
        point. Raises WizardAborted if the operator aborts."""
        ...


@dataclass(frozen=True)
class MotionLimits:
    """Speeds for the wizard's own moves (mm/s, mm/s²), how far a touch is retracted (mm, base +z), and
    how much a move may turn the flange (deg) before it goes through the hub pose instead (a straight
    move between two very different views can cross a wrist or shoulder singularity; from the hub, where
    the operator jogged the arm at the start, each view is one short, safe move)."""

    speed_mm_s: float = 150.0
    accel_mm_s2: float = 500.0
    retract_mm: float = 80.0
    via_hub_above_deg: float = 15.0


class ArmCameraPorts:
    """``CalibrationPorts`` over an open ``ArmPort`` and ``CameraPort``.

    ``T_flange_probe`` is the probe's pose on the flange (4x4, mm; from the cell's calibration file, it
    is not re-measured here). ``on_touch(request, point_base_mm)`` is called after every touch, for the
    wizard's live residuals. ``last_capture`` keeps the last frame (the wizard shows/uses it).
    """

    def __init__(self, arm: ArmPort, camera: CameraPort, operator: ProbeOperator, T_flange_probe: Matrix4, *,
                 limits: MotionLimits | None = None,
                 on_touch: Callable[[TouchRequest, NDArray[np.float64]], None] | None = None) -> None:
        self.arm = arm
        self.camera = camera
        self.operator = operator
        self.T_flange_probe = np.array(T_flange_probe, dtype=float)
        self.limits = limits or MotionLimits()
        self.on_touch = on_touch
        self.last_capture: Capture | None = None
        self.hub: Matrix4 | None = None
        self._series: tuple[int, int] = (0, 0)

    # -- CalibrationPorts --------------------------------------------------------------------------
    def move_flange(self, T_base_flange: Matrix4) -> None:
        """Straight-line move of the flange (the FLANGE tool is selected first); through ``hub`` (if set)
        when the move turns the flange by more than ``limits.via_hub_above_deg``."""
        self.arm.select_tool(Tool.FLANGE, np.eye(4))
        target = np.asarray(T_base_flange, float)
        if self.hub is not None:
            here = np.asarray(self.arm.flange_pose(), float)
            if rotation_angle_deg(here[:3, :3], target[:3, :3]) > self.limits.via_hub_above_deg:
                self.arm.move_linear(np.asarray(self.hub, float), self.limits.speed_mm_s, self.limits.accel_mm_s2)
        self.arm.move_linear(target, self.limits.speed_mm_s, self.limits.accel_mm_s2)

    def flange_pose(self) -> Matrix4:
        return np.asarray(self.arm.flange_pose(), float)

    def capture_view(self, T_base_flange: Matrix4) -> CalibrationView:
        """Move, take a frame, and report the flange pose the arm gives after the frame."""
        self.move_flange(T_base_flange)
        return self.capture_here()

    def capture_here(self) -> CalibrationView:
        """A frame from where the arm is now, with the flange pose read right after it."""
        capture = self.camera.capture()
        self.last_capture = capture
        return CalibrationView(rgb=capture.rgb, T_base_flange=self.flange_pose(), serial=capture.serial,
                               depth=capture.depth)

    def probe_touch(self, col: int, row: int, guess_base_mm: NDArray[np.float64] | None) -> NDArray[np.float64]:
        index, total = self._series
        self._series = (index + 1, total)
        where = "" if guess_base_mm is None else " (about " + ", ".join(f"{v:.0f}" for v in guess_base_mm) + " mm)"
        return self.touch(TouchRequest(f"board corner col {col}, row {row}{where}",
                                       None if guess_base_mm is None else np.asarray(guess_base_mm, float),
                                       board_corner=(col, row), index=index + 1, total=total))

    # -- MarkTouchPorts ----------------------------------------------------------------------------
    def mark_touch(self, tool: str, R_base_tool: NDArray[np.float64], index: int, total: int) -> Matrix4:
        """Freedrive touch of the touch-off mark with ``tool``'s tip at about ``R_base_tool``; returns the
        flange pose the arm reports then (4x4, mm). Teach mode is always left, the arm then lifts clear.

        Raises:
            WizardAborted: the operator aborted.
            DeviceError: the arm failed.
        """
        request = TouchRequest(f"the touch-off mark, {_describe_orientation(R_base_tool)}",
                               None, index=index, total=total, tool=tool, mark=True,
                               orientation_base=np.asarray(R_base_tool, float))
        self.arm.set_teach_mode(True)
        try:
            self.operator.guide_probe(request)
            pose = np.asarray(self.arm.flange_pose(), float).copy()
        finally:
            self.arm.set_teach_mode(False)
        self.retract()
        if self.on_touch is not None:
            self.on_touch(request, pose[:3, 3])
        return pose

    # -- touches -----------------------------------------------------------------------------------
    def start_series(self, total: int) -> None:
        """Number the next ``total`` board touches 1..total in the prompts."""
        self._series = (0, total)

    def touch(self, request: TouchRequest) -> NDArray[np.float64]:
        """Freedrive touch of one point; returns the PROBE TCP position (base, mm, (3,)).

        Teach mode is always left again, also when the operator aborts or a device fails.

        Raises:
            WizardAborted: the operator aborted.
            DeviceError: the arm failed.
        """
        self.arm.set_teach_mode(True)
        try:
            self.operator.guide_probe(request)
            self.arm.select_tool(Tool.PROBE, self.T_flange_probe)
            point = np.asarray(self.arm.tcp_pose(), float)[:3, 3].copy()
        finally:
            self.arm.set_teach_mode(False)
        self.retract()
        if self.on_touch is not None:
            self.on_touch(request, point)
        return point

    def retract(self) -> None:
        """Lift the flange straight up by ``retract_mm`` so the probe leaves the surface before any move."""
        if self.limits.retract_mm <= 0:
            return
        T = self.flange_pose().copy()
        T[2, 3] += self.limits.retract_mm
        self.move_flange(T)


def _describe_orientation(R_base_tool: NDArray[np.float64]) -> str:
    """How a person should hold the tool: its lean from vertical and towards which base direction, and its
    turn about its own axis (degrees)."""
    R = np.asarray(R_base_tool, float)
    z = R[:, 2]
    lean = float(np.degrees(np.arccos(np.clip(-z[2], -1.0, 1.0))))
    turn = float(np.degrees(np.arctan2(R[1, 0], R[0, 0])))
    if lean < 1.0:
        return f"pointing straight down, its x axis turned {turn:+.0f}° from base +x"
    towards = float(np.degrees(np.arctan2(-z[1], -z[0])))  # the tool's top leans opposite its pointing axis
    return f"leaning {lean:.0f}° with its top towards base azimuth {towards:+.0f}°, turned {turn:+.0f}°"
