"""The Luxonis OAK ToF camera (OAK-D SR PoE / "OAK-D ToF") over depthai v3, as a ``CameraPort``.

Pipeline: the ToF node on CAM_A gives RAW16 depth (uint16 mm, 0 = invalid); the colour Camera on
CAM_B gives BGR888i at ``size``; ``ImageAlign`` reprojects the depth into the colour camera
(``input`` = ToF depth, ``inputAlignTo`` = colour); ``Sync`` pairs them; one host queue carries the
pairs. Every capture holds the colour image, depth registered to it pixel for pixel, the colour
intrinsics of that very frame, and the device serial.

With ``undistort=True`` (the default) the device undistorts the colour output, so the captures'
distortion is empty (zeros) and the vision code can treat the image as a pinhole one.
"""

from __future__ import annotations

import logging
import time
from datetime import timedelta
from typing import Self

import depthai as dai

from drivers.connection import released_on_failure
from drivers.errors import DeviceNotConnectedError, DeviceNotFoundError
from drivers.oak_frames import (
    DEPTH_STREAM,
    RGB_STREAM,
    capture_from_frames,
    group_frames,
    intrinsics_from_calibration,
    intrinsics_from_frame,
    next_group,
)
from vision.capture import CameraIntrinsics, Capture

log = logging.getLogger(__name__)

SIZES = ((1280, 720), (640, 480))
TOF_PROFILES = {"low": dai.ToFConfig.Profile.LOW_RANGE, "mid": dai.ToFConfig.Profile.MID_RANGE,
                "high": dai.ToFConfig.Profile.HIGH_RANGE}


