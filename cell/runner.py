"""The job runner: drives the state machine through the stations of a mat, tying every crossing once.

It composes the device ports, vision and motion, and keeps the journal true at every step. It holds no
image maths and no protocol bytes. Every device command goes through a GuardedArm (safety envelope) and
every tie through the interlock (at the tie pose and still).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
from numpy.typing import NDArray

from calibration.calibration_file import CellCalibration
from calibration.transforms import apply
from cell.guarded_arm import GuardedArm
from cell.interlock import check_ready_to_tie
from cell.journal import FoundCrossing, Journal, JournalCrossing, TieState
from cell.recording import RunRecorder
from cell.state_machine import Event, State, StateMachine, Transition
from drivers.errors import DeviceError, ProtectiveStopError, TieOutcomeUnknownError
from drivers.ports import CameraPort, GunPort, PathWaypoint, Tool
from motion import order_ties
from motion.envelope import EnvelopeViolation
from motion.stations import Station
from vision import Detection
from vision.capture import CameraIntrinsics, Capture, write_capture
from vision.clearance import ClearanceParams, check_clearance

_T = TypeVar("_T")
_FAULTS = (DeviceError, EnvelopeViolation, RuntimeError, ValueError)


class TiePlanner(Protocol):
    """Turns a tie pose into the arm's waypoints (the motion package, seen from the runner)."""

    def approach(self, T_base_tcp_now: NDArray[np.float64], tie_point_mm: NDArray[np.float64],
                 bar_yaw_rad: float) -> list[PathWaypoint]:
        """Retract (if at a tie), travel, approach and descend: the last waypoint is the tie pose."""
        ...

    def retract(self, T_base_tie: NDArray[np.float64]) -> list[PathWaypoint]:
        ...

    def station_move(self, T_base_tcp_now: NDArray[np.float64],
                     T_base_tcp_station: NDArray[np.float64]) -> list[PathWaypoint]:
        ...


class TieInspector(Protocol):
    """Answers, for a tie left unconfirmed by a killed run, whether wire is on that crossing."""

    def has_wire(self, position_mm: NDArray[np.float64]) -> bool: ...


class ProgressSink(Protocol):
    """Where the runner reports progress for the operator (see cell.progress.RunProgress)."""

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
    """A ProgressSink that shows nothing (tests, replays)."""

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


@dataclass(frozen=True)
class RunnerSettings:
    at_pose_tolerance_mm: float = 0.5
    merge_radius_mm: float = 25.0
    min_confidence: float = 0.3
    edge_margin_px: float = 20.0
    clearance: ClearanceParams = field(default_factory=ClearanceParams)


@dataclass
class RunStats:
    """Wall time the software itself spent (detection, planning, the runner), excluding device calls."""

    detect_s: float = 0.0
    plan_s: float = 0.0
    device_s: float = 0.0
    wall_s: float = 0.0
    ties_fired: int = 0
    per_station_ties: dict[int, int] = field(default_factory=dict)

    @property
    def software_s(self) -> float:
        return max(0.0, self.wall_s - self.device_s)


