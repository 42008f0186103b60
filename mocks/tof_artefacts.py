"""What a time-of-flight camera does to a perfect depth image, and what its colour camera adds.

A ``ToFArtefacts`` is a frozen set of knobs. ``apply`` takes the clean z-depth (float mm, 0 = nothing
hit) and what the renderer knows about each pixel's surface, and returns the depth a real ToF sensor
would report (float mm, 0 = no return):

- range-dependent noise, sigma = ``relative_noise * z + constant_noise_mm`` (larger on dark surfaces,
  whose weak return has more shot noise);
- flying pixels at depth discontinuities: values part-way between the foreground and background;
- holes where bars or galvanised tie wire are shiny (a specular highlight saturates the sensor) and at
  grazing incidence;
- random single-pixel and clumped drop-outs;
- optionally, large sunlit patches where ambient infrared swamps the signal (the hard suite).

``apply_rgb`` adds the colour camera's exposure and white-balance error and sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

MATERIAL_NONE = 0
MATERIAL_FORMWORK = 1
MATERIAL_BOTTOM_BAR = 2
MATERIAL_TOP_BAR = 3
MATERIAL_CLUTTER = 4
MATERIAL_TIE_WIRE = 5


_LUT_STEPS = 4095
_GAMMA_LUT = (np.power(np.arange(_LUT_STEPS + 1) / _LUT_STEPS, 1 / 2.2) * 255.0).astype(np.float32)
"""sRGB-like gamma encoding of linear radiance, tabulated (a per-pixel power is the slow part)."""
_SHOT_LUT = np.sqrt(np.maximum(_GAMMA_LUT, 1.0) / 128.0).astype(np.float32)
"""Photon shot noise grows with the square root of the signal; relative to mid-grey."""


_NOISE_TABLE_SIZE = 1 << 23


@lru_cache(maxsize=1)
def _noise_table() -> NDArray[np.float32]:
    table = np.random.default_rng(0x70F).standard_normal(_NOISE_TABLE_SIZE, dtype=np.float32)
    table.setflags(write=False)
    return table


def gaussian_noise(shape: tuple[int, ...], rng: np.random.Generator) -> NDArray[np.float32]:
    """Unit Gaussian noise of ``shape``: a random window of a fixed table of 8 M normal samples.

    Drawing millions of fresh normals per frame is a large part of a frame's cost; a window at a random
    offset (and sign) is statistically the same for sensor noise and many times cheaper.
    """
    n = int(np.prod(shape))
    table = _noise_table()
    if n > len(table) // 2:
        return rng.standard_normal(shape, dtype=np.float32)
    start = int(rng.integers(0, len(table) - n))
    sign = np.float32(1.0 if rng.random() < 0.5 else -1.0)
    return (table[start:start + n] * sign).reshape(shape)


@dataclass(frozen=True)
class SurfaceInfo:
    """Per-pixel surface facts from the renderer, all (H, W).

    ``material``: uint8 MATERIAL_* id. ``specular``: float32 strength of the highlight in [0, 1]
    (1 = mirror-like glint straight back at the camera). ``cos_incidence``: float32 |cos| of the angle
    between the viewing ray and the surface normal (1 = head-on).
    """

    material: NDArray[np.uint8]
    specular: NDArray[np.float32]
    cos_incidence: NDArray[np.float32]


@dataclass(frozen=True)
class ToFArtefacts:
    """Knobs of the simulated sensor. Depth knobs are in mm or fractions; RGB knobs in 8-bit counts.

    ``sunlit_patches`` is a count of no-return blobs per frame with radii in ``sunlit_radius_px``.
    ``specular_hole_threshold`` above 1 disables shiny-bar holes. ``hard_suite`` marks the hard suite.
    """

    relative_noise: float = 0.0015
    constant_noise_mm: float = 0.4
    dark_noise_gain: float = 1.0
    dropout_fraction: float = 0.003
    clump_dropout_fraction: float = 0.0005
    flying_pixel_probability: float = 0.5
    edge_threshold_mm: float = 12.0
    specular_hole_threshold: float = 0.8
    grazing_cos: float = 0.08
    sunlit_patches: int = 0
    sunlit_radius_px: tuple[float, float] = (40.0, 110.0)
    rgb_noise_dn: float = 2.0
    exposure_jitter: float = 0.12
    white_balance_jitter: float = 0.05
    hard_suite: bool = False

    def __post_init__(self) -> None:
        for name in ("relative_noise", "constant_noise_mm", "dark_noise_gain", "rgb_noise_dn",
                     "exposure_jitter", "white_balance_jitter", "edge_threshold_mm"):
            if getattr(self, name) < 0:
                raise ValueError(f"ToFArtefacts.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("dropout_fraction", "clump_dropout_fraction", "flying_pixel_probability", "grazing_cos"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"ToFArtefacts.{name} must lie in [0, 1], got {getattr(self, name)}")
        if self.sunlit_patches < 0:
            raise ValueError(f"ToFArtefacts.sunlit_patches must be >= 0, got {self.sunlit_patches}")

    @classmethod
    def none(cls) -> ToFArtefacts:
        """A perfect sensor and a perfectly exposed, noiseless colour camera."""
        return cls(relative_noise=0.0, constant_noise_mm=0.0, dark_noise_gain=0.0, dropout_fraction=0.0,
                   clump_dropout_fraction=0.0, flying_pixel_probability=0.0, specular_hole_threshold=2.0,
                   grazing_cos=0.0, sunlit_patches=0, rgb_noise_dn=0.0, exposure_jitter=0.0,
                   white_balance_jitter=0.0)

    @classmethod
    def standard(cls) -> ToFArtefacts:
        """An indoor ToF: about 0.15 % of range noise, sparse drop-outs, glints on bar tops."""
        return cls()

    @classmethod
    def hard(cls) -> ToFArtefacts:
        """Outdoors in sun: doubled noise, many drop-outs, sunlit no-return patches, harsh exposure."""
        return cls(relative_noise=0.003, constant_noise_mm=0.8, dark_noise_gain=1.5, dropout_fraction=0.02,
                   clump_dropout_fraction=0.003, flying_pixel_probability=0.8, specular_hole_threshold=0.6,
                   grazing_cos=0.12, sunlit_patches=3, rgb_noise_dn=4.0, exposure_jitter=0.3,
                   white_balance_jitter=0.1, hard_suite=True)

    def noise_sigma_mm(self, depth_mm: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """The depth noise standard deviation on a white surface at ``depth_mm`` (mm)."""
        return self.relative_noise * np.asarray(depth_mm, dtype=np.float64) + self.constant_noise_mm

    def apply(self, depth_mm: NDArray[np.float64], surface: SurfaceInfo, rgb: NDArray[np.uint8],
              rng: np.random.Generator) -> NDArray[np.float64]:
        """The depth the sensor reports (float mm, 0 = no return) for clean z-depth ``depth_mm``.

        ``rgb`` (BGR uint8, same size) stands in for the infrared amplitude: dark pixels are noisier.

        Raises:
            ValueError: the arrays don't share one (H, W) shape.
        """
        depth = np.asarray(depth_mm, dtype=np.float64)
        shape = depth.shape
        if surface.material.shape != shape or rgb.shape[:2] != shape:
            raise ValueError(f"depth {shape}, surface {surface.material.shape} and rgb {rgb.shape[:2]}"
                             " must share one size")
        valid = depth > 0
        out = depth.copy()
        out = self._flying_pixels(out, valid, rng)
        amplitude = cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY).astype(np.float64) / 255.0
        sigma = self.noise_sigma_mm(out) * (1.0 + self.dark_noise_gain * (1.0 - amplitude))
        out = out + gaussian_noise(shape, rng) * sigma
        lost = ~valid | (out <= 0)
        if self.specular_hole_threshold <= 1.0:
            bars = (surface.material == MATERIAL_TOP_BAR) | (surface.material == MATERIAL_BOTTOM_BAR) | (
                surface.material == MATERIAL_TIE_WIRE)
            glint = bars & (surface.specular > self.specular_hole_threshold)
            lost |= cv2.dilate(glint.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & bars
        if self.grazing_cos > 0:
            lost |= valid & (surface.cos_incidence < self.grazing_cos)
        if self.dropout_fraction > 0:
            lost |= rng.random(shape, dtype=np.float32) < self.dropout_fraction
        if self.clump_dropout_fraction > 0:
            seeds = (rng.random(shape, dtype=np.float32) < self.clump_dropout_fraction).astype(np.uint8)
            lost |= cv2.dilate(seeds, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))).astype(bool)
        if self.sunlit_patches > 0:
            lost |= self._sunlit_mask(shape, rng)
        out[lost] = 0.0
        return out

    def _flying_pixels(self, depth: NDArray[np.float64], valid: NDArray[np.bool_],
                       rng: np.random.Generator) -> NDArray[np.float64]:
        """Mix fore- and background at depth edges, as a ToF pixel straddling both would."""
        if self.flying_pixel_probability <= 0:
            return depth
        kernel = np.ones((3, 3), np.uint8)
        big = depth.astype(np.float32)
        big[~valid] = 0.0
        small = big.copy()
        small[~valid] = 1e9
        hi = cv2.dilate(big, kernel)
        lo = cv2.erode(small, kernel)
        # The step is taken in float64, exactly as the edge test always has (the edge count drives the rng).
        edge = valid & (np.subtract(hi, lo, dtype=np.float64) > self.edge_threshold_mm) & (lo < 1e8)
        flat = np.flatnonzero(edge)
        pick = rng.random(len(flat)) < self.flying_pixel_probability
        flat = flat[pick]
        mix = rng.random(len(flat))
        out = depth.copy()
        lo_px, hi_px = lo.ravel()[flat].astype(np.float64), hi.ravel()[flat].astype(np.float64)
        out.ravel()[flat] = lo_px + mix * (hi_px - lo_px)
        return out

    def _sunlit_mask(self, shape: tuple[int, ...], rng: np.random.Generator) -> NDArray[np.bool_]:
        """Irregular blobs of no return: ellipses with noisy edges."""
        h, w = shape[:2]
        mask = np.zeros((h, w), np.uint8)
        for _ in range(self.sunlit_patches):
            r = rng.uniform(*self.sunlit_radius_px) * min(h, w) / 720.0
            centre = (int(rng.uniform(0, w)), int(rng.uniform(0, h)))
            axes = (int(r * rng.uniform(0.7, 1.6)), int(r * rng.uniform(0.5, 1.0)))
            cv2.ellipse(mask, centre, axes, float(rng.uniform(0, 180)), 0, 360, (1,), -1)
        noise = cv2.resize(rng.random((max(h // 16, 2), max(w // 16, 2))).astype(np.float32), (w, h),
                           interpolation=cv2.INTER_CUBIC)
        soft = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), sigmaX=max(h / 60.0, 1.0))
        return (soft + 0.35 * (noise - 0.5)) > 0.5

    def apply_rgb(self, linear_bgr: NDArray[np.floating], rng: np.random.Generator) -> NDArray[np.uint8]:
        """Expose, white-balance, gamma-encode and add sensor noise to linear BGR radiance (H, W, 3)."""
        gain = float(np.exp(rng.normal(0.0, self.exposure_jitter))) if self.exposure_jitter else 1.0
        wb = np.exp(rng.normal(0.0, self.white_balance_jitter, 3)) if self.white_balance_jitter else np.ones(3)
        # Per-channel gain as a diagonal channel mix: one pass in C (numpy broadcasts a (3,) row slowly).
        linear = np.ascontiguousarray(linear_bgr, dtype=np.float32)
        scaled = np.asarray(cv2.transform(linear.reshape(-1, 1, 3), np.diag(gain * wb * _LUT_STEPS)),
                            dtype=np.float32).reshape(linear.shape)
        np.clip(scaled, 0, _LUT_STEPS, out=scaled)
        codes = scaled.astype(np.intp)  # intp: take() would convert any other index dtype first
        encoded = np.take(_GAMMA_LUT, codes)
        if self.rgb_noise_dn > 0:
            shot = np.take(_SHOT_LUT, codes)
            shot *= np.float32(self.rgb_noise_dn)
            shot *= gaussian_noise(encoded.shape, rng)
            encoded += shot
        np.clip(encoded, 0, 255, out=encoded)
        return np.rint(encoded, out=encoded).astype(np.uint8)
