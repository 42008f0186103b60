"""The run's rerun recording, for the engineer who later asks why a tie missed.

Everything lives under ``/world`` in the arm's base frame, in millimetres: each capture (image, depth,
pinhole, the camera pose the cell believed), the detections with their confidence, the planned order,
the arm's poses, and each tie's result. State transitions go to a text log. Two timelines: ``step``
(one tick per runner event) and ``sim_time`` (the arm's clock).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from vision.capture import Capture

TRANSITIONS_ENTITY = "/log/transitions"
TIES_ENTITY = "/world/ties"


def default_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="Cell (base frame, mm)"),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/world/camera/image", name="Camera"),
                rrb.TextLogView(origin="/log", name="Transitions and events"),
                rrb.TimeSeriesView(origin="/metrics", name="Tie error (mm)"),
            ),
        ),
        collapse_panels=True,
    )


class RunRecorder:
    """Writes one ``.rrd`` file. Call ``close`` (or use ``with``) so the file gets its footer."""

    def __init__(self, path: Path, recording_id: str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rec = rr.RecordingStream("rebar_cell", recording_id=recording_id)
        self._rec.save(str(self.path), default_blueprint=default_blueprint())
        self._step = 0
        self._rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._rec.flush()
        self._rec.disconnect()

    def tick(self, sim_time_s: float) -> None:
        self._step += 1
        self._rec.set_time("step", sequence=self._step)
        self._rec.set_time("sim_time", duration=float(sim_time_s))

    def transition(self, text: str) -> None:
        self._rec.log(TRANSITIONS_ENTITY, rr.TextLog(text, level="INFO"))

    def event(self, text: str, level: str = "INFO") -> None:
        self._rec.log("/log/events", rr.TextLog(text, level=level))

    def truth(self, tie_points_base_mm: NDArray[np.float64]) -> None:
        """The simulator's true tie points, for comparison (sim runs only)."""
        self._rec.log("/world/truth", rr.Points3D(tie_points_base_mm, colors=[120, 120, 120], radii=3.0),
                      static=True)

    def capture(self, station: int, capture: Capture, T_base_camera: NDArray[np.float64]) -> None:
        self._rec.log("/world/camera", rr.Transform3D(translation=T_base_camera[:3, 3], mat3x3=T_base_camera[:3, :3]))
        self._rec.log("/world/camera/image", rr.Pinhole(image_from_camera=capture.intrinsics.K,
                                                        width=capture.intrinsics.width,
                                                        height=capture.intrinsics.height))
        self._rec.log("/world/camera/image", rr.Image(capture.rgb, color_model="BGR"))
        self._rec.log("/world/camera/image/depth", rr.DepthImage(capture.depth, meter=1000.0))
        self.event(f"station {station}: captured {capture.intrinsics.width}x{capture.intrinsics.height}"
                   f" from camera {capture.serial}")

    def detections(self, station: int, uv: NDArray[np.float64], confidence: Sequence[float],
                   points_base_mm: NDArray[np.float64], accepted: Sequence[bool]) -> None:
        labels = [f"{c:.2f}" for c in confidence]
        colors = [[40, 220, 40] if a else [230, 160, 20] for a in accepted]
        self._rec.log("/world/camera/image/detections", rr.Points2D(uv, labels=labels, colors=colors, radii=4.0))
        self._rec.log(f"/world/detections/station_{station}", rr.Points3D(points_base_mm, labels=labels,
                                                                          colors=colors, radii=4.0))

    def plan(self, station: int, points_base_mm: NDArray[np.float64]) -> None:
        if len(points_base_mm):
            self._rec.log(f"/world/plan/station_{station}", rr.LineStrips3D([points_base_mm], colors=[60, 140, 255]))

    def arm_pose(self, T_base_flange: NDArray[np.float64]) -> None:
        self._rec.log("/world/flange", rr.Transform3D(translation=T_base_flange[:3, 3], mat3x3=T_base_flange[:3, :3]))

    def tie(self, crossing_id: int, target_mm: NDArray[np.float64], ok: bool, error_mm: float | None) -> None:
        color = [40, 220, 40] if ok and (error_mm is None or error_mm <= 2.0) else [230, 40, 40]
        self._rec.log(f"{TIES_ENTITY}/{crossing_id}", rr.Points3D([target_mm], colors=[color], radii=5.0))
        if error_mm is not None:
            self._rec.log("/metrics/tie_error_mm", rr.Scalars(error_mm))
        detail = f" error {error_mm:.2f} mm" if error_mm is not None else ""
        self.event(f"tie {crossing_id} at {np.round(target_mm, 1).tolist()}: {'ok' if ok else 'FAILED'}{detail}",
                   level="INFO" if ok else "WARN")
