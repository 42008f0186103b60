"""Materials, lighting and shadows for the sim renderer.

The ray caster writes each surviving hit into a ``GBuffer`` through the ``shade_*`` functions, which
attach that surface's look: plywood formwork, rusty ribbed rebar (ribs are bump-mapped into the
normal, so the geometry stays an exact cylinder), coloured clutter boxes. ``shade`` then lights the
buffer: a sun (Lambert + Blinn-Phong specular) with soft-edged shadows of the bars and boxes on the
formwork, the bottom mat and the top mat's lower bars (``render_shadows``), and a hemispherical sky
ambient. It returns linear BGR radiance, auto-exposed, with lens
blur and vignetting; the colour camera's own errors are added by ``ToFArtefacts.apply_rgb``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from mocks.mat import ClutterBox, Layer, Mat
from mocks.render_arrays import dot_rows, dot_vector, fill_rows, put_rows
from mocks.render_rays import RayGrid
from mocks.render_shadows import shadow_factor
from mocks.render_textures import (
    PLYWOOD_TEXEL_MM,
    RUST_SIZE,
    RUST_TEXEL_MM,
    plywood_linear,
    plywood_texture,
    rust_texture,
    sample,
)
from mocks.tof_artefacts import MATERIAL_CLUTTER, MATERIAL_FORMWORK, MATERIAL_NONE
from vision.capture import CameraIntrinsics


class GBuffer:
    """Per-pixel nearest-hit data, stored flat (H*W) while casting, in the mat frame.

    ``depth`` is the ray parameter = z-depth in mm (inf = no hit); ``normal`` unit, mat frame;
    ``albedo`` linear BGR; ``material`` MATERIAL_* ids; ``object_index`` the bar's index in
    ``mat.bars``, the box's in ``mat.clutter``, or for tie wire its crossing's in ``mat.crossings``
    (-1 for formwork or nothing).
    """

    def __init__(self, h: int, w: int, directions: NDArray[np.floating], origin: NDArray[np.float64]) -> None:
        n = h * w
        self.height, self.width = h, w
        self.directions = directions
        self.origin = np.asarray(origin, dtype=np.float64)
        # Left uninitialised: ``shade_formwork`` fills every pixel first (the plane or nothing).
        self.depth = np.empty(n, np.float64)
        self.normal = np.empty((n, 3), np.float32)
        self.albedo = np.empty((n, 3), np.float32)
        self.ks = np.empty(n, np.float32)
        self.shininess = np.empty(n, np.float32)
        self.gloss = np.empty(n, np.float32)
        self.material_flat = np.empty(n, np.uint8)
        self.object_flat = np.empty(n, np.int32)
        self._tof_specular = np.zeros(n, np.float32)
        self._cos_incidence = np.zeros(n, np.float32)
        self.n_dot_view = np.zeros(n, np.float32)
        """Signed cosine between each normal and the unit vector from the hit towards the camera; set by
        ``finish`` (the lighting's half vector needs no per-pixel view vector beyond it)."""

    @classmethod
    def empty(cls, h: int, w: int, directions: NDArray[np.floating], origin: NDArray[np.float64]) -> GBuffer:
        return cls(h, w, directions, origin)

    def write(self, idx: NDArray[np.intp], t: NDArray[np.float64], normal: NDArray[np.float64],
              albedo: NDArray[np.float32], ks: NDArray[np.float32] | float, shininess: NDArray[np.float32] | float,
              gloss: NDArray[np.float32] | float, material: int, obj: NDArray[np.int32] | int) -> None:
        """Store hits ``idx`` (flat pixels, each once); per-hit values are arrays or one for all."""
        self.depth[idx] = t
        put_rows(self.normal, idx, normal)
        put_rows(self.albedo, idx, albedo)
        self.ks[idx] = ks
        self.shininess[idx] = shininess
        self.gloss[idx] = gloss
        self.material_flat[idx] = material
        self.object_flat[idx] = obj

    def finish(self, inverse_length: NDArray[np.float32]) -> None:
        """Compute what the ToF model needs: incidence and the co-axial (illuminator) glint.

        ``inverse_length`` is 1 / |direction| per pixel (``RayGrid.inverse_length``).
        """
        hit = np.isfinite(self.depth)
        # The view vector is -direction / |direction|.
        self.n_dot_view = dot_rows(self.normal, self.directions) * -inverse_length
        cos = np.abs(self.n_dot_view)
        self._cos_incidence = np.where(hit, cos, 0.0).astype(np.float32)
        c2 = cos * cos
        c8 = (c2 * c2) ** 2
        self._tof_specular = np.where(hit, self.gloss * (c8 * c8) ** 2 * c8, 0.0).astype(np.float32)  # cos^40

    @property
    def depth_mm(self) -> NDArray[np.float64]:
        """(H, W) clean z-depth in mm, 0 where nothing was hit."""
        return np.where(np.isfinite(self.depth), self.depth, 0.0).reshape(self.height, self.width)

    @property
    def material(self) -> NDArray[np.uint8]:
        return self.material_flat.reshape(self.height, self.width)

    @property
    def object_index(self) -> NDArray[np.int32]:
        return self.object_flat.reshape(self.height, self.width)

    @property
    def tof_specular(self) -> NDArray[np.float32]:
        return self._tof_specular.reshape(self.height, self.width)

    @property
    def cos_incidence(self) -> NDArray[np.float32]:
        return self._cos_incidence.reshape(self.height, self.width)


@dataclass(frozen=True)
class Lighting:
    """A sun direction (unit, mat frame, pointing towards the sun), its BGR intensity, and sky ambient."""

    sun_direction: tuple[float, float, float]
    sun_bgr: tuple[float, float, float] = (0.92, 0.97, 1.0)
    ambient_bgr: tuple[float, float, float] = (0.36, 0.34, 0.32)

    @classmethod
    def random(cls, rng: np.random.Generator) -> Lighting:
        elevation = np.radians(rng.uniform(45.0, 78.0))
        azimuth = rng.uniform(0.0, 2 * np.pi)
        d = (np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation))
        amb = rng.uniform(0.25, 0.45)
        return cls(d, (0.92, 0.97, 1.0), (amb * 1.06, amb, amb * 0.93))


