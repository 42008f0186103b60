"""The runner's steps before any tie: placing the base, finding where it stands, surveying the stations.

Each step reads the devices, calls pure policy (``cell.acceptance``, ``cell.frame_checks``,
``calibration.relocalization``), writes the journal and returns the event it ended with.

Frames: the journal's crossings are in the mat frame; the arm, the stations and the captures in the
base frame of the placement the arm stands at (``RunContext`` converts).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from calibration.relocalization import RelocalizationLimits, relocalize, smallest_spacing
from cell.acceptance import KnownCrossing, accept_crossings, obstruction_reason
from cell.frame_checks import depth_bias_reason
from cell.journal import LOOK_BEFORE_TYING
from cell.journal_records import SEEN_TIED, FoundCrossing, TieState
from cell.run_context import HUB_XY_MM, PathUnreachableError, RunContext
from cell.runner_frames import Frames
from cell.runner_ports import DetectionRecord, NewCrossing
from cell.state_machine import Event
from motion.poses import inverse, tool_down_pose, transform_points
from motion.tie_motion import yaw_of
from motion.waypoint import Waypoint
from vision.camera_model import normalised_grid
from vision.capture import Capture
from vision.clearance import check_clearance
from vision.types import Crossing

Step = tuple[Event, str]
SAMPLES_PER_CELL_SIDE = 4
"""The height map takes every n-th depth pixel, n such that a cell's side holds about this many: enough
that a cell beside a bar's edge, where the ToF drops pixels, still keeps the points it needs."""


