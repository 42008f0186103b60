"""Frame→Capture conversion with depthai's own host-side types: ImgFrame, a host-run Sync, calibration."""

from __future__ import annotations

import os

os.environ.setdefault("DEPTHAI_LEVEL", "error")

import time
from collections.abc import Iterator
from datetime import timedelta

import depthai as dai
import numpy as np
import pytest

from drivers.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError
from drivers.oak_frames import (
    capture_from_frames,
    capture_from_group,
    intrinsics_from_calibration,
    intrinsics_from_frame,
    next_group,
    opencv_distortion,
)
from vision.capture import CameraIntrinsics, CaptureError, read_capture, write_capture

W, H = 64, 48
SERIAL = "18443010D1E0F21200"
INTRINSICS = CameraIntrinsics(W, H, 50.0, 50.5, 32.0, 24.0)


def images(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    bgr = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(0, 6000, (H, W)).astype(np.uint16)
    depth[:5, :5] = 0  # no return
    return bgr, depth


def colour_frame(bgr: np.ndarray, stamp_s: float = 0.0) -> dai.ImgFrame:
    frame = dai.ImgFrame()
    frame.setCvFrame(bgr, dai.ImgFrame.Type.BGR888i)
    frame.setTimestamp(timedelta(seconds=stamp_s))
    return frame


def depth_frame(depth: np.ndarray, stamp_s: float = 0.0) -> dai.ImgFrame:
    frame = dai.ImgFrame()
    frame.setFrame(depth)
    frame.setType(dai.ImgFrame.Type.RAW16)
    frame.setWidth(depth.shape[1])
    frame.setHeight(depth.shape[0])
    frame.setTimestamp(timedelta(seconds=stamp_s))
    return frame


def test_capture_from_frames_keeps_pixels_intrinsics_and_serial() -> None:
    bgr, depth = images()
    stamp = time.monotonic() - 0.5
    capture = capture_from_frames(colour_frame(bgr, stamp), depth_frame(depth, stamp), INTRINSICS, SERIAL)
    np.testing.assert_array_equal(capture.rgb, bgr)
    np.testing.assert_array_equal(capture.depth, depth)
    assert capture.depth.dtype == np.uint16 and capture.rgb.dtype == np.uint8
    assert capture.serial == SERIAL and capture.intrinsics == INTRINSICS
    assert capture.timestamp_s == pytest.approx(time.time() - 0.5, abs=0.05)


def test_capture_survives_a_write_read_round_trip(tmp_path: os.PathLike[str]) -> None:
    bgr, depth = images(1)
    capture = capture_from_frames(colour_frame(bgr), depth_frame(depth), INTRINSICS, SERIAL, timestamp_s=12.5)
    back = read_capture(write_capture(os.path.join(tmp_path, "0000"), capture))
    np.testing.assert_array_equal(back.depth, depth)
    np.testing.assert_array_equal(back.rgb, bgr)
    assert back.serial == SERIAL and back.timestamp_s == 12.5


def test_capture_owns_its_pixels() -> None:
    bgr, depth = images()
    frame = depth_frame(depth)
    capture = capture_from_frames(colour_frame(bgr), frame, INTRINSICS, SERIAL)
    frame.setFrame(np.zeros_like(depth))
    np.testing.assert_array_equal(capture.depth, depth)


def test_depth_must_be_raw16() -> None:
    bgr, _ = images()
    with pytest.raises(CaptureError, match="RAW16"):
        capture_from_frames(colour_frame(bgr), colour_frame(bgr), INTRINSICS, SERIAL)


def test_unaligned_sizes_are_rejected() -> None:
    bgr, depth = images()
    with pytest.raises(CaptureError, match="registered"):
        capture_from_frames(colour_frame(bgr), depth_frame(depth[:, :32].copy()), INTRINSICS, SERIAL)


def test_intrinsics_for_another_size_are_rejected() -> None:
    bgr, depth = images()
    wrong = CameraIntrinsics(1280, 720, 800.0, 800.0, 640.0, 360.0)
    with pytest.raises(CaptureError, match="camera.json says 1280x720"):
        capture_from_frames(colour_frame(bgr), depth_frame(depth), wrong, SERIAL)


@pytest.fixture
def host_sync() -> Iterator[tuple[dai.InputQueue, dai.InputQueue, dai.MessageQueue]]:
    with dai.Pipeline(False) as pipeline:
        sync = pipeline.create(dai.node.Sync)
        sync.setRunOnHost(True)
        sync.setSyncThreshold(timedelta(milliseconds=20))
        rgb_in = sync.inputs["rgb"].createInputQueue()
        depth_in = sync.inputs["depth"].createInputQueue()
        out = sync.out.createOutputQueue()
        pipeline.start()
        yield rgb_in, depth_in, out
        pipeline.stop()
        pipeline.wait()


def test_capture_from_a_real_message_group(host_sync: tuple[dai.InputQueue, dai.InputQueue, dai.MessageQueue]) -> None:
    rgb_in, depth_in, out = host_sync
    bgr, depth = images(2)
    stamp = time.monotonic()
    rgb_in.send(colour_frame(bgr, stamp))
    depth_in.send(depth_frame(depth, stamp + 0.005))
    group = next_group(out, timeout_s=2.0)
    assert isinstance(group, dai.MessageGroup)
    capture = capture_from_group(group, INTRINSICS, SERIAL)
    np.testing.assert_array_equal(capture.rgb, bgr)
    np.testing.assert_array_equal(capture.depth, depth)
    with pytest.raises(CaptureError, match="lacks the 'colour' stream"):
        capture_from_group(group, INTRINSICS, SERIAL, rgb_name="colour")


def test_next_group_drops_frames_older_than_the_request(
    host_sync: tuple[dai.InputQueue, dai.InputQueue, dai.MessageQueue],
) -> None:
    rgb_in, depth_in, out = host_sync
    (old_bgr, old_depth), (new_bgr, new_depth) = images(3), images(4)
    asked_at = time.monotonic()
    for (bgr, depth), stamp in (((old_bgr, old_depth), asked_at - 1.0), ((new_bgr, new_depth), asked_at + 0.01)):
        rgb_in.send(colour_frame(bgr, stamp))
        depth_in.send(depth_frame(depth, stamp))
    group = next_group(out, timeout_s=2.0, not_before_s=asked_at)
    np.testing.assert_array_equal(capture_from_group(group, INTRINSICS, SERIAL).rgb, new_bgr)


def test_no_group_in_time_is_a_device_timeout(
    host_sync: tuple[dai.InputQueue, dai.InputQueue, dai.MessageQueue],
) -> None:
    _, _, out = host_sync
    started = time.monotonic()
    with pytest.raises(DeviceTimeoutError, match="no synced"):
        next_group(out, timeout_s=0.1)
    assert time.monotonic() - started < 1.0


def test_a_closed_queue_is_a_device_error_not_a_depthai_exception() -> None:
    # depthai closes its output queues when the device drops (a USB unplug, a PoE link loss) and then
    # raises MessageQueue.QueueException, which is no RuntimeError: the cell would not see a device fault.
    queue = dai.MessageQueue("sync", 4, False)
    queue.close()
    with pytest.raises(DeviceNotConnectedError, match="frame queue .sync.: MessageQueue was closed") as info:
        next_group(queue, timeout_s=0.5)
    assert isinstance(info.value, DeviceError) and isinstance(info.value.__cause__, dai.MessageQueue.QueueException)


def calibration() -> dai.CalibrationHandler:
    calib = dai.CalibrationHandler()
    socket = dai.CameraBoardSocket.CAM_B
    K = [[800.0, 0.0, 640.0], [0.0, 801.0, 400.0], [0.0, 0.0, 1.0]]
    calib.setCameraIntrinsics(socket, K, dai.Size2f(1280, 800))
    calib.setDistortionCoefficients(socket, [0.1, -0.2, 0.001, 0.002, 0.05, 0.01, 0.02, 0.03] + [0.0] * 6)
    return calib


def test_intrinsics_from_calibration_scale_to_the_output_size() -> None:
    intr = intrinsics_from_calibration(calibration(), dai.CameraBoardSocket.CAM_B, (1280, 720), undistorted=False)
    assert (intr.width, intr.height) == (1280, 720)
    assert (intr.fx, intr.fy, intr.cx) == pytest.approx((800.0, 801.0, 640.0))
    assert intr.cy == pytest.approx(360.0)  # 1280x800 cropped to 16:9, 40 rows off each edge
    assert intr.distortion == pytest.approx((0.1, -0.2, 0.001, 0.002, 0.05, 0.01, 0.02, 0.03), abs=1e-7)


def test_undistorted_output_has_zero_distortion() -> None:
    intr = intrinsics_from_calibration(calibration(), dai.CameraBoardSocket.CAM_B, (1280, 720), undistorted=True)
    assert intr.distortion == ()
    assert not intr.dist_coeffs.any()


def test_opencv_distortion_order_and_trimming() -> None:
    perspective = dai.CameraModel.Perspective
    fourteen = [0.1, -0.2, 0.001, 0.002, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.003]
    assert opencv_distortion(fourteen, perspective) == pytest.approx(fourteen)
    assert len(opencv_distortion([0.1, -0.2, 0.001, 0.002, 0.05] + [0.0] * 9, perspective)) == 5
    assert len(opencv_distortion([0.1, 0.0, 0.0, 0.0] + [0.0] * 10, perspective)) == 4
    assert len(opencv_distortion([0.0] * 5 + [0.01] + [0.0] * 8, perspective)) == 8
    with pytest.raises(CaptureError, match="Fisheye"):
        opencv_distortion([0.1, 0.2, 0.3, 0.4], dai.CameraModel.Fisheye)


def test_frame_intrinsics_follow_the_device_crop_where_calibration_guesses_wrong() -> None:
    K = [[800.0, 0.0, 640.0], [0.0, 801.0, 400.0], [0.0, 0.0, 1.0]]
    coefficients = [0.1, -0.2, 0.001, 0.002, 0.05] + [0.0] * 9
    transformation = dai.ImgTransformation(1280, 800, K, dai.CameraModel.Perspective, coefficients)
    transformation.addScale(0.6, 0.6)  # 1280x800 -> 768x480, then crop the middle 640 columns
    transformation.addCrop(64, 0, 640, 480)
    frame = colour_frame(np.zeros((480, 640, 3), np.uint8))
    frame.setTransformation(transformation)
    intr = intrinsics_from_frame(frame, undistorted=False)
    assert intr is not None
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == pytest.approx((480.0, 480.6, 320.0, 240.0), rel=1e-5)
    assert intr.distortion == pytest.approx((0.1, -0.2, 0.001, 0.002, 0.05), abs=1e-7)
    assert intrinsics_from_frame(frame, undistorted=True).distortion == ()  # type: ignore[union-attr]
    guessed = intrinsics_from_calibration(calibration(), dai.CameraBoardSocket.CAM_B, (640, 480),
                                          undistorted=True)
    assert guessed.fx == pytest.approx(400.0)  # depthai's resize guess: 20 % off for this crop


def test_frame_without_transformation_has_no_intrinsics() -> None:
    assert intrinsics_from_frame(colour_frame(images()[0]), undistorted=True) is None
