"""The simulated RGB-D camera: ray-casts a mat exactly, through the real lens model.

``render_mat`` casts one ray per pixel (rays from undistorting the pixel grid, see ``render_rays``)
against the formwork plane (z = 0 of the mat frame), every bar of all four layers as a finite
cylinder, the wire of tied crossings (``render_ties``), and the clutter boxes. It never tests every
ray against every object: each bar's projection is rasterised as a band (the projected axis, thickened
by the bar's apparent width) and only the band's pixels are tested; each box only on the pixels whose
rays pass within its corners' bounding rectangle. The
nearest hit fills a G-buffer (z-depth, normal, albedo, material); ``render_shading`` lights it, the
colour camera model exposes it, and ``ToFArtefacts`` corrupts the depth as a ToF sensor would.

Depth is the z coordinate in the OpenCV camera frame, in millimetres, registered to the colour image.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import apply, invert
from mocks.mat import Layer, Mat
from mocks.render_geometry import intersect_box_camera, intersect_cylinders_camera, intersect_plane_z0
from mocks.render_rays import NEAR_MM, RayGrid, draw_band, project_polylines, ray_grid, rotate_rows
from mocks.render_shading import BarLook, GBuffer, Lighting, bar_looks, shade, shade_bars, shade_boxes, shade_formwork
from mocks.render_ties import TieWire, cast_tie_wires, tie_wires, ties_in_view
from mocks.render_truth import view_truth
from mocks.tof_artefacts import (
    MATERIAL_BOTTOM_BAR,
    MATERIAL_TOP_BAR,
    SurfaceInfo,
    ToFArtefacts,
)
from vision.capture import CameraIntrinsics

BAR_SAMPLE_STEP_MM = 20.0
"""Spacing of the axis samples that bound a bar's projection; the band is exact-tested, so this only
needs to be fine enough that straight segments between samples stay inside the margin."""
BAND_MARGIN_PX = 1.5
LAYER_ORDER = (Layer.TOP_UPPER, Layer.TOP_LOWER, Layer.BOTTOM_UPPER, Layer.BOTTOM_LOWER)
"""Casting order, top down."""


@dataclass(frozen=True)
class RenderedView:
    """One rendered RGB-D frame.

    ``rgb`` (H, W, 3) uint8 BGR; ``depth`` (H, W) uint16 mm, 0 = no return, registered to ``rgb``;
    ``truth`` the JSON-serialisable ground truth (see ``render_truth.view_truth``). ``gbuffer`` holds the
    clean per-pixel geometry (float z-depth, material, object index) for tests and tools.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.uint16]
    truth: dict[str, Any]
    gbuffer: GBuffer | None = field(default=None, compare=False, repr=False)


def render_mat(mat: Mat, T_base_camera: NDArray[np.float64], intrinsics: CameraIntrinsics,
               artefacts: ToFArtefacts, rng: np.random.Generator,
               lighting: Lighting | None = None, tied: Collection[int] = ()) -> RenderedView:
    """Render ``mat`` seen by a camera at ``T_base_camera`` (4x4, mm) with ``intrinsics``.

    ``rng`` drives the lighting (unless ``lighting`` is given), the exposure and all sensor noise; the
    geometry and the mat's textures are deterministic. ``tied`` lists crossings (indices into
    ``mat.crossings``, the truth's ``crossing_index``) that already carry a tie: their wire is drawn
    (``render_ties``; the same wire from every view) and the truth marks them ``"tied"``.

    Raises:
        ValueError: ``T_base_camera`` is not a finite 4x4 matrix, the camera is below the formwork, or
            ``tied`` names a crossing the mat doesn't have.
    """
    T_base_camera = np.asarray(T_base_camera, dtype=np.float64)
    if T_base_camera.shape != (4, 4) or not np.all(np.isfinite(T_base_camera)):
        raise ValueError(f"T_base_camera must be a finite 4x4 matrix, got shape {T_base_camera.shape}")
    T_mat_camera = invert(mat.T_base_mat) @ T_base_camera
    if T_mat_camera[2, 3] <= 0:
        raise ValueError(f"camera is {T_mat_camera[2, 3]:.0f} mm above the formwork; it must be above it")
    tied_all = frozenset(int(i) for i in tied)
    wires = tie_wires(mat, ties_in_view(mat, tied_all, invert(T_mat_camera), intrinsics))
    grid = ray_grid(intrinsics)
    light = lighting if lighting is not None else Lighting.random(rng)
    gbuf = _cast(mat, T_mat_camera, intrinsics, grid, wires)
    linear = shade(gbuf, mat, T_mat_camera, intrinsics, grid, light)
    rgb = artefacts.apply_rgb(linear, rng)
    surface = SurfaceInfo(gbuf.material, gbuf.tof_specular, gbuf.cos_incidence)
    noisy = artefacts.apply(gbuf.depth_mm, surface, rgb, rng)
    depth = np.clip(np.round(noisy), 0, 65535).astype(np.uint16)
    truth = view_truth(mat, T_base_camera, T_mat_camera, intrinsics, gbuf, artefacts.hard_suite, tied_all)
    return RenderedView(rgb, depth, truth, gbuf)


