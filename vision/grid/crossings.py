"""The crossings of the top layer's bars: every upper x lower pair of fitted axes whose lines cross
within both bars, inside the image, on visible mat and away from clutter, with its parallax-correct tie
point, its confidence, and one crossing kept per place.

The masks it reads are in the plane view (``vision.grid.plane_view``); the tie point is in the camera
frame, mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from vision.camera_model import distort_normalised
from vision.capture import CameraIntrinsics
from vision.grid.bar_axis import BarAxes
from vision.grid.params import GridParams
from vision.grid.plane_view import PlaneView
from vision.grid.top_layer import TopLayer
from vision.types import Crossing, fold_yaw

MIN_CROSSING_DEG = 40.0
"""Bars cross at 60-120 degrees in plan (docs/vision.md); a tilted view shows that a little narrower,
and the lines are fitted to a fraction of a degree. Shallower pairs are no crossing."""


def _distance_at(mask: NDArray[np.uint8], ix: NDArray[np.int64], iy: NDArray[np.int64],
                 wanted: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Euclidean distance (px) from each pixel (ix, iy) to the nearest set pixel of ``mask`` (0 on it,
    inf if the mask is empty); only the ``wanted`` points are computed (the others get 0).

    The nearest set pixel of a point outside the mask always lies on the mask's outline, so a k-d tree
    over the outline answers a few hundred points far cheaper than a distance transform of the view."""
    out = np.zeros(ix.shape, np.float64)
    q = np.flatnonzero(wanted & (mask[iy, ix] == 0))
    if q.size == 0:
        return out
    edge = mask & (1 - np.asarray(cv2.erode(mask, np.ones((3, 3), np.uint8)), dtype=np.uint8))
    pts = cv2.findNonZero(edge)  # (K, 1, 2) x, y; far cheaper than np.nonzero
    if pts is None:
        out[q] = np.inf
        return out
    dist, _ = cKDTree(pts.reshape(-1, 2)).query(np.stack([ix[q], iy[q]], axis=1), k=1)
    out[q] = dist
    return out


