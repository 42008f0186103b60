"""The runner's tour of a placement: order its crossings, move to each, touch off, tie, and finish.

Every move goes through the GuardedArm (the safety envelope, checked before anything is sent); every tie
through the interlock (at the tie pose and still), checked right before the fire and with the arm
watched across it. From one tie to the next the gun hops, one blended up-over-down move as low as the
mapped heights between the two allow; where they are unknown or too high it goes the long way, up to
its travel height. A crossing the arm can't reach from here waits for a later placement that reaches
it, or is reported.

Frames: journal crossings in the mat frame; the arm in the base frame of this placement.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from cell.interlock import InterlockError, check_ready_to_tie
from cell.journal import LOOK_BEFORE_TYING
from cell.journal_records import SEEN_TIED, JournalCrossing, TieState
from cell.run_context import ContactDriftError, PathUnreachableError, RunContext
from cell.runner_frames import Frames
from cell.runner_inspection import TieChecks, retry_or_report
from cell.runner_ports import TieRecord
from cell.state_machine import Event
from drivers.errors import TieOutcomeUnknownError
from motion import order_ties
from motion.envelope import EnvelopeViolation
from motion.poses import inverse, transform_points
from motion.tie_planner import TouchOff
from motion.waypoint import Waypoint

Step = tuple[Event, str]


class Tour:
    """``order``, ``move``, ``tie`` and ``finish``: the states of a placement's tour. ``go_on`` is the
    runner's one rule for what follows the placement."""

    def __init__(self, ctx: RunContext, frames: Frames, go_on: Callable[[], Step]) -> None:
        self.ctx = ctx
        self.frames = frames
        self.go_on = go_on
        self.checks = TieChecks(ctx, frames)

    # -- order -----------------------------------------------------------------------------------------
    def order(self) -> Step:
        ctx = self.ctx
        mine = {s.index for s in ctx.here.stations}
        self.checks.settle_unconfirmed(mine)
        planned = [c for c in ctx.journal.crossings(state=TieState.PLANNED) if c.station in mine]
        planned = [c for c in planned if self._reachable_or_handed_on(c)]
        checks = self.checks
        if ctx.journal.get_meta(LOOK_BEFORE_TYING):
            planned = [c for c in planned if not checks.found_tied_already(c)]
        else:
            planned = [c for c in planned if not (c.note.startswith(SEEN_TIED) and checks.close_look_finds_wire(c))]
        if not planned:
            ctx.queue = []
            return Event.NOTHING_TO_TIE, f"placement {ctx.here.index}: nothing left to tie"
        with ctx.device():
            start = ctx.arm.tcp_pose()[:3, 3]
        t0 = time.perf_counter()
        points = ctx.to_base([c.position_mm for c in planned])
        travel = ctx.settings.travel
        order = order_ties(points, start, travel.speed_mm_s, travel.accel_mm_s2)
        ctx.stats.plan_s += time.perf_counter() - t0
        ctx.queue = [planned[i] for i in order]
        ctx.progress.ties_planned(len(ctx.queue))
        ctx.recorder.plan(ctx.here.index, ctx.to_mat(np.vstack([start[None, :], points[order]])))
        return Event.ORDERED, f"placement {ctx.here.index}: {len(order)} ties planned"

    def _reachable_or_handed_on(self, crossing: JournalCrossing) -> bool:
        """Whether this placement can tie ``crossing``; if not, it goes to the first later placement that
        reaches it where that is planned to stand (to its station nearest the crossing), or is skipped as
        out of reach of every one."""
        ctx = self.ctx
        if ctx.tie_reach is None:
            return True
        point = ctx.to_base([crossing.position_mm])[0]
        if ctx.tie_reach.reaches(point, crossing.yaw_rad - ctx.base_yaw_in_mat_rad):
            return True
        if not self._handed_on(crossing, f"out of reach from placement {ctx.here.index}"):
            self._skip(crossing, f"out of the arm's reach from placement {ctx.here.index} and from every later one")
        return False

    def _handed_on(self, crossing: JournalCrossing, why: str) -> bool:
        """Leave ``crossing`` to the first later placement that reaches it (its station nearest the crossing);
        False when none does."""
        ctx = self.ctx
        if ctx.tie_reach is None:
            return False
        for later in ctx.plan.placements[ctx.here.index + 1:]:
            there = transform_points(inverse(later.T_mat_base), crossing.position_mm[None, :])[0]
            turn = float(np.arctan2(later.T_mat_base[1, 0], later.T_mat_base[0, 0]))
            if later.stations and ctx.tie_reach.reaches(there, crossing.yaw_rad - turn):
                nearest = min(later.stations, key=lambda s: float(np.linalg.norm(s.centre_mm - there[:2])))
                ctx.journal.hand_on(crossing.id, nearest.index, f"{why}: left to placement {later.index}")
                return True
        return False

    def _skip(self, crossing: JournalCrossing, reason: str) -> None:
        ctx = self.ctx
        ctx.journal.skip(crossing.id, note=reason)
        ctx.recorder.skipped(crossing.id, reason)
        ctx.warn(f"crossing {crossing.id} not tied: {reason}")

    # -- move ------------------------------------------------------------------------------------------
    def move(self) -> Step:
        ctx = self.ctx
        crossing = ctx.queue[0]
        touch = ctx.settings.touch_off if ctx.arm.senses_contact else None
        point = ctx.to_base([crossing.position_mm])[0]
        yaw = crossing.yaw_rad - ctx.base_yaw_in_mat_rad
        with ctx.device():
            now = ctx.arm.tcp_pose()
        try:
            waypoints, T_tie = self._way_to_tie(now, point, yaw, touch)
            ctx.arm.check_path(waypoints)
        except (EnvelopeViolation, PathUnreachableError) as exc:
            where = "outside the safety envelope" if isinstance(exc, EnvelopeViolation) else "no path there"
            reason = f"{where} from placement {ctx.here.index}"
            if not self._handed_on(crossing, reason):
                self._skip(crossing, f"{reason} nor from any later one: {exc}")
            ctx.queue.pop(0)
            if ctx.queue:
                return Event.SKIPPED, f"crossing {crossing.id}: {reason}"
            return Event.TOUR_DONE, f"placement {ctx.here.index}"
        ctx.move_arm(waypoints)
        ctx.at_tie = T_tie
        with ctx.device():
            if touch is not None:
                started = ctx.clock.now()
                T_tie = self._touch_down(crossing, T_tie, touch)
                ctx.at_tie = T_tie
                ctx.stats.touch_off_s += ctx.clock.now() - started
            check_ready_to_tie(ctx.arm, T_tie, ctx.settings.at_pose_tolerance_mm)
        return Event.ARRIVED, f"crossing {crossing.id}"

    def _way_to_tie(self, now: NDArray[np.float64], point: NDArray[np.float64], yaw: float,
                    touch: TouchOff | None) -> tuple[list[Waypoint], NDArray[np.float64]]:
        """The path to the tie pose (a hop from the last tie, else an approach) and the tie pose.

        Raises:
            PathUnreachableError: no way the arm can follow leads there.
        """
        ctx = self.ctx
        planned = self._hop(now, point, yaw, touch) if ctx.at_tie is not None else None
        if planned is not None:
            return planned
        if touch is None:
            waypoints = ctx.feasible_or_via_hub(now, lambda T: ctx.planner.approach(T, point, yaw))
            return waypoints, np.asarray(waypoints[-1].T_base_tcp)
        waypoints = ctx.feasible_or_via_hub(now, lambda T: ctx.planner.approach_for_touch(T, point, yaw, touch)[0])
        return waypoints, ctx.planner.approach_for_touch(now, point, yaw, touch)[1]

    def _hop(self, now: NDArray[np.float64], point: NDArray[np.float64], yaw: float,
             touch: TouchOff | None) -> tuple[list[Waypoint], NDArray[np.float64]] | None:
        """A hop from the tie the gun is at, if the mapped heights between allow one."""
        ctx = self.ctx
        if ctx.height_map is None:
            return None
        a, b = ctx.to_mat([now[:3, 3], point])[:, :2]
        highest_mat = ctx.height_map.highest_along(a, b, ctx.settings.clearance.radius_mm)
        if not np.isfinite(highest_mat):
            return None
        highest = highest_mat - ctx.T_mat_base[2, 3]  # a level base: mat z less the base's height
        return ctx.planner.hop(now, point, yaw, highest, touch)

    def _touch_down(self, crossing: JournalCrossing, T_tie: NDArray[np.float64],
                    touch: TouchOff) -> NDArray[np.float64]:
        """End the descent on the bar; the tie pose's height is where the nose met it.

        Raises:
            ContactDriftError: no contact within the overtravel, or one beyond the drift limit.
        """
        ctx = self.ctx
        end = touch.end(T_tie)  # as far as the overtravel goes, but never below the envelope's floor
        end[2, 3] = max(end[2, 3], ctx.arm.lowest_tcp_z_mm(end[:2, 3]) + 0.1)
        contact = ctx.arm.move_until_contact(end, touch.speed_mm_s, touch.accel_mm_s2)
        if not contact.touched:
            raise ContactDriftError(crossing.id, f"crossing {crossing.id}: the gun met no bar down to "
                                                 f"{T_tie[2, 3] - end[2, 3]:.0f} mm below the predicted tie point")
        drift = float(contact.T_base_tcp[2, 3] - T_tie[2, 3])
        ctx.contact_drift[crossing.id] = drift
        ctx.stats.contact_drifts_mm.append(drift)
        if abs(drift) > touch.drift_limit_mm:
            raise ContactDriftError(crossing.id, f"crossing {crossing.id}: the gun met the bar {drift:+.1f} mm from "
                                                 f"the predicted height (limit ±{touch.drift_limit_mm:.1f} mm): the "
                                                 "depth calibration has drifted")
        touched = np.array(T_tie, dtype=float)
        touched[2, 3] = contact.T_base_tcp[2, 3]
        return touched

    # -- tie -------------------------------------------------------------------------------------------
    def tie(self) -> Step:
        ctx = self.ctx
        crossing = ctx.queue.pop(0)
        assert ctx.at_tie is not None
        with ctx.device():  # the interlock is the last thing before the fire, not only after the move
            fires = ctx.gun.health().fires
            check_ready_to_tie(ctx.arm, ctx.at_tie, ctx.settings.at_pose_tolerance_mm)
            before = ctx.arm.tcp_pose()
        ctx.journal.begin_tie(crossing.id, gun_fires=fires)
        ctx.recorder.gun_fired(crossing.id)
        try:
            with ctx.device():
                result = ctx.gun.tie()
        except TieOutcomeUnknownError as exc:
            text = (f"crossing {crossing.id} at {np.round(crossing.position_mm, 1).tolist()} mm: the gun took the "
                    f"tie but its outcome is unknown ({exc}); it will be inspected on resume")
            ctx.recorder.event(text, level="ERROR")
            ctx.progress.warn(text)
            raise
        with ctx.device():
            moved = float(np.linalg.norm(ctx.arm.tcp_pose()[:3, 3] - before[:3, 3]))
        if moved > ctx.settings.at_pose_tolerance_mm:
            ctx.journal.finish_tie(crossing.id, ok=False, note=f"the arm moved {moved:.2f} mm during the tie")
            raise InterlockError(f"the arm moved {moved:.2f} mm while the gun tied crossing {crossing.id}; the "
                                 "tie is recorded failed")
        drift = ctx.contact_drift.pop(crossing.id, None)
        contact_note = "" if drift is None else f"contact {drift:+.2f} mm from the predicted height"
        ctx.journal.finish_tie(crossing.id, ok=result.ok,
                               note="; ".join(n for n in (result.fault_code or "", contact_note) if n))
        ctx.stats.ties_fired += 1
        if result.ok:
            self.checks.tied_again(crossing.id)
        else:
            retry_or_report(ctx, crossing.id, result.fault_code or "the gun reported a failed tie")
        # A failed tie put no wire down: the port's last tie would be the one before.
        landed = ctx.evaluation.last_tie() if ctx.evaluation is not None and result.ok else None
        ctx.recorder.tie(TieRecord(crossing.id, crossing.station, ctx.T_mat_base @ ctx.at_tie, ctx.T_mat_base @ before,
                                   result, landed))
        with ctx.device():
            ctx.recorder.arm_pose(ctx.T_mat_base @ ctx.arm.flange_pose())
        ctx.progress.tie_done(f"placement {ctx.here.index}: tied crossing {crossing.id}"
                              f" ({'ok' if result.ok else 'FAILED'})", ok=result.ok)
        if ctx.queue:
            return Event.TIED, f"{len(ctx.queue)} left from placement {ctx.here.index}"
        return Event.TOUR_DONE, f"placement {ctx.here.index}"

    # -- finish ----------------------------------------------------------------------------------------
    def finish(self) -> Step:
        """Retract off the last tie; look back at the tour's ties (those without wire are tied again, once);
        the placement is done; then whatever follows."""
        ctx = self.ctx
        if ctx.at_tie is not None:
            ctx.move_arm(ctx.planner.retract(ctx.at_tie))
            ctx.at_tie = None
        if ctx.settings.verify_ties and self.checks.look_back():
            return Event.RETIE, f"placement {ctx.here.index}: ties without wire, tying them again"
        for station in ctx.here.stations:
            ctx.journal.mark_station(station.index, "done")
        ctx.journal.set_placement(ctx.here.index, "done")
        ctx.progress.placement_done()
        return self.go_on()
