"""Camera rays and projection for the sim renderer, through the real lens model.

Each pixel's ray is found by *undistorting* the pixel grid with the intrinsics' own distortion
coefficients, so a straight bar is drawn exactly as curved as the lens (and ``cv2.projectPoints``)
would show it. Rays are in the OpenCV camera frame (x right, y down, z forward) and scaled so that
their z component is 1: the ray parameter of a hit is then its z-depth in millimetres.

Projection of 3D points goes through ``cv2.projectPoints`` with the same coefficients; points far
outside the field of view, where the distortion polynomial folds back on itself, are flagged invalid
so that they can't be drawn into the image by mistake.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from itertools import pairwise

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import RectBivariateSpline

from vision.capture import CameraIntrinsics

NEAR_MM = 20.0
"""Points closer than this in front of the camera are not projected (mm)."""


@dataclass(frozen=True)
class RayGrid:
    """Per-pixel rays of one set of intrinsics.

    ``xy`` is (H*W, 2): the normalised, undistorted image coordinates (x/z, y/z) of each pixel centre,
    row-major. ``max_radius`` is the largest normalised radius inside the image; projections beyond
    ``1.25 * max_radius`` are treated as invalid (outside the lens's monotonic range).
    """

    width: int
    height: int
    xy: NDArray[np.float64]
    max_radius: float
    directions: NDArray[np.float32]
    """(H*W, 3) ray directions in the camera frame with z = 1 (read-only). float32: its 1e-7 relative
    error is far below a micrometre at these ranges, and it halves the per-frame memory traffic."""
    inverse_length: NDArray[np.float32]
    """(H*W,) 1 / |direction|: rotation-invariant, so unit view vectors need no per-frame square root."""
    vignette: NDArray[np.float32]
    """(H, W) relative illumination of the lens (1 on axis, about 0.72 in the corners)."""
    x: NDArray[np.float64]
    """(H*W,) ``xy[:, 0]``, contiguous: the ray casters evaluate per-pixel polynomials in x and y."""
    y: NDArray[np.float64]
    """(H*W,) ``xy[:, 1]``, contiguous."""
    col_x_range: NDArray[np.float64]
    """(W, 2) least and greatest x over each pixel column: bounds a selection by x to columns."""
    row_y_range: NDArray[np.float64]
    """(H, 2) least and greatest y over each pixel row."""

    def pixels_in_xy_box(self, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.intp]:
        """Flat indices (row-major) of the pixels whose ray's (x, y) lies in the box ``lo``..``hi``.

        Only the window of columns and rows whose ranges meet the box is tested, exactly as a test of
        every pixel would (the lens bends the grid, so the window is a bound, not the answer).
        """
        cols = np.flatnonzero((self.col_x_range[:, 1] >= lo[0]) & (self.col_x_range[:, 0] <= hi[0]))
        rows = np.flatnonzero((self.row_y_range[:, 1] >= lo[1]) & (self.row_y_range[:, 0] <= hi[1]))
        if len(cols) == 0 or len(rows) == 0:
            return np.zeros(0, np.intp)
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
        x = self.x.reshape(self.height, self.width)[r0:r1, c0:c1]
        y = self.y.reshape(self.height, self.width)[r0:r1, c0:c1]
        v, u = np.nonzero((x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]))
        return np.asarray((v + r0) * self.width + (u + c0), dtype=np.intp)


COARSE_STEP_PX = 8
"""The undistortion is solved exactly on a grid this coarse, splined to every pixel, then polished."""


@lru_cache(maxsize=4)
def ray_grid(intrinsics: CameraIntrinsics) -> RayGrid:
    """The rays of every pixel centre, cached per intrinsics (which are immutable and hashable)."""
    w, h = intrinsics.width, intrinsics.height
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.column_stack([u.ravel(), v.ravel()])
    if intrinsics.distortion:
        uc = np.linspace(0.0, w - 1.0, max(int(np.ceil((w - 1) / COARSE_STEP_PX)) + 1, 4))
        vc = np.linspace(0.0, h - 1.0, max(int(np.ceil((h - 1) / COARSE_STEP_PX)) + 1, 4))
        cu, cv = np.meshgrid(uc, vc)
        coarse = undistort_pixels(np.column_stack([cu.ravel(), cv.ravel()]), intrinsics)
        guess = np.column_stack([
            RectBivariateSpline(vc, uc, coarse[:, k].reshape(len(vc), len(uc)))(
                np.arange(h, dtype=np.float64), np.arange(w, dtype=np.float64)).ravel()
            for k in (0, 1)])
        xy = _newton_polish(pix, guess, intrinsics)
    else:
        xy = np.column_stack([(pix[:, 0] - intrinsics.cx) / intrinsics.fx, (pix[:, 1] - intrinsics.cy) / intrinsics.fy])
    xy.setflags(write=False)
    directions = np.column_stack([xy, np.ones(len(xy))]).astype(np.float32)
    directions.setflags(write=False)
    r2 = xy[:, 0] ** 2 + xy[:, 1] ** 2
    max_radius = float(np.sqrt(np.max(r2)))
    inverse_length = (1.0 / np.sqrt(1.0 + r2)).astype(np.float32)
    vignette = (1.0 - 0.28 * r2 / max(max_radius, 1e-6) ** 2).reshape(h, w).astype(np.float32)
    x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    x_img, y_img = x.reshape(h, w), y.reshape(h, w)
    col_x = np.column_stack([x_img.min(axis=0), x_img.max(axis=0)])
    row_y = np.column_stack([y_img.min(axis=1), y_img.max(axis=1)])
    for arr in (inverse_length, vignette, x, y, col_x, row_y):
        arr.setflags(write=False)
    return RayGrid(w, h, xy, max_radius, directions, inverse_length, vignette, x, y, col_x, row_y)


@lru_cache(maxsize=64)
def max_field_radius(intrinsics: CameraIntrinsics) -> float:
    """The largest normalised (undistorted) radius of any pixel: the half field of view is its arctan.

    Only the image border is undistorted; with a monotonic lens the extreme lies there. Cached per
    intrinsics: every rendered frame's truth needs it.
    """
    w, h = intrinsics.width, intrinsics.height
    u = np.arange(w, dtype=np.float64)
    v = np.arange(h, dtype=np.float64)
    border = np.concatenate([np.column_stack([u, np.zeros(w)]), np.column_stack([u, np.full(w, h - 1.0)]),
                             np.column_stack([np.zeros(h), v]), np.column_stack([np.full(h, w - 1.0), v])])
    xy = undistort_pixels(border, intrinsics)
    return float(np.max(np.hypot(xy[:, 0], xy[:, 1])))


def undistort_pixels(pix: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """Normalised undistorted coordinates (N, 2) of distorted pixels (N, 2).

    OpenCV's iterative undistortion, followed by Newton steps against the forward lens model so the
    round trip pixel -> ray -> pixel is exact to well under a thousandth of a pixel.
    """
    pix = np.asarray(pix, dtype=np.float64).reshape(-1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)
    xy = np.asarray(cv2.undistortPoints(pix.reshape(-1, 1, 2), intrinsics.K, intrinsics.dist_coeffs,
                                        criteria=criteria).reshape(-1, 2), dtype=np.float64)
    if not intrinsics.distortion:
        return xy
    return _newton_polish(pix, xy, intrinsics)


def _newton_polish(pix: NDArray[np.float64], xy: NDArray[np.float64],
                   intrinsics: CameraIntrinsics, tol_px: float = 1e-6) -> NDArray[np.float64]:
    """Newton steps on the points whose forward projection misses their pixel by more than ``tol_px``."""
    xy = np.array(xy, dtype=np.float64)
    active = np.arange(len(xy))
    for _ in range(5):
        residual = pix[active] - distort_normalised(xy[active], intrinsics)
        keep = np.max(np.abs(residual), axis=1) > tol_px
        active, residual = active[keep], residual[keep]
        if len(active) == 0:
            break
        _, jac = _distort_with_jacobian(xy[active], intrinsics)
        a, b, c, d = jac[:, 0, 0], jac[:, 0, 1], jac[:, 1, 0], jac[:, 1, 1]
        det = a * d - b * c
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        xy[active, 0] += (d * residual[:, 0] - b * residual[:, 1]) / det
        xy[active, 1] += (-c * residual[:, 0] + a * residual[:, 1]) / det
    return xy


def _distort_with_jacobian(
    xy: NDArray[np.float64], intrinsics: CameraIntrinsics
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixels of normalised points and the numerical 2x2 Jacobian d(pixel)/d(xy)."""
    eps = 1e-7
    base = distort_normalised(xy, intrinsics)
    jx = (distort_normalised(xy + np.array([eps, 0.0]), intrinsics) - base) / eps
    jy = (distort_normalised(xy + np.array([0.0, eps]), intrinsics) - base) / eps
    return base, np.stack([jx, jy], axis=2)


def distort_normalised(xy: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """Pixels (N, 2) of normalised undistorted coordinates (N, 2): OpenCV's lens model.

    Written out in numpy for up to 12 coefficients (radial, tangential, rational, thin prism), which is
    many times faster than ``cv2.projectPoints`` on a million points; the tilted-sensor model (14
    coefficients) goes through ``cv2.projectPoints``. Tests check the two agree.
    """
    xy = np.asarray(xy, dtype=np.float64)
    dist = intrinsics.distortion
    if len(dist) > 12:
        pts = np.column_stack([xy, np.ones(len(xy))]).reshape(-1, 1, 3)
        zero = np.zeros(3)
        out, _ = cv2.projectPoints(pts, zero, zero, intrinsics.K, intrinsics.dist_coeffs)
        return np.asarray(out.reshape(-1, 2), dtype=np.float64)
    k = np.zeros(12)
    k[: len(dist)] = dist
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = k
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r4 = r2 * r2
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4
    return np.column_stack([intrinsics.fx * xd + intrinsics.cx, intrinsics.fy * yd + intrinsics.cy])


def project_camera_points(
    points_camera: NDArray[np.float64], intrinsics: CameraIntrinsics, max_radius: float | None = None
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Distorted pixels (N, 2) of camera-frame points (N, 3, mm) and a validity mask.

    A point is invalid when it is behind or too near the camera, or (if ``max_radius`` is given) so far
    off-axis that the distortion polynomial is no longer trustworthy.
    """
    pts = np.asarray(points_camera, dtype=np.float64).reshape(-1, 3)
    z = pts[:, 2]
    valid = z > NEAR_MM
    safe_z = np.where(valid, z, 1.0)
    xy = pts[:, :2] / safe_z[:, None]
    if max_radius is not None:
        valid &= np.hypot(xy[:, 0], xy[:, 1]) <= 1.25 * max_radius
    xy = np.where(valid[:, None], xy, 0.0)
    return distort_normalised(xy, intrinsics), valid


def project_polylines(
    polylines: list[NDArray[np.float64]], T_camera_frame: NDArray[np.float64], intrinsics: CameraIntrinsics,
    max_radius: float,
) -> list[tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]]:
    """Project many (n_i, 3) polylines (in a frame mapped to the camera by ``T_camera_frame``) at once.

    Returns, per polyline: distorted pixels (n_i, 2), validity (n_i,), camera z (n_i,) in mm.
    """
    if not polylines:
        return []
    sizes = np.cumsum([0, *[len(p) for p in polylines]])
    pts = np.concatenate(polylines)
    cam = pts @ np.asarray(T_camera_frame)[:3, :3].T + np.asarray(T_camera_frame)[:3, 3]
    pix, valid = project_camera_points(cam, intrinsics, max_radius)
    return [(pix[a:b], valid[a:b], cam[a:b, 2]) for a, b in pairwise(sizes)]


def rotate_rows(vectors: NDArray[np.floating], R: NDArray[np.float64]) -> NDArray[np.floating]:
    """``vectors @ R.T`` for (N, 3) rows, in the rows' own dtype.

    Large float arrays go through ``cv2.transform``: one pass in C over interleaved rows, many times
    faster than numpy's strided column arithmetic and never waiting on a multi-threaded BLAS (which on
    a loaded machine costs more than the arithmetic). Small or other arrays are written out in numpy.
    """
    v = np.asarray(vectors)
    if v.ndim == 2 and v.shape[1] == 3 and len(v) >= 64 and v.dtype in (np.float32, np.float64):
        out = cv2.transform(np.ascontiguousarray(v).reshape(-1, 1, 3), np.asarray(R, dtype=np.float64))
        return np.asarray(out.reshape(-1, 3))
    R = np.asarray(R, dtype=v.dtype)
    rows = v[:, 0:1] * R[:, 0]
    rows += v[:, 1:2] * R[:, 1]
    rows += v[:, 2:3] * R[:, 2]
    return rows


def draw_band(label: NDArray[np.int32], pixels: NDArray[np.float64], valid: NDArray[np.bool_],
              thickness_px: float, value: int) -> None:
    """Rasterise a thick polyline through the valid runs of ``pixels`` into ``label`` (in place).

    The band is only a *candidate* region: every pixel inside it is then tested exactly, so it just has
    to be wide enough to contain the object's true silhouette.
    """
    thickness = int(min(max(np.ceil(thickness_px), 1), 255))
    h, w = label.shape
    # Runs of consecutive valid samples: each is drawn as its own polyline.
    edges = np.diff(np.concatenate([[0], valid.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    # Clip wildly outside coordinates; OpenCV's drawing uses fixed-point arithmetic.
    fixed = np.round(np.clip(pixels, [-4 * w, -4 * h], [5 * w, 5 * h]) * 16).astype(np.int32)
    runs = [fixed[a:b] for a, b in zip(starts, stops, strict=True)]
    if runs:
        cv2.polylines(label, runs, False, (int(value),), thickness, cv2.LINE_8, 4)
