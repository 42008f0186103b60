"""A camera whose depth is corrected by the calibration's ToF depth model, frame by frame.

The ToF camera's depth carries an offset, a scale error, a periodic wiggling and a registration tilt
(see ``calibration.depth_model``). The calibration measures them; this wrapper applies the correction at
the driver's output, so that everything downstream (vision, the clearance check, recordings) sees
corrected depth and no consumer can forget it. It wraps any ``CameraPort`` (the OAK driver, a replay,
the simulator's camera) and is one itself.

Frames: the depth image is registered to the colour image; the model's tilt term uses the normalised
coordinates of the colour camera's pixels. Units: uint16 mm, 0 = no return (kept 0).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Self

from calibration.depth_model import DepthModel, DepthPixelMaps
from drivers.ports import CameraPort
from vision.capture import CameraIntrinsics, Capture


class DepthCorrectedCamera:
    """``CameraPort`` over ``camera`` that corrects each frame's depth with ``model``.

    ``intrinsics``: the calibrated intrinsics, for the tilt term's per-pixel normalised coordinates (the
    model was fitted with them); when None, or when a frame's size differs from them, the frame's own
    intrinsics are used. Entering and leaving the wrapper enters and leaves ``camera``; a camera that is
    already open may be wrapped and used without entering the wrapper.
    """

    def __init__(self, camera: CameraPort, model: DepthModel, intrinsics: CameraIntrinsics | None = None) -> None:
        self.camera = camera
        self.model = model
        self.intrinsics = intrinsics
        self._maps: DepthPixelMaps | None = None
        self.frames_corrected = 0

    @property
    def serial(self) -> str:
        return self.camera.serial

    def __enter__(self) -> Self:
        self.camera.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self.camera.__exit__(*exc)

    def _pixel_maps(self, frame: Capture) -> DepthPixelMaps:
        intr = self.intrinsics
        if intr is None or (intr.height, intr.width) != frame.depth.shape:
            intr = frame.intrinsics
        if self._maps is None or self._maps.intrinsics != intr:
            self._maps = self.model.pixel_maps(intr)
        return self._maps

    def capture(self) -> Capture:
        """One frame from the wrapped camera with its depth corrected (a new array; the rest unchanged).

        Raises:
            DeviceTimeoutError, DeviceNotConnectedError: as the wrapped camera raises them.
        """
        frame = self.camera.capture()
        depth = self.model.correct_image(frame.depth, self._pixel_maps(frame))
        self.frames_corrected += 1
        return replace(frame, depth=depth)


def corrected_camera(camera: CameraPort, model: DepthModel | None,
                     intrinsics: CameraIntrinsics | None = None) -> CameraPort:
    """``camera`` with its depth corrected by ``model``; ``camera`` itself when there is no correction
    (no model, or the identity: a calibration file from before depth calibration)."""
    if model is None or model.is_identity:
        return camera
    return DepthCorrectedCamera(camera, model, intrinsics)


__all__ = ["DepthCorrectedCamera", "corrected_camera"]