class JobRunner:
    """Runs (or resumes) one job. ``detect`` maps a capture to a vision Detection."""

    def __init__(self, *, camera: CameraPort, arm: GuardedArm, gun: GunPort, calibration: CellCalibration,
                 stations: Sequence[Station], planner: TiePlanner, detect: Callable[[Capture], Detection],
                 journal: Journal, recorder: RunRecorder, run_dir: Path, settings: RunnerSettings,
                 clock: Callable[[], float], inspector: TieInspector,
                 progress: ProgressSink | None = None, operator: Operator | None = None,
                 tie_error: Callable[[], float | None] | None = None,
                 capture_sidecars: Callable[[], dict[str, Any]] | None = None) -> None:
        self.camera, self.arm, self.gun = camera, arm, gun
        self.calibration = calibration
        self.stations = list(stations)
        self.planner = planner
        self.detect = detect
        self.journal = journal
        self.recorder = recorder
        self.run_dir = Path(run_dir)
        self.settings = settings
        self.clock = clock
        self.inspector = inspector
        self.progress: ProgressSink = progress or NullProgress()
        self.operator: Operator = operator or UnattendedOperator()
        self.tie_error = tie_error or (lambda: None)
        self.capture_sidecars = capture_sidecars or dict
        self.stats = RunStats()
        self.machine = StateMachine([self._log_transition])
        self._queue: list[JournalCrossing] = []
        self._station_pos = 0
        self._at_tie: NDArray[np.float64] | None = None
        self._capture: Capture | None = None
        self.fault: BaseException | None = None

    # -- public ------------------------------------------------------------------------------------
    def run(self) -> State:
        """Run to DONE, or to ABORTED after a fault the operator did not clear (the journal stays
        consistent either way). Ctrl-C stops the arm and pauses; the operator continues or aborts."""
        started = time.perf_counter()
        try:
            self.journal.plan_stations(len(self.stations))
            self._device(lambda: self.arm.select_tool(Tool.GUN, self.calibration.T_flange_gun))
            self._resolve_unconfirmed_ties()
            self._begin()
            while not self.machine.finished:
                self._step_or_recover()
        except KeyboardInterrupt:
            self.machine.fire(Event.ABORT, "operator interrupt")
        except _FAULTS as exc:
            self._stop_for(exc)
        finally:
            self.stats.wall_s += time.perf_counter() - started
        return self.machine.state

    def _step_or_recover(self) -> None:
        """One step; a pause or a protective stop goes to the operator, who may let the job go on."""
        interrupted_in = self.machine.state
        try:
            self._step()
        except KeyboardInterrupt:
            self._stop_arm()
            self.machine.fire(Event.PAUSE, "operator interrupt: arm stopped")
            if not self.operator.continue_after_pause():
                self.machine.fire(Event.ABORT, "operator aborted the job; resume it with --resume")
                return
            self._continue(interrupted_in)
        except ProtectiveStopError as exc:
            self.fault = exc
            self.machine.fire(Event.FAULT, f"{type(exc).__name__}: {exc}")
            if not self.operator.confirm_unlock(str(exc)):
                self.machine.fire(Event.ABORT, "job stopped after a fault; resume with --resume")
                return
            self._device(self.arm.unlock_protective_stop)
            self.fault = None
            self.machine.fire(Event.RECOVERED, "operator confirmed the cell is safe; protective stop unlocked")
            self._continue(interrupted_in)

    def _continue(self, interrupted_in: State) -> None:
        """Leave PAUSED: settle any tie the interruption left unconfirmed, then recapture or re-plan."""
        self._resolve_unconfirmed_ties()
        if interrupted_in in (State.CAPTURE, State.DETECT):
            self.machine.fire(Event.CONTINUE_CAPTURE, f"station {self._station.index}")
        else:
            self._at_tie = None
            self.machine.fire(Event.CONTINUE_TIES, f"station {self._station.index}: re-planning what is left")

    def _stop_for(self, exc: BaseException) -> None:
        self.fault = exc
        self.machine.fire(Event.FAULT, f"{type(exc).__name__}: {exc}")
        self.machine.fire(Event.ABORT, "job stopped after a fault; resume with --resume")

    def _stop_arm(self) -> None:
        try:
            self._device(self.arm.stop)
        except DeviceError as exc:  # the pause still stands; say why the stop command failed
            self.progress.warn(f"could not command the arm to stop: {exc}")

    # -- the steps ---------------------------------------------------------------------------------
    def _begin(self) -> None:
        states = self.journal.station_states()
        pending = [s.index for s in self.stations if states.get(s.index) != "done"]
        if not pending:
            self._station_pos = len(self.stations)
            self.machine.fire(Event.MAT_DONE, "every station was already done")
            return
        self._station_pos = next(i for i, s in enumerate(self.stations) if s.index == pending[0])
        station = self.stations[self._station_pos]
        if states.get(station.index) == "captured":
            self.machine.fire(Event.RESUME_STATION, f"station {station.index} (crossings already found)")
        else:
            self.machine.fire(Event.START, f"station {station.index}")

    def _step(self) -> None:
        actions = {State.CAPTURE: self._do_capture, State.DETECT: self._do_detect, State.ORDER: self._do_order,
                   State.MOVE: self._do_move, State.TIE: self._do_tie, State.NEXT_GRID: self._do_next_grid}
        action = actions.get(self.machine.state)
        if action is None:
            raise RuntimeError(f"runner has no action for state {self.machine.state.value}")
        action()

    @property
    def _station(self) -> Station:
        return self.stations[self._station_pos]

    def _do_capture(self) -> None:
        station = self._station
        T_base_tcp = station.T_base_flange @ self.calibration.T_flange_gun
        waypoints = self.planner.station_move(self._device(self.arm.tcp_pose), T_base_tcp)
        self._device(lambda: self.arm.move_path(waypoints))
        self._at_tie = None
        raw = self._device(self.camera.capture)
        sidecars = self.capture_sidecars()
        T_base_flange = self._device(self.arm.flange_pose)
        T_base_camera = T_base_flange @ self.calibration.T_flange_camera
        capture = replace(raw, intrinsics=self._calibrated_intrinsics(raw), T_base_camera=T_base_camera,
                          T_base_flange=T_base_flange)
        write_capture(self._capture_dir(station.index), capture, sidecars)
        self._capture = capture
        self.recorder.tick(self.clock())
        self.recorder.capture(station.index, capture, T_base_camera)
        self.recorder.arm_pose(T_base_flange)
        self.machine.fire(Event.CAPTURED, f"station {station.index}")

    def _do_detect(self) -> None:
        assert self._capture is not None and self._capture.T_base_camera is not None
        capture, station = self._capture, self._station
        T_base_camera = self._capture.T_base_camera
        t0 = time.perf_counter()
        detection = self.detect(capture)
        self.stats.detect_s += time.perf_counter() - t0
        width, height = capture.intrinsics.width, capture.intrinsics.height
        margin = self.settings.edge_margin_px
        uv = np.array([[c.u, c.v] for c in detection.crossings]).reshape(-1, 2)
        points = apply(T_base_camera, np.array([c.xyz_camera_mm for c in detection.crossings]).reshape(-1, 3))
        in_image = _inside_image(uv, width, height, margin)
        if len(points):
            # A crossing is tied from the station that has it well inside. One that no later station will
            # see well (its own station's detection missed it) is taken here if it is clear of the border.
            later = self.stations[self._station_pos + 1:]
            seen_later = np.zeros(len(points), dtype=bool)
            for other in later:
                seen_later |= other.well_inside(points)
            fallback = ~seen_later & _inside_image(uv, width, height, 3 * margin)
            inside = in_image & (station.well_inside(points) | fallback)
        else:
            inside = in_image
        confident = np.array([c.confidence >= self.settings.min_confidence for c in detection.crossings], dtype=bool)
        accepted = inside & confident
        known = self.journal.known_positions()
        new: list[FoundCrossing] = []
        for crossing, point, ok in zip(detection.crossings, points, accepted, strict=True):
            if not ok or _near_any(point, known, self.settings.merge_radius_mm):
                continue
            if _near_any(point, np.array([n.position_mm for n in new]).reshape(-1, 3), self.settings.merge_radius_mm):
                continue
            upper_base = T_base_camera[:3, :3] @ crossing.upper_dir_camera
            room = check_clearance(capture.depth, capture.intrinsics, crossing, self.settings.clearance)
            reason = None if room.clear else (
                f"obstructed: something stands {room.highest_mm:.0f} mm above the tie point within "
                f"{self.settings.clearance.radius_mm:.0f} mm")
            if reason:
                self.progress.warn(f"station {station.index}: crossing at {np.round(point).tolist()} skipped, {reason}")
            new.append(FoundCrossing(point, float(np.arctan2(upper_base[1], upper_base[0])), crossing.confidence,
                                     reason))
        self.journal.record_station_detections(station.index, new)
        self.recorder.tick(self.clock())
        self.recorder.detections(station.index, uv, [c.confidence for c in detection.crossings], points,
                                 accepted.tolist())
        self.machine.fire(Event.DETECTED, f"station {station.index}: {len(detection.crossings)} found, "
                                          f"{int(accepted.sum())} well inside, {len(new)} new, "
                                          f"{sum(1 for n in new if n.skip_reason)} obstructed")

    def _do_order(self) -> None:
        station = self._station
        planned = self.journal.crossings(station=station.index, state=TieState.PLANNED)
        if not planned:
            self._queue = []
            self.machine.fire(Event.NOTHING_TO_TIE, f"station {station.index}")
            return
        t0 = time.perf_counter()
        start = self._device(self.arm.tcp_pose)[:3, 3]
        points = np.array([c.position_mm for c in planned])
        order = order_ties(points, start)
        self.stats.plan_s += time.perf_counter() - t0
        self._queue = [planned[i] for i in order]
        self.progress.ties_planned(len(self._queue))
        self.recorder.tick(self.clock())
        self.recorder.plan(station.index, np.vstack([start[None, :], points[order]]))
        self.machine.fire(Event.ORDERED, f"station {station.index}: {len(order)} ties planned")

    def _do_move(self) -> None:
        crossing = self._queue[0]
        try:
            waypoints = self.planner.approach(self._device(self.arm.tcp_pose), crossing.position_mm,
                                              crossing.yaw_rad)
            T_tie = np.asarray(waypoints[-1].T_base_tcp)
            self.arm.check_path(waypoints)
        except EnvelopeViolation as exc:
            self.journal.skip(crossing.id, note=f"outside the safety envelope: {exc}")
            self.recorder.event(f"crossing {crossing.id} skipped: {exc}", level="WARN")
            self.progress.warn(f"crossing {crossing.id} not tied: {exc}")
            self._queue.pop(0)
            if self._queue:
                self.machine.fire(Event.SKIPPED, f"crossing {crossing.id} outside the envelope")
            else:
                self.machine.fire(Event.STATION_CLEARED, f"station {self._station.index}")
            return
        self._device(lambda: self.arm.move_path(waypoints))
        self._at_tie = T_tie
        self._device(lambda: check_ready_to_tie(self.arm, T_tie, self.settings.at_pose_tolerance_mm))
        self.machine.fire(Event.ARRIVED, f"crossing {crossing.id}")

    def _do_tie(self) -> None:
        crossing = self._queue.pop(0)
        self.journal.begin_tie(crossing.id)
        try:
            result = self._device(self.gun.tie)
        except TieOutcomeUnknownError as exc:
            text = (f"crossing {crossing.id} at {np.round(crossing.position_mm, 1).tolist()} mm: the gun took the "
                    f"tie but its outcome is unknown ({exc}); it will be inspected on resume")
            self.recorder.event(text, level="ERROR")
            self.progress.warn(text)
            raise
        self.journal.finish_tie(crossing.id, ok=result.ok, note=result.fault_code or "")
        self.stats.ties_fired += 1
        self.stats.per_station_ties[self._station.index] = self.stats.per_station_ties.get(self._station.index, 0) + 1
        self.recorder.tick(self.clock())
        self.recorder.tie(crossing.id, crossing.position_mm, result.ok, self.tie_error())
        self.recorder.arm_pose(self._device(self.arm.flange_pose))
        self.progress.tie_done(f"station {self._station.index}: tied crossing {crossing.id}"
                               f" ({'ok' if result.ok else 'FAILED'})")
        self._after_tie()

    def _after_tie(self) -> None:
        if self._queue:
            self.machine.fire(Event.TIED, f"{len(self._queue)} left at station {self._station.index}")
        else:
            self.machine.fire(Event.STATION_CLEARED, f"station {self._station.index}")

    def _do_next_grid(self) -> None:
        if self._at_tie is not None:
            retract = self.planner.retract(self._at_tie)
            self._device(lambda: self.arm.move_path(retract))
            self._at_tie = None
        if self._station_pos < len(self.stations):
            self.journal.mark_station(self._station.index, "done")
            self.progress.station_done()
        self._station_pos += 1
        self.recorder.tick(self.clock())
        if self._station_pos >= len(self.stations):
            self.machine.fire(Event.MAT_DONE, "every station done")
        else:
            self.machine.fire(Event.NEXT_STATION, f"station {self._station.index}")

    # -- resume ------------------------------------------------------------------------------------
    def _resolve_unconfirmed_ties(self) -> None:
        for crossing in self.journal.crossings(state=TieState.STARTED):
            tied = self.inspector.has_wire(crossing.position_mm)
            note = "unconfirmed tie: inspection found wire" if tied else "unconfirmed tie: inspection found none"
            self.journal.resolve_unconfirmed(crossing.id, tied=tied, note=note)
            self.recorder.event(f"crossing {crossing.id}: {note}", level="WARN")
            self.progress.warn(f"crossing {crossing.id}: {note}")

    # -- helpers -----------------------------------------------------------------------------------
    def _calibrated_intrinsics(self, capture: Capture) -> CameraIntrinsics:
        """The calibrated intrinsics replace the camera's own, which may be stale or uncalibrated."""
        cal = self.calibration.intrinsics
        if (cal.width, cal.height) != (capture.intrinsics.width, capture.intrinsics.height):
            raise ValueError(f"calibration is for {cal.width}x{cal.height} but the camera gives "
                             f"{capture.intrinsics.width}x{capture.intrinsics.height}")
        return cal

    def _capture_dir(self, station: int) -> Path:
        base = self.run_dir / "captures"
        n = 0
        while (base / f"station_{station:02d}_{n}").exists():
            n += 1
        return base / f"station_{station:02d}_{n}"

    def _device(self, call: Callable[[], _T]) -> _T:
        """Run a device call, counting its wall time apart from the software's own."""
        t0 = time.perf_counter()
        try:
            return call()
        finally:
            self.stats.device_s += time.perf_counter() - t0

    def _log_transition(self, transition: Transition) -> None:
        text = f"{transition.source.value} --{transition.event.value}--> {transition.target.value}"
        if transition.detail:
            text += f" ({transition.detail})"
        self.recorder.transition(text)
        self.progress.note(text)
        if transition.target in (State.CAPTURE, State.ORDER) and transition.source is not State.DETECT:
            done = sum(1 for state in self.journal.station_states().values() if state == "done")
            self.progress.station_started(self._station.index, done)


def _inside_image(uv: NDArray[np.float64], width: int, height: int, margin: float) -> NDArray[np.bool_]:
    return ((uv[:, 0] >= margin) & (uv[:, 0] <= width - 1 - margin)
            & (uv[:, 1] >= margin) & (uv[:, 1] <= height - 1 - margin))


def _near_any(point: NDArray[np.float64], others: NDArray[np.float64], radius_mm: float) -> bool:
    return bool(len(others)) and bool(np.min(np.linalg.norm(others - point, axis=1)) <= radius_mm)
