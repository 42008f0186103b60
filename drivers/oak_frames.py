"""Turning depthai v3 messages into the cell's ``Capture``: images, intrinsics, serial, timestamp.

Kept apart from the device code in drivers/oak_camera.py so it can be tested with depthai's own
host-side types (hand-built ``ImgFrame``s, a host-run ``Sync`` giving real ``MessageGroup``s, a
host-built ``CalibrationHandler``) without a camera.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from datetime import timedelta

import depthai as dai
import numpy as np

from drivers.errors import DeviceNotConnectedError, DeviceTimeoutError
from vision.capture import CameraIntrinsics, Capture, CaptureError

RGB_STREAM = "rgb"
DEPTH_STREAM = "depth"
_OPENCV_LENGTHS = (4, 5, 8, 12, 14)


def opencv_distortion(coefficients: Sequence[float], model: dai.CameraModel) -> tuple[float, ...]:
    """depthai's distortion coefficients in OpenCV order, trimmed of trailing zeros.

    For the Perspective model depthai already uses OpenCV's 14-term order
    (k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, τx, τy), so this only drops trailing zeros down to
    the shortest length OpenCV accepts (4, 5, 8, 12 or 14) and converts float32 noise to float.

    Raises:
        CaptureError: the lens model is not a pinhole one OpenCV's standard functions take (Fisheye
            and others); request undistorted output instead.
    """
    if model != dai.CameraModel.Perspective:
        raise CaptureError(
            f"camera lens model {model.name} is not the pinhole (Perspective) model OpenCV's standard "
            "functions take; request undistorted output from the camera instead")
    values = [float(c) for c in coefficients]
    if len(values) > 14:
        raise CaptureError(f"expected at most 14 distortion coefficients, got {len(values)}")
    values += [0.0] * (14 - len(values))
    last = max((i + 1 for i, v in enumerate(values) if v != 0.0), default=0)
    length = next(n for n in _OPENCV_LENGTHS if n >= last)
    return tuple(values[:length])


def intrinsics_from_calibration(
    calibration: dai.CalibrationHandler,
    socket: dai.CameraBoardSocket,
    size: tuple[int, int],
    *,
    undistorted: bool,
) -> CameraIntrinsics:
    """The factory intrinsics of ``socket`` scaled to ``size`` = (width, height) pixels.

    With ``undistorted`` (the camera's output was undistorted on the device) the distortion is empty,
    i.e. zeros: applying the lens model a second time would bend straight bars.

    Raises:
        CaptureError: the calibration holds nonsense for this socket, or an unsupported lens model.
    """
    width, height = size
    K = np.asarray(calibration.getCameraIntrinsics(socket, width, height), dtype=float)
    distortion: tuple[float, ...] = ()
    if not undistorted:
        distortion = opencv_distortion(calibration.getDistortionCoefficients(socket),
                                       calibration.getDistortionModel(socket))
    return CameraIntrinsics(width=width, height=height, fx=float(K[0, 0]), fy=float(K[1, 1]),
                            cx=float(K[0, 2]), cy=float(K[1, 2]), distortion=distortion)


def intrinsics_from_frame(frame: dai.ImgFrame, *, undistorted: bool) -> CameraIntrinsics | None:
    """The intrinsics depthai attached to this very frame (its ``ImgTransformation``), or None if none.

    This is the better source: it follows every crop and scale the device applied, whereas
    ``getCameraIntrinsics(socket, w, h)`` guesses the resize. Checked on depthai 3.12 with a 1280x800
    calibration: for 640x480 it answers fx = 400 (fit the width, pad the height), while the Camera
    node's default CROP resize gives fx = 480. For 1280x720 the two agree.

    ``undistorted`` as in ``intrinsics_from_calibration``: the transformation keeps reporting the
    source sensor's coefficients even when the output was undistorted.

    Raises:
        CaptureError: the transformation's size differs from the frame's, or an unsupported lens model.
    """
    transformation = frame.getTransformation()
    if not transformation.isValid():
        return None
    width, height = transformation.getSize()
    if (width, height) != (frame.getWidth(), frame.getHeight()):
        raise CaptureError(f"frame is {frame.getWidth()}x{frame.getHeight()} but its transformation says "
                           f"{width}x{height}")
    K = np.asarray(transformation.getIntrinsicMatrix(), dtype=float)
    distortion: tuple[float, ...] = ()
    if not undistorted:
        distortion = opencv_distortion(transformation.getDistortionCoefficients(),
                                       transformation.getDistortionModel())
    return CameraIntrinsics(width=width, height=height, fx=float(K[0, 0]), fy=float(K[1, 1]),
                            cx=float(K[0, 2]), cy=float(K[1, 2]), distortion=distortion)


def frame_time_to_unix(frame: dai.ImgFrame) -> float:
    """The frame's timestamp as Unix time in seconds; now if the frame carries none.

    depthai stamps device frames on the host's steady clock (CLOCK_MONOTONIC on Linux, the clock of
    ``time.monotonic``), so the age of the frame is ``monotonic() - stamp``.
    """
    stamp = frame.getTimestamp().total_seconds()
    now_unix, now_mono = time.time(), time.monotonic()
    if stamp <= 0.0:
        return now_unix
    return now_unix - (now_mono - stamp)


def capture_from_frames(
    rgb_frame: dai.ImgFrame,
    depth_frame: dai.ImgFrame,
    intrinsics: CameraIntrinsics,
    serial: str,
    *,
    timestamp_s: float | None = None,
) -> Capture:
    """Build a ``Capture`` from a colour frame and the depth frame aligned to it.

    ``rgb_frame`` may be any colour type depthai can turn into BGR (BGR888i is what OakCamera asks
    for); ``depth_frame`` must be RAW16 millimetres, aligned to the colour frame (same size).
    ``intrinsics`` describe the colour image. ``timestamp_s`` defaults to the colour frame's time as
    Unix seconds. The capture owns copies of the pixels, not views into depthai's buffers.

    Raises:
        CaptureError: wrong frame types, unequal sizes, intrinsics for another size, or no valid depth.
    """
    if depth_frame.getType() != dai.ImgFrame.Type.RAW16:
        raise CaptureError(f"depth frame must be RAW16 (uint16 millimetres), got {depth_frame.getType().name}")
    try:
        bgr = np.array(rgb_frame.getCvFrame(), dtype=np.uint8, copy=True)
    except RuntimeError as exc:
        raise CaptureError(f"colour frame of type {rgb_frame.getType().name} cannot be read: {exc}") from exc
    if bgr.ndim != 3 or bgr.shape[2] != 3:
        raise CaptureError(f"colour frame must have 3 channels, got {rgb_frame.getType().name} "
                           f"of shape {bgr.shape}")
    depth = np.array(depth_frame.getFrame(), copy=True)
    if depth.dtype != np.uint16:
        depth = depth.view(np.uint16) if depth.dtype.itemsize == 2 else depth.astype(np.uint16)
    depth = depth.reshape(depth_frame.getHeight(), depth_frame.getWidth())
    return Capture(
        rgb=bgr,
        depth=depth,
        intrinsics=intrinsics,
        serial=serial,
        timestamp_s=frame_time_to_unix(rgb_frame) if timestamp_s is None else timestamp_s,
    )


def capture_from_group(
    group: dai.MessageGroup,
    intrinsics: CameraIntrinsics,
    serial: str,
    *,
    rgb_name: str = RGB_STREAM,
    depth_name: str = DEPTH_STREAM,
) -> Capture:
    """Build a ``Capture`` from a ``Sync`` node's ``MessageGroup`` holding ``rgb_name`` and ``depth_name``.

    Raises:
        CaptureError: a stream is missing from the group or is not an ImgFrame, or as capture_from_frames.
    """
    rgb, depth = group_frames(group, rgb_name=rgb_name, depth_name=depth_name)
    return capture_from_frames(rgb, depth, intrinsics, serial)


def group_frames(
    group: dai.MessageGroup, *, rgb_name: str = RGB_STREAM, depth_name: str = DEPTH_STREAM
) -> tuple[dai.ImgFrame, dai.ImgFrame]:
    """The colour and depth ``ImgFrame``s of a synced group.

    Raises:
        CaptureError: a stream is missing or is not an ImgFrame.
    """
    names = list(group.getMessageNames())
    frames = []
    for name in (rgb_name, depth_name):
        if name not in names:
            raise CaptureError(f"synced group lacks the {name!r} stream (has {names})")
        message = group[name]
        if not isinstance(message, dai.ImgFrame):
            raise CaptureError(f"synced {name!r} is a {type(message).__name__}, not an ImgFrame")
        frames.append(message)
    return frames[0], frames[1]


def next_group(
    queue: dai.MessageQueue,
    *,
    timeout_s: float,
    not_before_s: float | None = None,
    device: str = "camera",
) -> dai.MessageGroup:
    """The next ``MessageGroup`` from ``queue`` whose colour frame was taken at or after ``not_before_s``.

    ``not_before_s`` is on the ``time.monotonic`` clock (depthai's host-synced stamps); older groups
    (taken while the arm was still moving, say) are dropped. None takes the next group as it comes.

    Raises:
        DeviceTimeoutError: no suitable group arrived within ``timeout_s`` seconds.
        DeviceNotConnectedError: the queue is closed (depthai closes it when the device drops).
    """
    deadline = time.monotonic() + timeout_s
    dropped = 0
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        try:
            message = queue.get(timedelta(seconds=remaining))
        except (dai.MessageQueue.QueueException, RuntimeError) as exc:  # QueueException is no RuntimeError
            raise DeviceNotConnectedError(device, f"frame queue {queue.getName()!r}: {exc} (the camera dropped "
                                                  "off the bus or the network?)") from exc
        if message is None:
            break
        if not isinstance(message, dai.MessageGroup):
            raise CaptureError(f"expected a synced MessageGroup, got {type(message).__name__}")
        if not_before_s is None or _group_time(message) >= not_before_s:
            return message
        dropped += 1
    raise DeviceTimeoutError(
        device, f"no synced colour+depth frame within {timeout_s:.3g} s"
        + (f" ({dropped} older frame(s) dropped)" if dropped else ""))


def _group_time(group: dai.MessageGroup) -> float:
    stamp = group.getTimestamp().total_seconds()
    if RGB_STREAM in group.getMessageNames():
        message = group[RGB_STREAM]
        if isinstance(message, dai.ImgFrame):
            stamp = message.getTimestamp().total_seconds()
    return float(stamp)