class OakCamera:
    """An OAK ToF camera. Implements ``CameraPort``.

    ``device_id`` picks one camera by its device id (the serial, e.g. ``"18443010D1E0F21200"``) or
    its IP address; None takes the first found. ``fps`` drives both sensors. ``size`` is the colour
    output (and hence the aligned depth) in pixels, (1280, 720) or (640, 480). Discovery gives up
    after ``discovery_timeout_s``; ``frame_timeout_s`` bounds each ``capture()``. ``tof_profile`` is
    "low", "mid" or "high" range.
    """

    def __init__(
        self,
        *,
        device_id: str | None = None,
        fps: float = 10.0,
        size: tuple[int, int] = (1280, 720),
        discovery_timeout_s: float = 2.0,
        frame_timeout_s: float = 2.0,
        undistort: bool = True,
        tof_profile: str = "mid",
    ) -> None:
        if tuple(size) not in SIZES:
            raise ValueError(f"size must be one of {SIZES}, got {size}")
        if not 0 < fps <= 30:
            raise ValueError(f"fps must be in (0, 30] (the ToF sensor's limit), got {fps}")
        if tof_profile not in TOF_PROFILES:
            raise ValueError(f"tof_profile must be one of {sorted(TOF_PROFILES)}, got {tof_profile!r}")
        self._device_id = device_id
        self._fps = float(fps)
        self._size = (int(size[0]), int(size[1]))
        self._discovery_timeout_s = discovery_timeout_s
        self._frame_timeout_s = frame_timeout_s
        self._undistort = undistort
        self._profile = TOF_PROFILES[tof_profile]
        self._device: dai.Device | None = None
        self._pipeline: dai.Pipeline | None = None
        self._queue: dai.MessageQueue | None = None
        self._serial = ""
        self._calibrated: CameraIntrinsics | None = None
        self._checked_intrinsics = False

    @property
    def serial(self) -> str:
        """The device id depthai reports (``Device.getDeviceId()``); empty before connecting."""
        return self._serial

    # ---- connection -------------------------------------------------------------------------

    def __enter__(self) -> Self:
        """Find the camera, build and start the pipeline.

        Raises:
            DeviceNotFoundError: no OAK camera (or not the requested one) within the discovery timeout,
                or it has no ToF sensor on CAM_A.
            DeviceNotConnectedError: found but could not be opened or started.
        """
        info = self._discover()
        try:
            self._device = dai.Device(info)
        except RuntimeError as exc:
            raise DeviceNotConnectedError("camera", f"found {info.getDeviceId()} but could not open it: {exc}") from exc
        with released_on_failure(self._release):
            self._start(self._device)
        return self

    def __exit__(self, *exc: object) -> None:
        self._release()

    def _discover(self) -> dai.DeviceInfo:
        deadline = time.monotonic() + self._discovery_timeout_s
        seen: list[str] = []
        while True:
            found = dai.Device.getAllAvailableDevices()  # returns [] (never raises) when none is there
            seen = [f"{d.getDeviceId()} ({d.name})" for d in found]
            for info in found:
                if self._device_id is None or self._device_id in (info.getDeviceId(), info.name):
                    return info
            if time.monotonic() >= deadline:
                break
            time.sleep(0.1)
        wanted = f" with id {self._device_id!r}" if self._device_id else ""
        raise DeviceNotFoundError(
            "camera", f"no OAK camera found{wanted} within {self._discovery_timeout_s:.3g} s "
            f"(available: {', '.join(seen) if seen else 'none'}); check the cable/PoE link and power")

    def _start(self, device: dai.Device) -> None:
        self._serial = device.getDeviceId()
        sensors = {str(k): v for k, v in device.getCameraSensorNames().items()}
        log.info("OAK %s sensors: %s", self._serial, sensors)
        if not any("CAM_A" in k for k in sensors):
            raise DeviceNotFoundError("camera", f"OAK {self._serial} has no sensor on CAM_A (has {sensors}); "
                                      "this driver needs the ToF model")
        self._calibrated = intrinsics_from_calibration(
            device.readCalibration(), dai.CameraBoardSocket.CAM_B, self._size, undistorted=self._undistort)
        pipeline = dai.Pipeline(device)
        self._pipeline = pipeline
        tof = pipeline.create(dai.node.ToF).build(dai.CameraBoardSocket.CAM_A, self._profile, self._fps)
        colour = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
        colour_out = colour.requestOutput(self._size, type=dai.ImgFrame.Type.BGR888i, fps=self._fps,
                                          enableUndistortion=self._undistort)
        # As in Luxonis's tof_align example, alignment and sync run on the host.
        align = pipeline.create(dai.node.ImageAlign)
        align.setRunOnHost(True)
        tof.depth.link(align.input)
        colour_out.link(align.inputAlignTo)
        sync = pipeline.create(dai.node.Sync)
        sync.setRunOnHost(True)
        sync.setSyncThreshold(timedelta(seconds=0.5 / self._fps))
        colour_out.link(sync.inputs[RGB_STREAM])
        align.outputAligned.link(sync.inputs[DEPTH_STREAM])
        self._queue = sync.out.createOutputQueue(maxSize=4, blocking=False)
        try:
            pipeline.start()
        except RuntimeError as exc:
            raise DeviceNotConnectedError("camera", f"OAK {self._serial}: pipeline failed to start: {exc}") from exc

    def _release(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        device, self._device = self._device, None
        self._queue = None
        if pipeline is not None:
            try:
                if pipeline.isRunning():
                    pipeline.stop()
                    pipeline.wait()  # a bare stop() at interpreter exit aborts (code 134)
            except RuntimeError as exc:
                log.warning("stopping the OAK pipeline: %s", exc)
        if device is not None and not device.isClosed():
            device.close()

    # ---- CameraPort -------------------------------------------------------------------------

    def capture(self) -> Capture:
        """The first synced colour+depth pair taken after this call.

        Raises:
            DeviceTimeoutError: no pair within ``frame_timeout_s``.
            DeviceNotConnectedError: the camera is not open, or the device dropped.
            CaptureError: depthai delivered frames that do not make a valid capture.
        """
        queue, device = self._queue, self._device
        if queue is None or device is None:
            raise DeviceNotConnectedError("camera", "the OAK camera is not open; use it as a context manager")
        if device.isClosed():
            raise DeviceNotConnectedError("camera", f"OAK {self._serial} disconnected")
        group = next_group(queue, timeout_s=self._frame_timeout_s, not_before_s=time.monotonic())
        rgb, depth = group_frames(group)
        intrinsics = intrinsics_from_frame(rgb, undistorted=self._undistort) or self._calibrated
        assert intrinsics is not None
        self._compare_once(intrinsics)
        return capture_from_frames(rgb, depth, intrinsics, self._serial)

    def _compare_once(self, from_frame: CameraIntrinsics) -> None:
        if self._checked_intrinsics or self._calibrated is None:
            return
        self._checked_intrinsics = True
        calibrated = self._calibrated
        if abs(from_frame.fx - calibrated.fx) > 0.01 * calibrated.fx:
            log.warning("OAK %s: frame intrinsics fx=%.1f differ from getCameraIntrinsics fx=%.1f; "
                        "using the frame's", self._serial, from_frame.fx, calibrated.fx)
