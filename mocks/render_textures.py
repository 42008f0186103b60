"""Procedural textures for the sim renderer: plywood formwork and rust, made once and cached.

Textures are float32 images of values around 1.0 (brightness multipliers) or BGR albedo in [0, 1],
sampled at arbitrary surface coordinates with ``cv2.remap`` (bilinear, wrapping), so a frame costs a
few milliseconds of lookups, not a noise evaluation per pixel.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

PLYWOOD_TEXEL_MM = 1.0
"""Formwork texture resolution: one texel per millimetre, tiling every ``PLYWOOD_SIZE`` mm."""
PLYWOOD_SIZE = 2048
RUST_TEXEL_MM = 0.5
RUST_SIZE = (64, 1024)
"""Rust texture: rows around the bar's circumference, columns along it (0.5 mm per column)."""


def _octave_noise(rng: np.random.Generator, shape: tuple[int, int], scales: tuple[float, ...],
                  weights: tuple[float, ...], stretch: tuple[float, float] = (1.0, 1.0)) -> NDArray[np.float32]:
    """Value noise: white noise on coarse grids (cell ``scale * stretch`` texels), bicubically enlarged,
    summed over scales and normalised to zero mean and unit std. ``stretch`` is (along x, along y)."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    for scale, weight in zip(scales, weights, strict=True):
        cells_x = max(int(np.ceil(w / max(scale * stretch[0], 0.5))), 2)
        cells_y = max(int(np.ceil(h / max(scale * stretch[1], 0.5))), 2)
        coarse = rng.standard_normal((cells_y, cells_x)).astype(np.float32)
        layer = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC) if (cells_x, cells_y) != (w, h) \
            else coarse
        layer /= layer.std() + 1e-9
        out += weight * layer
    out -= out.mean()
    out /= out.std() + 1e-9
    return out


@lru_cache(maxsize=1)
def plywood_texture() -> NDArray[np.float32]:
    """BGR albedo (PLYWOOD_SIZE, PLYWOOD_SIZE, 3) of film-faced formwork plywood, grain along x."""
    rng = np.random.default_rng(20260101)
    n = PLYWOOD_SIZE
    grain = _octave_noise(rng, (n, n), (3.0, 12.0), (0.6, 0.4), stretch=(40.0, 1.0))
    blotch = _octave_noise(rng, (n, n), (30.0, 90.0), (0.5, 0.5))
    speck = _octave_noise(rng, (n, n), (0.8,), (1.0,))
    # Growth rings: a wavy sine across the grain.
    yy = np.arange(n, dtype=np.float32)[:, None]
    rings = np.sin(yy * 0.35 + 3.0 * _octave_noise(rng, (n, n), (60.0,), (1.0,), stretch=(6.0, 1.0)))
    shade = 1.0 + 0.03 * grain + 0.08 * blotch + 0.015 * speck + 0.02 * rings
    # Sheet seams every 1024 mm along x, with a dark gap; concrete-slurry stains here and there.
    xx = np.arange(n)[None, :]
    seam = np.where((xx % 1024) < 3, 0.55, 1.0)
    stains = np.clip(_octave_noise(rng, (n, n), (40.0,), (1.0,)) - 2.0, 0.0, None)
    base = np.array([0.30, 0.42, 0.54], np.float32)  # BGR: warm tan, slightly worn
    stain_colour = np.array([0.40, 0.42, 0.44], np.float32)  # grey cement laitance
    mix = np.clip(stains * 1.2, 0.0, 0.6)[..., None]
    albedo = (base * (shade * seam)[..., None]) * (1 - mix) + stain_colour * mix
    return np.clip(albedo, 0.0, 1.0).astype(np.float32)


@lru_cache(maxsize=1)
def plywood_linear() -> NDArray[np.float32]:
    """``plywood_texture`` converted to linear reflectance (gamma 2.2), for the renderer's lighting."""
    return np.power(plywood_texture(), 2.2).astype(np.float32)


@lru_cache(maxsize=1)
def rust_texture() -> NDArray[np.float32]:
    """Brightness/colour variation of rusty steel: (rows=circumference, cols=along, 3) BGR multipliers."""
    rng = np.random.default_rng(20260102)
    rows, cols = RUST_SIZE
    coarse = _octave_noise(rng, (rows, cols), (4.0, 12.0), (0.5, 0.5), stretch=(3.0, 1.0))
    fine = _octave_noise(rng, (rows, cols), (0.7,), (1.0,))
    pits = np.clip(_octave_noise(rng, (rows, cols), (1.5,), (1.0,)) - 1.8, 0.0, None)
    light = 1.0 + 0.16 * coarse + 0.10 * fine - 0.35 * pits
    # Patches of darker, browner scale versus orange fresh rust.
    hue = _octave_noise(rng, (rows, cols), (8.0,), (1.0,), stretch=(4.0, 1.0))
    orange = np.stack([0.85 - 0.1 * hue, 1.0 + 0.02 * hue, 1.05 + 0.08 * hue], axis=-1)
    return (light[..., None] * orange).astype(np.float32)


def sample(texture: NDArray[np.float32], u: NDArray[np.floating], v: NDArray[np.floating]) -> NDArray[np.float32]:
    """Bilinear, wrapping lookup of ``texture`` at texel coordinates (u = column, v = row), shape (N, C)."""
    h, w = texture.shape[:2]
    n = int(np.size(u))
    cols = 1024  # remap maps must stay below 32767 in each dimension
    rows = max(1, -(-n // cols))
    mu = np.zeros(rows * cols, np.float32)
    mv = np.zeros(rows * cols, np.float32)
    _wrap(np.ravel(u), w, mu[:n])
    _wrap(np.ravel(v), h, mv[:n])
    out = cv2.remap(texture, mu.reshape(rows, cols), mv.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_WRAP)
    return np.asarray(out.reshape(rows * cols, -1)[:n], dtype=np.float32)


def _wrap(values: NDArray[np.floating], period: int, out: NDArray[np.float32]) -> None:
    """``values`` modulo ``period`` into ``out`` (float32), as ``values - period * floor(values / period)``
    in the precision of ``values``.

    ``np.mod`` on floats is several times slower (it is exact ``fmod`` with a sign fix); the result here
    may land on ``period`` itself by round-off, which ``BORDER_WRAP`` samples as 0, and remap works to
    1/32 texel anyway. The wrap is needed at all because remap's fixed-point maps hold only +-32767.
    """
    values = np.asarray(values, dtype=np.result_type(values, np.float32))  # float32 or float64
    turns = np.floor(values * values.dtype.type(1.0 / period))
    turns *= values.dtype.type(period)
    np.subtract(values, turns, out=out, casting="unsafe")
