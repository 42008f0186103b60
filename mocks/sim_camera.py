"""The simulated RGB-D camera on the arm: a ``CameraPort`` that renders the scene from the arm's pose.

The camera sits on the flange at the TRUE ``T_flange_camera`` (from ``SimRig``), so every frame is
rendered from ``flange_pose() @ T_flange_camera`` with the TRUE intrinsics, where ``flange_pose`` is the
arm's TRUE flange (``SimArm.true_flange_pose``). Every depth frame, whatever the scene, then goes through
the physical ToF camera's systematic errors (``mocks.sensor_errors``: range offset, scale, wiggling,
multipath, and the depth-to-colour registration error) of the world's ``SimErrors``. The cell never sees those
values: it computes its own camera pose from its calibration. A capture carries no truth: what the
renderer knew about the last frame stays here (``last_truth``), for the simulator's evaluation port.

What is rendered is a ``SceneRenderer``: ``MatScene`` (a rebar mat) here; a calibration-board scene
can implement the same protocol.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from typing import Any, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from drivers.errors import DeviceNotConnectedError
from mocks.mat import Mat
from mocks.renderer import RenderedView, render_mat
from mocks.rig import SIM_CAMERA_SERIAL
from mocks.sensor_errors import ToFDepthModel
from mocks.sim_errors import SimErrors
from mocks.tof_artefacts import ToFArtefacts
from vision.capture import CameraIntrinsics, Capture


@runtime_checkable
class SceneRenderer(Protocol):
    """Something a sim camera can photograph."""

    def render(self, T_base_camera: NDArray[np.float64], intrinsics: CameraIntrinsics,
               rng: np.random.Generator) -> RenderedView:
        """Render the scene from a camera at ``T_base_camera`` (4x4, mm, base frame)."""
        ...


class MatScene:
    """A rebar mat (with its clutter) seen through a ToF sensor with ``artefacts``; ``tied`` says which of
    its crossings carry wire when a frame is taken (the world's ties: a tie once made shows in every later
    frame)."""

    def __init__(self, mat: Mat, artefacts: ToFArtefacts | None = None,
                 tied: Callable[[], Collection[int]] | None = None) -> None:
        self.mat = mat
        self.artefacts = artefacts if artefacts is not None else ToFArtefacts.standard()
        self.tied = tied or (lambda: ())

    def render(self, T_base_camera: NDArray[np.float64], intrinsics: CameraIntrinsics,
               rng: np.random.Generator) -> RenderedView:
        return render_mat(self.mat, T_base_camera, intrinsics, self.artefacts, rng, tied=self.tied())


class SimCamera:
    """A simulated CameraPort. Use it as a context manager; ``capture`` before ``__enter__`` raises.

    Args:
        scene: what to render.
        flange_pose: returns the arm's current TRUE flange pose, T_base_flange (4x4, mm).
        T_flange_camera: the TRUE camera mounting (4x4, mm).
        intrinsics: the TRUE intrinsics.
        serial: the device serial written into every capture.
        clock: returns the timestamp (s) for a capture; the sim's clock.
        seed: seeds the sensor noise, so a run is reproducible.
        errors: the world's systematic errors; the camera applies their depth part (None: ideal).
        advance, exposure_s: each frame takes ``exposure_s`` of the sim's clock, which ``advance`` moves on.
    """

    def __init__(self, scene: SceneRenderer, flange_pose: Callable[[], NDArray[np.float64]],
                 T_flange_camera: NDArray[np.float64], intrinsics: CameraIntrinsics,
                 serial: str = SIM_CAMERA_SERIAL, clock: Callable[[], float] | None = None,
                 seed: int = 0, errors: SimErrors | None = None,
                 advance: Callable[[float], None] | None = None, exposure_s: float = 0.0) -> None:
        T = np.asarray(T_flange_camera, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"T_flange_camera must be a finite 4x4 matrix, got shape {T.shape}")
        self._scene = scene
        self._flange_pose = flange_pose
        self._T_flange_camera = T
        self._intrinsics = intrinsics
        self._serial = serial
        self._clock = clock if clock is not None else (lambda: 0.0)
        self._advance = advance
        self.exposure_s = exposure_s
        self._seed = seed
        self._tof = ToFDepthModel(errors if errors is not None else SimErrors.ideal())
        self._rng: np.random.Generator | None = None
        self.frames_taken = 0
        self.last_truth: dict[str, Any] | None = None

    @property
    def serial(self) -> str:
        return self._serial

    def set_scene(self, scene: SceneRenderer) -> None:
        """Photograph another scene from now on (the mat, after the arm's base moved)."""
        self._scene = scene

    def scene_artefacts(self) -> ToFArtefacts | None:
        """The ToF artefacts of the current scene, if it is a mat scene."""
        return self._scene.artefacts if isinstance(self._scene, MatScene) else None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The true intrinsics (what a calibration should find)."""
        return self._intrinsics

    def __enter__(self) -> Self:
        self._rng = np.random.default_rng(self._seed)
        return self

    def __exit__(self, *exc: object) -> None:
        self._rng = None

    def capture(self) -> Capture:
        """Render one frame from where the arm is now.

        Raises:
            DeviceNotConnectedError: used outside its ``with`` block.
        """
        if self._rng is None:
            raise DeviceNotConnectedError("camera", f"sim camera {self._serial} is not open (use it in a with block)")
        if self._advance is not None and self.exposure_s > 0:
            self._advance(self.exposure_s)  # a frame takes its integration and read-out on the clock
        T_base_flange = np.asarray(self._flange_pose(), dtype=np.float64)
        T_base_camera = T_base_flange @ self._T_flange_camera
        view = self._scene.render(T_base_camera, self._intrinsics, self._rng)
        self.frames_taken += 1
        self.last_truth = {**view.truth, "frame": self.frames_taken}
        depth = self._tof.apply(view.depth, self._intrinsics)
        return Capture(rgb=view.rgb, depth=depth, intrinsics=self._intrinsics, serial=self._serial,
                       timestamp_s=float(self._clock()), T_base_flange=T_base_flange)
