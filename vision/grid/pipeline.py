"""The default detector: find the top layer, its two bar families, each bar's sub-pixel axis, the
parallax-correct tie point of every visible crossing, and whether it is tied.

Coarse stages run on a subsampled frame resampled onto the top-layer plane (a metric view: about 4 px
across a 12 mm bar, finer for thinner bars); only the per-bar profile fits and the tie test read the
full-resolution images. See docs/vision.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from vision.camera_model import block_grid, block_mean, distort_normalised, normalised_grid
from vision.capture import CameraIntrinsics
from vision.grid.bar_axis import BarAxes, BarLines, fit_axes, refine_lines
from vision.grid.families import CoarseBar, find_bars
from vision.grid.missing_bars import missing_bars
from vision.grid.plane_view import PlaneView
from vision.grid.stats import order_statistic
from vision.grid.ties import tie_decision, tie_evidence
from vision.grid.top_layer import (
    BAND_ABOVE_MM,
    BAND_BELOW_MAX_MM,
    BAND_BELOW_MIN_MM,
    CLUTTER_ABOVE_MM,
    TopLayer,
    TopLayerNotFound,
    band_below_mm,
    top_layer_hypotheses,
)
from vision.types import Crossing, Detection, fold_yaw


@dataclass(frozen=True)
class GridParams:
    """Knobs of the default detector (lengths in mm unless named _px)."""

    nominal_bar_mm: float = 12.0          # sets the working pixel (this bar PX_PER_BAR wide on the plane)
    # Crossings on clutter's footprint are always dropped; this far from it (in plan) too. By default
    # (0) vision reports every other crossing it sees: whether the gun's nose has room is the cell's
    # question, and the cell passes its clearance here (cell.detection) besides checking the depth
    # again before each tie.
    clutter_margin_mm: float = 0.0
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
    return float(1.4826 * order_statistic(np.abs(diff), 0.5) / np.sqrt(2.0))


def sparse_step(intrinsics: CameraIntrinsics, step: int) -> int:
    """Stride of the sparse sample the plane fit uses (about 6000 points)."""
    return max(step, int(np.sqrt(intrinsics.width * intrinsics.height / 6000.0)))


PX_PER_BAR = 4.0


def _working_resolution(top_depth_mm: float, intrinsics: CameraIntrinsics, params: GridParams) -> tuple[float, int]:
    """The coarse stages' plane-view pixel (mm) and the block size of the depth they read: about
    PX_PER_BAR pixels across a nominal bar, never finer than a captured pixel at the top layer's depth
    (the formwork and the bottom mat lie deeper and don't count); blocks 1 to 4 px."""
    pixel_mm = max(top_depth_mm, 1.0) / intrinsics.fx
    mm_per_px = max(params.nominal_bar_mm / PX_PER_BAR, pixel_mm)
    return mm_per_px, int(np.clip(np.floor(mm_per_px / pixel_mm), 1, 4))


def detect_grid(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
                params: GridParams | None = None, rgb: NDArray[np.uint8] | None = None) -> Detection:
    """Detect the top layer's crossings in a registered depth frame (uint16 mm, 0 = none).

    Raises nothing for an empty scene: a frame with no grid-like layer gives no crossings.
    """
    params = params or GridParams()
    # The plane needs only a few thousand points: take them on a coarse stride of the full depth.
    pstep = sparse_step(intrinsics, 1)
    pgx, pgy = normalised_grid(intrinsics, pstep)
    sparse = depth[::pstep, ::pstep]
    vs, us = np.nonzero(sparse)
    z = sparse[vs, us].astype(np.float64)
    X = np.stack([pgx[vs, us] * z, pgy[vs, us] * z, z], axis=1)
    hypotheses = top_layer_hypotheses(X, np.stack([vs, us], axis=1), sparse.shape)
    frame: _Frame | None = None
    best: _Found | None = None
    try:
        for k, plane in enumerate(hypotheses):
            if frame is None:
                mm_per_px, step = _working_resolution(plane.depth_mm, intrinsics, params)
                frame = _working_frame(depth, intrinsics, params, step, mm_per_px)
            found = _detect_on_plane(frame, plane)
            finer = _finer_resolution(found, frame, plane)
            if finer is not None:
                # Thin bars (6-10 mm) look 2-3 px wide at the coarse pixel: look again, finer.
                frame = _working_frame(depth, intrinsics, params, finer[1], finer[0])
                again = _detect_on_plane(frame, plane)
                found = again if again.score >= found.score else found
            if best is None or found.score > best.score:
                best = found
            # A healthy first guess is the answer; else the other sheets are tried (several at most).
            if (k == 0 and found.healthy) or k >= MAX_HYPOTHESES - 1:
                break
    except TopLayerNotFound:
        if best is None:
            return Detection((), None, "default")
    assert best is not None
    return Detection(tuple(_with_ties(best, depth, rgb, intrinsics, frame)), best.plane.depth_mm, "default")


def _with_ties(found: _Found, depth: NDArray[np.uint16], rgb: NDArray[np.uint8] | None,
               intrinsics: CameraIntrinsics, frame: _Frame | None) -> list[Crossing]:
    """The crossings found, each told tied or untied (vision.grid.ties)."""
    if not found.crossings or found.axes is None or found.pairs is None or frame is None:
        return found.crossings
    tie = np.array([c.xyz_camera_mm for c in found.crossings])
    evidence = tie_evidence(depth, intrinsics, found.plane, found.axes, found.pairs.upper, found.pairs.lower, tie,
                            frame.noise_full_mm, rgb, found.pairs.clutter_mm)
    tied, confidence = tie_decision(evidence)
    return [dataclasses.replace(c, tied=bool(t), tied_confidence=float(p))
            for c, t, p in zip(found.crossings, tied, confidence, strict=True)]


MIN_FAMILY_PX = 2.5
"""A family found narrower than this (view px), or not found at all, asks for a finer pixel."""


def _finer_resolution(found: _Found, frame: _Frame, plane: TopLayer) -> tuple[float, int] | None:
    """A finer (plane-view pixel mm, block size) to look again at, when a family was missed or found
    thinner than MIN_FAMILY_PX, and the captured pixel allows one; else None."""
    pixel_mm = max(plane.depth_mm, 1.0) / frame.intrinsics.fx
    if frame.mm_per_px <= 1.05 * pixel_mm or found.thinnest_mm >= MIN_FAMILY_PX * frame.mm_per_px:
        return None
    wanted = THINNEST_BAR_MM / PX_PER_BAR if found.thinnest_mm <= 0 else found.thinnest_mm / PX_PER_BAR
    mm_per_px = max(pixel_mm, min(wanted, 0.75 * frame.mm_per_px))
    return mm_per_px, int(np.clip(np.floor(mm_per_px / pixel_mm), 1, 4))


THINNEST_BAR_MM = 6.0
"""The thinnest bar of the physical range (EN 10080's 6 mm)."""


def _working_frame(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics, params: GridParams,
                   step: int, mm_per_px: float) -> _Frame:
    """Block means of the depth at ``step``, then a 3x3 median: the coarse masks see a fraction of
    the sensor noise, on a fraction of the pixels."""
    gx, gy = block_grid(intrinsics, step)
    zf = np.asarray(cv2.medianBlur(block_mean(depth, step), 3), dtype=np.float32)
    return _Frame(depth, intrinsics, params, step, mm_per_px, zf, zf > 0, gx, gy, depth_noise_mm(zf),
                  depth_noise_mm(depth, stride=16))


MAX_HYPOTHESES = 4


@dataclass(frozen=True)
class _Frame:
    """One frame's inputs and its working-resolution depth (see detect_grid)."""

    depth: NDArray[np.uint16]
    intrinsics: CameraIntrinsics
    params: GridParams
    step: int
    mm_per_px: float  # the plane view's pixel
    zf: NDArray[np.float32]
    valid: NDArray[np.bool_]
    gx: NDArray[np.float32]
    gy: NDArray[np.float32]
    noise_small_mm: float  # depth noise of zf (mm)
    noise_full_mm: float   # depth noise of the full-resolution depth (mm)


@dataclass(frozen=True)
class _Found:
    """The crossings found on one top-layer hypothesis, and how well its bars make a grid.

    ``healthy``: both families were found, the upper family has three bars or more and their tops lie
    on the plane (not well under it, as they do when the plane went through the tops of clutter), and
    some crossing was found.
    ``score``: healthy first, then the summed confidence of the crossings.
    """

    plane: TopLayer
    crossings: list[Crossing]
    healthy: bool
    thinnest_mm: float = 0.0
    """The narrower family's median width in the coarse view (mm); 0 when a family is missing."""
    axes: BarAxes | None = None
    pairs: _Pairs | None = None

    @property
    def score(self) -> tuple[bool, float]:
        return (self.healthy, float(sum(c.confidence for c in self.crossings)))


def _detect_on_plane(frame: _Frame, plane: TopLayer) -> _Found:
    """Bars, axes and crossings of the top layer, given the plane through the upper bars' tops."""
    depth, intrinsics, params, step = frame.depth, frame.intrinsics, frame.params, frame.step
    zf, valid, gx, gy = frame.zf, frame.valid, frame.gx, frame.gy
    none = _Found(plane, [], False)
    n = plane.normal.astype(np.float32)
    h = zf * (n[0] * gx + n[1] * gy + n[2]) - np.float32(plane.offset_mm)
    # Noisy depth (sun, dark bars) scatters the bars' tops above the plane: widen the band to 4 sigma.
    noise_small, noise_full = frame.noise_small_mm, frame.noise_full_mm
    above_small = max(BAND_ABOVE_MM, 4.0 * noise_small)
    above_full = max(BAND_ABOVE_MM, 4.0 * noise_full)
    below = band_below_mm(h[::2, ::2][valid[::2, ::2]], noise_small)
    band = (valid & (h > -below) & (h < above_small)).astype(np.uint8)
    clutter_min = above_small + CLUTTER_ABOVE_MM - BAND_ABOVE_MM
    clutter = (valid & (h >= clutter_min)).astype(np.uint8)
    f_small = intrinsics.fx / step
    px_per_mm = f_small / plane.depth_mm
    # The foot of clutter's sides: the lowest part of a side passes for top layer, so band pixels next
    # to it are dropped. A tall object's top edge occludes the mat behind it instead; the mat seen
    # right beside that edge is real.
    foot_of_side = np.zeros_like(clutter)
    trimmed = np.zeros_like(clutter)
    nearest = zf
    if clutter.any():
        clutter = cv2.morphologyEx(clutter, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        # A ToF flying pixel on a silhouette lies part-way along its ray towards what is behind; the
        # nearest depth of its 3x3 neighbourhood is the edge it belongs to. Continuous surfaces barely
        # change.
        nearest = np.asarray(cv2.erode(np.where(zf > 0, zf, np.float32(65535.0)), np.ones((3, 3), np.uint8)),
                             dtype=np.float32)
        h_near = nearest * (n[0] * gx + n[1] * gy + n[2]) - np.float32(plane.offset_mm)
        foot_of_side = clutter & (h_near < clutter_min + SIDE_FOOT_MM).astype(np.uint8)
        trim = int(np.ceil(params.clutter_trim_mm * px_per_mm))
        if trim > 0:
            near_side = cv2.dilate(foot_of_side, np.ones((2 * trim + 1, 2 * trim + 1), np.uint8))
            trimmed = band & near_side
            band &= 1 - near_side
    try:
        view = PlaneView(intrinsics, plane.normal, plane.offset_mm, frame.mm_per_px, step)
    except ValueError:
        return none
    # One nearest-neighbour remap carries all five masks (bit planes). The band dropped beside side
    # feet is unknown, like no return: it neither supports a crossing nor denies one.
    packed = view.remap(band | (clutter << 1) | ((~valid).astype(np.uint8) << 2) | (foot_of_side << 3)
                        | (trimmed << 4))
    band_v, clutter_v, holes_v, side_v, trimmed_v = (np.asarray((packed >> k) & 1, dtype=np.uint8)
                                                     for k in (0, 1, 2, 3, 4))
    holes_v |= 1 - view.inside()  # beyond the frame's footprint nothing is known either
    foot_v = _footprint(clutter, nearest, gx, gy, plane, view) if clutter.any() else clutter_v
    if band_v.sum() < 100:
        return none
    try:
        coarse = find_bars(band_v, holes_v, clutter_v | trimmed_v)
    except ValueError:
        return none
    if not coarse:
        return none
    fam_widths = [float(np.median([cb.width_px for cb in coarse if cb.family == k])) * view.mm_per_px
                  if any(cb.family == k for cb in coarse) else 0.0 for k in (0, 1)]
    thinnest = min(fam_widths)
    coarse = coarse + missing_bars(coarse, band_v, holes_v)
    lines = _normalised_lines(coarse, view, intrinsics)
    # The profiles must see each bar's whole silhouette: the lower bar's reaches d_upper + r_lower
    # (1 + sin(view angle)) below the upper tops. The histogram's estimate can fall short of it where
    # steep flanks give few pixels per millimetre of height; the families' widths bound it (either one
    # may be the upper).
    if min(fam_widths) > 0:
        w0, w1 = fam_widths
        reach = max(w0 + 0.5 * w1, w1 + 0.5 * w0) + 0.5 * max(w0, w1) * _sin_view(intrinsics)
        below = float(np.clip(max(below, reach + 2.0 * noise_full), BAND_BELOW_MIN_MM, BAND_BELOW_MAX_MM))
    # Per family: the profile window follows the family's width (the two may differ ten to one: 6 mm
    # bars on 57 mm ones).
    parts = [refine_lines(depth, intrinsics, plane, lines.take(lines.family == k), above_mm=above_full,
                          below_mm=below) for k in (0, 1)]
    lines = BarLines.concat([p[0] for p in parts])
    line_error = np.concatenate([p[1] for p in parts])
    axes = fit_axes(depth, intrinsics, plane, lines, line_error, above_mm=above_full, below_mm=below)
    pairs = _crossings(axes, plane, depth, intrinsics, view, band_v, clutter_v | trimmed_v, side_v, foot_v,
                       holes_v, params, noise_full)
    crossings = pairs.crossings
    fam = axes.lines.family
    both = bool(np.any(fam == 0) and np.any(fam == 1))
    tops = [float(np.median(axes.top_height_mm[fam == k])) if np.any(fam == k) else -np.inf for k in (0, 1)]
    upper = int(np.argmax(tops))
    # The upper bars' tops define the plane; a plane through clutter tops leaves them well under it.
    on_plane = tops[upper] >= -max(SHEET_TOLERANCE_MM, 3.0 * noise_full)
    # One or two long pieces on top may be clutter (a plank, a pipe) as well as bars: then the other
    # sheets get a chance too.
    several = int(np.count_nonzero(fam == upper)) >= 3
    return _Found(plane, crossings, both and on_plane and several and bool(crossings), thinnest, axes, pairs)


def _sin_view(intrinsics: CameraIntrinsics) -> float:
    """The sine of the widest angle (from the optical axis) the frame sees, tilt aside."""
    half_diag = np.hypot(intrinsics.width / intrinsics.fx, intrinsics.height / intrinsics.fy) / 2.0
    return float(np.sin(np.arctan(half_diag)))


def _normalised_lines(coarse: list[CoarseBar], view: PlaneView, intrinsics: CameraIntrinsics) -> BarLines:
    """The plane view's coarse bars as lines in normalised image coordinates (a homography maps lines
    to lines), with their widths in full-resolution pixels at their middle's depth."""
    c = np.array([cb.centroid for cb in coarse])
    d = np.array([cb.direction for cb in coarse])
    e0 = view.to_normalised(c + np.array([cb.t_min for cb in coarse])[:, None] * d)
    e1 = view.to_normalised(c + np.array([cb.t_max for cb in coarse])[:, None] * d)
    half = 0.5 * np.linalg.norm(e1 - e0, axis=1)
    direction = (e1 - e0) / np.maximum(2.0 * half, 1e-12)[:, None]
    width_mm = np.array([cb.width_px for cb in coarse]) * view.mm_per_px
    return BarLines(point=0.5 * (e0 + e1), direction=direction, s_min=-half, s_max=half,
                    width_px=width_mm * intrinsics.fx / view.depth_at(c),
                    family=np.array([cb.family for cb in coarse], dtype=np.int64))


MIN_CROSSING_DEG = 40.0
"""Bars cross at 60-120 degrees in plan (docs/vision.md); a tilted view shows that a little narrower,
and the lines are fitted to a fraction of a degree. Shallower pairs are no crossing."""
SHEET_TOLERANCE_MM = 8.0
SIDE_FOOT_MM = 30.0  # clutter pixels this far above the clutter threshold are the foot of a side


def _footprint(clutter: NDArray[np.uint8], nearest: NDArray[np.float32], gx: NDArray[np.float32],
               gy: NDArray[np.float32], plane: TopLayer, view: PlaneView) -> NDArray[np.uint8]:
    """Where the clutter stands on the mat, in the plane view: its pixels dropped along the normal
    onto the top-layer plane (its plan outline, seen from the camera). A box's top is seen displaced
    from its footprint (it is nearer the camera); the gun's clearance is measured in plan, from the
    footprint.

    ``nearest`` is the nearest depth of each pixel's 3x3 neighbourhood: a ToF flying pixel on a
    silhouette lies part-way along its ray towards the mat behind; dropped as it is, it would land
    between the object and the crossings beyond it, moving the footprint towards them by up to the
    object's height times the tangent of the view angle."""
    xy_px = cv2.findNonZero(clutter).reshape(-1, 2)  # clutter is not empty here
    xs, ys = xy_px[:, 0], xy_px[:, 1]
    z = nearest[ys, xs].astype(np.float64)
    X = np.stack([gx[ys, xs] * z, gy[ys, xs] * z, z], axis=1)
    pv = view.from_camera(X)
    hv, wv = view.shape
    ix, iy = np.rint(pv[:, 0]).astype(np.int64), np.rint(pv[:, 1]).astype(np.int64)
    inside = (ix >= 0) & (ix < wv) & (iy >= 0) & (iy < hv)
    out = np.zeros((hv, wv), np.uint8)
    out[iy[inside], ix[inside]] = 1
    # Close the gaps between dropped pixels, then clear specks of a pixel or two: stray flying pixels
    # beyond a silhouette, whose 3x3 neighbourhood doesn't reach the object. (The runner's clearance
    # check looks again at full resolution before each tie.)
    kernel = np.ones((3, 3), np.uint8)
    closed = cv2.morphologyEx(out, cv2.MORPH_CLOSE, kernel)
    return np.asarray(cv2.morphologyEx(closed, cv2.MORPH_OPEN, kernel), dtype=np.uint8)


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


def _crossings(axes: BarAxes, plane: TopLayer, depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
               view: PlaneView, band_v: NDArray[np.uint8], clutter_v: NDArray[np.uint8],
               side_v: NDArray[np.uint8], foot_v: NDArray[np.uint8], holes_v: NDArray[np.uint8],
               params: GridParams, noise_mm: float = 0.0) -> _Pairs:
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
    return _Pairs(found, iu[sel], il[sel], foot_mm[sel])


@dataclass(frozen=True)
class _Pairs:
    """Crossings found, with the indices of their upper and lower bars among the frame's axes and
    their distance to clutter."""

    crossings: list[Crossing]
    upper: NDArray[np.int64]
    lower: NDArray[np.int64]
    clutter_mm: NDArray[np.float64]  # plan distance to clutter's footprint, mm (inf for none)


NO_PAIRS = _Pairs([], np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