def _median_of_valid(values: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per row of (N, k) depths (mm, 0 = no return), the median of the non-zero ones; 0 for a row with
    none. (np.nanmedian does the same through masked arrays, several times slower on short rows.)"""
    n_valid = np.count_nonzero(values, axis=1)
    ordered = np.sort(np.where(values > 0, values, np.inf), axis=1)  # no-returns sort last
    rows = np.arange(values.shape[0])
    lo = np.maximum((n_valid - 1) // 2, 0)
    hi = np.minimum(n_valid // 2, values.shape[1] - 1)
    return np.where(n_valid > 0, 0.5 * (ordered[rows, lo] + ordered[rows, hi]), 0.0)


def _window_mean(mask: NDArray[np.uint8], ix: NDArray[np.int64], iy: NDArray[np.int64],
                 rad: int) -> NDArray[np.float64]:
    """Mean of a 0/1 mask over the (2 rad + 1)^2 window at each point (outside the image counts 0),
    from the integral image: the same as a box filter read at the points, without filtering it all."""
    ii = cv2.integral(mask)
    hv, wv = mask.shape
    x0, x1 = np.clip(ix - rad, 0, wv), np.clip(ix + rad + 1, 0, wv)
    y0, y1 = np.clip(iy - rad, 0, hv), np.clip(iy + rad + 1, 0, hv)
    total = ii[y1, x1] - ii[y0, x1] - ii[y1, x0] + ii[y0, x0]
    return total.astype(np.float64) / float((2 * rad + 1) ** 2)


def pair_crossings(axes: BarAxes, plane: TopLayer, depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
               view: PlaneView, band_v: NDArray[np.uint8], clutter_v: NDArray[np.uint8],
               side_v: NDArray[np.uint8], foot_v: NDArray[np.uint8], holes_v: NDArray[np.uint8],
               params: GridParams, noise_mm: float = 0.0) -> CrossingPairs:
    """Every upper x lower pair whose lines cross within both bars, inside the image, on visible mat
    and away from clutter; with its parallax-correct tie point. The masks are in the plane view:
    top layer, clutter (with the band dropped beside its sides' feet), the foot of clutter's sides,
    clutter's footprint on the mat, no return. Clutter and no return hide the mat without showing that
    it is absent.
    ``noise_mm``: the depth noise (one pixel, mm), which widens the hidden-tie test."""
    fam = axes.lines.family
    if not (np.any(fam == 0) and np.any(fam == 1)):
        return NO_PAIRS
    tops = [float(np.median(axes.top_height_mm[fam == k])) for k in (0, 1)]
    upper_f = 0 if tops[0] >= tops[1] else 1
    iu_all = np.flatnonzero(fam == upper_f)
    il_all = np.flatnonzero(fam != upper_f)
    iu, il = (a.ravel() for a in np.meshgrid(iu_all, il_all, indexing="ij"))
    L = axes.lines
    du, dl = L.direction[iu], L.direction[il]
    det = -(du[:, 0] * dl[:, 1] - du[:, 1] * dl[:, 0])  # det of [du, -dl]
    sin_angle = np.abs(det)
    ok = sin_angle >= np.sin(np.radians(MIN_CROSSING_DEG))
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
    rad = max(1, round(0.5 * float(np.median(axes.diameter_mm)) / view.mm_per_px))
    ixc, iyc = np.clip(ix, 0, wv - 1), np.clip(iy, 0, hv - 1)
    hidden_v = holes_v | clutter_v
    seen = _window_mean(band_v, ixc, iyc, rad)
    unknown = _window_mean(hidden_v, ixc, iyc, rad)
    ok &= seen + unknown >= params.min_support
    # Local evidence where a crossing lies past a bar's seen ends: each bar must show just beyond the
    # other one on both sides (or be hidden there in a no-return patch, or run out of the frame).
    extended = ~(inside_u & inside_l)
    if np.any(ok & extended):
        band_near = cv2.dilate(band_v, np.ones((3, 3), np.uint8))
        holes_near = cv2.erode(hidden_v, np.ones((3, 3), np.uint8))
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
    foot_mm = np.full(ok.shape, np.inf)
    if clutter_v.any():
        # In plan, the gun's clearance from the clutter's footprint; in the image, a little room from
        # the clutter seen (its sides). (The masks are quantised to a view pixel, which is given to
        # the crossing.)
        px_per_mm = 1.0 / view.mm_per_px
        # Not on the footprint (a crossing under clutter whose top gave no return would pass the
        # hidden-tie test), and at least the margin away from it.
        foot_px = _distance_at(foot_v, ixc, iyc, ok)
        foot_mm = foot_px * view.mm_per_px
        ok &= foot_px >= np.maximum(params.clutter_margin_mm * px_per_mm - 1.0, 0.5)
        ok &= _distance_at(side_v, ixc, iyc, ok) + 1.0 >= params.clutter_trim_mm * px_per_mm
    if not np.any(ok):
        return NO_PAIRS
    sel = np.flatnonzero(ok)
    iu, il, uv, support, sin_angle, foot_mm = iu[sel], il[sel], uv[sel], support[sel], sin_angle[sel], foot_mm[sel]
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
    # What the tie pixel's neighbourhood shows: the median of the valid depths of its 3x3 (one noisy
    # pixel neither hides a tie nor frees a hidden one); the tolerance is at least 4 sigma of the noise.
    rows = np.clip(tv[:, None] + np.repeat([-1, 0, 1], 3)[None, :], 0, intrinsics.height - 1)
    cols = np.clip(tu[:, None] + np.tile([-1, 0, 1], 3)[None, :], 0, intrinsics.width - 1)
    win = depth[rows, cols].astype(np.float64)
    z_seen = _median_of_valid(win)
    tolerance = max(params.hidden_tolerance_mm, 4.0 * noise_mm)
    visible = in_view & ((z_seen == 0) | (z_seen > tie[:, 2] - tolerance))
    if not np.all(visible):
        keep = np.flatnonzero(visible)
        iu, il, uv, support, sin_angle, tie = iu[keep], il[keep], uv[keep], support[keep], sin_angle[keep], tie[keep]
        Au, Al, foot_mm = Au[keep], Al[keep], foot_mm[keep]
    se_u, se_l = axes.line_error_px[iu], axes.line_error_px[il]
    conf = np.clip(sin_angle * np.minimum(support, 1.0) * np.exp(-0.5 * (se_u ** 2 + se_l ** 2) / 0.3 ** 2), 0, 1)
    # One crossing per place: a bar seen as two pieces, each extended, gives the same crossing twice,
    # displaced along the other bar by up to half the wider bar's width. Real crossings lie a spacing
    # (several widths) apart.
    order = np.argsort(-conf)
    wider_mm = np.maximum(axes.diameter_mm[iu], axes.diameter_mm[il])
    radius = np.maximum(5.0, 0.5 * wider_mm * intrinsics.fx / np.maximum(tie[:, 2], 1.0))
    close = np.hypot(uv[:, None, 0] - uv[None, :, 0], uv[:, None, 1] - uv[None, :, 1]) <= np.maximum(
        radius[:, None], radius[None, :])
    suppressed = np.zeros(len(order), bool)
    kept: list[int] = []
    for k in order.tolist():
        if not suppressed[k]:
            kept.append(k)
            suppressed |= close[k]
    sel = np.array(sorted(kept), dtype=np.int64)
    a_u = Au[sel] / np.linalg.norm(Au[sel], axis=1, keepdims=True)
    a_l = Al[sel] / np.linalg.norm(Al[sel], axis=1, keepdims=True)
    yaw = np.arctan2(a_u[:, 1], a_u[:, 0])
    found = [Crossing(u=float(uv[k, 0]), v=float(uv[k, 1]), confidence=float(conf[k]), xyz_camera_mm=tie[k].copy(),
                      yaw_rad=fold_yaw(float(yaw[i])), upper_dir_camera=a_u[i], lower_dir_camera=a_l[i])
             for i, k in enumerate(sel.tolist())]
    return CrossingPairs(found, iu[sel], il[sel], foot_mm[sel])


@dataclass(frozen=True)
class CrossingPairs:
    """Crossings found, with the indices of their upper and lower bars among the frame's axes and
    their distance to clutter."""

    crossings: list[Crossing]
    upper: NDArray[np.int64]
    lower: NDArray[np.int64]
    clutter_mm: NDArray[np.float64]  # plan distance to clutter's footprint, mm (inf for none)


NO_PAIRS = CrossingPairs([], np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))


__all__ = ["MIN_CROSSING_DEG", "NO_PAIRS", "CrossingPairs", "pair_crossings"]
