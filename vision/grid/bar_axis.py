"""Sub-pixel image lines and 3D axes of the bars, from full-resolution depth, all bars at once.

A bar's image line is the line through the centres of its silhouette. The camera centre, the axis and
that line lie in one plane (the bisector of the two planes tangent to the cylinder), so the line is the
projected axis. Centres come from depth profiles across each bar, laid out in undistorted normalised
coordinates (where the line is straight) and read in the distorted image.

The axis in 3D: a central ray (through the projected axis) meets the axis; it enters the cylinder
r / sin(psi) before it, psi being the angle between ray and axis, so axis points are the surface
points pushed that far along their viewing rays. The radius comes from the
apparent width: diameter ~ width_px * depth / f.

Everything is vectorised over all bars of a frame (segment sums by ``np.bincount``) to keep a
1280x720 frame within a few milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera_model import distort_normalised
from vision.capture import CameraIntrinsics
from vision.grid.stats import grouped_median
from vision.grid.top_layer import BAND_ABOVE_MM, BAND_BELOW_MM, TopLayer


@dataclass(frozen=True)
class BarLines:
    """N bar lines in normalised undistorted coordinates: ``point + s * direction``, s in [s_min, s_max].

    Arrays: point (N, 2), direction (N, 2) unit, s_min/s_max (N,), width_px (N,) apparent width in
    full-resolution px, family (N,) 0/1.
    """

    point: NDArray[np.float64]
    direction: NDArray[np.float64]
    s_min: NDArray[np.float64]
    s_max: NDArray[np.float64]
    width_px: NDArray[np.float64]
    family: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.point.shape[0])

    def take(self, keep: NDArray[np.bool_]) -> BarLines:
        return BarLines(self.point[keep], self.direction[keep], self.s_min[keep], self.s_max[keep],
                        self.width_px[keep], self.family[keep])

    @property
    def normal(self) -> NDArray[np.float64]:
        return np.stack([-self.direction[:, 1], self.direction[:, 0]], axis=1)

    @staticmethod
    def concat(parts: list[BarLines]) -> BarLines:
        return BarLines(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                          ("point", "direction", "s_min", "s_max", "width_px", "family")))


@dataclass(frozen=True)
class BarAxes:
    """The refined bars: their lines, 3D axes (camera frame, mm), diameters (mm), the standard error of
    each image line's position (px: RMS of the profile centres over the square root of their number)
    and the height of each bar's top above the top-layer plane (mm)."""

    lines: BarLines
    axis_point: NDArray[np.float64]
    axis_direction: NDArray[np.float64]
    diameter_mm: NDArray[np.float64]
    line_error_px: NDArray[np.float64]
    top_height_mm: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.lines)