class Survey:
    """``place_base``, ``localize``, ``capture`` and ``detect``: the states before the tour.
    ``go_on`` is the runner's one rule for what follows (start a station or plan the tour)."""

    def __init__(self, ctx: RunContext, frames: Frames, go_on: Callable[[], Step],
                 localize_limits: RelocalizationLimits | None = None) -> None:
        self.ctx = ctx
        self.frames = frames
        self.go_on = go_on
        self.localize_limits = localize_limits or RelocalizationLimits()

    # -- the base --------------------------------------------------------------------------------------
    def place_base(self) -> Step:
        """Bring the base to the next placement, the arm folded up above its mat top first."""
        ctx, placement = self.ctx, self.ctx.here
        if ctx.base is None:
            raise RuntimeError("a plan with several placements needs a base that moves")
        with ctx.device():
            T_now = ctx.arm.tcp_pose()
        if ctx.at_tie is not None or T_now[2, 3] < self._transport_z():
            ctx.move_arm(self._fold_up(T_now))
        ctx.at_tie = None
        label = f"placement {placement.index + 1} of {len(ctx.plan.placements)}"
        for index, (state, _, _) in ctx.journal.placements().items():  # the base leaves wherever it stood
            if index != placement.index and state in ("moving", "arrived", "localized"):
                ctx.journal.set_placement(index, "pending", note="the base moved on before it was done")
        ctx.journal.set_placement(placement.index, "moving")
        started = ctx.clock.now()
        with ctx.device():
            ctx.base.move_to(placement.T_mat_base, label)
        ctx.stats.relocation_s += ctx.clock.now() - started
        ctx.journal.set_placement(placement.index, "arrived")
        return Event.BASE_PLACED, f"{label}: the base stands about where it was asked to"

    def localize(self) -> Step:
        """Measure where the base stands on the mat: the first placement defines the mat frame; every
        later one is re-localised on the crossings it sees that earlier placements mapped.

        Raises:
            RelocalizationError: the pose can't be established (the message says why).
        """
        ctx, placement = self.ctx, self.ctx.here
        _, T_before, _ = ctx.journal.placements()[placement.index]
        if ctx.base is None or (placement.index == 0 and T_before is None):
            ctx.T_mat_base = np.eye(4)
            ctx.journal.set_placement(placement.index, "localized", ctx.T_mat_base, "the mat frame's origin")
            ctx.recorder.base_placed(placement.index, ctx.T_mat_base, "the mat frame's origin")
            return self.go_on()
        started = ctx.clock.now()
        ctx.station_pos = self._station_seeing_most_of_the_map()
        capture = self.frames.take(ctx.station)
        if capture is None:
            return Event.FRAME_REJECTED, "localisation frame refused"
        detection = ctx.detect(capture)
        assert capture.T_base_camera is not None
        seen = self.frames.seen(detection, capture)
        mapped = ctx.journal.crossings()
        mapped_points = np.array([c.position_mm for c in mapped]).reshape(-1, 3)
        seen_tied = np.array([c.tied for c in detection.crossings], dtype=bool)
        # Tie states count only where vision sees wire at all: a view of tied crossings in which it sees
        # none would otherwise argue for the wrong period.
        mapped_tied = np.array([c.state is TieState.TIED for c in mapped])
        tie_states = (mapped_tied, seen_tied) if seen_tied.any() else (None, None)
        result = relocalize(mapped_points, seen.points_base_mm, placement.T_mat_base,
                            smallest_spacing(mapped_points), self.localize_limits, *tie_states)
        ctx.T_mat_base = result.T_mat_base
        note = (f"re-localised on {result.matches} crossings: {result.rms_mm:.2f} mm RMS (max {result.max_mm:.2f}); "
                f"it stood {result.shift_from_prior_mm:.0f} mm and {result.turn_from_prior_deg:.1f}° from where "
                "it was asked to")
        ctx.journal.set_placement(placement.index, "localized", result.T_mat_base, note)
        ctx.recorder.base_placed(placement.index, result.T_mat_base, note)
        ctx.stats.relocation_s += ctx.clock.now() - started
        ctx.capture = None  # the survey takes its own frames
        return self.go_on()

    def _station_seeing_most_of_the_map(self) -> int:
        """The position (in its placement) of the station to re-localise from: the plan's choice, or, for a
        placement the base came back to, the one whose view holds the most crossings mapped so far."""
        placement = self.ctx.here
        if placement.localize_on is not None:
            return next(i for i, s in enumerate(placement.stations) if s.index == placement.localize_on)
        mapped = self.ctx.journal.known_positions()
        there = transform_points(inverse(placement.T_mat_base), mapped) if len(mapped) else mapped
        counts = [int(s.in_footprint(there).sum()) if len(there) else 0 for s in placement.stations]
        return int(np.argmax(counts))

    def _fold_up(self, T_now: NDArray[np.float64]) -> list[Waypoint]:
        """The way up to the transport height for the base's move: straight up; where that would leave the
        arm's reach (a tie at its edge: the reach shrinks with height), up to the travel height the tour
        moves at, in over the hub at that height, then up.

        Raises:
            PathUnreachableError: neither way is open.
        """
        ctx, z, yaw = self.ctx, self._transport_z(), yaw_of(T_now)
        straight = ctx.planner.station_move(T_now, tool_down_pose([T_now[0, 3], T_now[1, 3], z], yaw))
        if ctx.path_is_feasible(T_now, straight):
            return straight
        rise = ctx.planner.retract(T_now) if ctx.at_tie is not None else []
        low = np.asarray(rise[-1].T_base_tcp, dtype=float) if rise else T_now
        hub_low, hub_up = (tool_down_pose([*HUB_XY_MM, height], yaw) for height in (low[2, 3], z))
        via = [*rise, *ctx.planner.station_move(low, hub_low), *ctx.planner.station_move(hub_low, hub_up)[-1:]]
        if ctx.path_is_feasible(T_now, via):
            return via
        raise PathUnreachableError(f"the arm can't fold up for the base's move from {np.round(T_now[:3, 3]).tolist()} "
                                   f"mm, straight up or through the hub at {list(HUB_XY_MM)} mm")

    def _transport_z(self) -> float:
        top = self.ctx.mat_top_z_mm if self.ctx.mat_top_z_mm is not None else 0.0
        return top + 400.0

    # -- the stations ----------------------------------------------------------------------------------
    def capture(self) -> Step:
        ctx = self.ctx
        capture = self.frames.take(ctx.station)
        if capture is None:
            return Event.FRAME_REJECTED, ctx.rejected[-1]
        return Event.CAPTURED, f"station {ctx.station.index}"

    def detect(self) -> Step:
        ctx, capture, station = self.ctx, self.ctx.capture, self.ctx.station
        assert capture is not None and capture.T_base_camera is not None
        t0 = time.perf_counter()
        detection = ctx.detect(capture)
        ctx.stats.detect_s += time.perf_counter() - t0
        seen = self.frames.seen(detection, capture)
        if ctx.mat_top_z_mm is not None:  # judged in the mat frame, where the crossings are: a base that stands
            # a fraction of a degree tilted would shift the mat's top by millimetres a few metres away
            problem = depth_bias_reason(ctx.to_mat(seen.points_base_mm), ctx.mat_top_z_mm, ctx.settings.frames)
            if problem:
                return self.frames.reject(problem)
        self._map_heights(capture)
        journal_crossings = ctx.journal.crossings()
        known = [KnownCrossing(c.id, p, c.station, c.state is TieState.PLANNED)
                 for c, p in zip(journal_crossings, ctx.to_base([c.position_mm for c in journal_crossings]),
                                 strict=True)]
        verdict = accept_crossings(seen, station, ctx.later_stations(), known, ctx.settings.acceptance)
        turn = ctx.base_yaw_in_mat_rad
        points_mat = ctx.to_mat(seen.points_base_mm)
        new = [self._found(capture, detection.crossings[i], points_mat[i], float(seen.yaw_base_rad[i]) + turn,
                           float(seen.confidence[i]), owner) for i, owner in verdict.new]
        refined = [(crossing_id, FoundCrossing(points_mat[i], float(seen.yaw_base_rad[i]) + turn,
                                               float(seen.confidence[i]))) for i, crossing_id in verdict.refined]
        ids = ctx.journal.record_station_detections(station.index, new, refined)
        for i, crossing_id in verdict.refined:  # the owner's own view decides whether the nose has room
            reason = obstruction_reason(check_clearance(capture.depth, capture.intrinsics, detection.crossings[i],
                                                        ctx.settings.clearance), ctx.settings.clearance)
            if reason:
                ctx.journal.skip(crossing_id, note=reason)
                ctx.recorder.skipped(crossing_id, reason)
                ctx.progress.warn(f"station {station.index}: crossing {crossing_id} skipped, {reason}")
        ctx.rejected = []
        added = zip(verdict.new, ids, new, strict=True)
        ctx.recorder.detections(DetectionRecord(station.index, replace(seen, points_base_mm=points_mat),
                                                verdict.accepted,
                                                tuple(NewCrossing(i, cid, n.skip_reason) for (i, _), cid, n in added)))
        obstructed = sum(1 for n in new if n.skip_reason)
        detail = (f"station {station.index}: {len(seen)} found, {int(verdict.accepted.sum())} well inside, "
                  f"{len(new)} new, {obstructed} obstructed")
        event, _ = self.go_on()
        return (Event.STATION_SURVEYED if event is Event.START else Event.DETECTED), detail

    def _found(self, capture: Capture, crossing: Crossing, point_mat: NDArray[np.float64], yaw_mat: float,
               confidence: float, owner: int) -> FoundCrossing:
        """A new crossing as the journal takes it: skipped when the nose has no room, tied when vision sees
        its wire for sure."""
        ctx = self.ctx
        room = check_clearance(capture.depth, capture.intrinsics, crossing, ctx.settings.clearance)
        reason = obstruction_reason(room, ctx.settings.clearance)
        if reason:
            ctx.progress.warn(f"station {ctx.station.index}: crossing at {np.round(point_mat).tolist()} skipped, "
                              f"{reason}")
        sure = crossing.tied and crossing.tied_confidence >= ctx.settings.acceptance.already_tied_confidence
        if sure and not ctx.journal.get_meta(LOOK_BEFORE_TYING):
            # The job knows what it tied: a wire it did not make is rare, and a survey's call from afar is
            # checked by a close look before the crossing is passed over.
            return FoundCrossing(point_mat, yaw_mat, confidence, reason, owner,
                                 note=f"{SEEN_TIED} (confidence {crossing.tied_confidence:.2f})")
        tied = f"already tied: vision sees its wire (confidence {crossing.tied_confidence:.2f})" if sure else None
        return FoundCrossing(point_mat, yaw_mat, confidence, reason, owner, tied)

    def _map_heights(self, capture: Capture) -> None:
        """Fold the frame's depth into the height map (mat frame) that hops between ties are planned on."""
        ctx = self.ctx
        if ctx.height_map is None or capture.T_base_camera is None:
            return
        seen = capture.depth[capture.depth > 0]
        if not len(seen):
            return
        pixel_mm = float(np.median(seen)) / capture.intrinsics.fx
        step = max(1, int(ctx.height_map.cell_mm / (SAMPLES_PER_CELL_SIDE * pixel_mm)))
        xn, yn = normalised_grid(capture.intrinsics, step)
        z = capture.depth[::step, ::step].astype(np.float64)
        valid = z > 0
        cam = np.column_stack([xn[valid] * z[valid], yn[valid] * z[valid], z[valid]])
        T = ctx.T_mat_base @ capture.T_base_camera
        ctx.height_map.add_points(cam @ T[:3, :3].T + T[:3, 3])

