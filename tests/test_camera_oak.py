"""OakCamera: behaviour without a device here; the real thing under @pytest.mark.hardware."""

from __future__ import annotations

import os

os.environ.setdefault("DEPTHAI_LEVEL", "error")

import time

import numpy as np
import pytest

from drivers.errors import DeviceNotConnectedError, DeviceNotFoundError
from drivers.oak_camera import OakCamera
from drivers.ports import CameraPort


def test_missing_camera_is_reported_quickly_and_clearly() -> None:
    started = time.monotonic()
    with pytest.raises(DeviceNotFoundError, match="no OAK camera found with id 'NO-SUCH-OAK'") as info:
        OakCamera(device_id="NO-SUCH-OAK", discovery_timeout_s=0.2).__enter__()
    assert isinstance(info.value, ConnectionError)
    assert time.monotonic() - started < 3.0


def test_capture_before_connect_raises() -> None:
    camera = OakCamera()
    assert isinstance(camera, CameraPort)
    with pytest.raises(DeviceNotConnectedError, match="not open"):
        camera.capture()


@pytest.mark.parametrize("kwargs", [{"size": (1920, 1080)}, {"fps": 60}, {"tof_profile": "extreme"}])
def test_bad_settings_are_rejected(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        OakCamera(**kwargs)  # type: ignore[arg-type]


@pytest.mark.hardware
@pytest.mark.parametrize("size", [(1280, 720), (640, 480)])
def test_real_camera_delivers_registered_frames(size: tuple[int, int]) -> None:
    with OakCamera(size=size, discovery_timeout_s=5.0) as camera:
        first = camera.capture()
        second = camera.capture()
    for capture in (first, second):
        assert capture.rgb.shape == (size[1], size[0], 3) and capture.depth.shape == size[::-1]
        assert capture.depth.dtype == np.uint16 and np.count_nonzero(capture.depth) > 0
        assert capture.serial == camera.serial != ""
        assert capture.intrinsics.distortion == ()  # undistorted on the device
        assert abs(capture.timestamp_s - time.time()) < 5.0
    assert second.timestamp_s > first.timestamp_s
