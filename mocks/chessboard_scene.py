"""A printed chessboard lying in the sim world, rendered by the sim camera for calibration.

Rendering is by inverse mapping, so it matches OpenCV's camera model exactly: every pixel is
undistorted (iteratively, to 1e-10 in normalised coordinates) into a ray, the ray is intersected with
the board plane, and the hit's board coordinates decide the colour. Edges are box-filtered over the
pixel's footprint on the board (an exact, separable antialiasing of the checker), then a mild optical
blur and sensor noise are added. Depth is the camera-frame z of the hit, in mm. Around the sheet the
board plane continues as a plain grey table, so the depth image has no holes under the board.

A real print is not its file: ``print_scale`` stretches it (printers and paper scale by a few tenths of
a percent), ``bow_mm`` bows the sheet (its centre stands above its edges; one refinement of the ray hit
on the bowed surface), and ``print_jitter_mm`` moves each printed square corner off the ideal grid (the
pattern between them is interpolated). ``corners_in_base`` and ``project_corners`` give the TRUE printed
corners; the calibration only knows the file (``BoardSpec``). ``realistic_optics`` renders through a
real colour camera instead of the ideal one: a Bayer mosaic demosaiced by OpenCV, a wider blur that grows
towards the image corners, uneven light (a gradient and vignetting), and shot noise, which together put
the detected corners 0.1-0.2 px from the true ones (the ideal optics: about 0.04 px).

Frames: ``T_base_board`` places the board frame (see ``calibration.board``) in the base frame; the
camera pose is ``T_base_camera`` (OpenCV camera frame). All mm.
"""

from __future__ import annotations

from collections import OrderedDict
from functools import lru_cache
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardSpec
from calibration.transforms import invert
from vision.capture import CameraIntrinsics

_RAY_CACHE: OrderedDict[CameraIntrinsics, NDArray[np.float64]] = OrderedDict()
_RAY_CACHE_SIZE = 4
WINDOW_STRIDE_PX = 8
"""The grid on which the sheet's image window is found (see ``ChessboardScene._sheet_window``)."""


