"""The run's rerun recording, for the engineer who later asks "why did tie 17 miss?".

Everything lives under ``/world`` in the arm's base frame, in millimetres (so a depth image's unit is a
world unit: ``meter=1.0``). The transform tree holds the calibration's frames: ``/world/flange`` moves
with the arm, and carries ``camera``, ``gun_tcp`` and ``probe``. ``/world/capture`` is the camera where
the cell believed it was when it took the current station's frame; under it the undistorted image, its
depth, and the detections (the visual crossing and the tie point, both labelled, in 2D and in 3D, so
each mark coincides with its point in the viewer). Every crossing the job added is one entity,
``/world/ties/<crossing id>``, holding what found it (station, capture folder, confidence), and once the
gun fired, the planned tie pose, the arm's pose at the fire, the gun's answer and timing and, from a
simulator only, where the wire landed: green when good, red (with the reason) when missed, failed or
skipped. Gun fires and the state machine's transitions are text logs; arm paths (commanded) and the TCP
(read back) are line strips.

Every entry is stamped with the job's clock: ``sim_time`` (a duration) when a simulator keeps time,
``wall_time`` (a UTC timestamp) on a real cell; both carry on across a resumed job, whose parts share one
recording id (the job id), so ``rerun`` opens them as one recording.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from calibration.calibration_file import CellCalibration
from calibration.transforms import apply, invert
from cell.devices import JobClock
from cell.live_view import LiveView
from cell.outcomes import COLOURS, GOOD, Outcome, skip_outcome, tie_outcome
from cell.recording_images import encode_undistorted, project, undistorted_pixels
from cell.run_sidecars import TieLog
from cell.runner_ports import DetectionRecord, TieRecord
from motion.stations import Station
from motion.waypoint import Waypoint
from vision.capture import Capture

TRANSITIONS_ENTITY = "/log/transitions"
EVENTS_ENTITY = "/log/events"
GUN_ENTITY = "/log/gun"
TIES_ENTITY = "/world/ties"
CAPTURE_ENTITY = "/world/capture"
IMAGE_ENTITY = "/world/capture/image"
_DETECTED = (70, 130, 230)
_REJECTED = (150, 150, 150)


class RecordingExistsError(FileExistsError):
    """The recording's path holds a file already; a recording is never overwritten."""


def check_new_recording(path: Path) -> None:
    """Raises RecordingExistsError if ``path`` exists."""
    if Path(path).exists():
        raise RecordingExistsError(f"{path} exists; a recording is never overwritten: name another --rrd or leave "
                                   "it out")


@dataclass(frozen=True)
class Timeline:
    """The timeline every entry is stamped on: its name, whether it counts seconds from the job's start
    (``duration``) or is a UTC time (``timestamp``), and the clock that reads it (s)."""

    name: str
    kind: Literal["duration", "timestamp"]
    now: Callable[[], float]


def timeline_for(clock: JobClock) -> Timeline:
    """The sim's clock continues across resumes by itself; a real cell's part-relative clock does not,
    so its entries are stamped with the UTC time instead."""
    if clock.name == "sim":
        return Timeline("sim_time", "duration", clock.now)
    return Timeline("wall_time", "timestamp", time.time)


def default_blueprint(timeline: str, look_at_mm: NDArray[np.float64] | None = None,
                      size_mm: float = 1500.0) -> rrb.Blueprint:
    """The mat in 3D beside the current capture with its detections; text logs and metrics below it."""
    eye = None
    if look_at_mm is not None:
        target = np.asarray(look_at_mm, dtype=float)
        eye = rrb.EyeControls3D(position=target + np.array([0.0, -0.6, 1.1]) * size_mm, look_target=target,
                                eye_up=[0.0, 0.0, 1.0])
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="Mat (base frame, mm)", eye_controls=eye),
            rrb.Vertical(
                rrb.Spatial2DView(origin=IMAGE_ENTITY, name="Current capture and its detections"),
                rrb.Tabs(rrb.TextLogView(origin="/log", name="Ties, gun and transitions"),
                         rrb.TimeSeriesView(origin="/metrics", name="Tie error (mm) and gun cycle (s)")),
                row_shares=[3, 2]),
            column_shares=[3, 2]),
        rrb.TimePanel(timeline=timeline),
        collapse_panels=True,
    )


