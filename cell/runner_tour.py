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
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from cell.interlock import InterlockError, check_ready_to_tie
from cell.journal import LOOK_BEFORE_TYING, SEEN_TIED, JournalCrossing, TieState
from cell.run_context import (
    MAX_TIE_ATTEMPTS,
    ContactDriftError,
    PathUnreachableError,
    RunContext,
    TiesWithoutWireError,
)
from cell.runner_frames import Frames
from cell.runner_ports import TieRecord
from cell.state_machine import Event
from drivers.errors import TieOutcomeUnknownError
from motion import order_ties
from motion.envelope import EnvelopeViolation
from motion.poses import inverse, tool_down_pose, transform_points
from motion.stations import FieldOfView, Station, plan_stations
from motion.tie_motion import yaw_of
from motion.tie_planner import TouchOff
from motion.waypoint import Waypoint
from vision.capture import Capture

Step = tuple[Event, str]
INSPECT_HEIGHT_MM = 450.0
"""The camera looks at a tie it must settle from this high above it: about half a millimetre a pixel,
where the wire shows plainly (from the survey's height it may be a third of a pixel)."""
LOOK_MATCH_MM = 15.0
"""A crossing seen within this of the one looked for is that one."""
SURELY_UNTIED = 0.05
SYSTEMATIC_MISSES = (3, 0.25)
"""A look back that finds at least this many of a tour's ties, and this share of them, without wire finds
a fault of the cell, not misfires: the job stops rather than tie them again."""
"""Vision's confidence in a tie at or under which a crossing it sees plainly carries no wire."""