@dataclass(frozen=True)
class BarLook:
    """A bar's own rust: linear BGR colour, texture offset (texels), and its unit axis (mat frame)."""

    colour: tuple[float, float, float]
    offset: float
    direction: tuple[float, float, float]


def bar_looks(mat: Mat) -> tuple[BarLook, ...]:
    """Deterministic per-bar colour variation: fresh orange rust to dull brown scale."""
    rng = np.random.default_rng(mat.spec.seed * 7919 + 17)
    looks = []
    for bar in mat.bars:
        base = np.array([38.0, 58.0, 100.0]) * rng.uniform(0.7, 1.15)
        base *= 1.0 + rng.normal(0.0, 0.05, 3)
        if bar.layer in (Layer.BOTTOM_LOWER, Layer.BOTTOM_UPPER):
            base = base * 0.8 + 12.0  # dustier, duller
        lin = _linear(np.clip(base, 5.0, 250.0) / 255.0)
        looks.append(BarLook((float(lin[0]), float(lin[1]), float(lin[2])),
                             float(rng.uniform(0, RUST_SIZE[1])), tuple(bar.direction.tolist())))
    return tuple(looks)


def _linear(srgb: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.power(np.clip(srgb, 0.0, 1.0), 2.2)


def shade_formwork(gbuf: GBuffer, t_plane: NDArray[np.float64]) -> None:
    """Fill the whole buffer with the formwork plane (t = NaN where a ray misses it): plywood texture."""
    hit = np.isfinite(t_plane)
    t = np.where(hit, t_plane, np.inf)
    t32 = np.where(hit, t_plane, 0.0).astype(np.float32)  # texture lookups need no more than float32
    x = np.float32(gbuf.origin[0] / PLYWOOD_TEXEL_MM) + t32 * (gbuf.directions[:, 0] / np.float32(PLYWOOD_TEXEL_MM))
    y = np.float32(gbuf.origin[1] / PLYWOOD_TEXEL_MM) + t32 * (gbuf.directions[:, 1] / np.float32(PLYWOOD_TEXEL_MM))
    albedo = sample(plywood_linear(), x, y)
    gbuf.depth[:] = t
    fill_rows(gbuf.normal, (0.0, 0.0, 1.0))
    gbuf.albedo[:] = albedo
    gbuf.ks[:] = 0.05
    gbuf.shininess[:] = 12.0
    gbuf.gloss[:] = 0.0
    gbuf.material_flat[:] = np.where(hit, MATERIAL_FORMWORK, MATERIAL_NONE)
    gbuf.object_flat[:] = -1


def shade_bars(gbuf: GBuffer, idx: NDArray[np.intp], t: NDArray[np.float64], normal: NDArray[np.float64],
               s_hit: NDArray[np.float64], which: NDArray[np.int32], material: int, mat: Mat,
               looks: tuple[BarLook, ...]) -> None:
    """Rusty ribbed rebar: inclined transverse ribs (bump-mapped), two longitudinal ribs, rust texture.

    Per-pixel work is on contiguous float32 columns (x, y, z of the normal separately) with per-bar
    tables gathered by ``take``: (N, 3) row arithmetic and fancy row gathers cost several times more.
    """
    f32 = np.float32
    which = np.asarray(which, dtype=np.intp)  # take() converts any other index dtype on every call
    table_dir = np.array([lk.direction for lk in looks], f32)
    # The horizontal unit vector across each bar: a x up, normalised (its z is 0).
    side_x, side_y = table_dir[:, 1].copy(), -table_dir[:, 0]
    side_len = np.maximum(np.hypot(side_x, side_y), f32(1e-9))
    sx, sy = np.take(side_x / side_len, which), np.take(side_y / side_len, which)
    dx, dy, dz = (np.take(np.ascontiguousarray(table_dir[:, i]), which) for i in range(3))
    offsets = np.take(np.array([lk.offset for lk in looks]), which)
    pitch = np.take(0.65 * np.array([b.diameter_mm for b in mat.bars]), which)
    nx, ny, nz = (normal[:, i].astype(f32) for i in range(3))
    # Angle around the bar from its top: cos = n.up, sin = n.side (the normal is across the axis).
    cos_t = nz
    sin_t = nx * sx + ny * sy
    theta = np.arctan2(sin_t, cos_t)
    phase = (2 * np.pi * s_hit / pitch + offsets).astype(f32) + f32(0.9) * theta
    crescent = np.sqrt(np.abs(cos_t))
    longitudinal = np.exp(-(((np.abs(theta) - f32(np.pi / 2)) * f32(1 / 0.12)) ** 2))
    # Bump: tilt along the axis on the transverse ribs; towards the tangent around the bar
    # (a x n = cos side - sin up) on the longitudinal ribs.
    along = f32(0.55) * np.sin(phase) * crescent
    lift = f32(0.35) * longitudinal * np.sign(theta)
    across = lift * cos_t
    bumped = [nx + along * dx + across * sx, ny + along * dy + across * sy, nz + along * dz - lift * sin_t]
    inv_len = f32(1.0) / np.sqrt(bumped[0] * bumped[0] + bumped[1] * bumped[1] + bumped[2] * bumped[2])
    bumped_normal = np.stack([b * inv_len for b in bumped], axis=1)
    rust = sample(rust_texture(), s_hit / RUST_TEXEL_MM + offsets, (theta / (2 * np.pi) + 0.5) * RUST_SIZE[0])
    crest = f32(1.0) + f32(0.15) * np.cos(phase) * crescent + f32(0.1) * longitudinal
    albedo = np.take(np.array([lk.colour for lk in looks], f32), which, axis=0) * rust
    albedo *= crest[:, None]
    brightness = (rust[:, 0] + rust[:, 1] + rust[:, 2]) / f32(3.0)
    gloss = np.clip((brightness - f32(1.08)) * f32(5.0), f32(0.0), f32(1.0))
    gbuf.write(idx, t, bumped_normal, albedo, 0.22, 22.0, gloss, material, which.astype(np.int32))


def shade_boxes(gbuf: GBuffer, idx: NDArray[np.intp], t: NDArray[np.float64], normal: NDArray[np.float64],
                box_index: int, box: ClutterBox) -> None:
    """Painted clutter: its colour modulated by a wood grain (the plywood texture, stretched)."""
    d = np.take(gbuf.directions, idx, axis=0)
    px, py, pz = (gbuf.origin[k] + t * d[:, k] for k in range(3))
    grain = sample(plywood_texture(), px * 3.0 + pz * 2.0, py * 3.0 - pz).mean(axis=1)
    base = _linear(np.array(box.color_bgr, dtype=np.float64) / 255.0).astype(np.float32)
    albedo = base[None, :] * (0.85 + 0.3 * grain / 0.5)[:, None].astype(np.float32)
    gbuf.write(idx, t, normal, albedo, 0.15, 30.0, 0.0, MATERIAL_CLUTTER, box_index)


def shade(gbuf: GBuffer, mat: Mat, T_mat_camera: NDArray[np.float64], intrinsics: CameraIntrinsics,
          grid: RayGrid, light: Lighting) -> NDArray[np.float32]:
    """Light the G-buffer; returns (H, W, 3) linear BGR radiance, exposed so highlights sit near 0.8."""
    sun = np.asarray(light.sun_direction, dtype=np.float64)
    sun /= np.linalg.norm(sun)
    n = gbuf.normal
    shadow = shadow_factor(gbuf.material_flat, gbuf.object_flat, gbuf.depth, gbuf.directions, gbuf.origin, mat, sun)
    n_dot_sun = dot_vector(n, sun)
    ndl = np.clip(n_dot_sun, 0.0, None) * shadow
    # Blinn-Phong half vector h = (v + s) / |v + s| of the unit view and sun vectors: n.h needs only n.v,
    # n.s and |v + s| = sqrt(2 + 2 v.s), with v.s = -(direction.s) / |direction|.
    v_dot_sun = dot_vector(gbuf.directions, sun) * -grid.inverse_length
    ndh = (gbuf.n_dot_view + n_dot_sun) / np.sqrt(np.maximum(2.0 + 2.0 * v_dot_sun, 1e-12))
    # Below n.h = 0.6 the broadest lobe is < 0.2 % (shininess >= 12): no highlight there.
    spec = gbuf.ks * np.power(np.maximum(ndh, np.float32(0.6)), gbuf.shininess) * shadow
    spec[ndh <= 0.6] = 0.0
    sky = (0.55 + 0.45 * n[:, 2]) * (0.75 + 0.25 * shadow)
    # albedo * (ndl sun + sky ambient) + spec sun, as two 3x3 channel mixes of the planes (ndl, sky, spec)
    # in OpenCV: single passes in C, where numpy's broadcasting over (N, 3) rows costs several times more.
    terms = cv2.merge([ndl, sky, spec]).reshape(-1, 1, 3)
    sun_bgr, ambient_bgr = np.asarray(light.sun_bgr, np.float64), np.asarray(light.ambient_bgr, np.float64)
    diffuse = np.column_stack([sun_bgr, ambient_bgr, np.zeros(3)])
    specular = np.column_stack([np.zeros(3), np.zeros(3), sun_bgr])
    radiance = cv2.multiply(gbuf.albedo.reshape(-1, 1, 3), cv2.transform(terms, diffuse))
    cv2.add(radiance, cv2.transform(terms, specular), dst=radiance)
    radiance = np.asarray(radiance, dtype=np.float32).reshape(-1, 3)
    radiance[gbuf.material_flat == MATERIAL_NONE] = 0.02
    img = radiance.reshape(gbuf.height, gbuf.width, 3)
    img = np.asarray(cv2.GaussianBlur(img, (0, 0), sigmaX=0.6), dtype=np.float32)
    img *= grid.vignette[..., None]
    level = float(np.percentile(img[::4, ::4].mean(axis=2), 97))
    img *= np.float32(0.72 / max(level, 1e-4))
    return img
