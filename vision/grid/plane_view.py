"""A metric view of the top-layer plane: the masks of one frame resampled onto the plane itself.

Seen through a tilted lens, one family of parallel bars fans out towards a vanishing point and its
width shrinks with depth. Mapped onto the plane through the upper bars' tops (a homography, after
undistorting the lens), every bar of a family is a straight strip of one direction and one width in
millimetres, wherever it lies in the frame and however the camera is tilted. (A bar lower down, at
height -h, maps by a similarity about the camera's foot, scaled by about 1 - h / depth: still straight,
still parallel to its family.) So the coarse stages can state their thresholds in millimetres.

Coordinates: a view pixel (i, j) = (column, row) is the plane point
``origin + (a0 + i p) e1 + (b0 + j p) e2`` (camera frame, mm), p = ``mm_per_px``; e1 and e2 are unit
vectors in the plane, e1 along the camera's x axis projected on it, e2 towards the camera's y. The view
covers the frame's footprint on the plane.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera_model import UndistortedView, undistort_pixels
from vision.capture import CameraIntrinsics

MAX_VIEW_PX = 900_000
"""Largest view (pixels) built; a coarser pixel is used beyond (a very wide, very tilted footprint)."""


@lru_cache(maxsize=8)
def _border_rays(intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """Normalised undistorted coordinates (N, 2) of pixels around the image border (every 8 px)."""
    w, h = intrinsics.width, intrinsics.height
    u = np.r_[np.arange(0, w - 1, 8.0), w - 1.0]
    v = np.r_[np.arange(0, h - 1, 8.0), h - 1.0]
    border = np.concatenate([np.column_stack([u, np.zeros_like(u)]), np.column_stack([u, np.full_like(u, h - 1.0)]),
                             np.column_stack([np.zeros_like(v), v]), np.column_stack([np.full_like(v, w - 1.0), v])])
    return undistort_pixels(border, intrinsics)


class PlaneView:
    """The top-layer plane (``normal`` . X = ``offset_mm``, camera frame) seen square on, at
    ``mm_per_px``, for masks computed on ``step`` x ``step`` blocks of the captured image (see
    ``vision.camera_model.block_mean``).

    Raises:
        ValueError: the plane doesn't face the camera (no ray of the image border meets it).
    """

    def __init__(self, intrinsics: CameraIntrinsics, normal: NDArray[np.float64], offset_mm: float,
                 mm_per_px: float, step: int) -> None:
        n = np.asarray(normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        self.normal, self.offset_mm, self.step = n, float(offset_mm), int(step)
        e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
        e1 /= np.linalg.norm(e1)
        e2 = np.array([0.0, 1.0, 0.0]) - n[1] * n - (e1[1]) * e1
        e2 /= np.linalg.norm(e2)
        self.e1, self.e2 = e1, e2
        self.origin = self.offset_mm * n  # the plane's point nearest the camera
        rays = _border_rays(intrinsics)
        rays3 = np.column_stack([rays, np.ones(len(rays))])
        along = rays3 @ n
        front = along < -1e-6
        if not np.any(front):
            raise ValueError("the top-layer plane doesn't face the camera")
        pts = rays3[front] * (self.offset_mm / along[front])[:, None]
        a, b = (pts - self.origin) @ e1, (pts - self.origin) @ e2
        p = float(mm_per_px)
        area = (a.max() - a.min()) * (b.max() - b.min()) / (p * p)
        if area > MAX_VIEW_PX:
            p *= float(np.sqrt(area / MAX_VIEW_PX))
        self.mm_per_px = p
        self.a0, self.b0 = float(a.min()), float(b.min())
        w = int(np.ceil((a.max() - a.min()) / p)) + 1
        h = int(np.ceil((b.max() - b.min()) / p)) + 1
        self.shape = (h, w)
        # View pixel -> camera-frame plane point (homogeneous): X = M (i, j, 1).
        self.M = np.column_stack([p * e1, p * e2, self.origin + self.a0 * e1 + self.b0 * e2])
        self.M_inv = np.linalg.inv(self.M)
        # Resampling maps: view pixel -> undistorted lens view pixel (a homography) -> block pixel of the
        # captured image (the lens's cached table, interpolated).
        lens = UndistortedView(intrinsics, step)
        K_lens = np.array([[lens.f, 0.0, lens.cx], [0.0, lens.f, lens.cy], [0.0, 0.0, 1.0]])
        H = K_lens @ self.M
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        self.map_x = cv2.warpPerspective(lens.map_x, H, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT,
                                         borderValue=-1e4)
        self.map_y = cv2.warpPerspective(lens.map_y, H, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT,
                                         borderValue=-1e4)
        self.block_shape = (intrinsics.height // step, intrinsics.width // step)

    def remap(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Nearest-neighbour resample of a block image (see class) into the view; 0 outside the frame."""
        out = cv2.remap(image, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0)
        return np.asarray(out, dtype=np.uint8)

    def inside(self) -> NDArray[np.uint8]:
        """1 where a view pixel sees the frame, 0 beyond its footprint (where ``remap`` reads nothing)."""
        hb, wb = self.block_shape
        ok = (self.map_x > -0.5) & (self.map_x < wb - 0.5) & (self.map_y > -0.5) & (self.map_y < hb - 0.5)
        return ok.astype(np.uint8)

    def to_camera(self, ij: NDArray[np.float64]) -> NDArray[np.float64]:
        """Camera-frame plane points (..., 3) of view pixel positions (..., 2)."""
        ij = np.asarray(ij, dtype=np.float64)
        return np.asarray(ij[..., 0:1] * self.M[:, 0] + ij[..., 1:2] * self.M[:, 1] + self.M[:, 2], dtype=np.float64)

    def to_normalised(self, ij: NDArray[np.float64]) -> NDArray[np.float64]:
        """Normalised undistorted image coordinates (..., 2) of view pixel positions (..., 2)."""
        X = self.to_camera(ij)
        return np.asarray(X[..., :2] / X[..., 2:3], dtype=np.float64)

    def from_normalised(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """View pixel positions (..., 2) where the rays through normalised coordinates (..., 2) meet the
        plane."""
        xy = np.asarray(xy, dtype=np.float64)
        q = xy[..., 0:1] * self.M_inv[:, 0] + xy[..., 1:2] * self.M_inv[:, 1] + self.M_inv[:, 2]
        return np.asarray(q[..., :2] / q[..., 2:3], dtype=np.float64)

    def from_camera(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """View pixel positions (..., 2) of camera-frame points (..., 3) dropped along the normal onto
        the plane (their plan position)."""
        d = np.asarray(X, dtype=np.float64) - self.origin
        return np.stack([(d @ self.e1 - self.a0) / self.mm_per_px, (d @ self.e2 - self.b0) / self.mm_per_px],
                        axis=-1)

    def depth_at(self, ij: NDArray[np.float64]) -> NDArray[np.float64]:
        """Camera z (mm) of the plane at view pixel positions (..., 2)."""
        return np.asarray(self.to_camera(ij)[..., 2], dtype=np.float64)
