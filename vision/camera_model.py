"""The lens model: pixels of the distorted image <-> normalised undistorted coordinates.

Normalised coordinates (x, y) are the pinhole ones: a camera-frame point (X, Y, Z) projects to
(X/Z, Y/Z). Bars are straight lines there, and curved in the captured image. The per-pixel tables are
cached per intrinsics because building them costs tens of milliseconds.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.capture import CameraIntrinsics

_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)


def undistort_pixels(uv: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(N, 2) distorted pixels -> (N, 2) normalised undistorted coordinates (iterative, converged)."""
    pts = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2))
    if pts.shape[0] == 0:
        return np.zeros((0, 2))
    if not intrinsics.distortion or not any(intrinsics.distortion):
        out = np.empty((pts.shape[0], 2))
        out[:, 0] = (pts[:, 0, 0] - intrinsics.cx) / intrinsics.fx
        out[:, 1] = (pts[:, 0, 1] - intrinsics.cy) / intrinsics.fy
        return out
    und = cv2.undistortPoints(pts, intrinsics.K, intrinsics.dist_coeffs, None, None, None, _UNDISTORT_CRITERIA)
    return und.reshape(-1, 2).astype(np.float64)


def distort_normalised(xy: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(N, 2) normalised undistorted coordinates -> (N, 2) distorted pixels.

    The common 4/5/8-coefficient models are evaluated here in numpy (fast for many points); the
    thin-prism and tilted models go through cv2.projectPoints.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    d = intrinsics.distortion
    x, y = xy[:, 0], xy[:, 1]
    if len(d) in (0, 4, 5, 8):
        k = list(d) + [0.0] * (8 - len(d))
        k1, k2, p1, p2, k3, k4, k5, k6 = k
        r2 = x * x + y * y
        radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([intrinsics.fx * xd + intrinsics.cx, intrinsics.fy * yd + intrinsics.cy], axis=1)
    obj = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    img, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), intrinsics.K, intrinsics.dist_coeffs)
    return img.reshape(-1, 2).astype(np.float64)


def _key(intrinsics: CameraIntrinsics) -> tuple[object, ...]:
    i = intrinsics
    return (i.width, i.height, i.fx, i.fy, i.cx, i.cy, tuple(i.distortion))


def normalised_grid(intrinsics: CameraIntrinsics, step: int = 1) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Normalised undistorted (x, y) of every ``step``-th pixel (rows ::step, cols ::step), float32."""
    return _normalised_grid(_key(intrinsics), intrinsics, step, False)


def block_grid(intrinsics: CameraIntrinsics, step: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Normalised undistorted (x, y) of the centres of the ``step`` x ``step`` blocks that
    ``block_mean`` averages: shape (height // step, width // step), float32."""
    return _normalised_grid(_key(intrinsics), intrinsics, step, True)


