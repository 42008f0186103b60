"""The default detector: find the top layer, its two bar families, each bar's sub-pixel axis, and the
parallax-correct tie point of every visible crossing.

Coarse stages run on a subsampled frame (about 4 px per bar width) resampled into an undistorted view;
only the per-bar profile fits read full-resolution depth. See docs/vision.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera_model import UndistortedView, block_grid, block_mean, distort_normalised, normalised_grid
from vision.capture import CameraIntrinsics
from vision.grid.bar_axis import BarAxes, BarLines, fit_axes, refine_lines
from vision.grid.families import find_bars
from vision.grid.top_layer import (
    BAND_ABOVE_MM,
    BAND_BELOW_MM,
    CLUTTER_ABOVE_MM,
    TopLayer,
    TopLayerNotFound,
    find_top_layer,
)
from vision.types import Crossing, Detection, fold_yaw


@dataclass(frozen=True)
class GridParams:
    """Knobs of the default detector (lengths in mm unless named _px)."""

    nominal_bar_mm: float = 12.0          # sets the working resolution (about 3 px per bar)
    clutter_margin_mm: float = 40.0       # crossings this close to clutter or its footprint are dropped
    clutter_trim_mm: float = 8.0          # band pixels this close to clutter are ignored (box sides)
    end_margin_widths: float = 1.0        # how far past a bar's seen end a crossing may lie
    min_support: float = 0.5              # fraction of mask at the crossing
    extend_fraction: float = 0.5          # how far (fraction of the frame width) past its seen ends a
                                          # bar may be extended to a crossing that shows local evidence
    border_margin_px: float = 0.0         # crossings closer to the image border are dropped
    hidden_tolerance_mm: float = 15.0     # a tie whose pixel shows something this much nearer is hidden


def depth_noise_mm(depth: NDArray[np.uint16] | NDArray[np.float32], stride: int = 8) -> float:
    """Robust per-pixel depth noise (mm): the MAD of differences between horizontal neighbours on a
    sparse set of rows (edges are a minority and don't move a median)."""
    d = depth[::stride].astype(np.float32)
    a, b = d[:, :-1:3], d[:, 1::3]
    ok = (a > 0) & (b > 0)
    diff = (a - b)[ok]
    if diff.size < 100:
        return 0.0
    return float(1.4826 * np.median(np.abs(diff)) / np.sqrt(2.0))


def sparse_step(intrinsics: CameraIntrinsics, step: int) -> int:
    """Stride of the sparse sample the plane fit uses (about 6000 points)."""
    return max(step, int(np.sqrt(intrinsics.width * intrinsics.height / 6000.0)))


def _working_step(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, params: GridParams) -> int:
    sub = depth[::8, ::8]
    valid = sub[sub > 0]
    z = float(np.median(valid)) if valid.size else 1000.0
    px_per_bar = params.nominal_bar_mm * intrinsics.fx / z
    return int(np.clip(np.floor(px_per_bar / 3.0), 1, 4))


def detect_grid(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
                params: GridParams | None = None) -> Detection:
    """Detect the top layer's crossings in a registered depth frame (uint16 mm, 0 = none).

    Raises nothing for an empty scene: a frame with no grid-like layer gives no crossings.
    """
    params = params or GridParams()
    step = _working_step(depth, intrinsics, params)
    gx, gy = block_grid(intrinsics, step)
    # Block means, then a 3x3 median: the coarse masks see a fraction of the sensor noise.
    zf = np.asarray(cv2.medianBlur(block_mean(depth, step), 3), dtype=np.float32)
    valid = zf > 0
    # The plane needs only a few thousand points: take them on a coarser stride.
    pstep = sparse_step(intrinsics, step)
    pgx, pgy = normalised_grid(intrinsics, pstep)
    sparse = depth[::pstep, ::pstep]
    vs, us = np.nonzero(sparse)
    z = sparse[vs, us].astype(np.float64)
    X = np.stack([pgx[vs, us] * z, pgy[vs, us] * z, z], axis=1)
    try:
        plane = find_top_layer(X, np.stack([vs, us], axis=1), sparse.shape)
    except TopLayerNotFound:
        return Detection((), None, "default")
    n = plane.normal.astype(np.float32)
    h = zf * (n[0] * gx + n[1] * gy + n[2]) - np.float32(plane.offset_mm)
    # Noisy depth (sun, dark bars) scatters the bars' tops above the plane: widen the band to 4 sigma.
    above_small = max(BAND_ABOVE_MM, 4.0 * depth_noise_mm(zf))
    above_full = max(BAND_ABOVE_MM, 4.0 * depth_noise_mm(depth))
    band = (valid & (h > -BAND_BELOW_MM) & (h < above_small)).astype(np.uint8)
    clutter = (valid & (h >= above_small + CLUTTER_ABOVE_MM - BAND_ABOVE_MM)).astype(np.uint8)
    f_small = intrinsics.fx / step
    px_per_mm = f_small / plane.depth_mm
    if clutter.any():
        clutter = cv2.morphologyEx(clutter, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        trim = int(np.ceil(params.clutter_trim_mm * px_per_mm))
        if trim > 0:
            band &= 1 - cv2.dilate(clutter, np.ones((2 * trim + 1, 2 * trim + 1), np.uint8))
    view = UndistortedView(intrinsics, step)
    band_v = view.remap(band)
    clutter_v = view.remap(clutter)
    if clutter.any():
        clutter_v = _with_footprint(clutter_v, clutter, zf, gx, gy, plane, view)
    holes_v = view.remap((~valid).astype(np.uint8))
    if band_v.sum() < 100:
        return Detection((), plane.depth_mm, "default")
    # Mean bar width: area over half the outline length (a strip of length L, width w has 2L outline).
    outline = int(np.count_nonzero(band_v)) - int(np.count_nonzero(cv2.erode(band_v, np.ones((3, 3), np.uint8))))
    width_v = float(2.0 * np.count_nonzero(band_v) / max(outline, 1))
    try:
        coarse = find_bars(band_v, width_v)
    except ValueError:
        return Detection((), plane.depth_mm, "default")
    scale = intrinsics.fx / view.f  # full-res px per view px
    if not coarse:
        return Detection((), plane.depth_mm, "default")
    lines = BarLines(
        point=view.to_normalised(np.array([cb.centroid for cb in coarse])),
        direction=np.array([cb.direction for cb in coarse]),
        s_min=np.array([cb.t_min for cb in coarse]) / view.f,
        s_max=np.array([cb.t_max for cb in coarse]) / view.f,
        width_px=np.array([cb.width_px for cb in coarse]) * scale,
        family=np.array([cb.family for cb in coarse], dtype=np.int64),
    )
    # Per family: the profile window follows the family's width (diameters may differ 3:1).
    parts = [refine_lines(depth, intrinsics, plane, lines.take(lines.family == k), above_mm=above_full)
             for k in (0, 1)]
    lines = BarLines.concat([p[0] for p in parts])
    line_error = np.concatenate([p[1] for p in parts])
    axes = fit_axes(depth, intrinsics, plane, lines, line_error, above_mm=above_full)
    crossings = _crossings(axes, plane, depth, intrinsics, view, band_v, clutter_v, holes_v, params)
    return Detection(tuple(crossings), plane.depth_mm, "default")


def _with_footprint(clutter_v: NDArray[np.uint8], clutter: NDArray[np.uint8], zf: NDArray[np.float32],
                    gx: NDArray[np.float32], gy: NDArray[np.float32], plane: TopLayer,
                    view: UndistortedView) -> NDArray[np.uint8]:
    """Add to the clutter mask (undistorted view) where the clutter stands on the mat: its pixels
    dropped along the normal onto the top-layer plane. A box's top is seen displaced from its footprint
    (it is nearer the camera); crossings at the footprint are the ones it blocks."""
    ys, xs = np.nonzero(clutter)
    z = zf[ys, xs].astype(np.float64)
    X = np.stack([gx[ys, xs] * z, gy[ys, xs] * z, z], axis=1)
    foot = X - np.outer(X @ plane.normal - plane.offset_mm, plane.normal)
    foot = foot[foot[:, 2] > 1.0]
    pv = view.from_normalised(foot[:, :2] / foot[:, 2:3])
    hv, wv = clutter_v.shape
    ix, iy = np.rint(pv[:, 0]).astype(np.int64), np.rint(pv[:, 1]).astype(np.int64)
    inside = (ix >= 0) & (ix < wv) & (iy >= 0) & (iy < hv)
    out = clutter_v.copy()
    out[iy[inside], ix[inside]] = 1
    return np.asarray(cv2.morphologyEx(out, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)), dtype=np.uint8)


def _crossings(axes: BarAxes, plane: TopLayer, depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
               view: UndistortedView, band_v: NDArray[np.uint8], clutter_v: NDArray[np.uint8],
               holes_v: NDArray[np.uint8], params: GridParams) -> list[Crossing]:
    """Every upper x lower pair whose lines cross within both bars, inside the image, on visible mat
    and away from clutter; with its parallax-correct tie point."""
    fam = axes.lines.family
    if not (np.any(fam == 0) and np.any(fam == 1)):
        return []
    tops = [float(np.median(axes.top_height_mm[fam == k])) for k in (0, 1)]
    upper_f = 0 if tops[0] >= tops[1] else 1
    iu_all = np.flatnonzero(fam == upper_f)
    il_all = np.flatnonzero(fam != upper_f)
    iu, il = (a.ravel() for a in np.meshgrid(iu_all, il_all, indexing="ij"))
    L = axes.lines
    du, dl = L.direction[iu], L.direction[il]
    det = -(du[:, 0] * dl[:, 1] - du[:, 1] * dl[:, 0])  # det of [du, -dl]
    sin_angle = np.abs(det)
    ok = sin_angle >= np.sin(np.radians(20.0))
    det = np.where(ok, det, 1.0)
    w = L.point[il] - L.point[iu]
    su = (w[:, 0] * -dl[:, 1] + dl[:, 0] * w[:, 1]) / det
    sl = (du[:, 0] * w[:, 1] - du[:, 1] * w[:, 0]) / det
    width_u = axes.diameter_mm[iu] / plane.depth_mm
    width_l = axes.diameter_mm[il] / plane.depth_mm
    # A bar seen in pieces (holes, noise, thin bars) may not cover its crossings: allow a crossing
    # up to ``extend_fraction`` of the frame past a bar's seen ends when the bars show on both sides
    # of it (local evidence below).
    m = params.end_margin_widths
    reach = params.extend_fraction * intrinsics.width / intrinsics.fx
    inside_u = (su >= L.s_min[iu] - m * width_l) & (su <= L.s_max[iu] + m * width_l)
    inside_l = (sl >= L.s_min[il] - m * width_u) & (sl <= L.s_max[il] + m * width_u)
    near_u = (su >= L.s_min[iu] - reach) & (su <= L.s_max[iu] + reach)
    near_l = (sl >= L.s_min[il] - reach) & (sl <= L.s_max[il] + reach)
    ok &= near_u & near_l
    xy = L.point[iu] + su[:, None] * du
    uv = distort_normalised(xy, intrinsics)
    b = params.border_margin_px
    ok &= (uv[:, 0] >= b) & (uv[:, 0] <= intrinsics.width - 1 - b)
    ok &= (uv[:, 1] >= b) & (uv[:, 1] <= intrinsics.height - 1 - b)
    pv = view.from_normalised(xy)
    hv, wv = band_v.shape
    ix = np.rint(pv[:, 0]).astype(np.int64)
    iy = np.rint(pv[:, 1]).astype(np.int64)
    ok &= (ix >= 0) & (ix < wv) & (iy >= 0) & (iy < hv)
    # Support: in a window about half a bar wide, the fraction of pixels that are top layer or give no
    # return (a sun patch or drop-out hides nothing; a box top does). Box filters, read at the point.
    rad = max(1, round(0.5 * float(np.median(axes.diameter_mm)) / plane.depth_mm * view.f))
    ksize = (2 * rad + 1, 2 * rad + 1)
    ixc, iyc = np.clip(ix, 0, wv - 1), np.clip(iy, 0, hv - 1)
    band_near = cv2.dilate(band_v, np.ones((3, 3), np.uint8))
    holes_near = cv2.erode(holes_v, np.ones((3, 3), np.uint8))
    seen = cv2.blur(band_v.astype(np.float32), ksize, borderType=cv2.BORDER_CONSTANT)[iyc, ixc]
    unknown = cv2.blur(holes_v.astype(np.float32), ksize, borderType=cv2.BORDER_CONSTANT)[iyc, ixc]
    ok &= seen + unknown >= params.min_support
    # Local evidence where a crossing lies past a bar's seen ends: each bar must show just beyond the
    # other one on both sides (or be hidden there in a no-return patch, or run out of the frame).
    extended = ~(inside_u & inside_l)
    if np.any(ok & extended):
        evid = np.ones(ok.shape, bool)
        for dvec, off in ((dl, 0.5 * width_u + 0.8 * width_l), (du, 0.5 * width_l + 0.8 * width_u)):
            for sign in (-1.0, 1.0):
                q = view.from_normalised(xy + sign * off[:, None] * dvec)
                qx = np.clip(np.rint(q[:, 0]).astype(np.int64), 0, wv - 1)
                qy = np.clip(np.rint(q[:, 1]).astype(np.int64), 0, hv - 1)
                outside = (q[:, 0] < 0) | (q[:, 0] > wv - 1) | (q[:, 1] < 0) | (q[:, 1] > hv - 1)
                evid &= (band_near[qy, qx] > 0) | (holes_near[qy, qx] > 0) | outside
        ok &= ~extended | evid
    support = 0.5 + 0.5 * np.clip(seen / np.maximum(seen + unknown, 1e-6), 0.0, 1.0)
    if clutter_v.any():
        clutter_dist = cv2.distanceTransform((clutter_v == 0).astype(np.uint8), cv2.DIST_L2, 3)
        ok &= clutter_dist[iyc, ixc] >= params.clutter_margin_mm * view.f / plane.depth_mm
    if not np.any(ok):
        return []
    sel = np.flatnonzero(ok)
    iu, il, uv, support, sin_angle = iu[sel], il[sel], uv[sel], support[sel], sin_angle[sel]
    # Intersection of the two axes seen along the mat normal: P_u + t d_u + k n = P_l + s d_l.
    n = plane.normal
    Pu, Au = axes.axis_point[iu], axes.axis_direction[iu]
    Pl, Al = axes.axis_point[il], axes.axis_direction[il]
    M = np.stack([Au, -Al, np.broadcast_to(n, Au.shape)], axis=2)
    sol = np.linalg.solve(M, (Pl - Pu)[:, :, None])[:, :, 0]
    tie = Pu + sol[:, :1] * Au + 0.5 * axes.diameter_mm[iu, None] * n[None, :]
    # The tie point itself must be in view and not hidden (its pixel shows something at its depth;
    # a hole in the depth passes).
    tie_uv = distort_normalised(tie[:, :2] / tie[:, 2:3], intrinsics)
    in_view = (tie_uv[:, 0] >= 0) & (tie_uv[:, 0] <= intrinsics.width - 1) & (tie_uv[:, 1] >= 0) & (
        tie_uv[:, 1] <= intrinsics.height - 1)
    tu = np.clip(np.rint(tie_uv[:, 0]).astype(np.int64), 0, intrinsics.width - 1)
    tv = np.clip(np.rint(tie_uv[:, 1]).astype(np.int64), 0, intrinsics.height - 1)
    z_seen = depth[tv, tu].astype(np.float64)
    visible = in_view & ((z_seen == 0) | (z_seen > tie[:, 2] - params.hidden_tolerance_mm))
    if not np.all(visible):
        keep = np.flatnonzero(visible)
        iu, il, uv, support, sin_angle, tie = iu[keep], il[keep], uv[keep], support[keep], sin_angle[keep], tie[keep]
        Au, Al = Au[keep], Al[keep]
    se_u, se_l = axes.line_error_px[iu], axes.line_error_px[il]
    conf = np.clip(sin_angle * np.minimum(support, 1.0) * np.exp(-0.5 * (se_u ** 2 + se_l ** 2) / 0.3 ** 2), 0, 1)
    # One crossing per place: a bar seen as two overlapping pieces gives the same crossing twice.
    order = np.argsort(-conf)
    radius = np.maximum(5.0, 0.5 * axes.diameter_mm[iu] * intrinsics.fx / np.maximum(tie[:, 2], 1.0))
    close = np.hypot(uv[:, None, 0] - uv[None, :, 0], uv[:, None, 1] - uv[None, :, 1]) <= np.maximum(
        radius[:, None], radius[None, :])
    suppressed = np.zeros(len(order), bool)
    kept: list[int] = []
    for k in order.tolist():
        if not suppressed[k]:
            kept.append(k)
            suppressed |= close[k]
    out = []
    for k in sorted(kept):
        a_u = Au[k] / np.linalg.norm(Au[k])
        a_l = Al[k] / np.linalg.norm(Al[k])
        out.append(Crossing(u=float(uv[k, 0]), v=float(uv[k, 1]), confidence=float(conf[k]),
                            xyz_camera_mm=tie[k].copy(), yaw_rad=fold_yaw(float(np.arctan2(a_u[1], a_u[0]))),
                            upper_dir_camera=a_u, lower_dir_camera=a_l))
    return out
