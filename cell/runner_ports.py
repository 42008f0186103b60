"""What the job runner needs of its surroundings besides the devices: the planner, the recording, the
operator's display and the operator, as protocols, with the do-nothing versions tests and scripts use.

The runner hands the recorder plain records of what it did (``DetectionRecord``, ``TieRecord``): the
recording, the report and the tie log are built from them and never reach back into the runner.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from cell.acceptance import SeenCrossings
from cell.evaluation import TieEvaluation
from drivers.ports import TieResult
from motion.tie_planner import TouchOff
from motion.waypoint import Waypoint
from vision.capture import Capture


class TiePlanner(Protocol):
    """Turns a tie pose into the arm's waypoints (``motion.tie_planner.TiePathPlanner``)."""

    def approach(self, T_base_tcp_now: NDArray[np.float64], tie_point_mm: NDArray[np.float64],
                 bar_yaw_rad: float) -> list[Waypoint]:
        """Retract (if at a tie), travel, approach and descend: the last waypoint is the tie pose."""
        ...

    def approach_for_touch(self, T_base_tcp_now: NDArray[np.float64], tie_point_mm: NDArray[np.float64],
                           bar_yaw_rad: float, touch: TouchOff) -> tuple[list[Waypoint], NDArray[np.float64]]:
        """The approach ending above the predicted tie pose, where the touch-off starts; and that pose."""
        ...

    def hop(self, T_base_tie_now: NDArray[np.float64], tie_point_mm: NDArray[np.float64], bar_yaw_rad: float,
            highest_between_mm: float, touch: TouchOff | None) -> tuple[list[Waypoint], NDArray[np.float64]] | None:
        """From one tie to the next in one blended move over what lies between (its top ``highest_between_mm``,
        base frame), ending where the touch-off starts or at the tie pose; and that pose. None: no hop."""
        ...

    def retract(self, T_base_tie: NDArray[np.float64]) -> list[Waypoint]: ...

    def station_move(self, T_base_tcp_now: NDArray[np.float64],
                     T_base_tcp_station: NDArray[np.float64]) -> list[Waypoint]: ...

    def turn_in_place(self, T_base_tcp_now: NDArray[np.float64], turn_rad: float) -> list[Waypoint]: ...


@dataclass(frozen=True)
class NewCrossing:
    """A crossing a station added to the journal: its index in the station's detection, its journal id,
    and why it must not be tied (None if it is planned)."""

    detection_index: int
    crossing_id: int
    skip_reason: str | None


@dataclass(frozen=True)
class DetectionRecord:
    """What one station's detection found in its latest capture (``seen``, base frame, mm; image px of the
    captured, distorted image), which of it the station took (``accepted``, (N,) bool), and the crossings
    new to the job."""

    station: int
    seen: SeenCrossings
    accepted: NDArray[np.bool_]
    new: tuple[NewCrossing, ...]


@dataclass(frozen=True)
class TieRecord:
    """One firing of the gun at a crossing: the planned tie pose and the TCP pose read from the arm just
    before the fire (both T_base_tcp, 4x4, mm), the gun's answer, and (a simulator only) where the wire
    really landed."""

    crossing_id: int
    station: int
    T_base_tcp_planned: NDArray[np.float64]
    T_base_tcp_fired: NDArray[np.float64]
    result: TieResult
    landed: TieEvaluation | None = None


