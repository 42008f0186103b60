"""The job runner: drives the state machine through the placements and stations of a mat, tying every
crossing once.

Each state's handler (``cell.runner_survey`` before the ties, ``cell.runner_tour`` for them) reads the
devices, calls pure policy, writes the devices and the journal, and returns the event it ended with;
which state follows is the state machine's table alone. Every arm command goes through a GuardedArm
(safety envelope) and every tie through the interlock (at the tie pose and still).

Only device faults, envelope violations, interlock refusals and a failed re-localisation are faults of
the job: it stops, the journal stays true, and ``--resume`` carries on. A termination signal
(``cell.signals``) ends the job the same way, without asking. Anything else is a bug: the arm is
stopped, the journal is left as consistent as every committed step made it, and the exception
propagates with its traceback. Whenever the job stops, for whatever reason, the arm is commanded to stop
and the gun's trigger off.

A tie the gun reports failed is offered again, up to ``MAX_TIE_ATTEMPTS`` firings at that crossing in
all (also on resume); after that it stays failed and is reported.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Mapping

from calibration.relocalization import RelocalizationError, RelocalizationLimits
from cell.interlock import InterlockError
from cell.journal_records import TieState
from cell.run_context import (
    MAX_TIE_ATTEMPTS,
    ContactDriftError,
    FrameMismatchError,
    FrameRejectedError,
    PathUnreachableError,
    RunContext,
    RunnerSettings,
    RunStats,
    TiesWithoutWireError,
)
from cell.runner_frames import Frames
from cell.runner_survey import Survey
from cell.runner_tour import Tour
from cell.signals import JobTerminated
from cell.state_machine import ACTIVE_STATES, Event, State, StateMachine, Transition
from drivers.errors import DeviceError, ProtectiveStopError
from drivers.ports import SwitchableGun, Tool
from motion.envelope import EnvelopeViolation

JOB_FAULTS = (DeviceError, EnvelopeViolation, InterlockError, RelocalizationError, PathUnreachableError,
              TiesWithoutWireError)
"""What stops a job for the operator to recover from; anything else is a bug."""
Step = tuple[Event, str]

__all__ = ["JOB_FAULTS", "MAX_TIE_ATTEMPTS", "ContactDriftError", "FrameMismatchError", "FrameRejectedError",
           "JobRunner", "RunStats", "RunnerSettings"]


class JobRunner:
    """Runs (or resumes) one job on the ports and plan of ``ctx``."""

    def __init__(self, ctx: RunContext, localize_limits: RelocalizationLimits | None = None) -> None:
        self.ctx = ctx
        self.machine = StateMachine([self._log_transition])
        self.fault: BaseException | None = None
        self._last_transition_at = ctx.clock.now()
        frames = Frames(ctx)
        survey = Survey(ctx, frames, self._where_to_go_on, localize_limits)
        tour = Tour(ctx, frames, self._where_to_go_on)
        self._handlers: dict[State, Callable[[], Step]] = {
            State.MOVE_BASE: survey.place_base, State.LOCALIZE: survey.localize, State.CAPTURE: survey.capture,
            State.DETECT: survey.detect, State.ORDER: tour.order, State.MOVE: tour.move, State.TIE: tour.tie,
            State.NEXT_GRID: tour.finish}

    @property
    def stats(self) -> RunStats:
        return self.ctx.stats

    # -- the loop ----------------------------------------------------------------------------------
    def run(self) -> State:
        """Run to DONE, or to ABORTED after a fault the operator did not clear. Ctrl-C stops the arm and
        pauses; the operator continues or aborts."""
        ctx = self.ctx
        started = time.perf_counter()
        try:
            ctx.journal.plan_placements(len(ctx.plan.placements))
            ctx.journal.plan_stations(max((s.index for s in ctx.plan.stations), default=-1) + 1)
            with ctx.device():
                ctx.arm.select_tool(Tool.GUN, ctx.calibration.T_flange_gun)
            self._measure_again_where_the_base_may_have_moved()
            self._reopen_for_unconfirmed_and_failed_ties()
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
            ctx.stats.wall_s += time.perf_counter() - started
        return self.machine.state

    def _step_or_recover(self) -> None:
        """One step; a pause or a protective stop goes to the operator, who may let the job go on."""
        ctx = self.ctx
        try:
            with self._software_on_the_clock():
                step = self._handlers[self.machine.state]()
            self.machine.fire(*step)
        except KeyboardInterrupt:
            self._make_safe()
            self.machine.fire(Event.PAUSE, "operator interrupt: arm stopped")
            if not ctx.operator.continue_after_pause():
                self.machine.fire(Event.ABORT, "operator aborted the job; resume it with --resume")
                return
            self._go_on()
        except ContactDriftError as exc:
            self._make_safe()
            self.machine.fire(Event.PAUSE, str(exc))
            ctx.progress.warn(str(exc))
            if not ctx.operator.continue_after_pause():
                self.fault = exc
                self.machine.fire(Event.ABORT, "job stopped: recalibrate (rebar-cell calibrate), then --resume")
                return
            ctx.journal.skip(exc.crossing_id, note=f"{exc}; skipped on the operator's word")
            self._go_on()
        except ProtectiveStopError as exc:
            self.fault = exc
            self.machine.fire(Event.FAULT, f"{type(exc).__name__}: {exc}")
            if not ctx.operator.confirm_unlock(str(exc)):
                self.machine.fire(Event.ABORT, "job stopped after a fault; resume with --resume")
                return
            with ctx.device():
                ctx.arm.unlock_protective_stop()
            self.fault = None
            self.machine.fire(Event.RECOVERED, "operator confirmed the cell is safe; protective stop unlocked")
            self._go_on()

    def _go_on(self) -> None:
        """Leave PAUSED and carry on from the journal (a tie the interruption left unconfirmed is settled
        by the tour, before it ties anything else)."""
        self.ctx.at_tie = None  # where the arm stopped is not a tie pose any more: re-plan from there
        self.machine.fire(*self._where_to_go_on())

    def _where_to_go_on(self) -> Step:
        """The one rule that starts, continues and moves the job on, read from the journal: the first
        placement not done, and how far it got."""
        ctx = self.ctx
        recorded = ctx.journal.placements()
        for placement in ctx.plan.placements:
            state, T_measured, _ = recorded[placement.index]
            if state == "done":
                continue
            ctx.placement = placement
            label = f"placement {placement.index}"
            if state in ("pending", "moving") and not self._base_stands_at(placement.index, recorded):
                return Event.PLACE_BASE, label
            if state != "localized" or T_measured is None:
                return Event.LOCALIZE_BASE, label
            ctx.T_mat_base = T_measured
            stations = ctx.journal.station_states()
            pending = [i for i, s in enumerate(placement.stations) if stations.get(s.index) == "pending"]
            if pending:
                ctx.station_pos = pending[0]
                return Event.START, f"{label}, station {ctx.station.index}"
            ctx.station_pos = len(placement.stations) - 1
            return Event.RESUME_STATION, f"{label}: planning what is left"
        return Event.MAT_DONE, "every placement is done"

    @staticmethod
    def _base_stands_at(index: int, recorded: Mapping[int, tuple[str, object, str]]) -> bool:
        """The first placement is where the base stood when the job started, as long as it never moved."""
        return index == 0 and all(state == "pending" for i, (state, _, _) in recorded.items() if i != 0)

    def _make_safe(self) -> None:
        """Stop the arm and switch the gun's trigger off, as far as the devices still answer."""
        ctx = self.ctx
        try:
            with ctx.device():
                ctx.arm.stop()
        except DeviceError as exc:  # the stop stands as far as we can make it; say why the command failed
            ctx.progress.warn(f"could not command the arm to stop: {exc}")
        if isinstance(ctx.gun, SwitchableGun):
            try:
                ctx.gun.emergency_off()
            except DeviceError as exc:
                ctx.progress.warn(f"could not switch the gun off: {exc}")

    # -- resume --------------------------------------------------------------------------------------
    def _measure_again_where_the_base_may_have_moved(self) -> None:
        """A later placement measured before the job stopped is measured again: while the cell stood
        still, somebody may have nudged the cart."""
        journal = self.ctx.journal
        for index, (state, _, _) in journal.placements().items():
            if index > 0 and state == "localized":
                journal.set_placement(index, "arrived", note="measured again on resume")

    def _reopen_for_unconfirmed_and_failed_ties(self) -> None:
        """A resume reopens the placement of a tie left unconfirmed (the tour settles it by looking) and of
        a failed tie with attempts left (offered again); the base goes back to it when it has moved on."""
        ctx = self.ctx
        for crossing in ctx.journal.crossings(state=TieState.FAILED):
            if crossing.attempts < MAX_TIE_ATTEMPTS:
                ctx.journal.retry(crossing.id, note="offered again on resume")
        recorded = ctx.journal.placements()
        here = max((i for i, (state, _, _) in recorded.items() if state != "pending"), default=0)
        open_ties = ctx.journal.crossings(state=TieState.STARTED) + ctx.journal.crossings(state=TieState.PLANNED)
        for index in sorted({ctx.plan.placement_of(c.station).index for c in open_ties}):
            if recorded[index][0] == "done":
                ctx.journal.set_placement(index, "arrived" if index == here else "pending",
                                          note="reopened for a tie left open")

    # -- accounting ----------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _software_on_the_clock(self) -> Iterator[None]:
        """The step's own computing (not its device calls) held the cell up: book it on the job's clock."""
        stats = self.ctx.stats
        t0, device0 = time.perf_counter(), stats.device_s
        try:
            yield
        finally:
            charged = max(0.0, time.perf_counter() - t0 - (stats.device_s - device0))
            stats.charged_s += charged
            self.ctx.clock.charge(charged)

    def _log_transition(self, transition: Transition) -> None:
        ctx = self.ctx
        now = ctx.clock.now()
        spent = ctx.stats.job_time_by_state_s
        spent[transition.source.value] = spent.get(transition.source.value, 0.0) + now - self._last_transition_at
        self._last_transition_at = now
        text = f"{transition.source.value} --{transition.event.value}--> {transition.target.value}"
        if transition.detail:
            text += f" ({transition.detail})"
        ctx.recorder.transition(text)
        ctx.progress.note(text)
        if transition.target is State.LOCALIZE or (transition.source in (State.IDLE, State.PAUSED)
                                                   and transition.target in ACTIVE_STATES):
            done = sum(1 for state, _, _ in ctx.journal.placements().values() if state == "done")
            ctx.progress.placement_started(ctx.here.index, done)

