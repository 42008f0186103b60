"""ToF depth calibration: the correction from the depth a ToF camera reports to the true camera-frame z.

A ToF camera measures range (the phase of light along each pixel's ray), and its errors are errors of
range: a constant (a few mm), a scale (its datasheet's ~1 % accuracy class), and a periodic "wiggling"
of a millimetre or two that depends on the range (the modulation's harmonics). Its depth image holds z
(the range divided by the ray's length L = √(1 + x² + y²) at normalised image coordinates (x, y)), so a
constant range offset reads 20 % smaller in z in the image's corners than at its centre. Through its
registration to the colour image it also gets a slight tilt: a rotation of the ToF-to-RGB extrinsic by
ω puts a depth error of about z·(ω_x·y − ω_y·x). The correction of a measured depth d (mm) at (x, y) is

    z = f(d·L) / L + d · (g_x · x + g_y · y)

where f maps measured range to true range: a cubic spline (a P-spline: B-splines on evenly spaced
knots with a penalty on second differences, Eilers & Marx 1996, so that a large penalty leaves a
straight line: offset and scale only), and g are the tilt gains. Beyond the calibrated range f continues
as the straight line fitted over the range (the wiggling is unknown there).

The fit against board views is ``calibration.depth_fit``.

Units: mm; (x, y) are undistorted normalised image coordinates (x/z, y/z) of the OpenCV camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BSpline

from vision.capture import CameraIntrinsics

DEGREE = 3
_MAX_DEPTH = 65535
_LUT_STEP_MM = 1.0
_LUT_MAX_RANGE_MM = 1.8 * _MAX_DEPTH  # a uint16 depth at the widest lens's corner rays


class DepthCalibrationError(ValueError):
    """The depth samples cannot calibrate the depth (too few views, too narrow a depth range, bad data)."""


@dataclass(frozen=True, eq=False)
class DepthModel:
    """The correction z = f(d·L)/L + d·(g_x·x + g_y·y) (mm), see the module docstring.

    ``knots_mm``: the spline's full knot vector (mm of measured range); ``coefficients_mm`` its B-spline
    coefficients (mm of true range); an empty knot vector means f is the straight line alone. ``line`` =
    (a0, a1): the straight line f(r) = a0 + a1·r that f follows outside ``range_mm`` = (lo, hi), the
    measured ranges the fit saw. ``tilt`` = (g_x, g_y), dimensionless gains per unit of normalised image
    coordinate.
    """

    line: tuple[float, float] = (0.0, 1.0)
    tilt: tuple[float, float] = (0.0, 0.0)
    range_mm: tuple[float, float] = (0.0, float(_MAX_DEPTH))
    knots_mm: tuple[float, ...] = ()
    coefficients_mm: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        values = (*self.line, *self.tilt, *self.range_mm, *self.knots_mm, *self.coefficients_mm)
        if not all(np.isfinite(v) for v in values):
            raise DepthCalibrationError("depth model: every number must be finite")
        if len(self.line) != 2 or len(self.tilt) != 2 or len(self.range_mm) != 2:
            raise DepthCalibrationError("depth model: line, tilt and range_mm take two numbers each")
        if not 0.5 < self.line[1] < 2.0:
            raise DepthCalibrationError(f"depth model: scale {self.line[1]} is not plausible (0.5-2)")
        lo, hi = self.range_mm
        if not 0 <= lo < hi:
            raise DepthCalibrationError(f"depth model: range {self.range_mm} is not an interval of depths")
        if self.knots_mm:
            t = np.asarray(self.knots_mm)
            if np.any(np.diff(t) < 0) or len(self.coefficients_mm) != len(t) - DEGREE - 1:
                raise DepthCalibrationError("depth model: knots must increase and number coefficients + 4")
        elif self.coefficients_mm:
            raise DepthCalibrationError("depth model: coefficients without knots")

    @classmethod
    def identity(cls) -> DepthModel:
        """No correction (z = d)."""
        return cls()

    @property
    def is_identity(self) -> bool:
        return self.line == (0.0, 1.0) and self.tilt == (0.0, 0.0) and not self.knots_mm

    @property
    def sensor_scale(self) -> float:
        """How much longer than the truth the sensor reads (1.01 = 1 % long), from the straight line."""
        return 1.0 / self.line[1]

    @property
    def sensor_offset_mm(self) -> float:
        """The sensor's constant range error (mm) in r_measured ≈ sensor_scale·r + sensor_offset_mm."""
        return -self.line[0] / self.line[1]

    def f(self, range_mm: ArrayLike) -> NDArray[np.float64]:
        """The range correction f(r) (mm of true range) for measured ranges ``range_mm``."""
        d = np.asarray(range_mm, dtype=float)
        a0, a1 = self.line
        out = a0 + a1 * d
        if self.knots_mm:
            lo, hi = self.range_mm
            inside = (d >= lo) & (d <= hi)
            spline = BSpline(np.asarray(self.knots_mm), np.asarray(self.coefficients_mm), DEGREE, extrapolate=False)
            out = np.where(inside, spline(np.clip(d, lo, hi)), out)
            # Continuous at the ends: beyond the range, the line shifted to meet the spline's end value.
            for end in (lo, hi):
                gap = float(spline(np.array([end]))[0]) - (a0 + a1 * end)
                side = d < lo if end == lo else d > hi
                out = np.where(side, out + gap, out)
        return np.asarray(out, dtype=float)

    def correct_mm(self, depth_mm: ArrayLike, x: ArrayLike = 0.0, y: ArrayLike = 0.0) -> NDArray[np.float64]:
        """Corrected z (mm, float) for measured depths at normalised image coordinates (x, y)."""
        d = np.asarray(depth_mm, dtype=float)
        xa, ya = np.asarray(x, float), np.asarray(y, float)
        L = np.sqrt(1.0 + xa * xa + ya * ya)
        return self.f(d * L) / L + d * (self.tilt[0] * xa + self.tilt[1] * ya)

    @cached_property
    def _range_table(self) -> NDArray[np.float64]:
        """f on a 1 mm grid of measured range, for the images' per-pixel interpolation."""
        table = self.f(np.arange(0.0, _LUT_MAX_RANGE_MM + _LUT_STEP_MM, _LUT_STEP_MM))
        table.setflags(write=False)
        return table

    def pixel_maps(self, intrinsics: CameraIntrinsics) -> DepthPixelMaps:
        """What ``correct_image`` needs per pixel of an image with ``intrinsics`` (compute once per camera)."""
        rays = normalised_pixel_grid(intrinsics)
        L = np.sqrt(1.0 + rays[..., 0] ** 2 + rays[..., 1] ** 2)
        tilt = self.tilt[0] * rays[..., 0] + self.tilt[1] * rays[..., 1]
        return DepthPixelMaps(intrinsics, L, None if self.tilt == (0.0, 0.0) else tilt)

    def correct_image(self, depth: NDArray[np.uint16], maps: DepthPixelMaps) -> NDArray[np.uint16]:
        """A corrected copy of a uint16 depth image (mm, 0 = no return, kept 0), as the camera driver
        delivers it (rounded to whole mm). ``maps``: ``pixel_maps`` of the image's intrinsics.

        Raises:
            DepthCalibrationError: the image is not uint16 2D, or ``maps`` are for another image size.
        """
        d = np.asarray(depth)
        if d.dtype != np.uint16 or d.ndim != 2:
            raise DepthCalibrationError(f"expected an (H, W) uint16 depth image, got {d.dtype} {d.shape}")
        if maps.ray_length.shape != d.shape:
            raise DepthCalibrationError(f"depth image {d.shape} does not match the pixel maps {maps.ray_length.shape}")
        df = d.astype(np.float64)
        r = df * maps.ray_length
        table = self._range_table
        z = np.interp(r.ravel(), np.arange(len(table)) * _LUT_STEP_MM, table).reshape(d.shape) / maps.ray_length
        if maps.tilt is not None:
            z += df * maps.tilt
        out = np.clip(np.rint(z), 1, _MAX_DEPTH).astype(np.uint16)
        out[d == 0] = 0
        return out

    def to_json(self) -> dict[str, Any]:
        return {"line": list(self.line), "tilt": list(self.tilt), "range_mm": list(self.range_mm),
                "knots_mm": list(self.knots_mm), "coefficients_mm": list(self.coefficients_mm),
                "sensor_scale": self.sensor_scale, "sensor_offset_mm": self.sensor_offset_mm}

    @classmethod
    def from_json(cls, data: Any, source: str = "depth model") -> DepthModel:
        """Raises DepthCalibrationError naming the field when ``data`` is malformed."""
        if not isinstance(data, dict):
            raise DepthCalibrationError(f"{source}: expected an object")
        keys = {"line", "tilt", "range_mm", "knots_mm", "coefficients_mm"}
        unknown = sorted(set(data) - keys - {"sensor_scale", "sensor_offset_mm"})
        missing = sorted(keys - set(data))
        if unknown or missing:
            raise DepthCalibrationError(f"{source}: " + "; ".join(
                ([f"unknown field(s) {', '.join(unknown)}"] if unknown else [])
                + ([f"missing field(s) {', '.join(missing)}"] if missing else [])))
        values: dict[str, tuple[float, ...]] = {}
        for key in sorted(keys):
            v = data[key]
            if not isinstance(v, list) or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
                raise DepthCalibrationError(f"{source}: {key} must be a list of numbers")
            values[key] = tuple(float(x) for x in v)
        try:
            return cls(line=values["line"], tilt=values["tilt"], range_mm=values["range_mm"],  # type: ignore[arg-type]
                       knots_mm=values["knots_mm"], coefficients_mm=values["coefficients_mm"])
        except DepthCalibrationError as exc:
            raise DepthCalibrationError(f"{source}: {exc}") from None


