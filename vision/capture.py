"""The capture format: one RGB-D frame on disk, shared by recordings, the simulator and the benchmarks.

A capture is a folder holding ``rgb.png`` (8-bit BGR, as OpenCV writes it), ``depth.png`` (uint16
millimetres, 0 = no return, registered to the RGB image), ``camera.json`` (intrinsics and distortion in
OpenCV order), and optionally ``pose.json`` (where the camera was, in the arm's base frame). Other
JSON files beside them are sidecars that this module writes atomically with the capture but never
reads into a ``Capture``: a simulator's ``truth.json`` is one, read only by scoring and benchmarks
(``vision.scoring.read_truth``), so no product type carries ground truth. Readers ignore fields they
don't know, so captures from other renderers and later versions still load.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

RGB_FILE = "rgb.png"
DEPTH_FILE = "depth.png"
CAMERA_FILE = "camera.json"
POSE_FILE = "pose.json"


class CaptureError(ValueError):
    """A capture on disk or in memory is malformed; the message names the file and the fault."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels, with OpenCV-ordered distortion (k1, k2, p1, p2[, k3, ...])."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        problems = []
        if self.width <= 0 or self.height <= 0:
            problems.append(f"width and height must be positive, got {self.width}x{self.height}")
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not math.isfinite(value):
                problems.append(f"{name} must be finite, got {value}")
        if self.fx <= 0 or self.fy <= 0:
            problems.append(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if not (0 <= self.cx <= self.width and 0 <= self.cy <= self.height):
            problems.append(f"principal point ({self.cx}, {self.cy}) lies outside the image")
        if len(self.distortion) not in (0, 4, 5, 8, 12, 14):
            problems.append(f"distortion needs 0, 4, 5, 8, 12 or 14 values, got {len(self.distortion)}")
        if not all(math.isfinite(d) for d in self.distortion):
            problems.append("distortion coefficients must be finite")
        if problems:
            raise CaptureError("camera intrinsics: " + "; ".join(problems))

    @property
    def K(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> NDArray[np.float64]:
        """Distortion as the float array OpenCV functions take (zeros when there is none)."""
        return np.array(self.distortion if self.distortion else (0.0, 0.0, 0.0, 0.0, 0.0), dtype=float)

    def to_json(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": list(self.distortion),
        }

    @classmethod
    def from_json(cls, data: Any, source: str = "camera.json") -> CameraIntrinsics:
        """Build from a ``camera.json`` mapping; unknown fields are ignored.

        Raises:
            CaptureError: a field is missing, of the wrong type, or nonsensical.
        """
        if not isinstance(data, dict):
            raise CaptureError(f"{source}: expected a JSON object, got {type(data).__name__}")
        missing = [k for k in ("width", "height", "fx", "fy", "cx", "cy") if k not in data]
        if missing:
            raise CaptureError(f"{source}: missing field(s) {', '.join(missing)}")
        try:
            width, height = data["width"], data["height"]
            if isinstance(width, bool) or isinstance(height, bool) or int(width) != width or int(height) != height:
                raise TypeError("width and height must be whole numbers")
            distortion = data.get("distortion") or []
            if not isinstance(distortion, list):
                raise TypeError("distortion must be a list")
            return cls(
                width=int(width),
                height=int(height),
                fx=_number(data["fx"], "fx"),
                fy=_number(data["fy"], "fy"),
                cx=_number(data["cx"], "cx"),
                cy=_number(data["cy"], "cy"),
                distortion=tuple(_number(d, "distortion") for d in distortion),
            )
        except (TypeError, ValueError) as exc:
            if isinstance(exc, CaptureError):
                raise CaptureError(f"{source}: {exc}") from None
            raise CaptureError(f"{source}: {exc}") from None


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{name} must be a number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Capture:
    """One registered RGB-D frame.

    ``rgb`` is (H, W, 3) uint8 in BGR order; ``depth`` is (H, W) uint16 millimetres, 0 = no return,
    registered pixel-for-pixel to ``rgb``. ``T_base_camera`` (4x4, mm) is where the camera was when the
    frame was taken, as the cell believed it (arm pose times hand-eye), or None if unknown.
    ``T_base_flange`` is the arm's reported flange pose at capture time, or None.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.uint16]
    intrinsics: CameraIntrinsics
    serial: str = "unknown"
    timestamp_s: float = 0.0
    T_base_camera: NDArray[np.float64] | None = None
    T_base_flange: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        validate_images(self.rgb, self.depth, self.intrinsics)
        for name in ("T_base_camera", "T_base_flange"):
            value = getattr(self, name)
            if value is not None:
                arr = np.asarray(value, dtype=float)
                if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
                    raise CaptureError(f"{name} must be a finite 4x4 matrix, got shape {arr.shape}")


def validate_images(rgb: Any, depth: Any, intrinsics: CameraIntrinsics, source: str = "capture") -> None:
    """Check dtypes, channel counts and sizes of an RGB-D pair.

    Raises:
        CaptureError: naming the first fault found.
    """
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8:
        raise CaptureError(f"{source}: rgb must be a uint8 array, got {getattr(rgb, 'dtype', type(rgb))}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise CaptureError(f"{source}: rgb must have 3 channels (H, W, 3), got shape {rgb.shape}")
    if not isinstance(depth, np.ndarray) or depth.dtype != np.uint16:
        raise CaptureError(
            f"{source}: depth must be uint16 millimetres, got {getattr(depth, 'dtype', type(depth))}"
        )
    if depth.ndim != 2:
        raise CaptureError(f"{source}: depth must be single-channel (H, W), got shape {depth.shape}")
    if rgb.shape[:2] != depth.shape:
        raise CaptureError(
            f"{source}: rgb is {rgb.shape[1]}x{rgb.shape[0]} but depth is {depth.shape[1]}x{depth.shape[0]};"
            " they must be registered at the same size"
        )
    if (intrinsics.width, intrinsics.height) != (depth.shape[1], depth.shape[0]):
        raise CaptureError(
            f"{source}: camera.json says {intrinsics.width}x{intrinsics.height} but the images are "
            f"{depth.shape[1]}x{depth.shape[0]}"
        )
    if not np.any(depth):
        raise CaptureError(f"{source}: depth has no valid pixel (all zeros: no return anywhere)")


def read_capture(path: str | os.PathLike[str]) -> Capture:
    """Load a capture folder.

    Raises:
        CaptureError: a file is missing or unreadable, or its content is malformed.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise CaptureError(f"{folder}: not a capture folder (no such directory)")
    for name in (RGB_FILE, DEPTH_FILE, CAMERA_FILE):
        if not (folder / name).is_file():
            raise CaptureError(f"{folder}: missing {name}")
    intrinsics = CameraIntrinsics.from_json(_read_json(folder / CAMERA_FILE), str(folder / CAMERA_FILE))
    rgb = cv2.imread(str(folder / RGB_FILE), cv2.IMREAD_UNCHANGED)
    if rgb is None:
        raise CaptureError(f"{folder / RGB_FILE}: not a readable PNG")
    if rgb.dtype != np.uint8:
        raise CaptureError(f"{folder / RGB_FILE}: must be 8-bit, got {rgb.dtype}")
    if rgb.ndim == 3 and rgb.shape[2] == 4:
        rgb = cv2.cvtColor(rgb, cv2.COLOR_BGRA2BGR)
    depth = cv2.imread(str(folder / DEPTH_FILE), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise CaptureError(f"{folder / DEPTH_FILE}: not a readable PNG")
    validate_images(rgb, depth, intrinsics, source=str(folder))
    pose: dict[str, Any] = {}
    if (folder / POSE_FILE).is_file():
        pose = _read_json(folder / POSE_FILE)
        if not isinstance(pose, dict):
            raise CaptureError(f"{folder / POSE_FILE}: expected a JSON object")
    try:
        return Capture(
            rgb=rgb.astype(np.uint8, copy=False),
            depth=depth.astype(np.uint16, copy=False),
            intrinsics=intrinsics,
            serial=str(pose.get("serial", "unknown")),
            timestamp_s=float(pose.get("timestamp_s", 0.0)),
            T_base_camera=_matrix_or_none(pose.get("T_base_camera")),
            T_base_flange=_matrix_or_none(pose.get("T_base_flange")),
        )
    except CaptureError as exc:
        raise CaptureError(f"{folder / POSE_FILE}: {exc}") from None


def write_capture(path: str | os.PathLike[str], capture: Capture,
                  sidecars: Mapping[str, Any] | None = None) -> Path:
    """Write a capture folder atomically: it appears whole or not at all.

    ``sidecars`` maps file names (e.g. ``truth.json``) to JSON-serialisable data written beside the
    capture, in the same atomic step.

    Raises:
        FileExistsError: the folder already exists (captures are never overwritten).
    """
    folder = Path(path)
    if folder.exists():
        raise FileExistsError(f"{folder}: capture folder already exists")
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        if not cv2.imwrite(str(staging / RGB_FILE), capture.rgb):
            raise OSError(f"could not write {staging / RGB_FILE}")
        if not cv2.imwrite(str(staging / DEPTH_FILE), capture.depth):
            raise OSError(f"could not write {staging / DEPTH_FILE}")
        _write_json(staging / CAMERA_FILE, capture.intrinsics.to_json())
        pose: dict[str, Any] = {"serial": capture.serial, "timestamp_s": capture.timestamp_s}
        if capture.T_base_camera is not None:
            pose["T_base_camera"] = np.asarray(capture.T_base_camera).tolist()
        if capture.T_base_flange is not None:
            pose["T_base_flange"] = np.asarray(capture.T_base_flange).tolist()
        _write_json(staging / POSE_FILE, pose)
        for name, data in (sidecars or {}).items():
            if name in (RGB_FILE, DEPTH_FILE, CAMERA_FILE, POSE_FILE) or Path(name).name != name:
                raise ValueError(f"sidecar name {name!r} must be a plain file name other than the capture's own")
            _write_json(staging / name, data)
        os.replace(staging, folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return folder


def list_capture_folders(root: str | os.PathLike[str]) -> list[Path]:
    """The capture folders directly under ``root``, sorted by name (hidden staging folders skipped).

    Raises:
        CaptureError: ``root`` is not a folder.
    """
    folder = Path(root)
    if not folder.is_dir():
        raise CaptureError(f"{folder}: not a folder of captures")
    return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")
                  and (p / CAMERA_FILE).is_file())


def read_sidecar(path: str | os.PathLike[str], name: str) -> Any:
    """The JSON sidecar ``name`` of a capture folder, or None if the folder has none.

    Raises:
        CaptureError: the sidecar exists but is not readable JSON.
    """
    file = Path(path) / name
    return _read_json(file) if file.is_file() else None


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise CaptureError(f"{path}: not valid JSON ({exc})") from None
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc})") from None


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=1))


def _matrix_or_none(value: Any) -> NDArray[np.float64] | None:
    if value is None:
        return None
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CaptureError(f"pose matrix is not numeric: {value!r}") from None