class Tour:
    """``order``, ``move``, ``tie`` and ``finish``: the states of a placement's tour. ``go_on`` is the
    runner's one rule for what follows the placement."""

    def __init__(self, ctx: RunContext, frames: Frames, go_on: Callable[[], Step]) -> None:
        self.ctx = ctx
        self.frames = frames
        self.go_on = go_on
        # The ties a look back has seen in this part of the job. A tie made in an earlier part (whose look back
        # a stop cut short) is looked at again before its placement is done.
        self._looked_back_at: set[int] = set()

    # -- order -----------------------------------------------------------------------------------------
    def order(self) -> Step:
        ctx = self.ctx
        mine = {s.index for s in ctx.here.stations}
        self._settle_unconfirmed(mine)
        planned = [c for c in ctx.journal.crossings(state=TieState.PLANNED) if c.station in mine]
        planned = [c for c in planned if self._reachable_or_handed_on(c)]
        if ctx.journal.get_meta(LOOK_BEFORE_TYING):
            planned = [c for c in planned if not self._found_tied_already(c)]
        else:
            planned = [c for c in planned if not (c.note.startswith(SEEN_TIED) and self._close_look_finds_wire(c))]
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
        for later in ctx.plan.placements[ctx.here.index + 1:]:
            there = transform_points(inverse(later.T_mat_base), crossing.position_mm[None, :])[0]
            turn = float(np.arctan2(later.T_mat_base[1, 0], later.T_mat_base[0, 0]))
            if later.stations and ctx.tie_reach.reaches(there, crossing.yaw_rad - turn):
                nearest = min(later.stations, key=lambda s: float(np.linalg.norm(s.centre_mm - there[:2])))
                ctx.journal.hand_on(crossing.id, nearest.index,
                                    f"out of reach from placement {ctx.here.index}: left to placement {later.index}")
                return False
        reason = f"out of the arm's reach from placement {ctx.here.index} and from every later one"
        ctx.journal.skip(crossing.id, note=reason)
        ctx.recorder.skipped(crossing.id, reason)
        ctx.warn(f"crossing {crossing.id} not tied: {reason}")
        return False

    # -- ties started and never answered -------------------------------------------------------------
    def _settle_unconfirmed(self, stations: set[int]) -> None:
        """A tie the gun took but never answered (the process was killed, the gun went silent) is settled
        before anything else is tied from here: the camera looks at it from above, and where the picture
        can't tell, the gun's own fire count says whether it fired (at the tie pose: the interlock passed);
        where neither can, a person is asked (with nobody at the cell, the job stops rather than guess).
        Wire found: tied; none: planned again."""
        ctx = self.ctx
        for crossing in ctx.journal.crossings(state=TieState.STARTED):
            if crossing.station not in stations:
                continue
            seen, how = self._look_at(crossing), "a look at it"
            if seen is None:
                seen, how = self._gun_fired_at(crossing), "the gun's fire count"
            if seen is None:
                seen = ctx.inspector.has_wire(crossing.position_mm, "a tie was started there and never confirmed, "
                                              "and neither a look nor the gun's count can tell")
                how = "the operator"
            note = f"unconfirmed tie: {how} found {'wire' if seen else 'none'}"
            ctx.journal.resolve_unconfirmed(crossing.id, tied=seen, note=note)
            ctx.warn(f"crossing {crossing.id}: {note}")

    def _close_look_finds_wire(self, crossing: JournalCrossing) -> bool:
        """A crossing the survey saw tied, in a job that knows what it tied itself: recorded tied only when a
        close look plainly finds its wire. When the look can't tell, it is tied: a tie made twice costs a
        length of wire, one never made leaves the mat short of it."""
        if self._look_at(crossing) is not True:
            return False
        self.ctx.journal.found_tied(crossing.id, note="already tied: the survey and a close look found its wire")
        return True

    def _found_tied_already(self, crossing: JournalCrossing) -> bool:
        """In a job that lost its record of what it tied: whether a close look finds this crossing tied (it
        is then recorded so, not tied again). A crossing vision is unsure of is left to the operator."""
        seen = self._look_at(crossing)
        if seen is None and not crossing.note.startswith("a close look"):
            seen = self.ctx.inspector.has_wire(crossing.position_mm, "the job's record of what it tied was set "
                                               "aside, and a close look can't tell whether it is tied")
        if seen:
            self.ctx.journal.found_tied(crossing.id, note="already tied: a close look found its wire")
        return bool(seen)

    def _gun_fired_at(self, crossing: JournalCrossing) -> bool | None:
        """Whether the gun fired since the count noted before this tie (None: the gun can't count, or its
        count can't be compared, e.g. it went backwards)."""
        before = self.ctx.journal.fires_before(crossing.id)
        with self.ctx.device():
            now = self.ctx.gun.health().fires
        if before is None or now is None or now < before:
            return None
        return now > before

    def _look_at(self, crossing: JournalCrossing) -> bool | None:
        """Whether the picture from right above the crossing shows its wire: True, False, or None when it
        can't tell (the crossing not found, the wire neither clearly there nor clearly absent, no way to
        look from there)."""
        ctx = self.ctx
        point = ctx.to_base([crossing.position_mm])[0]
        capture = self._frame_over(point, crossing.station, f"look at crossing {crossing.id}")
        if capture is None:
            return None
        detection = ctx.detect(capture)
        seen = self.frames.seen(detection, capture)
        if not len(seen):
            return None
        gaps = np.linalg.norm(seen.points_base_mm - point, axis=1)
        nearest = int(np.argmin(gaps))
        if gaps[nearest] > LOOK_MATCH_MM:
            return None
        confidence = detection.crossings[nearest].tied_confidence
        if confidence >= ctx.settings.acceptance.already_tied_confidence:
            return True
        return False if confidence <= SURELY_UNTIED else None

    def _frame_over(self, point: NDArray[np.float64], station: int, label: str) -> Capture | None:
        """A frame from ``INSPECT_HEIGHT_MM`` right above ``point`` (base frame), or None when the camera
        can't get there (the envelope, the arm's reach) or the frame was refused."""
        ctx = self.ctx
        with ctx.device():
            yaw = yaw_of(ctx.arm.tcp_pose())
        T_base_camera = tool_down_pose(point + [0.0, 0.0, INSPECT_HEIGHT_MM], yaw)
        T_base_flange = T_base_camera @ inverse(ctx.calibration.T_flange_camera)
        corners = point[None, :2] + np.array([[-60.0, -60.0], [60.0, -60.0], [60.0, 60.0], [-60.0, 60.0]])
        look = Station(station, T_base_camera, T_base_flange, point[:2], yaw, (60.0, 60.0), 0.0, corners)
        try:
            ctx.arm.check_pose(T_base_flange @ ctx.calibration.T_flange_gun, label)
            return self.frames.take(look, look=True)
        except (EnvelopeViolation, PathUnreachableError) as exc:
            ctx.warn(f"{label}: the camera can't look from above ({exc})")
            return None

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
            reason = (f"outside the safety envelope: {exc}" if isinstance(exc, EnvelopeViolation)
                      else f"the arm can't get there from this placement: {exc}")
            ctx.journal.skip(crossing.id, note=reason)
            ctx.recorder.skipped(crossing.id, reason)
            ctx.warn(f"crossing {crossing.id} not tied: {exc}")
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
            self._looked_back_at.discard(crossing.id)  # tied again: its new wire is to be looked at
        else:
            self._retry_or_report(crossing.id, result.fault_code or "the gun reported a failed tie")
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

    def _retry_or_report(self, crossing_id: int, why: str) -> bool:
        """A failed tie goes back to the end of the queue while attempts remain (True); else it stays
        failed and is reported (False)."""
        ctx = self.ctx
        failed = next(c for c in ctx.journal.crossings(state=TieState.FAILED) if c.id == crossing_id)
        if failed.attempts >= MAX_TIE_ATTEMPTS:
            ctx.progress.warn(f"crossing {crossing_id} failed {failed.attempts} times ({why}); reported, not retried")
            return False
        ctx.journal.retry(crossing_id, note=f"retried after: {why}")
        ctx.queue.append(next(c for c in ctx.journal.crossings(state=TieState.PLANNED) if c.id == crossing_id))
        return True

    # -- finish ----------------------------------------------------------------------------------------
    def finish(self) -> Step:
        """Retract off the last tie; look back at the tour's ties (those without wire are tied again, once);
        the placement is done; then whatever follows."""
        ctx = self.ctx
        if ctx.at_tie is not None:
            ctx.move_arm(ctx.planner.retract(ctx.at_tie))
            ctx.at_tie = None
        if ctx.settings.verify_ties and self._look_back():
            return Event.RETIE, f"placement {ctx.here.index}: ties without wire, tying them again"
        for station in ctx.here.stations:
            ctx.journal.mark_station(station.index, "done")
        ctx.journal.set_placement(ctx.here.index, "done")
        ctx.progress.placement_done()
        return self.go_on()

    def _look_back(self) -> bool:
        """Look at the tour's ties from close above, as many at a frame as it holds well inside; each one
        whose wire the frame plainly lacks gets a look of its own, and if that confirms it, goes back to be
        tied (while attempts remain; else it is reported failed). True when some are to be tied again.

        Raises:
            TiesWithoutWireError: so many lack wire (``SYSTEMATIC_MISSES``) that it is no odd misfire."""
        ctx = self.ctx
        stations = {s.index for s in ctx.here.stations}
        tied = [c for c in ctx.journal.crossings(state=TieState.TIED)
                if c.station in stations and c.id not in self._looked_back_at]
        if not tied:
            return False
        self._looked_back_at |= {c.id for c in tied}
        # A close look finds the wire, or can't tell: the tie stands.
        bare = [c for c in self._plainly_without_wire(tied) if self._look_at(c) is False]
        for crossing in bare:
            ctx.journal.doubt(crossing.id, note="a look back found no wire on it (a misfire?)")
        if len(bare) >= SYSTEMATIC_MISSES[0] and len(bare) >= SYSTEMATIC_MISSES[1] * len(tied):
            raise TiesWithoutWireError(
                f"placement {ctx.here.index}: {len(bare)} of the {len(tied)} ties just made show no wire on a "
                "second look: the wire lands off the crossings (check the calibration: rebar-cell validate) or "
                "the gun misfires (check it); then --resume ties them again")
        again = False
        for crossing in bare:
            again |= self._retry_or_report(crossing.id, "a look back found no wire on it")
        return again

    def _plainly_without_wire(self, tied: list[JournalCrossing]) -> list[JournalCrossing]:
        """Of ``tied``, those that frames from close above plainly show without wire."""
        ctx = self.ctx
        if not tied:
            return []
        points = ctx.to_base([c.position_mm for c in tied])
        lo, hi = points[:, :2].min(axis=0) - 60.0, points[:, :2].max(axis=0) + 60.0
        region = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        intr = ctx.calibration.intrinsics
        fov = FieldOfView.from_intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
        with ctx.device():
            start = ctx.arm.tcp_pose()[:2, 3]
        looks = plan_stations(region, fov, INSPECT_HEIGHT_MM, float(np.median(points[:, 2])),
                              ctx.calibration.T_flange_camera, crossing_margin_mm=40.0, start_xy_mm=start)
        missing: list[JournalCrossing] = []
        unseen = set(range(len(tied)))
        for look in looks:
            mine = [i for i in sorted(unseen) if look.well_inside(points[i][None, :])[0]]
            if not mine:
                continue
            try:
                ctx.arm.check_pose(look.T_base_flange @ ctx.calibration.T_flange_gun, "look back")
                capture = self.frames.take(replace(look, index=tied[mine[0]].station), look=True)
            except (EnvelopeViolation, PathUnreachableError) as exc:
                ctx.warn(f"placement {ctx.here.index}: a look back can't be taken from above ({exc})")
                continue
            if capture is None:
                continue
            detection = ctx.detect(capture)
            seen = self.frames.seen(detection, capture)
            unseen -= set(mine)
            for i in mine:
                if not len(seen):
                    break
                gaps = np.linalg.norm(seen.points_base_mm - points[i], axis=1)
                nearest = int(np.argmin(gaps))
                if gaps[nearest] <= LOOK_MATCH_MM and detection.crossings[nearest].tied_confidence <= SURELY_UNTIED:
                    missing.append(tied[i])
        return missing