@dataclass(frozen=True, eq=False)
class DepthPixelMaps:
    """Per-pixel values a depth correction needs for one image size: the ray length L (H, W) and the tilt
    term g_x·x + g_y·y (H, W; None without tilt), for ``intrinsics``."""

    intrinsics: CameraIntrinsics
    ray_length: NDArray[np.float64]
    tilt: NDArray[np.float64] | None


_GRID_CACHE: dict[CameraIntrinsics, NDArray[np.float64]] = {}


def normalised_pixel_grid(intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(H, W, 2) undistorted normalised coordinates (x/z, y/z) of every pixel centre (cached)."""
    cached = _GRID_CACHE.get(intrinsics)
    if cached is not None:
        return cached
    h, w = intrinsics.height, intrinsics.width
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    rays = np.asarray(cv2.undistortPoints(pix, intrinsics.K, intrinsics.dist_coeffs, criteria=criteria),
                      dtype=np.float64).reshape(h, w, 2)
    rays.setflags(write=False)
    if len(_GRID_CACHE) >= 4:
        _GRID_CACHE.pop(next(iter(_GRID_CACHE)))
    _GRID_CACHE[intrinsics] = rays
    return rays


def undistort_pixels(uv: ArrayLike, intrinsics: CameraIntrinsics) -> NDArray[np.float64]:
    """(N, 2) normalised coordinates (x/z, y/z) of (N, 2) distorted pixels."""
    pts = np.asarray(uv, dtype=float).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    return np.asarray(cv2.undistortPoints(pts, intrinsics.K, intrinsics.dist_coeffs, criteria=criteria),
                      dtype=np.float64).reshape(-1, 2)


__all__ = ["DEGREE", "DepthCalibrationError", "DepthModel", "DepthPixelMaps", "normalised_pixel_grid",
           "undistort_pixels"]
