"""The run's recording, read back with rerun's RrdReader: values, not only entities.

A synthetic station: a distorted camera looking straight down at a flat mat 700 mm below, one crossing
whose tie point lies on the ray of its visual crossing, a tie whose wire (the "sim" says) caught nothing
9.8 mm away, on a clock the test sets.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.calibration_file import calibration_from_known
from calibration.transforms import apply, invert, make_transform
from cell.acceptance import SeenCrossings
from cell.devices import JobClock
from cell.evaluation import TieEvaluation
from cell.outcomes import COLOURS, Outcome
from cell.recording import RecordingExistsError, RunRecorder, timeline_for
from cell.run_sidecars import TieLog, read_tie_log
from cell.runner_ports import DetectionRecord, NewCrossing, TieRecord
from drivers.ports import TieResult
from motion.poses import tool_down_pose
from motion.waypoint import Waypoint
from tests.rrd_reading import entities, latest, one, rows, seconds
from vision.camera_model import distort_normalised
from vision.capture import CameraIntrinsics, Capture

INTRINSICS = CameraIntrinsics(640, 480, 500.0, 502.0, 318.0, 243.0, distortion=(-0.12, 0.03, 0.001, -0.0005, 0.0))
T_BASE_CAMERA = tool_down_pose([100.0, 50.0, 700.0])
TIE_POINT = np.array([430.0, -150.0, 0.0])  # near a corner of the image, where the lens bends most
OBSTRUCTED_POINT = np.array([20.0, 120.0, 0.0])


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _capture() -> Capture:
    rng = np.random.default_rng(3)
    rgb = cv2.GaussianBlur(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8), (9, 9), 3)
    depth = np.full((480, 640), 700, dtype=np.uint16)
    depth[:40, :40] = 0
    return Capture(rgb, depth, INTRINSICS, serial="CAM-1", timestamp_s=1.0, T_base_camera=T_BASE_CAMERA,
                   T_base_flange=T_BASE_CAMERA)


def _distorted_uv(point_base: np.ndarray) -> np.ndarray:
    p = apply(invert(T_BASE_CAMERA), point_base[None, :])
    return distort_normalised(p[:, :2] / p[:, 2:3], INTRINSICS)[0]


@pytest.fixture()
def recorded(tmp_path: Path) -> tuple[Path, Clock, Path]:
    clock = Clock()
    calibration = calibration_from_known("CAM-1", INTRINSICS, np.eye(4), make_transform(np.eye(3), [0, 30, 210]),
                                         make_transform(np.eye(3), [0, 0, 260]))
    path = tmp_path / "run.rrd"
    with RunRecorder(path, "job-123", timeline_for(JobClock("sim", clock)), tie_log=TieLog(tmp_path)) as recorder:
        recorder.calibration_frames(calibration)
        clock.now = 10.0
        recorder.capture(0, _capture(), tmp_path / "captures" / "station_00_0")
        uv = np.array([_distorted_uv(TIE_POINT), _distorted_uv(OBSTRUCTED_POINT)])
        seen = SeenCrossings(uv, np.array([TIE_POINT, OBSTRUCTED_POINT]), np.array([0.93, 0.81]), np.zeros(2),
                             (640, 480))
        clock.now = 10.5
        recorder.detections(DetectionRecord(0, seen, np.array([True, True]), (
            NewCrossing(0, 17, None), NewCrossing(1, 18, "obstructed: something stands 40 mm above"))))
        T_tie = tool_down_pose(TIE_POINT)
        recorder.arm_path([Waypoint(tool_down_pose(TIE_POINT + [0, 0, 80]), 250, 1200, purpose="approach"),
                           Waypoint(T_tie, 50, 500, purpose="descend")])
        clock.now = 12.0
        recorder.gun_fired(17)
        clock.now = 12.8
        fired = tool_down_pose(TIE_POINT + [0.3, 0.0, 0.0])
        recorder.tie(TieRecord(17, 0, T_tie, fired, TieResult(True, 0.8),
                               TieEvaluation(TIE_POINT + [9.8, 0.0, 0.0], None, 9.8)))
    return path, clock, tmp_path


def test_every_tie_is_one_entity_with_its_detection_gun_and_landing(recorded: tuple[Path, Clock, Path]) -> None:
    path, _, _ = recorded
    tie = latest(path, "/world/ties/17")
    assert one(tie["station"]) == 0 and one(tie["capture"]) == "station_00_0"
    assert one(tie["confidence"]) == pytest.approx(0.93)
    assert one(tie["outcome"]) == Outcome.OFF_CROSSING.value
    assert "caught no crossing" in one(tie["reason"])
    assert one(tie["landing_error_mm"]) == pytest.approx(9.8)
    assert one(tie["on_crossing"]) is False
    assert one(tie["gun_ok"]) is True and one(tie["gun_cycle_s"]) == pytest.approx(0.8)
    assert np.allclose(tie["planned_tcp_mm"], TIE_POINT)
    assert np.allclose(tie["fired_tcp_mm"], TIE_POINT + [0.3, 0, 0])
    assert one(tie["fired_offset_mm"]) == pytest.approx(0.3)
    r, g, b = COLOURS[Outcome.OFF_CROSSING]
    assert one(tie["Points3D:colors"]) == (r << 24) | (g << 16) | (b << 8) | 255
    assert "off-crossing" in one(tie["Points3D:labels"])
    assert np.allclose(one(latest(path, "/world/ties/17/landed")["Points3D:positions"]), TIE_POINT + [9.8, 0, 0])


def test_an_obstructed_crossing_is_shown_red_with_its_reason(recorded: tuple[Path, Clock, Path]) -> None:
    path, _, _ = recorded
    crossing = latest(path, "/world/ties/18")
    assert one(crossing["outcome"]) == Outcome.OBSTRUCTED.value
    assert one(crossing["reason"]).startswith("obstructed: something stands 40 mm")
    r, g, b = COLOURS[Outcome.OBSTRUCTED]
    assert one(crossing["Points3D:colors"]) == (r << 24) | (g << 16) | (b << 8) | 255


def test_entries_are_stamped_with_the_job_clock(recorded: tuple[Path, Clock, Path]) -> None:
    path, _, _ = recorded
    gun = rows(path, "/log/gun")
    assert [seconds(r["sim_time"]) for r in gun] == pytest.approx([12.0, 12.8])
    assert "fired at crossing 17" in one(gun[0]["TextLog:text"])
    assert seconds(latest(path, "/world/capture/image")["sim_time"]) == pytest.approx(10.0)
    tie = latest(path, "/world/ties/17")
    assert one(tie["fired_at_s"]) == pytest.approx(12.0) and one(tie["answered_at_s"]) == pytest.approx(12.8)


def test_depth_is_in_world_units_and_the_pinhole_has_the_calibrated_K(recorded: tuple[Path, Clock, Path]) -> None:
    path, _, _ = recorded
    depth = latest(path, "/world/capture/image/depth")
    assert one(depth["EncodedDepthImage:meter"]) == 1.0
    assert one(depth["EncodedDepthImage:media_type"]) == "image/png"
    decoded = cv2.imdecode(np.frombuffer(bytes(one(depth["EncodedDepthImage:blob"])), np.uint8), cv2.IMREAD_UNCHANGED)
    assert decoded.dtype == np.uint16 and decoded.shape == (480, 640)
    assert np.median(decoded[decoded > 0]) == 700  # mm, unscaled
    image = latest(path, "/world/capture/image")
    K = np.asarray(one(image["Pinhole:image_from_camera"])).reshape(3, 3).T  # rerun stores column-major
    assert np.allclose(K, INTRINSICS.K)
    assert one(image["EncodedImage:media_type"]) == "image/jpeg"
    assert np.allclose(one(latest(path, "/world/capture")["Transform3D:translation"]), T_BASE_CAMERA[:3, 3])


def test_visual_crossing_and_tie_point_coincide_in_2d_and_3d(recorded: tuple[Path, Clock, Path]) -> None:
    """The tie point here lies on its crossing's ray: the undistorted 2D mark must sit where rerun's
    pinhole projects the 3D tie point, and the 3D visual crossing on the tie point."""
    path, _, _ = recorded
    marks = np.asarray(latest(path, "/world/capture/image/crossings")["Points2D:positions"])
    ties_2d = np.asarray(latest(path, "/world/capture/image/tie_points")["Points2D:positions"])
    p = apply(invert(T_BASE_CAMERA), TIE_POINT[None, :])[0]
    expected = INTRINSICS.K @ (p / p[2])
    assert np.allclose(marks[0], expected[:2], atol=0.05) and np.allclose(ties_2d[0], expected[:2], atol=0.05)
    assert not np.allclose(marks[0], _distorted_uv(TIE_POINT), atol=1.0)  # the distortion was really taken out
    visual_3d = np.asarray(latest(path, "/world/detections/station_0/crossings")["Points3D:positions"])
    assert np.allclose(visual_3d[0], TIE_POINT, atol=0.05)
    assert latest(path, "/world/capture/image/crossings")["Points2D:labels"][0] == "#17 crossing"
    assert latest(path, "/world/capture/image/tie_points")["Points2D:labels"][0] == "#17 tie point"


def test_calibration_frames_hang_under_the_flange(recorded: tuple[Path, Clock, Path]) -> None:
    path, _, _ = recorded
    assert {"/world/flange/camera", "/world/flange/gun_tcp", "/world/flange/probe"} <= entities(path)
    assert np.allclose(one(latest(path, "/world/flange/gun_tcp")["Transform3D:translation"]), [0, 0, 260])
    assert np.allclose(one(latest(path, "/world/flange/probe")["Transform3D:translation"]), [0, 30, 210])
    commanded = latest(path, "/world/arm/commanded")
    assert np.allclose(np.asarray(one(commanded["LineStrips3D:strips"]))[-1], TIE_POINT)


def test_the_tie_log_keeps_the_sim_landing(recorded: tuple[Path, Clock, Path]) -> None:
    _, _, folder = recorded
    (tie,) = read_tie_log(folder)
    assert tie.crossing_id == 17 and tie.time_s == pytest.approx(12.8) and tie.clock == "sim"
    assert tie.on_crossing is False and tie.error_mm == pytest.approx(9.8)


def test_a_recording_is_never_overwritten(recorded: tuple[Path, Clock, Path]) -> None:
    path, clock, _ = recorded
    before = path.read_bytes()
    with pytest.raises(RecordingExistsError):
        RunRecorder(path, "job-123", timeline_for(JobClock("sim", clock)))
    assert path.read_bytes() == before


def test_a_real_cell_is_stamped_in_utc(tmp_path: Path) -> None:
    path = tmp_path / "wall.rrd"
    with RunRecorder(path, "job-9", timeline_for(JobClock("wall", lambda: 3.0))) as recorder:
        recorder.event("hello")
    import time

    stamped = seconds(one(rows(path, "/log/events"))["wall_time"])
    assert abs(stamped - time.time()) < 3600  # a UTC time, not the part-relative 3 s
