"""What a real ToF camera's systematic errors do to a depth image that was perfect up to its noise.

The scenes render the depth a perfectly calibrated, perfectly registered sensor would give (with its
zero-mean noise, flying pixels and holes). ``ToFDepthModel.apply`` then makes it what one physical
camera delivers:

1. Range errors, along each pixel's ray: the constant offset, the scale error and the periodic
   "wiggling" of ``DepthErrors``, and a multipath bias where the surface lies in a concave corner (a lower
   bar beside the upper bar lying on it: light bounced off the nearer surface arrives late and reads long).
2. Registration: the ToF sensor is not quite where the factory registration puts it relative to the
   colour camera (``SimErrors.T_registered_tof``), so each depth pixel is back-projected, moved by that
   small rigid error, re-projected through the colour camera's lens and z-buffered (nearest wins); the
   one-pixel cracks a forward warp leaves are filled from the source pixel that maps there.

Frames: the OpenCV camera frame of the colour camera (x right, y down, z forward); depth is z in mm,
uint16, 0 = no return.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from mocks.chessboard import pixel_rays
from mocks.sim_errors import DepthErrors, SimErrors
from vision.capture import CameraIntrinsics

MULTIPATH_NEAR_PX = 5
MULTIPATH_FAR_PX = 21
"""Multipath is sensed as the centre lying farther than its surroundings: the mean depth over a small
window minus that over a large one (a plane gives zero, a convex bar top a negative value)."""
MULTIPATH_FULL_MM = 10.0
"""A corner this deep (mm) gets the whole multipath bias; a shallower one proportionally less."""
MULTIPATH_CUTOFF_MM = (60.0, 80.0)
"""Beyond this depth step the nearer surface is too far away to send light back: the bias fades out."""


class ToFDepthModel:
    """The depth path of one physical ToF camera (``SimErrors.depth`` and ``T_registered_tof``)."""

    def __init__(self, errors: SimErrors) -> None:
        self.depth: DepthErrors = errors.depth
        self.T_registered_tof = errors.T_registered_tof
        self._registration_is_identity = bool(np.allclose(self.T_registered_tof, np.eye(4), atol=1e-12))
        self._moved: dict[CameraIntrinsics, tuple[NDArray[np.float32], ...]] = {}

    @property
    def is_identity(self) -> bool:
        return self.depth.is_zero and self._registration_is_identity

    def apply(self, depth: NDArray[np.uint16], intrinsics: CameraIntrinsics) -> NDArray[np.uint16]:
        """The delivered depth image (H, W) uint16 mm for the perfectly registered ``depth``.

        Computed in float32 (the input is whole millimetres; float32 keeps ranges to ~1e-4 mm, so the
        delivered millimetres are those of a float64 evaluation but for the odd pixel a hair from .5).
        """
        if self.is_identity:
            return depth
        valid = depth > 0
        z = depth.astype(np.float32)
        ray_length = _ray_planes(intrinsics)[2]
        r = z * ray_length  # range along the pixel's ray
        if self.depth.multipath_mm > 0:
            r += np.float32(self.depth.multipath_mm) * _concavity_weight(z, valid)
        z_measured = np.asarray((r + self.depth.range_error_mm(r)) / ray_length, dtype=np.float32)
        z_measured[~valid] = 0.0
        if not self._registration_is_identity:
            z_measured = _warp(z_measured, valid, self._moved_rays(intrinsics), intrinsics, self.T_registered_tof)
        return np.where(z_measured > 0, np.clip(np.rint(z_measured), 1, 65535), 0).astype(np.uint16)


    def _moved_rays(self, intrinsics: CameraIntrinsics) -> tuple[NDArray[np.float32], ...]:
        """(H, W) components of R (x, y, 1) per pixel, R the registration error's rotation: the direction
        part of the warp, fixed for one camera and one set of intrinsics."""
        moved = self._moved.get(intrinsics)
        if moved is None:
            x, y, _ = _ray_planes(intrinsics)
            R = self.T_registered_tof[:3, :3].astype(np.float32)
            moved = tuple(R[k, 0] * x + R[k, 1] * y + R[k, 2] for k in range(3))
            if len(self._moved) >= 4:
                self._moved.clear()
            self._moved[intrinsics] = moved
        return moved


@lru_cache(maxsize=4)
def _ray_planes(intrinsics: CameraIntrinsics) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """(H, W) float32 x/z and y/z of each pixel's ray (``pixel_rays``) and its length per mm of z, cached."""
    rays = pixel_rays(intrinsics)
    planes = (rays[..., 0].astype(np.float32), rays[..., 1].astype(np.float32),
              np.sqrt(1.0 + rays[..., 0] ** 2 + rays[..., 1] ** 2).astype(np.float32))
    for plane in planes:
        plane.setflags(write=False)
    return planes


