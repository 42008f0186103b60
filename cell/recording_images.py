"""A capture made fit for the recording: undistorted, so that rerun's pinhole (which has no lens
distortion) places every pixel on its true ray, and compressed (JPEG colour, PNG depth), so that a
station costs about a megabyte instead of four.

The undistorted image keeps the calibrated K: a camera-frame point (X, Y, Z) lands at K (X/Z, Y/Z, 1)
in it, exactly where rerun projects it. Depth is remapped by nearest neighbour: a depth value is a
point's z, which undistortion moves but must never blend with its neighbours' (a blended edge is a
flying pixel).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera_model import undistort_pixels
from vision.capture import CameraIntrinsics, Capture

JPEG_QUALITY = 85
"""Enough to read bars and rust at 1280x720 (about 200 kB a frame); the lossless original stays in the
capture folder."""


@dataclass(frozen=True)
class EncodedFrame:
    """``jpeg``: the undistorted colour image; ``depth_png``: the undistorted depth, uint16 mm (0 = none)."""

    jpeg: bytes
    depth_png: bytes


def encode_undistorted(capture: Capture) -> EncodedFrame:
    """Raises ValueError: OpenCV could not encode the frame."""
    map_x, map_y = _undistort_maps(_key(capture.intrinsics))
    rgb = cv2.remap(capture.rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    depth = cv2.remap(capture.depth, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    ok_rgb, jpeg = cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    ok_depth, png = cv2.imencode(".png", depth, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not (ok_rgb and ok_depth):
        raise ValueError("OpenCV could not encode the capture for the recording")
    return EncodedFrame(jpeg.tobytes(), png.tobytes())


def undistorted_pixels(uv: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(N, 2) pixels of the captured (distorted) image -> (N, 2) pixels of the undistorted one."""
    xy = undistort_pixels(np.asarray(uv, dtype=float).reshape(-1, 2), intrinsics)
    return np.column_stack([intrinsics.fx * xy[:, 0] + intrinsics.cx, intrinsics.fy * xy[:, 1] + intrinsics.cy])


def project(points_camera_mm: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(N, 3) camera-frame points -> (N, 2) pixels of the undistorted image (rerun's projection)."""
    p = np.asarray(points_camera_mm, dtype=float).reshape(-1, 3)
    return np.column_stack([intrinsics.fx * p[:, 0] / p[:, 2] + intrinsics.cx,
                            intrinsics.fy * p[:, 1] / p[:, 2] + intrinsics.cy])


def _key(intrinsics: CameraIntrinsics) -> tuple[int, int, float, float, float, float, tuple[float, ...]]:
    i = intrinsics
    return (i.width, i.height, i.fx, i.fy, i.cx, i.cy, tuple(i.distortion))


@lru_cache(maxsize=4)
def _undistort_maps(key: tuple[int, int, float, float, float, float, tuple[float, ...]]) -> tuple[
        NDArray[np.float32], NDArray[np.float32]]:
    """For each pixel of the undistorted image, where to read the captured one (built once per lens)."""
    width, height, fx, fy, cx, cy, distortion = key
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    dist = np.array(distortion if distortion else (0.0, 0.0, 0.0, 0.0, 0.0), dtype=float)
    map_x, map_y = cv2.initUndistortRectifyMap(K, dist, None, K, (width, height), cv2.CV_32FC1)
    return np.asarray(map_x, dtype=np.float32), np.asarray(map_y, dtype=np.float32)