def block_mean(depth: NDArray[np.uint16], step: int) -> NDArray[np.float32]:
    """Mean of the valid (non-zero) depths in each ``step`` x ``step`` block (0 where fewer than half are
    valid), shape (height // step, width // step). Averaging cuts the noise by up to ``step``."""
    if step == 1:
        return depth.astype(np.float32)
    h, w = depth.shape[0] // step, depth.shape[1] // step
    d = depth[: h * step, : w * step]
    total = cv2.resize(d, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)  # mean incl. zeros
    valid = np.asarray(cv2.compare(d, np.zeros_like(d), cv2.CMP_GT), dtype=np.uint8)
    count = cv2.resize(valid, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    frac = count * np.float32(1.0 / 255.0)
    return np.where(frac >= 0.5, total / np.maximum(frac, np.float32(1e-3)), np.float32(0.0))


_GRIDS: dict[tuple[object, ...], tuple[NDArray[np.float32], NDArray[np.float32]]] = {}
LENSES_KEPT = 4
"""Per-lens tables are kept for this many lenses (a cell has one; the bench's scenes one each)."""


def _evict(cache: dict[tuple[object, ...], object], lens_key: tuple[object, ...], key_len: int) -> None:
    """Drop the tables of the least recently added lenses beyond LENSES_KEPT, never ``lens_key``'s (a
    whole-cache clear part-way through ``vision.api.prepare_camera`` threw away tables it had just
    built)."""
    lenses = list(dict.fromkeys(k[:key_len] for k in cache))
    for old in lenses[: max(len(lenses) - LENSES_KEPT, 0)]:
        if old != lens_key:
            for k in [k for k in cache if k[:key_len] == old]:
                del cache[k]


def _normalised_grid(key: tuple[object, ...], intrinsics: CameraIntrinsics,
                     step: int, blocks: bool) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    full_key = (*key, step, blocks)
    if full_key not in _GRIDS:
        _evict(_GRIDS, key, len(key))  # type: ignore[arg-type]
        if blocks:
            h, w = intrinsics.height // step, intrinsics.width // step
            vs, us = np.mgrid[0:h, 0:w] * float(step) + (step - 1) / 2.0
        else:
            vs, us = np.mgrid[0:intrinsics.height:step, 0:intrinsics.width:step]
        xy = undistort_pixels(np.stack([us.ravel(), vs.ravel()], axis=1).astype(np.float64), intrinsics)
        gx = xy[:, 0].reshape(us.shape).astype(np.float32)
        gy = xy[:, 1].reshape(us.shape).astype(np.float32)
        _GRIDS[full_key] = (gx, gy)
    return _GRIDS[full_key]


class UndistortedView:
    """A virtual pinhole camera covering the whole distorted image at 1/``step`` resolution.

    ``remap(img)`` resamples a block image (see ``block_mean``: pixel k covers full-resolution pixels
    k*step .. k*step+step-1) into it, so straight bars become straight
    lines; ``to_normalised``/``from_normalised`` convert its pixel coordinates.
    """

    def __init__(self, intrinsics: CameraIntrinsics, step: int) -> None:
        self.step = step
        h = intrinsics.height // step
        w = intrinsics.width // step
        self.shape = (h, w)
        lens_key = _key(intrinsics)
        key = (*lens_key, step)
        if key not in _VIEWS:
            _evict(_VIEWS, lens_key, len(lens_key))  # type: ignore[arg-type]
            gx, gy = block_grid(intrinsics, step)
            # Cover the undistorted extent of the image with the same number of pixels.
            x0, x1 = float(gx.min()), float(gx.max())
            y0, y1 = float(gy.min()), float(gy.max())
            f = min((w - 1) / (x1 - x0), (h - 1) / (y1 - y0))
            cx, cy = -x0 * f, -y0 * f
            # For every virtual pixel, where it falls in the subsampled distorted image.
            vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
            xy = np.stack([(uu.ravel() - cx) / f, (vv.ravel() - cy) / f], axis=1)
            src = (distort_normalised(xy, intrinsics) - (step - 1) / 2.0) / step
            map_x = src[:, 0].reshape(h, w).astype(np.float32)
            map_y = src[:, 1].reshape(h, w).astype(np.float32)
            _VIEWS[key] = (f, cx, cy, map_x, map_y)
        self.f, self.cx, self.cy, self.map_x, self.map_y = _VIEWS[key]

    def remap(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Nearest-neighbour resample of a subsampled distorted image into the undistorted view."""
        out = cv2.remap(image, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0)
        return np.asarray(out, dtype=np.uint8)

    def to_normalised(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([(uv[..., 0] - self.cx) / self.f, (uv[..., 1] - self.cy) / self.f], axis=-1)

    def from_normalised(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([xy[..., 0] * self.f + self.cx, xy[..., 1] * self.f + self.cy], axis=-1)


_VIEWS: dict[tuple[object, ...], tuple[float, float, float, NDArray[np.float32], NDArray[np.float32]]] = {}