def _concavity_weight(z: NDArray[np.float32], valid: NDArray[np.bool_]) -> NDArray[np.float32]:
    """0..1 per pixel: how deep a concave corner it sits in (see ``MULTIPATH_*``); 0 where not ``valid``."""
    w = valid.astype(np.float32)
    zf = np.where(valid, z, np.float32(0.0))

    def mean(size: int) -> NDArray[np.float32]:
        num = cv2.boxFilter(zf, -1, (size, size), normalize=False, borderType=cv2.BORDER_REPLICATE)
        den = cv2.boxFilter(w, -1, (size, size), normalize=False, borderType=cv2.BORDER_REPLICATE)
        return np.asarray(num / np.maximum(den, np.float32(1.0)), dtype=np.float32)

    depth_step = mean(MULTIPATH_NEAR_PX) - mean(MULTIPATH_FAR_PX)
    lo, hi = MULTIPATH_CUTOFF_MM
    weight = np.clip(depth_step * np.float32(1.0 / MULTIPATH_FULL_MM), 0.0, 1.0)
    weight *= np.clip((np.float32(hi) - depth_step) * np.float32(1.0 / (hi - lo)), 0.0, 1.0)
    weight[~valid] = 0.0
    return weight


def _project(X: NDArray[np.float32], Y: NDArray[np.float32], Z: NDArray[np.float32],
             intrinsics: CameraIntrinsics) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Pixel positions (u, v) of camera-frame points (X, Y, Z) through the lens (OpenCV's model)."""
    dist = np.asarray(intrinsics.dist_coeffs, dtype=np.float64).ravel()
    if len(dist) > 5:  # a rational or thin-prism model: leave it to OpenCV (slower)
        P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1).astype(np.float64).reshape(-1, 1, 3)
        pix, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), intrinsics.K, dist)
        pix = np.asarray(pix, dtype=np.float32).reshape(*X.shape, 2)
        return pix[..., 0], pix[..., 1]
    k1, k2, p1, p2, k3 = (np.float32(c) for c in np.pad(dist, (0, 5 - len(dist))))
    x, y = X / Z, Y / Z
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.float32(intrinsics.fx) * xd + np.float32(intrinsics.cx), np.float32(intrinsics.fy) * yd + np.float32(
        intrinsics.cy)


def _warp(z: NDArray[np.float32], valid: NDArray[np.bool_], moved_rays: tuple[NDArray[np.float32], ...],
          intrinsics: CameraIntrinsics, T: NDArray[np.float64]) -> NDArray[np.float32]:
    """Forward-warp depth ``z`` (H, W) by the rigid ``T`` (camera frame), z-buffered, cracks filled.

    ``moved_rays`` are the (H, W) components of ``T``'s rotation applied to each pixel's ray (x/z, y/z, 1)."""
    h, w = z.shape
    zf = np.asarray(z, dtype=np.float32)
    t = T[:3, 3].astype(np.float32)
    X, Y, Z = (zf * moved_rays[k] + t[k] for k in range(3))
    keep = valid & (Z > 1.0)
    Z = np.where(keep, Z, np.float32(1.0))
    u, v = _project(X, Y, Z, intrinsics)
    ui, vi = np.rint(u).astype(np.int32), np.rint(v).astype(np.int32)
    keep &= (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    out = np.full(h * w, np.inf, dtype=np.float32)
    np.minimum.at(out, (vi * w + ui)[keep], Z[keep])  # the z-buffer: the nearest surface wins
    out = out.reshape(h, w)
    # Cracks: a target no source landed on takes the source pixel its own displacement points back to.
    empty_v, empty_u = np.nonzero(np.isinf(out) & keep)
    if len(empty_v):
        su = np.rint(2 * empty_u - u[empty_v, empty_u]).astype(np.int64)
        sv = np.rint(2 * empty_v - v[empty_v, empty_u]).astype(np.int64)
        ok = (su >= 0) & (su < w) & (sv >= 0) & (sv < h)
        su, sv = su[ok], sv[ok]
        out[empty_v[ok], empty_u[ok]] = np.where(keep[sv, su], Z[sv, su], np.float32(np.inf))
    out[np.isinf(out)] = 0.0
    return out