def _lookup(depth: NDArray[np.uint16], uv: NDArray[np.float64]) -> NDArray[np.float64]:
    """Depth (mm, 0 = none/outside) at the nearest pixel of (..., 2) distorted pixel positions."""
    h, w = depth.shape
    u = np.rint(uv[..., 0]).astype(np.int64)
    v = np.rint(uv[..., 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    z = depth.reshape(-1)[np.where(inside, v * w + u, 0)].astype(np.float64)
    z[~inside] = 0.0
    return z


def refine_lines(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, plane: TopLayer, bars: BarLines,
                 step_px: float = 5.0, min_profiles: int = 6,
                 above_mm: float = BAND_ABOVE_MM, step_widths: float = 0.25,
                 below_mm: float = BAND_BELOW_MM, width_slack_px: float = 0.0) -> tuple[BarLines, NDArray[np.float64]]:
    """Fit every bar's centre line to full-resolution depth profiles around its coarse line.

    ``above_mm`` and ``below_mm`` bound the band around the plane (raised for noisy depth, lowered for
    thick bars). Profiles run
    across the bar every ``step_px`` or ``step_widths`` bar widths, whichever is longer (a wide bar's
    centre is as sure from fewer profiles: each spans more pixels); samples 1 px apart over +-(width + 4) px. In-band
    samples (inside the top-layer band) form a run around the coarse centre; profiles whose run touches
    the window's ends or is far from the expected width (crossings, holes, clutter) are dropped. Each
    bar's centres get a least-squares line, twice trimmed of outliers. Across a profile the distortion
    is linear to well under 0.05 px, so only its two ends are distorted.

    ``width_slack_px``: how far (px) the coarse widths may be off. A coarse width is read off a mask a
    few pixels across, and a bar 2 or 3 of those pixels wide, by where it falls on their grid, is
    measured at half or at the whole of its width: judged against that, every profile of the bar would
    be "too wide" and the bar, with all its crossings, lost. So the width a profile is judged against
    is the bar's own: the median run of its profiles that show both edges, when that lies within the
    coarse width's bounds widened by the slack (else the coarse width, as with no such profile); and
    the window is wide enough for the widest bar the slack allows.

    Returns (refined bars with measured widths, standard error of each line's position in px: the RMS
    of the centres about it over the square root of their number); bars with fewer than
    ``min_profiles`` good profiles are dropped.
    """
    f = float(intrinsics.fx)
    n_bars = len(bars)
    if n_bars == 0:
        return bars, np.zeros(0)
    w_max = float(bars.width_px.max())
    half = int(np.ceil(max(0.8 * w_max, 0.5 * (w_max + width_slack_px)) + 4))
    offs = np.arange(-half, half + 1, dtype=np.float64)
    step = np.maximum(step_px, step_widths * bars.width_px)
    counts = np.maximum(2, ((bars.s_max - bars.s_min) * f / step).astype(np.int64))
    bar_of = np.repeat(np.arange(n_bars), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    frac = (np.arange(bar_of.size) - first[bar_of]) / np.maximum(counts[bar_of] - 1, 1)
    s = bars.s_min[bar_of] + frac * (bars.s_max - bars.s_min)[bar_of]
    nrm = bars.normal
    base = bars.point[bar_of] + s[:, None] * bars.direction[bar_of]
    ends = np.concatenate([base - (half / f) * nrm[bar_of], base + (half / f) * nrm[bar_of]])
    uv_ends = distort_normalised(ends, intrinsics)
    k = base.shape[0]
    a_uv, b_uv = uv_ends[:k], uv_ends[k:]
    t = ((offs + half) / (2 * half)).astype(np.float32)
    # Samples along each profile (K x J, the bulk of this stage's work): nearest pixels, read by remap.
    h_img, w_img = depth.shape
    a32, d32 = a_uv.astype(np.float32), (b_uv - a_uv).astype(np.float32)
    map_u = a32[:, 0:1] + t[None, :] * d32[:, 0:1]
    map_v = a32[:, 1:2] + t[None, :] * d32[:, 1:2]
    inside = (map_u >= -0.5) & (map_u < w_img - 0.5) & (map_v >= -0.5) & (map_v < h_img - 0.5)
    z = np.asarray(cv2.remap(depth, map_u, map_v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=0), dtype=np.float32)
    n = plane.normal
    ray_n = (n[0] * base[:, 0] + n[1] * base[:, 1] + n[2]).astype(np.float32)
    nrm_n = ((n[0] * nrm[bar_of, 0] + n[1] * nrm[bar_of, 1]) / f).astype(np.float32)
    g = ray_n[:, None] + offs.astype(np.float32)[None, :] * nrm_n[:, None]
    h = z * g - np.float32(plane.offset_mm)
    inband = (z > 0) & (h > -below_mm) & (h < above_mm)
    # No return says nothing: the run around the centre goes on through it, and ends at the first
    # sample that returned depth out of the band (or left the image).
    unknown = (z == 0) & inside
    J = offs.size
    jc = half
    run = inband | (unknown & _band_on_both_sides(inband, HOLE_BRIDGE_SAMPLES))
    out_left = ~run[:, jc::-1]
    out_right = ~run[:, jc:]
    left = np.where(out_left.any(axis=1), jc - out_left.argmax(axis=1), -1)
    right = np.where(out_right.any(axis=1), jc + out_right.argmax(axis=1), J)
    width = (right - left - 1).astype(np.float64)
    rows = np.arange(k)
    # An edge is only seen where the run ended inside the image (the border cuts, it is no edge: the
    # centre would be biased).
    edge_l = (left >= 0) & inside[rows, np.clip(left, 0, J - 1)]
    edge_r = (right <= J - 1) & inside[rows, np.clip(right, 0, J - 1)]
    cut_l = (left >= 0) & ~inside[rows, np.clip(left, 0, J - 1)]
    cut_r = (right <= J - 1) & ~inside[rows, np.clip(right, 0, J - 1)]
    whole = inband[:, jc] & edge_l & edge_r
    w_exp = _expected_width(bars.width_px, bar_of, width, whole, min_profiles, width_slack_px)[bar_of]
    ok = whole & (width >= 0.5 * w_exp) & (width <= 1.5 * w_exp + 2)
    centre = 0.5 * (left + right) - jc  # px from the coarse line
    # A bar running along the border, partly outside the image, shows one edge only: its centre lies
    # half the family's width inside that edge. Such profiles are used only for bars that have too
    # few whole ones.
    if np.any(ok):
        w_family = float(np.median(width[ok]))
        one_l = inband[:, jc] & edge_l & cut_r & (width >= 0.4 * w_family) & (width <= 1.2 * w_family)
        one_r = inband[:, jc] & edge_r & cut_l & (width >= 0.4 * w_family) & (width <= 1.2 * w_family)
        clipped = np.bincount(bar_of, ok, n_bars) < min_profiles
        one_l &= clipped[bar_of]
        one_r &= clipped[bar_of]
        centre = np.where(one_l, left + 0.5 + 0.5 * w_family - jc, centre)
        centre = np.where(one_r, right - 0.5 - 0.5 * w_family - jc, centre)
        width = np.where(one_l | one_r, w_family, width)
        ok |= one_l | one_r
    ss = s * f  # px along the line
    weight = ok.astype(np.float64)
    a = np.zeros(n_bars)
    b = np.zeros(n_bars)
    for _ in range(3):
        sw = np.bincount(bar_of, weight, n_bars)
        s1 = np.bincount(bar_of, weight * ss, n_bars)
        s2 = np.bincount(bar_of, weight * ss * ss, n_bars)
        c1 = np.bincount(bar_of, weight * centre, n_bars)
        sc = np.bincount(bar_of, weight * ss * centre, n_bars)
        det = sw * s2 - s1 * s1
        good = (sw >= min_profiles) & (np.abs(det) > 1e-9)
        det = np.where(good, det, 1.0)
        a = np.where(good, (s2 * c1 - s1 * sc) / det, 0.0)
        b = np.where(good, (sw * sc - s1 * c1) / det, 0.0)
        res = centre - (a[bar_of] + b[bar_of] * ss)
        var = np.bincount(bar_of, weight * res * res, n_bars) / np.maximum(sw, 1)
        sigma = np.maximum(np.sqrt(var), 0.4)
        weight = (ok & (np.abs(res) < 2.5 * sigma[bar_of])).astype(np.float64)
    sw = np.bincount(bar_of, weight, n_bars)
    rms = np.sqrt(np.bincount(bar_of, weight * res * res, n_bars) / np.maximum(sw, 1))
    wsum = np.bincount(bar_of, weight * width, n_bars) / np.maximum(sw, 1)
    keep = sw >= min_profiles
    new_dir = bars.direction + b[:, None] * nrm
    new_dir /= np.linalg.norm(new_dir, axis=1, keepdims=True)
    new_point = bars.point + (a / f)[:, None] * nrm
    # Re-express the extent along the new line.
    p0 = bars.point + bars.s_min[:, None] * bars.direction
    p1 = bars.point + bars.s_max[:, None] * bars.direction
    t0 = np.einsum("ij,ij->i", p0 - new_point, new_dir)
    t1 = np.einsum("ij,ij->i", p1 - new_point, new_dir)
    refined = BarLines(new_point, new_dir, np.minimum(t0, t1), np.maximum(t0, t1), wsum, bars.family)
    return refined.take(keep), (rms / np.sqrt(np.maximum(sw, 1)))[keep]


def _expected_width(coarse_px: NDArray[np.float64], bar_of: NDArray[np.int64], width: NDArray[np.float64],
                    whole: NDArray[np.bool_], min_profiles: int, slack_px: float) -> NDArray[np.float64]:
    """Per bar, the width (px) its profiles are judged against: the median width of its ``whole``
    profiles (both edges seen; crossings and holes run on past the window and aren't among them, and
    the profiles they widen are fewer than half of a bar's), when there are ``min_profiles`` of them
    and it lies within [0.5 w - slack, 1.5 w + 2 + slack] of the coarse width w; else w."""
    n_bars = coarse_px.size
    count = np.bincount(bar_of[whole], minlength=n_bars)
    measured = grouped_median(bar_of[whole], width[whole], n_bars)
    plausible = (count >= min_profiles) & np.isfinite(measured)
    measured = np.where(plausible, measured, coarse_px)
    plausible &= (measured >= 0.5 * coarse_px - slack_px) & (measured <= 1.5 * coarse_px + 2.0 + slack_px)
    return np.where(plausible, measured, coarse_px)


HOLE_BRIDGE_SAMPLES = 3


def _band_on_both_sides(inband: NDArray[np.bool_], reach: int) -> NDArray[np.bool_]:
    """Per profile sample, whether in-band samples lie within ``reach`` samples on both sides."""
    left = np.zeros_like(inband)
    right = np.zeros_like(inband)
    for k in range(1, reach + 1):
        left[:, k:] |= inband[:, :-k]
        right[:, :-k] |= inband[:, k:]
    return left & right


def fit_axes(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, plane: TopLayer, bars: BarLines,
             line_error_px: NDArray[np.float64], step_px: float = 3.0, min_points: int = 8,
             slope_prior_px: float = 150.0, above_mm: float = BAND_ABOVE_MM, step_widths: float = 0.15,
             below_mm: float = BAND_BELOW_MM) -> BarAxes:
    """Every bar's 3D axis from the depth on its central image line (see module docstring).

    The axis lies in the plane through the camera centre and the bar's image line, which the profile
    fit pins down to a small fraction of a pixel; what depth must add is only its height above the
    top-layer plane, modelled as linear along the bar: h(s) = alpha + beta * s. That fit is robust
    (started from the median, trimmed at 2.5 sigma: the lower bar's centre line runs under the upper
    bars at crossings) and ridge-regularised towards a bar parallel to the plane, so short pieces don't
    tilt. Bars with too few points are dropped. Points are ``step_px`` or ``step_widths`` bar widths
    apart, whichever is longer.
    """
    f = float(intrinsics.fx)
    n_bars = len(bars)
    if n_bars == 0:
        return BarAxes(bars, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0))
    step = np.maximum(step_px, step_widths * bars.width_px)
    counts = np.maximum(2, ((bars.s_max - bars.s_min) * f / step).astype(np.int64))
    bar_of = np.repeat(np.arange(n_bars), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    frac = (np.arange(bar_of.size) - first[bar_of]) / np.maximum(counts[bar_of] - 1, 1)
    s = bars.s_min[bar_of] + frac * (bars.s_max - bars.s_min)[bar_of]
    xy = bars.point[bar_of] + s[:, None] * bars.direction[bar_of]
    z = _lookup(depth, distort_normalised(xy, intrinsics))
    rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    n = plane.normal
    ray_n = rays @ n
    h_surface = z * ray_n - plane.offset_mm
    ok = (z > 0) & (h_surface > -below_mm) & (h_surface < above_mm)
    sw = np.bincount(bar_of, ok, n_bars)
    z_mean = np.bincount(bar_of, ok * z, n_bars) / np.maximum(sw, 1)
    diameter = bars.width_px * z_mean / f
    r = diameter / 2
    # Axis point on each central ray: the ray meets the axis at angle psi, so it enters the cylinder
    # r / sin(psi) before reaching the axis. The axis direction is close to where the bar's viewing plane
    # meets the top-layer plane.
    p3 = np.concatenate([bars.point, np.ones((n_bars, 1))], axis=1)
    d3 = np.concatenate([bars.direction, np.zeros((n_bars, 1))], axis=1)
    along = np.cross(np.cross(p3, d3), n)
    along /= np.maximum(np.linalg.norm(along, axis=1, keepdims=True), 1e-12)
    ray_len = np.linalg.norm(rays, axis=1)
    cos_psi = np.einsum("ij,ij->i", rays, along[bar_of]) / ray_len
    sin_psi = np.sqrt(np.maximum(1.0 - cos_psi * cos_psi, 0.0))
    h_axis = h_surface + r[bar_of] / np.maximum(sin_psi, 0.2) * ray_n / ray_len
    sp = (s - 0.5 * (bars.s_min + bars.s_max)[bar_of]) * f  # px from the bar's middle
    alpha = grouped_median(bar_of[ok], h_axis[ok], n_bars)
    alpha = np.where(np.isfinite(alpha), alpha, 0.0)
    beta = np.zeros(n_bars)
    res = h_axis - alpha[bar_of]
    mad = grouped_median(bar_of[ok], np.abs(res[ok]), n_bars)
    sigma = np.maximum(np.where(np.isfinite(mad), 1.4826 * mad, 1.0), 1.0)
    weight = (ok & (np.abs(res) < 2.5 * sigma[bar_of])).astype(np.float64)
    lam = slope_prior_px ** 2
    for _ in range(3):
        sw = np.bincount(bar_of, weight, n_bars)
        denom = np.maximum(sw, 1)
        ms = np.bincount(bar_of, weight * sp, n_bars) / denom
        mh = np.bincount(bar_of, weight * h_axis, n_bars) / denom
        vs = np.bincount(bar_of, weight * sp * sp, n_bars) / denom - ms * ms
        cv = np.bincount(bar_of, weight * sp * h_axis, n_bars) / denom - ms * mh
        beta = cv / (vs + lam / np.maximum(sw, 1))
        alpha = mh - beta * ms
        res = h_axis - (alpha[bar_of] + beta[bar_of] * sp)
        sigma = np.maximum(np.sqrt(np.bincount(bar_of, weight * res * res, n_bars) / denom), 1.0)
        weight = (ok & (np.abs(res) < 2.5 * sigma[bar_of])).astype(np.float64)
    keep = np.bincount(bar_of, weight, n_bars) >= min_points
    # Two points of each axis: where the rays through the line's ends reach the fitted height.
    half_len = 0.5 * (bars.s_max - bars.s_min)
    mid = 0.5 * (bars.s_min + bars.s_max)
    pts = []
    for sign in (-1.0, 1.0):
        s_end = mid + sign * half_len
        xy_e = bars.point + s_end[:, None] * bars.direction
        ray_e = np.concatenate([xy_e, np.ones((n_bars, 1))], axis=1)
        h_e = alpha + beta * sign * half_len * f + plane.offset_mm
        pts.append(ray_e * (h_e / (ray_e @ n))[:, None])
    centre = 0.5 * (pts[0] + pts[1])
    direction = pts[1] - pts[0]
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    top = alpha + r
    return BarAxes(bars.take(keep), centre[keep], direction[keep], diameter[keep], line_error_px[keep],
                   top[keep])