def _cast(mat: Mat, T_mat_camera: NDArray[np.float64], intrinsics: CameraIntrinsics,
          grid: RayGrid, wires: tuple[TieWire, ...] = ()) -> GBuffer:
    """Nearest hit of every pixel ray, written into a fresh G-buffer (flat arrays, mat frame)."""
    h, w = intrinsics.height, intrinsics.width
    R, C = T_mat_camera[:3, :3], T_mat_camera[:3, 3]
    D = rotate_rows(grid.directions, R)
    gbuf = GBuffer.empty(h, w, D, C)

    shade_formwork(gbuf, intersect_plane_z0(C, D))

    T_camera_mat = invert(T_mat_camera)
    looks = bar_looks(mat)
    # Top down: a bar is always in front of any bar of a lower layer where they overlap in view (it
    # lies on them), so each layer only tests the band pixels no higher layer has claimed.
    rank = np.array([LAYER_ORDER.index(b.layer) for b in mat.bars] + [len(LAYER_ORDER)], dtype=np.int32)
    for layer in LAYER_ORDER:
        members = [i for i, bar in enumerate(mat.bars) if bar.layer == layer]
        # Alternate bars go in separate passes: neighbours whose jitter makes them touch or cross in
        # view then still each get their own band (a band image holds one bar per pixel).
        for group in (members[0::2], members[1::2]):
            _cast_bar_group(mat, group, LAYER_ORDER.index(layer), rank, T_camera_mat, intrinsics, grid, gbuf,
                            looks)
    cast_tie_wires(wires, T_camera_mat, intrinsics, grid, gbuf)
    for box_index, box in enumerate(mat.clutter):
        _cast_box(box_index, box, T_camera_mat, intrinsics, grid, gbuf)
    gbuf.finish(grid.inverse_length)
    return gbuf