def pixel_rays(intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(H, W, 2) normalised undistorted ray coordinates (x/z, y/z) of every pixel centre.

    Pixel centres sit at integer coordinates, as in OpenCV. Cached per intrinsics (it is the slow part).
    """
    cached = _RAY_CACHE.get(intrinsics)
    if cached is not None:
        _RAY_CACHE.move_to_end(intrinsics)
        return cached
    h, w = intrinsics.height, intrinsics.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    norm = cv2.undistortPoints(pix, intrinsics.K, intrinsics.dist_coeffs, criteria=criteria)
    rays = np.asarray(norm, dtype=np.float64).reshape(h, w, 2)
    rays.setflags(write=False)
    _RAY_CACHE[intrinsics] = rays
    if len(_RAY_CACHE) > _RAY_CACHE_SIZE:
        _RAY_CACHE.popitem(last=False)
    return rays


def _ramp(signed_dist: NDArray[np.float64], width: NDArray[np.float64]) -> NDArray[np.float64]:
    """Box-filtered step: 0..1 across an edge, for a pixel footprint ``width`` (mm) on the board."""
    return np.clip(0.5 + signed_dist / width, 0.0, 1.0)


def _soft_square_wave(coord: NDArray[np.float64], period: float, width: NDArray[np.float64]) -> NDArray[np.float64]:
    """Box-filtered square wave, +1 on even cells (floor(coord/period) even), -1 on odd ones."""
    cells = coord / period
    cell = np.floor(cells)
    parity = 1 - 2 * (cell % 2)  # +1 or -1, in the coordinates' own float type
    frac = cells - cell  # 0..1 within the cell
    dist_to_edge = np.minimum(frac, 1 - frac) * period  # >= 0, mm
    return parity * np.clip(2 * dist_to_edge / width, 0, 1)


class ChessboardScene:
    """A chessboard at ``T_base_board`` on a plain table, with the sensor's noise settings.

    ``black``/``white``/``background`` are grey levels (0-255); ``noise_sigma`` is the per-pixel sensor
    noise in grey levels; ``blur_sigma_px`` the optical blur; ``depth_noise_mm`` the ToF noise (σ, mm).
    The print's errors (``print_scale``, relative; ``bow_mm``; ``print_jitter_mm``, σ per axis, drawn
    from ``print_seed``) and ``realistic_optics``: see the module docstring.
    """

    def __init__(
        self,
        board: BoardSpec,
        T_base_board: NDArray[np.float64],
        *,
        black: float = 28.0,
        white: float = 215.0,
        background: float = 105.0,
        noise_sigma: float = 2.0,
        blur_sigma_px: float = 0.7,
        depth_noise_mm: float = 1.0,
        max_range_mm: float = 5000.0,
        print_scale: float = 0.0,
        bow_mm: float = 0.0,
        print_jitter_mm: float = 0.0,
        print_seed: int = 0,
        realistic_optics: bool = False,
    ) -> None:
        self.board = board
        self.T_base_board = np.array(T_base_board, dtype=float)
        self.black, self.white, self.background = black, white, background
        self.noise_sigma = noise_sigma
        self.blur_sigma_px = blur_sigma_px
        self.depth_noise_mm = depth_noise_mm
        self.max_range_mm = max_range_mm
        self.print_scale = float(print_scale)
        self.bow_mm = float(bow_mm)
        self.realistic_optics = realistic_optics
        # Offsets (mm) of every printed square corner, lattice x = -s .. cols*s, y = -s .. rows*s.
        lattice = (board.rows + 2, board.cols + 2, 2)
        self._jitter = (np.random.default_rng([0xB0A2D, int(print_seed)]).normal(0.0, print_jitter_mm, lattice)
                        if print_jitter_mm > 0 else np.zeros(lattice))

    @classmethod
    def for_world(cls, board: BoardSpec, T_base_board: NDArray[np.float64], errors: Any,
                  **kwargs: Any) -> ChessboardScene:
        """The board as one world's print (``mocks.sim_errors.SimErrors``: scale, bow, corner jitter, optics)."""
        return cls(board, T_base_board, print_scale=errors.board_scale, bow_mm=errors.board_bow_mm,
                   print_jitter_mm=errors.board_print_jitter_mm, print_seed=errors.seed or 0,
                   realistic_optics=errors.board_optics_realistic, **kwargs)

    # -- the print: file coordinates (what BoardSpec says) to where the ink really is (board frame, mm) ---------
    def _jitter_at(self, fx: NDArray[np.float64], fy: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                                                   NDArray[np.float64]]:
        """Bilinear interpolation of the corner offsets at file coordinates (fx, fy) (mm)."""
        s = self.board.square_mm
        rows, cols = self._jitter.shape[:2]
        gx = np.clip((fx + s) / s, 0.0, cols - 1.0)
        gy = np.clip((fy + s) / s, 0.0, rows - 1.0)
        ix, iy = np.minimum(gx.astype(np.intp), cols - 2), np.minimum(gy.astype(np.intp), rows - 2)  # gx, gy >= 0
        tx, ty = gx - ix, gy - iy
        at = iy * cols + ix  # flat index of each point's lower-left lattice corner: four flat gathers per axis
        out = []
        for k in range(2):
            j = self._jitter[..., k].ravel()
            out.append((1 - ty) * ((1 - tx) * j.take(at) + tx * j.take(at + 1))
                       + ty * ((1 - tx) * j.take(at + cols) + tx * j.take(at + cols + 1)))
        return out[0], out[1]

    def _bow_at(self, X: NDArray[np.float64], Y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Height (mm, board +z) of the bowed sheet at board-frame (X, Y); 0 off the sheet."""
        x_lo, x_hi, y_lo, y_hi = self.board.extent_mm()
        u = (2 * X - (x_lo + x_hi)) / (x_hi - x_lo)
        v = (2 * Y - (y_lo + y_hi)) / (y_hi - y_lo)
        return np.where((np.abs(u) < 1) & (np.abs(v) < 1), self.bow_mm * (1 - u * u) * (1 - v * v), 0.0)

    def printed_corners(self) -> NDArray[np.float64]:
        """(N, 3) where the inner corners really are on the sheet, board frame (mm), OpenCV order."""
        pts = self.board.corner_points().copy()
        jx, jy = self._jitter_at(pts[:, 0], pts[:, 1])
        pts[:, 0] = pts[:, 0] * (1 + self.print_scale) + jx
        pts[:, 1] = pts[:, 1] * (1 + self.print_scale) + jy
        pts[:, 2] = self._bow_at(pts[:, 0], pts[:, 1])
        return pts

    def corners_in_base(self) -> NDArray[np.float64]:
        """(N, 3) true inner-corner positions in the base frame (mm), OpenCV order."""
        pts = self.printed_corners()
        return pts @ self.T_base_board[:3, :3].T + self.T_base_board[:3, 3]

    def project_corners(self, T_base_camera: NDArray[np.float64], intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
        """(N, 2) true pixel positions of the inner corners (distorted image)."""
        T_camera_board = invert(T_base_camera) @ self.T_base_board
        rvec, _ = cv2.Rodrigues(T_camera_board[:3, :3])
        px, _ = cv2.projectPoints(self.printed_corners(), rvec, T_camera_board[:3, 3],
                                  intrinsics.K, intrinsics.dist_coeffs)
        return np.asarray(px, dtype=np.float64).reshape(-1, 2)

    def _board_xy(self, rays: NDArray[np.float64], lam: NDArray[np.float64], R: NDArray[np.float64],
                  o: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Board-frame (X, Y) (mm) where camera rays ``rays`` (..., 2) meet the board at camera depth ``lam``."""
        X = o[0] + lam * (R[0, 0] * rays[..., 0] + R[0, 1] * rays[..., 1] + R[0, 2])
        Y = o[1] + lam * (R[1, 0] * rays[..., 0] + R[1, 1] * rays[..., 1] + R[1, 2])
        return X, Y

    def _sheet_window(self, rays: NDArray[np.float64], lam: NDArray[np.float64], hit: NDArray[np.bool_],
                      R: NDArray[np.float64], o: NDArray[np.float64]) -> tuple[slice, slice] | None:
        """The image rectangle holding every pixel within two squares of the sheet, or None if none is.

        Found on a grid of every ``WINDOW_STRIDE_PX``-th pixel and grown by two strides, so it holds the
        whole padded sheet (its image is smooth and far wider than a stride), at a 1/64 of the cost."""
        k = WINDOW_STRIDE_PX
        X, Y = self._board_xy(rays[::k, ::k], lam[::k, ::k], R, o)
        sx_lo, sx_hi, sy_lo, sy_hi = self.board.extent_mm()
        pad = 2.0 * self.board.square_mm
        half_x, half_y = (sx_hi - sx_lo) / 2 + pad, (sy_hi - sy_lo) / 2 + pad
        near = hit[::k, ::k] & (np.abs(X - (sx_lo + sx_hi) / 2) < half_x) & (np.abs(Y - (sy_lo + sy_hi) / 2) < half_y)
        rows, cols = np.flatnonzero(near.any(axis=1)), np.flatnonzero(near.any(axis=0))
        if rows.size == 0:
            return None
        h, w = lam.shape
        r0, r1 = max(0, (rows[0] - 2) * k), min(h, (rows[-1] + 2) * k + 1)
        c0, c1 = max(0, (cols[0] - 2) * k), min(w, (cols[-1] + 2) * k + 1)
        if r1 - r0 < 2 or c1 - c0 < 2:
            return None
        return slice(r0, r1), slice(c0, c1)

    def _shade_window(self, rays: NDArray[np.float64], lam: NDArray[np.float64], dz: NDArray[np.float64],
                      R: NDArray[np.float64], o: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                                              NDArray[np.float64]]:
        """(depth, grey) over one window of rays: the bowed sheet's depth and the antialiased print."""
        X, Y = self._board_xy(rays, lam, R, o)
        if self.bow_mm != 0.0:  # the ray meets the bowed sheet this much nearer (one step is exact to µm)
            with np.errstate(divide="ignore", invalid="ignore"):
                lam = np.where(lam > 0, lam + self._bow_at(X, Y) / dz, 0.0)
            X, Y = self._board_xy(rays, lam, R, o)
        b, s = self.board, self.board.square_mm
        sx_lo, sx_hi, sy_lo, sy_hi = b.extent_mm()
        if self.print_scale != 0.0 or np.any(self._jitter):
            # Back to the file's coordinates: where on the file this bit of ink was meant to be.
            fx, fy = X / (1 + self.print_scale), Y / (1 + self.print_scale)
            jx, jy = self._jitter_at(fx, fy)
            X, Y = fx - jx / (1 + self.print_scale), fy - jy / (1 + self.print_scale)
        # Shading needs far less than float64 (grey levels to 1e-3; mm on the board to 1e-4): float32 halves
        # the memory traffic of the passes below, which are the render's cost.
        X, Y = X.astype(np.float32), Y.astype(np.float32)
        # Pixel footprint on the board (mm): how far X and Y move across one pixel.
        dXv, dXu = np.gradient(X)
        dYv, dYu = np.gradient(Y)
        wx = np.clip(np.abs(dXu) + np.abs(dXv), 1e-3, 1e3)
        wy = np.clip(np.abs(dYu) + np.abs(dYv), 1e-3, 1e3)
        checker = _soft_square_wave(X + s, s, wx) * _soft_square_wave(Y + s, s, wy)  # +1 on black
        x_lo, x_hi, y_lo, y_hi = -s, b.cols * s, -s, b.rows * s
        in_squares = (_ramp(X - x_lo, wx) * _ramp(x_hi - X, wx)) * (_ramp(Y - y_lo, wy) * _ramp(y_hi - Y, wy))
        on_sheet = (_ramp(X - sx_lo, wx) * _ramp(sx_hi - X, wx)) * (_ramp(Y - sy_lo, wy) * _ramp(sy_hi - Y, wy))
        board_grey = self.white - (self.white - self.black) * in_squares * (1.0 + checker) / 2.0
        return lam, on_sheet * board_grey + (1.0 - on_sheet) * self.background

    def render_arrays(
        self, T_base_camera: NDArray[np.float64], intrinsics: CameraIntrinsics, rng: np.random.Generator
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint16], dict[str, Any]]:
        """Render (bgr (H,W,3) uint8, depth (H,W) uint16 mm, truth) for a camera at ``T_base_camera``."""
        rays = pixel_rays(intrinsics)
        T_board_camera = invert(self.T_base_board) @ np.asarray(T_base_camera, dtype=float)
        R, o = T_board_camera[:3, :3], T_board_camera[:3, 3]
        # Ray direction in the board frame for camera ray (x, y, 1).
        dz = R[2, 0] * rays[..., 0] + R[2, 1] * rays[..., 1] + R[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -o[2] / dz  # camera-frame z of the hit, since the camera ray has z = 1
        hit = np.isfinite(lam) & (lam > 0) & (lam < self.max_range_mm)
        lam = np.where(hit, lam, 0.0)
        grey = np.where(hit, self.background, self.background * 0.5)
        # Shade only the pixels around the sheet (the expensive part); the rest is plain table.
        win = self._sheet_window(rays, lam, hit, R, o)
        if win is not None:
            lam_w, shaded = self._shade_window(rays[win], lam[win], dz[win], R, o)
            lam[win] = np.where(hit[win], lam_w, lam[win])
            grey[win] = np.where(hit[win], shaded, grey[win])
        grey = grey.astype(np.float32)
        tint = np.array([1.0, 0.98, 0.95], dtype=np.float32)  # a warm light: the channels differ slightly
        if self.realistic_optics:
            bgr = _real_colour_camera(grey, tint, rng)
        else:
            if self.blur_sigma_px > 0:
                grey = cv2.GaussianBlur(grey, (0, 0), self.blur_sigma_px)
            if self.noise_sigma > 0:
                grey = grey + np.float32(self.noise_sigma) * rng.standard_normal(grey.shape, dtype=np.float32)
            bgr = np.clip(np.rint(grey[..., None] * tint), 0, 255).astype(np.uint8)

        depth_mm = lam
        if self.depth_noise_mm > 0:
            depth_mm = lam + self.depth_noise_mm * rng.standard_normal(lam.shape, dtype=np.float32)
        depth = np.where(hit, np.clip(np.rint(depth_mm), 0, 65535), 0).astype(np.uint16)

        b = self.board
        corners_px = self.project_corners(T_base_camera, intrinsics)
        inside = bool(np.all((corners_px >= 0) & (corners_px <= [intrinsics.width - 1, intrinsics.height - 1])))
        truth: dict[str, Any] = {
            "kind": "chessboard",
            "board": {"cols": b.cols, "rows": b.rows, "square_mm": b.square_mm, "margin_mm": b.margin_mm},
            "T_base_board": self.T_base_board.tolist(),
            "T_base_camera": np.asarray(T_base_camera, dtype=float).tolist(),
            "corners_px": corners_px.tolist(),
            "all_corners_in_image": inside,
        }
        return bgr, depth, truth

    def render(self, T_base_camera: NDArray[np.float64], intrinsics: CameraIntrinsics,
               rng: np.random.Generator) -> Any:
        """Render one view as a ``mocks.renderer.RenderedView`` (rgb BGR uint8, depth uint16 mm, truth)."""
        from mocks.renderer import RenderedView  # owned by the scene renderer; imported lazily

        bgr, depth, truth = self.render_arrays(T_base_camera, intrinsics, rng)
        return RenderedView(rgb=bgr, depth=depth, truth=truth)


REAL_BLUR_SIGMA_PX = (1.0, 1.6)
"""A real lens's blur, σ at the image centre and in its corners (px)."""
REAL_LIGHT_GRADIENT = 0.15
"""Light falls off by up to this fraction across the image (a lamp to one side), and vignetting adds more."""
REAL_READ_NOISE = 2.0
REAL_SHOT_NOISE_AT_WHITE = 5.0
"""Sensor noise (grey levels): a read-noise floor, and shot noise growing with the square root of the signal."""


@lru_cache(maxsize=4)
def _image_fields(h: int, w: int) -> tuple[NDArray[np.float32], ...]:
    """Per-pixel fields of an (h, w) image that every frame of a real colour camera uses: the pixel's
    position from the centre as a fraction of the image (u, v, as (1, w) and (h, 1) rows), the vignetting,
    and the weight of the corners' blur (both from the squared radius: 0 at the centre, 2 in the corners)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((u - w / 2) / (w / 2)) ** 2 + ((v - h / 2) / (h / 2)) ** 2
    fields = (u[:1] / w - 0.5, v[:, :1] / h - 0.5, 1.0 - 0.08 * r2, np.clip(r2 / 2.0, 0.0, 1.0))
    for f in fields:
        f.setflags(write=False)
    return fields


def _real_colour_camera(grey: NDArray[np.float32], tint: NDArray[np.float32],
                        rng: np.random.Generator) -> NDArray[np.uint8]:
    """Grey radiance (H, W) through a real colour camera: blur growing off-axis, uneven light, a Bayer
    mosaic with shot and read noise, demosaiced by OpenCV's bilinear demosaic. Returns BGR uint8."""
    h, w = grey.shape
    u_rel, v_rel, vignette, weight = _image_fields(h, w)
    angle = rng.uniform(0.0, 2 * np.pi)
    gradient = 1.0 - REAL_LIGHT_GRADIENT * 0.5 * (1.0 + (np.cos(angle) * u_rel + np.sin(angle) * v_rel))
    light = (gradient * vignette).astype(np.float32)
    sharp = cv2.GaussianBlur(grey, (0, 0), REAL_BLUR_SIGMA_PX[0])
    soft = cv2.GaussianBlur(grey, (0, 0), REAL_BLUR_SIGMA_PX[1])
    radiance = (sharp * (1 - weight) + soft * weight) * light
    mosaic = np.empty((h, w), np.float32)  # BGGR: B at (even, even), G at (even, odd) and (odd, even), R at (odd, odd)
    mosaic[0::2, 0::2] = radiance[0::2, 0::2] * tint[0]
    mosaic[0::2, 1::2] = radiance[0::2, 1::2] * tint[1]
    mosaic[1::2, 0::2] = radiance[1::2, 0::2] * tint[1]
    mosaic[1::2, 1::2] = radiance[1::2, 1::2] * tint[2]
    sigma = np.sqrt(REAL_READ_NOISE**2 + REAL_SHOT_NOISE_AT_WHITE**2 * np.maximum(mosaic, 0.0) / 215.0)
    noisy = mosaic + sigma * rng.standard_normal(mosaic.shape, dtype=np.float32)
    raw = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return np.asarray(cv2.cvtColor(raw, cv2.COLOR_BayerRG2BGR), dtype=np.uint8)


__all__ = ["REAL_BLUR_SIGMA_PX", "REAL_LIGHT_GRADIENT", "REAL_READ_NOISE", "REAL_SHOT_NOISE_AT_WHITE",
           "ChessboardScene", "pixel_rays"]
