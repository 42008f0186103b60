"""Depth samples of the board for the ToF depth correction's fit (``calibration.depth_fit``): in one
view, measured depths at pixels on the board, each with the reference z where its ray meets the board.

The reference is the board: each sampled pixel's ray meets the board's real surface (its plane from PnP,
and, when known, its bow), in the camera frame. PnP distance scales with the board's print scale, so the
caller must pass a T_camera_board computed with the board's MEASURED size and shape, or a 0.2 % print
error becomes a 0.2 % depth scale error.

Units: mm; (x, y) are undistorted normalised image coordinates of the OpenCV camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibration.board import BoardObservation
from calibration.depth_model import DepthCalibrationError, normalised_pixel_grid
from calibration.transforms import Matrix4
from vision.capture import CameraIntrinsics


@dataclass(frozen=True)
class DepthSamples:
    """Depth samples of one view: measured depth ``depth_mm`` (N,), normalised coordinates ``x``, ``y``
    (N,), and the reference z ``z_ref_mm`` (N,) where the pixel's ray meets the board plane."""

    depth_mm: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    z_ref_mm: NDArray[np.float64]

    def __post_init__(self) -> None:
        n = len(self.depth_mm)
        if not (len(self.x) == len(self.y) == len(self.z_ref_mm) == n):
            raise DepthCalibrationError("depth samples: arrays of different lengths")

    def __len__(self) -> int:
        return len(self.depth_mm)


@dataclass(frozen=True)
class BoardSurface:
    """The board's real surface as a height field in its own frame: ``z_mm`` (rows, cols) at the grid
    ``xs_mm`` (cols,) × ``ys_mm`` (rows,) (the refined corners; a bowed print stands off its plane)."""

    xs_mm: NDArray[np.float64]
    ys_mm: NDArray[np.float64]
    z_mm: NDArray[np.float64]

    @classmethod
    def from_corners(cls, corners_mm: ArrayLike, cols: int, rows: int) -> BoardSurface:
        """From (cols·rows, 3) corners in OpenCV's row-major order (board frame, mm)."""
        c = np.asarray(corners_mm, dtype=float).reshape(rows, cols, 3)
        return cls(c[0, :, 0].copy(), c[:, 0, 1].copy(), c[:, :, 2].copy())

    def height(self, X: NDArray[np.float64], Y: NDArray[np.float64]) -> NDArray[np.float64]:
        """The surface's z (mm) at board-frame (X, Y), bilinear between corners, held at the edges."""
        from scipy.interpolate import RegularGridInterpolator

        interp = RegularGridInterpolator((self.ys_mm, self.xs_mm), self.z_mm, bounds_error=False, fill_value=None)
        Yc = np.clip(Y, self.ys_mm.min(), self.ys_mm.max())
        Xc = np.clip(X, self.xs_mm.min(), self.xs_mm.max())
        return np.asarray(interp(np.column_stack([Yc, Xc])), dtype=float)


def board_plane_samples(observation: BoardObservation, depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
                        T_camera_board: Matrix4, *, surface: BoardSurface | None = None, stride_px: int = 6,
                        inset: float = 0.1, max_samples: int = 2000,
                        rng: np.random.Generator | None = None) -> DepthSamples:
    """Samples of the board in one view: every ``stride_px``-th pixel inside the detected corners'
    outline (pulled ``inset`` of the way towards its centre, away from the sheet's edges where a ToF
    mixes the board with the table), with a valid depth, at most ``max_samples`` (a random subset). The
    reference z is where the pixel's ray meets the board: its plane, or with ``surface`` its real
    (bowed) surface.

    ``T_camera_board`` must come from the board's metric size (see the module docstring), and
    ``surface`` be in the same board frame.

    Raises:
        DepthCalibrationError: the depth image does not match the intrinsics, or no valid return.
    """
    d_img = np.asarray(depth)
    if d_img.shape != (intrinsics.height, intrinsics.width):
        raise DepthCalibrationError(f"depth image {d_img.shape} does not match the intrinsics "
                                    f"({intrinsics.height}, {intrinsics.width})")
    img = observation.image_points
    hull = cv2.convexHull(img.astype(np.float32)).reshape(-1, 2)
    centre = hull.mean(axis=0)
    hull = centre + (hull - centre) * (1.0 - inset)
    mask = np.zeros(d_img.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.rint(hull).astype(np.int32), 1)
    grid = np.zeros_like(mask)
    grid[::stride_px, ::stride_px] = 1
    v, u = np.nonzero(mask & grid & (d_img > 0))
    if len(u) == 0:
        raise DepthCalibrationError("no valid depth return on the board")
    if len(u) > max_samples:
        keep = (rng or np.random.default_rng(0)).choice(len(u), max_samples, replace=False)
        u, v = u[keep], v[keep]
    rays = normalised_pixel_grid(intrinsics)[v, u]
    n = T_camera_board[:3, 2]
    dist = float(n @ T_camera_board[:3, 3])
    denom = rays @ n[:2] + n[2]
    z_ref = dist / denom
    if surface is not None:  # one step onto the bowed surface (its slope is tiny: one step is exact to µm)
        R, t = T_camera_board[:3, :3], T_camera_board[:3, 3]
        hit = np.column_stack([rays * z_ref[:, None], z_ref]) - t
        board_xy = hit @ R[:, :2]
        z_ref = (dist + surface.height(board_xy[:, 0], board_xy[:, 1])) / denom
    return DepthSamples(d_img[v, u].astype(float), rays[:, 0].copy(), rays[:, 1].copy(), z_ref)



__all__ = ["BoardSurface", "DepthSamples", "board_plane_samples"]