def _cast_bar_group(mat: Mat, members: list[int], layer_rank: int, rank: NDArray[np.int32],
                    T_camera_mat: NDArray[np.float64], intrinsics: CameraIntrinsics, grid: RayGrid, gbuf: GBuffer,
                    looks: tuple[BarLook, ...]) -> None:
    """Test bars ``members`` (one layer, none adjacent) within their projected bands."""
    if not members:
        return
    layer = mat.bars[members[0]].layer
    label = np.full((intrinsics.height, intrinsics.width), -1, np.int32)
    axes = []
    for i in members:
        bar = mat.bars[i]
        length = float(np.linalg.norm(bar.end_mm - bar.start_mm))
        n = max(int(np.ceil(length / BAR_SAMPLE_STEP_MM)) + 1, 2)
        axes.append(bar.start_mm + np.linspace(0.0, 1.0, n)[:, None] * (bar.end_mm - bar.start_mm))
    projected = project_polylines(axes, T_camera_mat, intrinsics, grid.max_radius)
    w, h = intrinsics.width, intrinsics.height
    for i, (pix, valid, z) in zip(members, projected, strict=True):
        inside = valid & (pix[:, 0] > -200) & (pix[:, 0] < w + 200) & (pix[:, 1] > -200) & (pix[:, 1] < h + 200)
        if not np.any(inside):
            continue
        bar = mat.bars[i]
        z_min = float(np.min(z[valid]))
        width_px = bar.diameter_mm * max(intrinsics.fx, intrinsics.fy) / max(z_min - bar.diameter_mm, 1.0)
        draw_band(label, pix, valid, width_px + 2 * BAND_MARGIN_PX, i)
    flat = label.ravel()
    idx = np.flatnonzero(flat >= 0)
    idx = idx[rank[gbuf.object_flat[idx]] >= layer_rank]  # not already showing a bar of a higher layer
    if len(idx) == 0:
        return
    which = flat[idx]
    t, normal, s_hit = intersect_cylinders_camera(gbuf.origin, T_camera_mat[:3, :3].T, np.take(grid.x, idx),
                                                  np.take(grid.y, idx), which, _bar_table(mat, "start"),
                                                  _bar_table(mat, "end"), _bar_table(mat, "radius"))
    closer = np.flatnonzero(t < gbuf.depth[idx])  # false where t is NaN (a miss)
    if len(closer) == 0:
        return
    material = MATERIAL_TOP_BAR if layer in (Layer.TOP_LOWER, Layer.TOP_UPPER) else MATERIAL_BOTTOM_BAR
    shade_bars(gbuf, idx[closer], t[closer], np.take(normal, closer, axis=0), s_hit[closer], which[closer],
               material, mat, looks)


def _bar_table(mat: Mat, what: str) -> NDArray[np.float64]:
    if what == "start":
        return np.array([b.start_mm for b in mat.bars], dtype=np.float64)
    if what == "end":
        return np.array([b.end_mm for b in mat.bars], dtype=np.float64)
    return np.array([b.diameter_mm / 2 for b in mat.bars], dtype=np.float64)


def _cast_box(box_index: int, box: Any, T_camera_mat: NDArray[np.float64], intrinsics: CameraIntrinsics,
              grid: RayGrid, gbuf: GBuffer) -> None:
    """Test one clutter box on the pixels whose rays fall in the bounding box of its corners' rays."""
    sx, sy, sz = box.size_mm
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    signs = [(fx, fy, fz) for fx in (-0.5, 0.5) for fy in (-0.5, 0.5) for fz in (0.0, 1.0)]
    corners = {k: np.array([box.centre_mm[0] + c * k[0] * sx - s * k[1] * sy,
                            box.centre_mm[1] + s * k[0] * sx + c * k[1] * sy, box.centre_mm[2] + k[2] * sz])
               for k in signs}
    samples = apply(T_camera_mat, np.array(list(corners.values())))
    if np.any(samples[:, 2] <= NEAR_MM):
        idx = np.arange(intrinsics.width * intrinsics.height)
    else:
        # In undistorted normalised coordinates a convex box projects inside the box of its corners'
        # projections, exactly; the lens only moves pixels, so select pixels by their rays.
        xy = samples[:, :2] / samples[:, 2:3]
        idx = grid.pixels_in_xy_box(xy.min(axis=0) - 1e-3, xy.max(axis=0) + 1e-3)
        if len(idx) == 0:
            return
    t, normal = intersect_box_camera(gbuf.origin, T_camera_mat[:3, :3].T, np.take(grid.x, idx), np.take(grid.y, idx),
                                     box.centre_mm, box.size_mm, box.yaw_rad)
    closer = np.flatnonzero(t < gbuf.depth[idx])  # false where t is NaN (a miss)
    if len(closer):
        shade_boxes(gbuf, idx[closer], t[closer], np.take(normal, closer, axis=0), box_index, box)
