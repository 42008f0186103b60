"""Frames the runner takes: a move to where the camera looks from, the settling wait, the frame, its
checks (stale, torn), the calibrated intrinsics and pose, the capture folder and the record; and the
crossings a detection finds, where the tool must go for them.

Shared by the survey (stations, re-localisation) and the tour (looking at a tie to settle it).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from cell.acceptance import SeenCrossings
from cell.frame_checks import stale_reason, torn_reason
from cell.run_context import FrameMismatchError, FrameRejectedError, PathUnreachableError, RunContext
from cell.state_machine import Event
from motion.poses import inverse
from motion.stations import Station
from motion.tie_motion import yaw_of
from motion.waypoint import Waypoint
from vision import Detection
from vision.capture import CameraIntrinsics, Capture, write_capture

Step = tuple[Event, str]


class Frames:
    """Takes and checks the job's frames (one per job: it names the capture folders)."""

    def __init__(self, ctx: RunContext) -> None:
        self.ctx = ctx
        self._named: set[Path] = set()

    def take(self, station: Station, look: bool = False) -> Capture | None:
        """Move to a station, let the arm settle, take a frame and check it; None when it was refused. A
        ``look`` (at ties, from close above) is recorded without its depth image (1.5 MB a station)."""
        ctx = self.ctx
        with ctx.device():
            now = ctx.arm.tcp_pose()
        ctx.move_arm(self._way_to(station, now))
        ctx.at_tie = None
        with ctx.device():
            ctx.clock.wait(ctx.settings.settle_s)  # the camera's mount stops ringing before the frame
            raw = ctx.camera.capture()
            T_base_flange = ctx.arm.flange_pose()
        sidecars = ctx.evaluation.capture_sidecars() if ctx.evaluation is not None else {}
        problem = stale_reason(raw, ctx.capture) or torn_reason(raw.depth, ctx.settings.frames)
        if problem:
            self.reject(problem)
            return None
        T_base_camera = T_base_flange @ ctx.calibration.T_flange_camera
        capture = replace(raw, intrinsics=self._calibrated_intrinsics(raw), T_base_camera=T_base_camera,
                          T_base_flange=T_base_flange)
        folder = self._capture_dir(station.index)
        if ctx.background is not None:
            ctx.background.submit(write_capture, folder, capture, sidecars)
        else:
            write_capture(folder, capture, sidecars)
        ctx.capture = capture
        shown = replace(capture, T_base_camera=ctx.T_mat_base @ T_base_camera)  # the record is in the mat frame
        ctx.recorder.capture(station.index, shown, folder, depth=not look)
        ctx.recorder.arm_pose(ctx.T_mat_base @ T_base_flange)
        return capture

    def reject(self, reason: str) -> Step:
        """Take the station's frame again, up to the retry budget; then the camera has failed."""
        ctx = self.ctx
        ctx.rejected.append(reason)
        ctx.warn(f"station {ctx.station.index}: frame refused, {reason}")
        if len(ctx.rejected) > ctx.settings.frames.retries:
            raise FrameRejectedError("camera", f"station {ctx.station.index}: {len(ctx.rejected)} frames in a "
                                               f"row refused ({'; '.join(ctx.rejected)})")
        return Event.FRAME_REJECTED, reason

    def seen(self, detection: Detection, capture: Capture) -> SeenCrossings:
        """The detection's crossings in the base frame, where the tool must go for them (the calibration's
        local correction applied)."""
        assert capture.T_base_camera is not None
        seen = SeenCrossings.from_detection(detection, capture.T_base_camera,
                                            (capture.intrinsics.width, capture.intrinsics.height))
        corrected = self.ctx.calibration.correct_tie_points(seen.points_base_mm, yaw_of(capture.T_base_camera))
        return replace(seen, points_base_mm=corrected)

    def _way_to(self, station: Station, now: NDArray[np.float64]) -> list[Waypoint]:
        """The path to the station's pose; where the wrist can't turn that way (wound near its limit), to
        the same view with the camera turned half round its axis (a frame is as good either way up).

        Raises:
            PathUnreachableError: neither way is open.
        """
        ctx = self.ctx
        T_camera_tcp = inverse(ctx.calibration.T_flange_camera) @ ctx.calibration.T_flange_gun
        half_turn = np.diag([-1.0, -1.0, 1.0, 1.0])  # about the camera's optical axis
        refused: list[PathUnreachableError] = []
        for T_base_camera in (station.T_base_camera, station.T_base_camera @ half_turn):
            end = T_base_camera @ T_camera_tcp

            def plan(T: NDArray[np.float64], end: NDArray[np.float64] = end) -> list[Waypoint]:
                return ctx.planner.station_move(T, end)
            try:
                return ctx.feasible_or_via_hub(now, plan)
            except PathUnreachableError as exc:
                refused.append(exc)
        raise refused[0]

    def _calibrated_intrinsics(self, capture: Capture) -> CameraIntrinsics:
        """The calibrated intrinsics replace the camera's own, which may be stale or uncalibrated."""
        cal = self.ctx.calibration.intrinsics
        if (cal.width, cal.height) != (capture.intrinsics.width, capture.intrinsics.height):
            raise FrameMismatchError("camera", f"calibration is for {cal.width}x{cal.height} but the camera gives "
                                               f"{capture.intrinsics.width}x{capture.intrinsics.height}")
        return cal

    def _capture_dir(self, station: int) -> Path:
        """A new capture folder's name: not on disk, nor taken by a capture still being written."""
        base = self.ctx.run_dir / "captures"
        n = 0
        while (base / f"station_{station:02d}_{n}").exists() or (base / f"station_{station:02d}_{n}") in self._named:
            n += 1
        folder = base / f"station_{station:02d}_{n}"
        self._named.add(folder)
        return folder