class Recorder(Protocol):
    """The run's record (``cell.recording.RunRecorder``). Each entry is stamped by the recorder with the
    job's clock when it is logged, so the runner passes no times."""

    def transition(self, text: str) -> None: ...

    def event(self, text: str, level: str = "INFO") -> None: ...

    def capture(self, station: int, capture: Capture, folder: Path, depth: bool = True) -> None:
        """A station's capture (calibrated intrinsics, ``T_base_camera`` set), written to ``folder``;
        ``depth`` False keeps its depth image out of the record (a close look's frame: its colour is what
        it was taken for, and the capture folder keeps the whole frame)."""
        ...

    def detections(self, record: DetectionRecord) -> None: ...

    def plan(self, station: int, points_base_mm: NDArray[np.float64]) -> None:
        """The station's tie order: (N, 3) base mm, starting where the TCP was."""
        ...

    def arm_path(self, waypoints: Sequence[Waypoint]) -> None:
        """A path the arm is about to be commanded along (checked against the envelope already)."""
        ...

    def arm_pose(self, T_base_flange: NDArray[np.float64]) -> None:
        """Where the arm was read to be (4x4, mm)."""
        ...

    def gun_fired(self, crossing_id: int) -> None:
        """The gun is being triggered at this crossing (its answer follows in ``tie``)."""
        ...

    def tie(self, record: TieRecord) -> None: ...

    def skipped(self, crossing_id: int, reason: str) -> None:
        """A planned crossing the job will not tie, and why."""
        ...

    def base_placed(self, placement: int, T_mat_base: NDArray[np.float64], note: str) -> None:
        """Where the arm's base was measured to stand at a placement (4x4, mat frame), and how well."""
        ...


class ProgressSink(Protocol):
    """Where the runner reports progress for the operator (``cell.progress.RunProgress``)."""

    def placement_started(self, index: int, done_before: int) -> None: ...

    def ties_planned(self, count: int) -> None:
        """The current station's queue: ``count`` ties to go there."""
        ...

    def tie_done(self, text: str, ok: bool = True) -> None: ...

    def placement_done(self) -> None: ...

    def note(self, text: str) -> None: ...

    def warn(self, text: str) -> None: ...


class Operator(Protocol):
    """The person at the cell, as the runner needs them during a job."""

    def continue_after_pause(self) -> bool:
        """The job is paused (the arm stopped): True to go on, False to abort it."""
        ...

    def confirm_unlock(self, reason: str) -> bool:
        """The arm is in a protective stop: True once the cell is safe and the stop may be unlocked."""
        ...

    def move_base(self, instruction: str) -> bool:
        """Asked to move the arm's base as ``instruction`` says: True once it stands there."""
        ...


class UnattendedOperator:
    """No one at the keyboard (CI, scripts): never continue after a pause, never unlock."""

    def continue_after_pause(self) -> bool:
        return False

    def confirm_unlock(self, reason: str) -> bool:
        return False

    def move_base(self, instruction: str) -> bool:
        return False


class NullProgress:
    """A ProgressSink that shows nothing."""

    def placement_started(self, index: int, done_before: int) -> None:
        return None

    def ties_planned(self, count: int) -> None:
        return None

    def tie_done(self, text: str, ok: bool = True) -> None:
        return None

    def placement_done(self) -> None:
        return None

    def note(self, text: str) -> None:
        return None

    def warn(self, text: str) -> None:
        return None


class NullRecorder:
    """A Recorder that keeps nothing (tests, scripts); subclass it to keep only what a test looks at."""

    def transition(self, text: str) -> None:
        return None

    def event(self, text: str, level: str = "INFO") -> None:
        return None

    def capture(self, station: int, capture: Capture, folder: Path, depth: bool = True) -> None:
        return None

    def detections(self, record: DetectionRecord) -> None:
        return None

    def plan(self, station: int, points_base_mm: NDArray[np.float64]) -> None:
        return None

    def arm_path(self, waypoints: Sequence[Waypoint]) -> None:
        return None

    def arm_pose(self, T_base_flange: NDArray[np.float64]) -> None:
        return None

    def gun_fired(self, crossing_id: int) -> None:
        return None

    def tie(self, record: TieRecord) -> None:
        return None

    def skipped(self, crossing_id: int, reason: str) -> None:
        return None

    def base_placed(self, placement: int, T_mat_base: NDArray[np.float64], note: str) -> None:
        return None