class RunRecorder:
    """Writes one ``.rrd`` file (and streams to ``live``, if given). Close it (or use ``with``) so the file
    gets its footer. ``tie_log`` receives every tie too, for the report.

    Raises:
        RecordingExistsError: ``path`` exists.
    """

    def __init__(self, path: Path, recording_id: str, timeline: Timeline, *, tie_log: TieLog | None = None,
                 live: LiveView | None = None, look_at_mm: NDArray[np.float64] | None = None) -> None:
        self.path = Path(path)
        check_new_recording(self.path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._timeline = timeline
        self._tie_log = tie_log
        self._live = live
        self._rec = rr.RecordingStream("rebar_cell", recording_id=recording_id)
        sinks: list[rr.FileSink | rr.GrpcServerSink] = [rr.FileSink(str(self.path))]
        if live is not None:
            sinks.append(live.sink)
        self._rec.set_sinks(*sinks, default_blueprint=default_blueprint(timeline.name, look_at_mm))
        if live is not None:
            live.start_web_viewer()
        self._rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._capture: Capture | None = None
        self._capture_folder = ""
        self._T_flange_gun = np.eye(4)
        self._station: int | None = None
        self._trace: list[NDArray[np.float64]] = []
        self._last_tcp_mm: NDArray[np.float64] | None = None
        self._fired_at_s: dict[int, float] = {}
        self._stamp_s: float | None = None

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._rec.flush()
        self._rec.disconnect()
        if self._live is not None:
            self._live.close()

    def stamp(self, now_s: float) -> None:
        """Stamp what follows with this reading of the job's clock (taken when the runner logged it, for a
        recorder written to in the background) instead of reading the clock."""
        self._stamp_s = float(now_s)

    def _now(self) -> float:
        """Stamp what follows with the job's clock; returns its reading (s)."""
        now = float(self._timeline.now()) if self._stamp_s is None else self._stamp_s
        if self._timeline.kind == "duration":
            self._rec.set_time(self._timeline.name, duration=now)
        else:
            self._rec.set_time(self._timeline.name, timestamp=now)
        return now

    # -- what the job knows before the runner starts ---------------------------------------------------
    def calibration_frames(self, calibration: CellCalibration) -> None:
        """The tools on the flange and the camera, as the calibration has them (a part's calibration)."""
        self._now()
        self._T_flange_gun = np.asarray(calibration.T_flange_gun, dtype=float)
        for name, T in (("camera", calibration.T_flange_camera), ("gun_tcp", calibration.T_flange_gun),
                        ("probe", calibration.T_flange_probe)):
            self._rec.log(f"/world/flange/{name}", _transform(T), rr.TransformAxes3D(40.0))

    def site(self, mat_outline_mm: NDArray[np.float64], mat_top_z_mm: float, stations: Sequence[Station]) -> None:
        self._now()
        outline = np.asarray(mat_outline_mm, dtype=float).reshape(-1, 2)
        ring = np.vstack([outline, outline[:1]])
        self._rec.log("/world/mat/outline", rr.LineStrips3D([np.column_stack([ring, np.full(len(ring), mat_top_z_mm)])],
                                                            colors=[[200, 200, 200]], radii=1.5))
        for s in stations:
            corners = np.asarray(s.footprint_base_mm, dtype=float).reshape(-1, 2)
            loop = np.vstack([corners, corners[:1]])
            self._rec.log(f"/world/stations/station_{s.index}", rr.LineStrips3D(
                [np.column_stack([loop, np.full(len(loop), mat_top_z_mm)])], labels=[f"station {s.index}"],
                colors=[[110, 110, 160]], radii=1.0))

    def truth(self, tie_points_base_mm: NDArray[np.float64]) -> None:
        """The simulator's true tie points, for comparison (sim runs only)."""
        self._rec.log("/world/truth", rr.Points3D(tie_points_base_mm, colors=[120, 120, 120], radii=3.0),
                      static=True)

    # -- the runner's Recorder --------------------------------------------------------------------------
    def transition(self, text: str) -> None:
        self._now()
        self._rec.log(TRANSITIONS_ENTITY, rr.TextLog(text, level="INFO"))

    def event(self, text: str, level: str = "INFO") -> None:
        self._now()
        self._rec.log(EVENTS_ENTITY, rr.TextLog(text, level=level))

    def capture(self, station: int, capture: Capture, folder: Path, depth: bool = True) -> None:
        assert capture.T_base_camera is not None, "the runner records captures it has placed"
        self._now()
        self._capture, self._capture_folder = capture, Path(folder).name
        self._start_station(station)
        frame = encode_undistorted(capture)
        K = capture.intrinsics
        self._rec.log(CAPTURE_ENTITY, _transform(capture.T_base_camera))
        self._rec.log(IMAGE_ENTITY, rr.Pinhole(image_from_camera=K.K, width=K.width, height=K.height,
                                               image_plane_distance=150.0),
                      rr.EncodedImage(contents=frame.jpeg, media_type="image/jpeg"))
        if depth:
            self._rec.log(f"{IMAGE_ENTITY}/depth", rr.EncodedDepthImage(frame.depth_png, media_type="image/png",
                                                                         meter=1.0))
        else:
            self._rec.log(f"{IMAGE_ENTITY}/depth", rr.Clear(recursive=False))
        self._rec.log(f"{IMAGE_ENTITY}/crossings", rr.Clear(recursive=False))
        self._rec.log(f"{IMAGE_ENTITY}/tie_points", rr.Clear(recursive=False))
        self._rec.log(EVENTS_ENTITY, rr.TextLog(f"station {station}: captured {K.width}x{K.height} from camera "
                                                f"{capture.serial} into {self._capture_folder}", level="INFO"))

    def detections(self, record: DetectionRecord) -> None:
        capture = self._capture
        assert capture is not None and capture.T_base_camera is not None, "detections follow their capture"
        self._now()
        seen, K = record.seen, capture.intrinsics
        new = {n.detection_index: n for n in record.new}
        labels, colours = [], []
        for i in range(len(seen)):
            if i in new:
                n = new[i]
                outcome = None if n.skip_reason is None else skip_outcome(n.skip_reason)
                labels.append(f"#{n.crossing_id}" + ("" if outcome is None else f" {outcome.value}"))
                colours.append(_DETECTED if outcome is None else COLOURS[outcome])
            else:
                labels.append(f"{seen.confidence[i]:.2f}" + ("" if record.accepted[i] else " not taken"))
                colours.append(_DETECTED if record.accepted[i] else _REJECTED)
        tie_camera = apply(invert(capture.T_base_camera), seen.points_base_mm)
        uv = undistorted_pixels(seen.uv, K)
        rays = np.column_stack([(uv[:, 0] - K.cx) / K.fx, (uv[:, 1] - K.cy) / K.fy, np.ones(len(uv))])
        visual_camera = rays * tie_camera[:, 2:3]  # the visual crossing, on its ray, at the tie point's depth
        station = f"/world/detections/station_{record.station}"
        self._rec.log(f"{IMAGE_ENTITY}/crossings", rr.Points2D(uv, labels=[f"{s} crossing" for s in labels],
                                                               colors=colours, radii=5.0))
        self._rec.log(f"{IMAGE_ENTITY}/tie_points", rr.Points2D(project(tie_camera, K), labels=[
            f"{s} tie point" for s in labels], colors=colours, radii=3.0))
        self._rec.log(f"{station}/crossings", rr.Points3D(apply(capture.T_base_camera, visual_camera),
                                                          labels=[f"{s} crossing" for s in labels],
                                                          colors=colours, radii=4.0))
        self._rec.log(f"{station}/tie_points", rr.Points3D(seen.points_base_mm, labels=[f"{s} tie point"
                                                                                      for s in labels],
                                                           colors=colours, radii=3.0))
        for i, n in new.items():
            state, reason = ("planned", "") if n.skip_reason is None else ("skipped", n.skip_reason)
            outcome = None if n.skip_reason is None else skip_outcome(n.skip_reason)
            self._rec.log(f"{TIES_ENTITY}/{n.crossing_id}",
                          rr.Points3D([seen.points_base_mm[i]], labels=[labels[i]], colors=[colours[i]], radii=6.0),
                          rr.AnyValues(station=record.station, capture=self._capture_folder,
                                       confidence=float(seen.confidence[i]), crossing_u_px=float(seen.uv[i, 0]),
                                       crossing_v_px=float(seen.uv[i, 1]), detected_as=state,
                                       outcome=outcome.value if outcome else "planned", reason=reason))
            if outcome is not None:
                self._rec.log(EVENTS_ENTITY, rr.TextLog(f"crossing {n.crossing_id} (station {record.station}) "
                                                        f"{outcome.value}: {reason}", level="WARN"))

    def plan(self, station: int, points_base_mm: NDArray[np.float64]) -> None:
        self._now()
        if len(points_base_mm):
            self._rec.log(f"/world/plan/station_{station}", rr.LineStrips3D([points_base_mm], colors=[60, 140, 255]))

    def arm_path(self, waypoints: Sequence[Waypoint]) -> None:
        self._now()
        points = np.array([np.asarray(w.T_base_tcp, dtype=float)[:3, 3] for w in waypoints]).reshape(-1, 3)
        if self._last_tcp_mm is not None:
            points = np.vstack([self._last_tcp_mm[None, :], points])
        self._rec.log("/world/arm/commanded", rr.LineStrips3D([points], colors=[[255, 200, 60]], radii=1.0),
                      rr.AnyValues(purposes=[w.purpose for w in waypoints]))
        if len(points):
            self._last_tcp_mm = points[-1]

    def arm_pose(self, T_base_flange: NDArray[np.float64]) -> None:
        self._now()
        T = np.asarray(T_base_flange, dtype=float)
        self._rec.log("/world/flange", _transform(T))
        tcp = (T @ self._T_flange_gun)[:3, 3]
        self._last_tcp_mm = tcp
        self._trace_point(tcp)

    def gun_fired(self, crossing_id: int) -> None:
        self._fired_at_s[crossing_id] = self._now()
        self._rec.log(GUN_ENTITY, rr.TextLog(f"gun fired at crossing {crossing_id}", level="INFO"))

    def tie(self, record: TieRecord) -> None:
        now = self._now()
        self._start_station(record.station)
        landed = record.landed
        on_crossing = None if landed is None else landed.crossing_index is not None
        error = None if landed is None else landed.error_mm
        outcome = tie_outcome(record.result.ok, on_crossing, error)
        planned, fired = record.T_base_tcp_planned, record.T_base_tcp_fired
        offset = float(np.linalg.norm(fired[:3, 3] - planned[:3, 3]))
        reason = _tie_reason(outcome, record, error)
        label = f"#{record.crossing_id} {outcome.value}" + ("" if error is None else f" {error:.1f} mm")
        entity = f"{TIES_ENTITY}/{record.crossing_id}"
        fired_at = self._fired_at_s.pop(record.crossing_id, now)
        values: dict[str, Any] = {
            "outcome": outcome.value, "reason": reason, "gun_ok": record.result.ok,
            "gun_cycle_s": record.result.duration_s, "gun_fault": record.result.fault_code or "",
            "fired_at_s": fired_at, "answered_at_s": now, "planned_tcp_mm": planned[:3, 3].tolist(),
            "fired_tcp_mm": fired[:3, 3].tolist(), "fired_offset_mm": offset}
        if landed is not None:
            values.update(landed_mm=np.asarray(landed.landed_mm, dtype=float).tolist(), on_crossing=bool(on_crossing),
                          landing_error_mm=float("nan") if error is None else float(error))
        self._rec.log(entity, rr.Points3D([planned[:3, 3]], labels=[label], colors=[COLOURS[outcome]], radii=6.0),
                      rr.AnyValues(**values))
        self._rec.log(f"{entity}/planned", _transform(planned), rr.TransformAxes3D(20.0))
        self._rec.log(f"{entity}/fired", _transform(fired), rr.TransformAxes3D(12.0))
        if landed is not None:
            self._rec.log(f"{entity}/landed", rr.Points3D([landed.landed_mm], colors=[COLOURS[outcome]], radii=2.5),
                          rr.LineStrips3D([[planned[:3, 3], landed.landed_mm]], colors=[COLOURS[outcome]], radii=0.8))
            if error is not None:
                self._rec.log("/metrics/tie_error_mm", rr.Scalars(error))
        self._rec.log("/metrics/gun_cycle_s", rr.Scalars(record.result.duration_s))
        level = "INFO" if outcome in GOOD else ("ERROR" if not record.result.ok else "WARN")
        self._rec.log(GUN_ENTITY, rr.TextLog(f"gun answered at crossing {record.crossing_id}: "
                                             f"{'ok' if record.result.ok else 'FAILED'} in "
                                             f"{record.result.duration_s:.2f} s", level=level))
        self._rec.log(EVENTS_ENTITY, rr.TextLog(f"tie {record.crossing_id} (station {record.station}): "
                                                f"{outcome.value}; {reason}", level=level))
        self._trace_point(fired[:3, 3])
        if self._tie_log is not None:
            self._tie_log.append(record, now, self._timeline.name.removesuffix("_time"))

    def skipped(self, crossing_id: int, reason: str) -> None:
        self._now()
        outcome = skip_outcome(reason)
        self._rec.log(f"{TIES_ENTITY}/{crossing_id}", rr.Points3D.from_fields(
            labels=[f"#{crossing_id} {outcome.value}"], colors=[COLOURS[outcome]]),
            rr.AnyValues(outcome=outcome.value, reason=reason))
        self._rec.log(EVENTS_ENTITY, rr.TextLog(f"crossing {crossing_id} {outcome.value}: {reason}", level="WARN"))

    def base_placed(self, placement: int, T_mat_base: NDArray[np.float64], note: str) -> None:
        self._now()
        T = np.asarray(T_mat_base, dtype=float)
        self._rec.log(f"/world/bases/placement_{placement}", _transform(T), rr.TransformAxes3D(150.0))
        self._rec.log(f"/world/bases/placement_{placement}/marker", rr.Points3D(
            [[0.0, 0.0, 0.0]], labels=[f"base at placement {placement + 1}"], colors=[[230, 140, 40]], radii=25.0))
        self._rec.log(EVENTS_ENTITY, rr.TextLog(f"placement {placement + 1}: {note}", level="INFO"))

    # -- helpers ------------------------------------------------------------------------------------------
    def _start_station(self, station: int) -> None:
        if station != self._station:
            self._station, self._trace = station, []

    def _trace_point(self, tcp_mm: NDArray[np.float64]) -> None:
        """The TCP as read back from the arm (at each capture and each fire), one strip per station."""
        self._trace.append(np.asarray(tcp_mm, dtype=float))
        if self._station is not None and len(self._trace) > 1:
            self._rec.log(f"/world/arm/tcp_trace/station_{self._station}",
                          rr.LineStrips3D([np.array(self._trace)], colors=[[255, 255, 255]], radii=0.8))


def _transform(T: NDArray[np.float64]) -> rr.Transform3D:
    T = np.asarray(T, dtype=float)
    return rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])


def _tie_reason(outcome: Outcome, record: TieRecord, error_mm: float | None) -> str:
    gun = f"gun ok in {record.result.duration_s:.2f} s" if record.result.ok else (
        f"the gun reported a failure ({record.result.fault_code or 'no code'})")
    if outcome is Outcome.OFF_CROSSING:
        where = "" if error_mm is None else f", {error_mm:.1f} mm from the nearest tie point"
        return f"the wire caught no crossing{where}; {gun}"
    if outcome is Outcome.TIED_OFF:
        return f"the wire landed {error_mm:.1f} mm from the tie point; {gun}"
    if error_mm is not None:
        return f"the wire landed {error_mm:.2f} mm from the tie point; {gun}"
    return gun
