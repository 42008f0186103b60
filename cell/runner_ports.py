"""What the job runner needs of its surroundings besides the devices: the planner, the recording, the
operator's display and the operator, as protocols, with the do-nothing versions tests and scripts use."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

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

    def retract(self, T_base_tie: NDArray[np.float64]) -> list[Waypoint]: ...

    def station_move(self, T_base_tcp_now: NDArray[np.float64],
                     T_base_tcp_station: NDArray[np.float64]) -> list[Waypoint]: ...


class Recorder(Protocol):
    """The run's recording (``cell.recording.RunRecorder``): every method logs at the time of ``tick``."""

    def tick(self, time_s: float) -> None: ...

    def transition(self, text: str) -> None: ...

    def event(self, text: str, level: str = "INFO") -> None: ...

    def capture(self, station: int, capture: Capture, T_base_camera: NDArray[np.float64]) -> None: ...

    def detections(self, station: int, uv: NDArray[np.float64], confidence: Sequence[float],
                   points_base_mm: NDArray[np.float64], accepted: Sequence[bool]) -> None: ...

    def plan(self, station: int, points_base_mm: NDArray[np.float64]) -> None: ...

    def arm_pose(self, T_base_flange: NDArray[np.float64]) -> None: ...

    def tie(self, crossing_id: int, target_mm: NDArray[np.float64], ok: bool, error_mm: float | None) -> None: ...


class ProgressSink(Protocol):
    """Where the runner reports progress for the operator (``cell.progress.RunProgress``)."""

    def station_started(self, index: int, done_before: int) -> None: ...

    def ties_planned(self, count: int) -> None: ...

    def tie_done(self, text: str) -> None: ...

    def station_done(self) -> None: ...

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


class UnattendedOperator:
    """No one at the keyboard (CI, scripts): never continue after a pause, never unlock."""

    def continue_after_pause(self) -> bool:
        return False

    def confirm_unlock(self, reason: str) -> bool:
        return False


class NullProgress:
    """A ProgressSink that shows nothing."""

    def station_started(self, index: int, done_before: int) -> None:
        return None

    def ties_planned(self, count: int) -> None:
        return None

    def tie_done(self, text: str) -> None:
        return None

    def station_done(self) -> None:
        return None

    def note(self, text: str) -> None:
        return None

    def warn(self, text: str) -> None:
        return None
