"""The job runner: drives the state machine through the stations of a mat, tying every crossing once.

Each state's handler reads the devices, calls pure policy (``cell.acceptance``, ``motion``), writes the
devices and the journal, and returns the event it ended with; which state follows is the state
machine's table alone. Every arm command goes through a GuardedArm (safety envelope) and every tie
through the interlock (at the tie pose and still).

Only device faults, envelope violations and interlock refusals are faults of the job: it stops, the
journal stays true, and ``--resume`` carries on. A termination signal (``cell.signals``) ends the job the
same way, without asking. Anything else is a bug: the arm is stopped, the journal is left as consistent
as every committed step made it, and the exception propagates with its traceback. Whenever the job
stops, for whatever reason, the arm is commanded to stop and the gun's trigger off.

A tie the gun reports failed is offered again, up to ``MAX_TIE_ATTEMPTS`` firings at that crossing in
all (also on resume); after that it stays failed and is reported.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from calibration.calibration_file import CellCalibration
from cell.acceptance import AcceptanceRules, KnownCrossing, SeenCrossings, accept_crossings, obstruction_reason
from cell.devices import JobClock, TieInspector
from cell.evaluation import EvaluationPort
from cell.frame_checks import FrameLimits, depth_bias_reason, stale_reason, torn_reason
from cell.guarded_arm import GuardedArm
from cell.interlock import InterlockError, check_ready_to_tie
from cell.journal import FoundCrossing, Journal, JournalCrossing, TieState
from cell.runner_ports import (
    DetectionRecord,
    NewCrossing,
    NullProgress,
    Operator,
    ProgressSink,
    Recorder,
    TiePlanner,
    TieRecord,
    UnattendedOperator,
)
from cell.signals import JobTerminated
from cell.state_machine import Event, State, StateMachine, Transition
from drivers.errors import DeviceError, ProtectiveStopError, TieOutcomeUnknownError
from drivers.ports import CameraPort, GunPort, SwitchableGun, Tool
from motion import order_ties
from motion.envelope import EnvelopeViolation
from motion.move_cost import MoveProfile
from motion.stations import Station
from motion.tie_planner import TouchOff
from vision import Detection
from vision.capture import CameraIntrinsics, Capture, write_capture
from vision.clearance import ClearanceParams, check_clearance

_T = TypeVar("_T")
JOB_FAULTS = (DeviceError, EnvelopeViolation, InterlockError)
"""What stops a job for the operator to recover from; anything else is a bug."""
MAX_TIE_ATTEMPTS = 2
"""How many times the gun may be fired at one crossing before it is reported failed."""
Step = tuple[Event, str]


class FrameMismatchError(DeviceError):
    """The camera delivers frames of another size than its calibration was made for."""


class FrameRejectedError(DeviceError):
    """The camera kept delivering frames unfit to tie from (stale, torn, biased) at one station."""


class ContactDriftError(Exception):
    """The gun's nose met the bar (or nothing) too far from where the depth said it would: the
    calibration no longer holds. The job pauses; the operator recalibrates, or skips this crossing."""

    def __init__(self, crossing_id: int, message: str) -> None:
        super().__init__(message)
        self.crossing_id = crossing_id


@dataclass(frozen=True)
class RunnerSettings:
    """The interlock's tolerance (mm), what a station accepts, the gun's room, the travel profile that
    ranks tie orders."""

    at_pose_tolerance_mm: float = 0.5
    acceptance: AcceptanceRules = field(default_factory=AcceptanceRules)
    frames: FrameLimits = field(default_factory=FrameLimits)
    clearance: ClearanceParams = field(default_factory=ClearanceParams)
    travel: MoveProfile = field(default_factory=MoveProfile)
    touch_off: TouchOff | None = None
    settle_s: float = 0.25


@dataclass
class RunStats:
    """Wall time the software itself spent (detection, planning, the runner), excluding device calls."""

    detect_s: float = 0.0
    plan_s: float = 0.0
    device_s: float = 0.0
    wall_s: float = 0.0
    ties_fired: int = 0
    contact_drifts_mm: list[float] = field(default_factory=list)

    @property
    def software_s(self) -> float:
        return max(0.0, self.wall_s - self.device_s)


class JobRunner:
    """Runs (or resumes) one job. ``detect`` maps a capture to a vision Detection."""

    def __init__(self, *, camera: CameraPort, arm: GuardedArm, gun: GunPort, calibration: CellCalibration,
                 stations: Sequence[Station], planner: TiePlanner, detect: Callable[[Capture], Detection],
                 journal: Journal, recorder: Recorder, run_dir: Path, settings: RunnerSettings,
                 clock: JobClock, inspector: TieInspector, progress: ProgressSink | None = None,
                 operator: Operator | None = None, evaluation: EvaluationPort | None = None,
                 mat_top_z_mm: float | None = None) -> None:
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
        self.evaluation = evaluation
        self.mat_top_z_mm = mat_top_z_mm
        self.stats = RunStats()
        self.machine = StateMachine([self._log_transition])
        self.fault: BaseException | None = None
        self._handlers: dict[State, Callable[[], Step]] = {
            State.CAPTURE: self._capture_station, State.DETECT: self._detect_crossings,
            State.ORDER: self._order_ties, State.MOVE: self._move_to_tie, State.TIE: self._tie,
            State.NEXT_GRID: self._next_station}
        self._queue: list[JournalCrossing] = []
        self._station_pos = 0
        self._at_tie: NDArray[np.float64] | None = None
        self._capture: Capture | None = None
        self._rejected: list[str] = []  # why this station's frames were refused so far
        self._contact_drift: dict[int, float] = {}  # crossing id -> contact height minus predicted (mm)

    # -- the loop ----------------------------------------------------------------------------------
    def run(self) -> State:
        """Run to DONE, or to ABORTED after a fault the operator did not clear. Ctrl-C stops the arm and
        pauses; the operator continues or aborts."""
        started = time.perf_counter()
        try:
            self.journal.plan_stations(len(self.stations))
            with self._device():
                self.arm.select_tool(Tool.GUN, self.calibration.T_flange_gun)
            self._resolve_unconfirmed_ties()
            self._offer_failed_ties_again()
            self.machine.fire(*self._where_to_go_on())
            while not self.machine.finished:
                self._step_or_recover()
        except KeyboardInterrupt:
            self._make_safe()
            self.machine.fire(Event.ABORT, "operator interrupt")
        except JobTerminated as exc:
            self._make_safe()
            self.fault = exc
            self.machine.fire(Event.ABORT, f"{exc}; resume with --resume")
        except JOB_FAULTS as exc:
            self._make_safe()
            self.fault = exc
            if self.machine.state is not State.FAULT:  # a second fault while recovering from the first
                self.machine.fire(Event.FAULT, f"{type(exc).__name__}: {exc}")
            self.machine.fire(Event.ABORT, "job stopped after a fault; resume with --resume")
        except BaseException:
            self._make_safe()
            raise
        finally:
            self.stats.wall_s += time.perf_counter() - started
        return self.machine.state

    def _step_or_recover(self) -> None:
        """One step; a pause or a protective stop goes to the operator, who may let the job go on."""
        try:
            with self._software_on_the_clock():
                step = self._handlers[self.machine.state]()
            self.machine.fire(*step)
        except KeyboardInterrupt:
            self._make_safe()
            self.machine.fire(Event.PAUSE, "operator interrupt: arm stopped")
            if not self.operator.continue_after_pause():
                self.machine.fire(Event.ABORT, "operator aborted the job; resume it with --resume")
                return
            self._go_on()
        except ContactDriftError as exc:
            self._make_safe()
            self.machine.fire(Event.PAUSE, str(exc))
            self.progress.warn(str(exc))
            if not self.operator.continue_after_pause():
                self.fault = exc
                self.machine.fire(Event.ABORT, "job stopped: recalibrate (rebar-cell calibrate), then --resume")
                return
            self.journal.skip(exc.crossing_id, note=f"{exc}; skipped on the operator's word")
            self._go_on()
        except ProtectiveStopError as exc:
            self.fault = exc
            self.machine.fire(Event.FAULT, f"{type(exc).__name__}: {exc}")
            if not self.operator.confirm_unlock(str(exc)):
                self.machine.fire(Event.ABORT, "job stopped after a fault; resume with --resume")
                return
            with self._device():
                self.arm.unlock_protective_stop()
            self.fault = None
            self.machine.fire(Event.RECOVERED, "operator confirmed the cell is safe; protective stop unlocked")
            self._go_on()

    def _go_on(self) -> None:
        """Leave PAUSED: settle any tie the interruption left unconfirmed, then carry on from the journal."""
        self._resolve_unconfirmed_ties()
        self._at_tie = None  # where the arm stopped is not a tie pose any more: re-plan from there
        self.machine.fire(*self._where_to_go_on())

    def _where_to_go_on(self) -> Step:
        """The event that starts or continues the job: the first station not done, and whether its
        crossings are known."""
        states = self.journal.station_states()
        pending = [i for i, s in enumerate(self.stations) if states.get(s.index) != "done"]
        if not pending:
            self._station_pos = len(self.stations)
            return Event.MAT_DONE, "every station is done"
        self._station_pos = pending[0]
        index = self._station.index
        if states.get(index) == "captured":
            return Event.RESUME_STATION, f"station {index}: re-planning what is left"
        return Event.START, f"station {index}"

    def _make_safe(self) -> None:
        """Stop the arm and switch the gun's trigger off, as far as the devices still answer."""
        try:
            with self._device():
                self.arm.stop()
        except DeviceError as exc:  # the stop stands as far as we can make it; say why the command failed
            self.progress.warn(f"could not command the arm to stop: {exc}")
        if isinstance(self.gun, SwitchableGun):
            try:
                self.gun.emergency_off()
            except DeviceError as exc:
                self.progress.warn(f"could not switch the gun off: {exc}")

    # -- the states' handlers ----------------------------------------------------------------------
    @property
    def _station(self) -> Station:
        return self.stations[self._station_pos]

    def _capture_station(self) -> Step:
        station = self._station
        T_base_tcp = station.T_base_flange @ self.calibration.T_flange_gun
        with self._device():
            waypoints = self.planner.station_move(self.arm.tcp_pose(), T_base_tcp)
            self.recorder.arm_path(waypoints)
            self.arm.move_path(waypoints)
            self._at_tie = None
            self.clock.wait(self.settings.settle_s)  # the camera's mount stops ringing before the frame
            raw = self.camera.capture()
            T_base_flange = self.arm.flange_pose()
        sidecars = self.evaluation.capture_sidecars() if self.evaluation is not None else {}
        problem = stale_reason(raw, self._capture) or torn_reason(raw.depth, self.settings.frames)
        if problem:
            return self._reject_frame(problem)
        T_base_camera = T_base_flange @ self.calibration.T_flange_camera
        capture = replace(raw, intrinsics=self._calibrated_intrinsics(raw), T_base_camera=T_base_camera,
                          T_base_flange=T_base_flange)
        folder = self._capture_dir(station.index)
        write_capture(folder, capture, sidecars)
        self._capture = capture
        self.recorder.capture(station.index, capture, folder)
        self.recorder.arm_pose(T_base_flange)
        return Event.CAPTURED, f"station {station.index}"

    def _detect_crossings(self) -> Step:
        capture, station = self._capture, self._station
        assert capture is not None and capture.T_base_camera is not None
        t0 = time.perf_counter()
        detection = self.detect(capture)
        self.stats.detect_s += time.perf_counter() - t0
        seen = SeenCrossings.from_detection(detection, capture.T_base_camera,
                                            (capture.intrinsics.width, capture.intrinsics.height))
        if self.mat_top_z_mm is not None:
            problem = depth_bias_reason(seen.points_base_mm, self.mat_top_z_mm, self.settings.frames)
            if problem:
                return self._reject_frame(problem)
        known = [KnownCrossing(c.id, c.position_mm, c.station, c.state is TieState.PLANNED)
                 for c in self.journal.crossings()]
        verdict = accept_crossings(seen, station, self.stations[self._station_pos + 1:], known,
                                   self.settings.acceptance)
        new = []
        for i, owner in verdict.new:
            room = check_clearance(capture.depth, capture.intrinsics, detection.crossings[i], self.settings.clearance)
            reason = obstruction_reason(room, self.settings.clearance)
            if reason:
                self.progress.warn(f"station {station.index}: crossing at "
                                   f"{np.round(seen.points_base_mm[i]).tolist()} skipped, {reason}")
            seen_tie = detection.crossings[i]
            tied = (f"already tied: vision sees its wire (confidence {seen_tie.tied_confidence:.2f})"
                    if seen_tie.tied and seen_tie.tied_confidence >= self.settings.acceptance.already_tied_confidence
                    else None)
            new.append(FoundCrossing(seen.points_base_mm[i], float(seen.yaw_base_rad[i]), float(seen.confidence[i]),
                                     reason, owner, tied))
        refined = [(crossing_id, FoundCrossing(seen.points_base_mm[i], float(seen.yaw_base_rad[i]),
                                               float(seen.confidence[i]))) for i, crossing_id in verdict.refined]
        ids = self.journal.record_station_detections(station.index, new, refined)
        for i, crossing_id in verdict.refined:  # the owner's own view decides whether the nose has room
            room = check_clearance(capture.depth, capture.intrinsics, detection.crossings[i], self.settings.clearance)
            reason = obstruction_reason(room, self.settings.clearance)
            if reason:
                self.journal.skip(crossing_id, note=reason)
                self.recorder.skipped(crossing_id, reason)
                self.progress.warn(f"station {station.index}: crossing {crossing_id} skipped, {reason}")
        self._rejected = []
        added = zip(verdict.new, ids, new, strict=True)
        self.recorder.detections(DetectionRecord(station.index, seen, verdict.accepted,
                                                 tuple(NewCrossing(i, cid, n.skip_reason) for (i, _), cid, n in added)))
        obstructed = sum(1 for n in new if n.skip_reason)
        return Event.DETECTED, (f"station {station.index}: {len(seen)} found, {int(verdict.accepted.sum())} well "
                                f"inside, {len(new)} new, {obstructed} obstructed")

    def _order_ties(self) -> Step:
        station = self._station
        planned = self.journal.crossings(station=station.index, state=TieState.PLANNED)
        if not planned:
            self._queue = []
            return Event.NOTHING_TO_TIE, f"station {station.index}"
        with self._device():
            start = self.arm.tcp_pose()[:3, 3]
        t0 = time.perf_counter()
        points = np.array([c.position_mm for c in planned])
        travel = self.settings.travel
        order = order_ties(points, start, travel.speed_mm_s, travel.accel_mm_s2)
        self.stats.plan_s += time.perf_counter() - t0
        self._queue = [planned[i] for i in order]
        self.progress.ties_planned(len(self._queue))
        self.recorder.plan(station.index, np.vstack([start[None, :], points[order]]))
        return Event.ORDERED, f"station {station.index}: {len(order)} ties planned"

    def _move_to_tie(self) -> Step:
        crossing = self._queue[0]
        touch = self.settings.touch_off if self.arm.senses_contact else None
        with self._device():
            now = self.arm.tcp_pose()
        if touch is None:
            waypoints = self.planner.approach(now, crossing.position_mm, crossing.yaw_rad)
            T_tie = np.asarray(waypoints[-1].T_base_tcp)
        else:
            waypoints, T_tie = self.planner.approach_for_touch(now, crossing.position_mm, crossing.yaw_rad, touch)
        try:
            self.arm.check_path(waypoints)
        except EnvelopeViolation as exc:
            self.journal.skip(crossing.id, note=f"outside the safety envelope: {exc}")
            self.recorder.skipped(crossing.id, f"outside the safety envelope: {exc}")
            self.progress.warn(f"crossing {crossing.id} not tied: {exc}")
            self._queue.pop(0)
            if self._queue:
                return Event.SKIPPED, f"crossing {crossing.id} outside the envelope"
            return Event.STATION_CLEARED, f"station {self._station.index}"
        self.recorder.arm_path(waypoints)
        with self._device():
            self.arm.move_path(waypoints)
            self._at_tie = T_tie
            if touch is not None:
                T_tie = self._touch_down(crossing, T_tie, touch)
                self._at_tie = T_tie
            check_ready_to_tie(self.arm, T_tie, self.settings.at_pose_tolerance_mm)
        return Event.ARRIVED, f"crossing {crossing.id}"

    def _touch_down(self, crossing: JournalCrossing, T_tie: NDArray[np.float64],
                    touch: TouchOff) -> NDArray[np.float64]:
        """End the descent on the bar; the tie pose's height is where the nose met it.

        Raises:
            ContactDriftError: no contact within the overtravel, or one beyond the drift limit.
        """
        end = touch.end(T_tie)  # as far as the overtravel goes, but never below the envelope's floor
        end[2, 3] = max(end[2, 3], self.arm.lowest_tcp_z_mm(end[:2, 3]) + 0.1)
        contact = self.arm.move_until_contact(end, touch.speed_mm_s, touch.accel_mm_s2)
        if not contact.touched:
            raise ContactDriftError(crossing.id, f"crossing {crossing.id}: the gun met no bar down to "
                                                 f"{T_tie[2, 3] - end[2, 3]:.0f} mm below the predicted tie point")
        drift = float(contact.T_base_tcp[2, 3] - T_tie[2, 3])
        self._contact_drift[crossing.id] = drift
        self.stats.contact_drifts_mm.append(drift)
        if abs(drift) > touch.drift_limit_mm:
            raise ContactDriftError(crossing.id, f"crossing {crossing.id}: the gun met the bar {drift:+.1f} mm from "
                                                 f"the predicted height (limit ±{touch.drift_limit_mm:.1f} mm): the "
                                                 "depth calibration has drifted")
        touched = np.array(T_tie, dtype=float)
        touched[2, 3] = contact.T_base_tcp[2, 3]
        return touched

    def _tie(self) -> Step:
        crossing = self._queue.pop(0)
        assert self._at_tie is not None
        with self._device():  # the interlock is the last thing before the fire, not only after the move
            check_ready_to_tie(self.arm, self._at_tie, self.settings.at_pose_tolerance_mm)
            before = self.arm.tcp_pose()
        self.journal.begin_tie(crossing.id)
        self.recorder.gun_fired(crossing.id)
        try:
            with self._device():
                result = self.gun.tie()
        except TieOutcomeUnknownError as exc:
            text = (f"crossing {crossing.id} at {np.round(crossing.position_mm, 1).tolist()} mm: the gun took the "
                    f"tie but its outcome is unknown ({exc}); it will be inspected on resume")
            self.recorder.event(text, level="ERROR")
            self.progress.warn(text)
            raise
        with self._device():
            moved = float(np.linalg.norm(self.arm.tcp_pose()[:3, 3] - before[:3, 3]))
        if moved > self.settings.at_pose_tolerance_mm:
            self.journal.finish_tie(crossing.id, ok=False, note=f"the arm moved {moved:.2f} mm during the tie")
            raise InterlockError(f"the arm moved {moved:.2f} mm while the gun tied crossing {crossing.id}; the "
                                 "tie is recorded failed")
        drift = self._contact_drift.pop(crossing.id, None)
        contact_note = "" if drift is None else f"contact {drift:+.2f} mm from the predicted height"
        self.journal.finish_tie(crossing.id, ok=result.ok,
                                note="; ".join(n for n in (result.fault_code or "", contact_note) if n))
        self.stats.ties_fired += 1
        if not result.ok:
            self._retry_or_report(crossing.id, result.fault_code or "the gun reported a failed tie")
        # A failed tie put no wire down: the port's last tie would be the one before.
        landed = self.evaluation.last_tie() if self.evaluation is not None and result.ok else None
        self.recorder.tie(TieRecord(crossing.id, crossing.station, self._at_tie, before, result, landed))
        with self._device():
            self.recorder.arm_pose(self.arm.flange_pose())
        self.progress.tie_done(f"station {self._station.index}: tied crossing {crossing.id}"
                               f" ({'ok' if result.ok else 'FAILED'})", ok=result.ok)
        if self._queue:
            return Event.TIED, f"{len(self._queue)} left at station {self._station.index}"
        return Event.STATION_CLEARED, f"station {self._station.index}"

    def _next_station(self) -> Step:
        if self._at_tie is not None:
            retract = self.planner.retract(self._at_tie)
            self.recorder.arm_path(retract)
            with self._device():
                self.arm.move_path(retract)
            self._at_tie = None
        self.journal.mark_station(self._station.index, "done")
        self.progress.station_done()
        return self._where_to_go_on()

    def _reject_frame(self, reason: str) -> Step:
        """Take the station's frame again, up to the retry budget; then the camera has failed."""
        self._rejected.append(reason)
        self.recorder.event(f"station {self._station.index}: frame refused, {reason}", level="WARN")
        self.progress.warn(f"station {self._station.index}: frame refused, {reason}")
        if len(self._rejected) > self.settings.frames.retries:
            raise FrameRejectedError("camera", f"station {self._station.index}: {len(self._rejected)} frames in a "
                                               f"row refused ({'; '.join(self._rejected)})")
        return Event.FRAME_REJECTED, reason

    def _retry_or_report(self, crossing_id: int, why: str) -> None:
        """A failed tie goes back to the end of this station's queue while attempts remain."""
        failed = next(c for c in self.journal.crossings(state=TieState.FAILED) if c.id == crossing_id)
        if failed.attempts >= MAX_TIE_ATTEMPTS:
            self.progress.warn(f"crossing {crossing_id} failed {failed.attempts} times ({why}); reported, not retried")
            return
        self.journal.retry(crossing_id, note=f"retried after: {why}")
        self._queue.append(next(c for c in self.journal.crossings(state=TieState.PLANNED) if c.id == crossing_id))

    # -- resume --------------------------------------------------------------------------------------
    def _resolve_unconfirmed_ties(self) -> None:
        for crossing in self.journal.crossings(state=TieState.STARTED):
            tied = self.inspector.has_wire(crossing.position_mm)
            note = "unconfirmed tie: inspection found wire" if tied else "unconfirmed tie: inspection found none"
            self.journal.resolve_unconfirmed(crossing.id, tied=tied, note=note)
            self.recorder.event(f"crossing {crossing.id}: {note}", level="WARN")
            self.progress.warn(f"crossing {crossing.id}: {note}")

    def _offer_failed_ties_again(self) -> None:
        """A resume offers again the failed ties that still have attempts left, reopening their station."""
        states = self.journal.station_states()
        for crossing in self.journal.crossings(state=TieState.FAILED):
            if crossing.attempts < MAX_TIE_ATTEMPTS:
                self.journal.retry(crossing.id, note="offered again on resume")
                if states.get(crossing.station) == "done":
                    self.journal.mark_station(crossing.station, "captured")
                    states[crossing.station] = "captured"

    # -- helpers -----------------------------------------------------------------------------------
    def _calibrated_intrinsics(self, capture: Capture) -> CameraIntrinsics:
        """The calibrated intrinsics replace the camera's own, which may be stale or uncalibrated."""
        cal = self.calibration.intrinsics
        if (cal.width, cal.height) != (capture.intrinsics.width, capture.intrinsics.height):
            raise FrameMismatchError("camera", f"calibration is for {cal.width}x{cal.height} but the camera gives "
                                               f"{capture.intrinsics.width}x{capture.intrinsics.height}")
        return cal

    def _capture_dir(self, station: int) -> Path:
        base = self.run_dir / "captures"
        n = 0
        while (base / f"station_{station:02d}_{n}").exists():
            n += 1
        return base / f"station_{station:02d}_{n}"

    @contextlib.contextmanager
    def _software_on_the_clock(self) -> Iterator[None]:
        """The step's own computing (not its device calls) held the cell up: book it on the job's clock."""
        t0, device0 = time.perf_counter(), self.stats.device_s
        try:
            yield
        finally:
            self.clock.charge(max(0.0, time.perf_counter() - t0 - (self.stats.device_s - device0)))

    @contextlib.contextmanager
    def _device(self) -> Iterator[None]:
        """Device calls inside are counted apart from the software's own time."""
        t0 = time.perf_counter()
        try:
            yield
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
