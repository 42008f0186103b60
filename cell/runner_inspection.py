"""Checking ties by looking at them: the tour's look back at what it tied, a close look at one crossing,
and settling a tie that was started and never answered.

Vision's tied/untied call (``tied_confidence``, tied at 0.5 and over) is what the gun can't tell: a
misfire reports ok and leaves no wire. The look back frames the tour's ties from close above, several
at a frame; a tie the frames doubt (the call says untied, or no frame saw it) gets a close look of its
own, which decides (or, where it can't see the crossing, the look back's call does). A call counts only
where vision put the crossing on the tie (``LOOK_JUDGE_MM``), once. Plainly no wire
(``SURELY_UNTIED``) and the tie goes again (once, then it is reported failed). A call in between stands,
with a warning: on a 3 m x 2 m mat four real ties scored under 0.5 twice, and tying them again tied
them twice. A tie no look could see at all stands too.

Frames: journal crossings in the mat frame; the arm in the base frame of this placement.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from cell.journal_records import JournalCrossing, TieState
from cell.run_context import MAX_TIE_ATTEMPTS, PathUnreachableError, RunContext, TiesWithoutWireError
from cell.runner_frames import Frames
from motion.envelope import EnvelopeViolation
from motion.poses import inverse, tool_down_pose
from motion.stations import FieldOfView, Station, plan_stations
from motion.tie_motion import yaw_of
from vision import Detection
from vision.capture import Capture

INSPECT_HEIGHT_MM = 450.0
"""The camera looks at a tie it must settle from this high above it: about half a millimetre a pixel,
where the wire shows plainly (from the survey's height it may be a third of a pixel)."""
LOOK_MATCH_MM = 15.0
"""A crossing seen within this of the one looked for is that one."""
LOOK_JUDGE_MM = 5.0
"""Vision's tied call on a crossing counts where it put the crossing within this of the tie: the wire is
wrapped along the diagonals through the crossing's middle, and the look and the tour agree on it to a few
millimetres (calibration and detection, about 1 mm each)."""
SURELY_UNTIED = 0.05
"""Vision's confidence in a tie at or under which a crossing it sees plainly carries no wire."""
TIED_CALL = 0.5
"""Vision's own line between tied and untied (``vision.types.Crossing.tied``)."""
SYSTEMATIC_MISSES = (3, 0.25)
"""A look back that finds at least this many of a tour's ties, and this share of them, without wire finds
a fault of the cell, not misfires: the job stops rather than tie them again."""


def retry_or_report(ctx: RunContext, crossing_id: int, why: str) -> bool:
    """A failed tie goes back to the end of the queue while attempts remain (True); else it stays failed and
    is reported (False)."""
    failed = next(c for c in ctx.journal.crossings(state=TieState.FAILED) if c.id == crossing_id)
    if failed.attempts >= MAX_TIE_ATTEMPTS:
        ctx.progress.warn(f"crossing {crossing_id} failed {failed.attempts} times ({why}); reported, not retried")
        return False
    ctx.journal.retry(crossing_id, note=f"retried after: {why}")
    ctx.queue.append(next(c for c in ctx.journal.crossings(state=TieState.PLANNED) if c.id == crossing_id))
    return True


class TieChecks:
    """The looks the tour takes at ties, and what it makes of them."""

    def __init__(self, ctx: RunContext, frames: Frames) -> None:
        self.ctx = ctx
        self.frames = frames
        # The ties a look back has seen in this part of the job. A tie made in an earlier part (whose look back
        # a stop cut short) is looked at again before its placement is done.
        self._looked_back_at: set[int] = set()

    def tied_again(self, crossing_id: int) -> None:
        """The crossing has new wire: the next look back looks at it."""
        self._looked_back_at.discard(crossing_id)

    # -- ties started and never answered -------------------------------------------------------------
    def settle_unconfirmed(self, stations: set[int]) -> None:
        """A tie the gun took but never answered (the process was killed, the gun went silent) is settled
        before anything else is tied from here: the camera looks at it from above, and where the picture
        can't tell, the gun's own fire count says whether it fired (at the tie pose: the interlock passed);
        where neither can, a person is asked (with nobody at the cell, the job stops rather than guess).
        Wire found: tied; none: planned again."""
        ctx = self.ctx
        for crossing in ctx.journal.crossings(state=TieState.STARTED):
            if crossing.station not in stations:
                continue
            seen, how = self.look_at(crossing), "a look at it"
            if seen is None:
                seen, how = self._gun_fired_at(crossing), "the gun's fire count"
            if seen is None:
                seen = ctx.inspector.has_wire(crossing.position_mm, "a tie was started there and never confirmed, "
                                              "and neither a look nor the gun's count can tell")
                how = "the operator"
            note = f"unconfirmed tie: {how} found {'wire' if seen else 'none'}"
            ctx.journal.resolve_unconfirmed(crossing.id, tied=seen, note=note)
            ctx.warn(f"crossing {crossing.id}: {note}")

    def _gun_fired_at(self, crossing: JournalCrossing) -> bool | None:
        """Whether the gun fired since the count noted before this tie (None: the gun can't count, or its
        count can't be compared, e.g. it went backwards)."""
        before = self.ctx.journal.fires_before(crossing.id)
        with self.ctx.device():
            now = self.ctx.gun.health().fires
        if before is None or now is None or now < before:
            return None
        return now > before

    # -- crossings found tied before this job tied them ---------------------------------------------
    def close_look_finds_wire(self, crossing: JournalCrossing) -> bool:
        """A crossing the survey saw tied, in a job that knows what it tied itself: recorded tied only when a
        close look plainly finds its wire. When the look can't tell, it is tied: a tie made twice costs a
        length of wire, one never made leaves the mat short of it."""
        if self.look_at(crossing) is not True:
            return False
        self.ctx.journal.found_tied(crossing.id, note="already tied: the survey and a close look found its wire")
        return True

    def found_tied_already(self, crossing: JournalCrossing) -> bool:
        """In a job that lost its record of what it tied: whether a close look finds this crossing tied (it
        is then recorded so, not tied again). A crossing vision is unsure of is left to the operator."""
        seen = self.look_at(crossing)
        if seen is None and not crossing.note.startswith("a close look"):
            seen = self.ctx.inspector.has_wire(crossing.position_mm, "the job's record of what it tied was set "
                                               "aside, and a close look can't tell whether it is tied")
        if seen:
            self.ctx.journal.found_tied(crossing.id, note="already tied: a close look found its wire")
        return bool(seen)

    # -- one crossing, from close above ---------------------------------------------------------------
    def look_at(self, crossing: JournalCrossing) -> bool | None:
        """Whether the picture from right above the crossing shows its wire: True (plainly), False (plainly
        not), or None when it can't tell (not found, the call unsure, no way to look from there)."""
        confidence = self._tied_confidence_at(crossing)
        if confidence is None:
            return None
        if confidence >= self.ctx.settings.acceptance.already_tied_confidence:
            return True
        return False if confidence <= SURELY_UNTIED else None

    def _tied_confidence_at(self, crossing: JournalCrossing) -> float | None:
        """Vision's tied confidence for the crossing in a frame from right above it; None when the frame
        can't be taken or doesn't show the crossing."""
        point = self.ctx.to_base([crossing.position_mm])[0]
        capture = self._frame_over(point, crossing.station, f"look at crossing {crossing.id}")
        if capture is None:
            return None
        return self._confidences(capture, point[None, :])[0]

    def _confidences(self, capture: Capture, points: NDArray[np.float64]) -> list[float | None]:
        """Each point's (base frame) tied confidence in the frame; None where it shows no crossing there, or
        one that vision placed beside the tie (more than ``LOOK_JUDGE_MM`` off it), or more than one (it
        split the crossing). Close above a 16 mm bar vision may put the crossing at one side of the bar,
        9 mm off, or at both, 14 mm apart: the wire is not on that middle's diagonals, and its "no wire" is
        not about the tie (bench.faults, seed 7: three corner ties were called bare so, and tied twice)."""
        ctx = self.ctx
        detection: Detection = ctx.detect(capture)
        seen = self.frames.seen(detection, capture)
        if not len(seen):
            return [None] * len(points)
        out: list[float | None] = []
        for point in points:
            gaps = np.linalg.norm(seen.points_base_mm - point, axis=1)
            near = np.flatnonzero(gaps <= LOOK_MATCH_MM)
            judged = len(near) == 1 and gaps[near[0]] <= LOOK_JUDGE_MM
            out.append(detection.crossings[int(near[0])].tied_confidence if judged else None)
        return out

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

    # -- the tour's ties, looked back at -----------------------------------------------------------
    def look_back(self) -> bool:
        """Look at the tour's ties from close above, as many at a frame as it holds well inside; each one the
        frames doubt gets a look of its own, and the two decide: without wire, it goes back to be tied again
        (once; then it is reported). True when a tie goes again.

        Raises:
            TiesWithoutWireError: so many ties lack wire that the cell, not the gun's luck, is at fault.
        """
        ctx = self.ctx
        stations = {s.index for s in ctx.here.stations}
        tied = [c for c in ctx.journal.crossings(state=TieState.TIED)
                if c.station in stations and c.id not in self._looked_back_at]
        if not tied:
            return False
        self._looked_back_at |= {c.id for c in tied}
        bare = [c for c, first in zip(tied, self._look_back_confidences(tied), strict=True)
                if self._without_wire(c, first)]
        for crossing in bare:
            ctx.journal.doubt(crossing.id, note="a look back found no wire on it (a misfire?)")
        if len(bare) >= SYSTEMATIC_MISSES[0] and len(bare) >= SYSTEMATIC_MISSES[1] * len(tied):
            raise TiesWithoutWireError(
                f"placement {ctx.here.index}: {len(bare)} of the {len(tied)} ties just made show no wire on a "
                "second look: the wire lands off the crossings (check the calibration: rebar-cell validate) or "
                "the gun misfires (check it); then --resume ties them again")
        again = False
        for crossing in bare:
            again |= retry_or_report(ctx, crossing.id, "a look back found no wire on it")
        return again

    def _without_wire(self, crossing: JournalCrossing, first: float | None) -> bool:
        """Whether the tie plainly lacks wire, given the look back's confidence (None: not seen). A tie vision
        calls tied stands; any other gets a close look, whose call decides where it sees the crossing (else
        the look back's does). Only a plain "no wire" ties it again: a real tie vision is unsure of (wire
        half hidden, at a frame's edge) must not be tied twice, so an unsure call stands, with a warning."""
        if first is not None and first >= TIED_CALL:
            return False
        close = self._tied_confidence_at(crossing)
        evidence = close if close is not None else first
        if evidence is None:
            self.ctx.warn(f"crossing {crossing.id}: no look could see it; its tie stands unchecked")
            return False
        if evidence <= SURELY_UNTIED:
            return True
        if evidence < TIED_CALL:
            self.ctx.warn(f"crossing {crossing.id}: a look back can't tell whether its wire is there "
                          f"(confidence {evidence:.2f}); its tie stands")
        return False

    def _look_back_confidences(self, tied: list[JournalCrossing]) -> list[float | None]:
        """Each tie's tied confidence in the look-back frames (None: no frame showed it)."""
        ctx = self.ctx
        points = ctx.to_base([c.position_mm for c in tied])
        lo, hi = points[:, :2].min(axis=0) - 60.0, points[:, :2].max(axis=0) + 60.0
        region = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
        intr = ctx.calibration.intrinsics
        fov = FieldOfView.from_intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
        with ctx.device():
            start = ctx.arm.tcp_pose()[:2, 3]
        looks = plan_stations(region, fov, INSPECT_HEIGHT_MM, float(np.median(points[:, 2])),
                              ctx.calibration.T_flange_camera, crossing_margin_mm=40.0, start_xy_mm=start)
        found: list[float | None] = [None] * len(tied)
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
            unseen -= set(mine)
            for i, confidence in zip(mine, self._confidences(capture, points[mine]), strict=True):
                found[i] = confidence
        return found


__all__ = ["INSPECT_HEIGHT_MM", "TieChecks", "retry_or_report"]
