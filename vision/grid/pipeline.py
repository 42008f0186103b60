"""The default detector: find the top layer, its two bar families, each bar's sub-pixel axis, the
parallax-correct tie point of every visible crossing, and whether it is tied.

Coarse stages run on a subsampled frame resampled onto the top-layer plane (a metric view: about 4 px
across a 12 mm bar, finer for thinner bars); only the per-bar profile fits and the tie test read the
full-resolution images. The working frame is ``vision.grid.working_frame``'s, the pairing of the fitted
axes into crossings ``vision.grid.crossings``', the knobs ``vision.grid.params``'. See docs/vision.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.camera_model import normalised_grid
from vision.capture import CameraIntrinsics
from vision.grid.bar_axis import BarAxes, BarLines, fit_axes, refine_lines
from vision.grid.crossings import MIN_CROSSING_DEG, NO_PAIRS, CrossingPairs, pair_crossings
from vision.grid.crossings import _distance_at as _distance_at  # re-exported: the helpers' tests import them here
from vision.grid.crossings import _median_of_valid as _median_of_valid
from vision.grid.families import CoarseBar, find_bars
from vision.grid.missing_bars import missing_bars
from vision.grid.params import GridParams
from vision.grid.plane_view import PlaneView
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
from vision.grid.working_frame import (
    PX_PER_BAR,
    WorkingFrame,
    depth_noise_mm,
    sparse_step,
    working_frame,
    working_resolution,
)
from vision.types import Crossing, Detection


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
    frame: WorkingFrame | None = None
    best: _Found | None = None
    try:
        for k, plane in enumerate(hypotheses):
            if frame is None:
                mm_per_px, step = working_resolution(plane.depth_mm, intrinsics, params)
                frame = working_frame(depth, intrinsics, params, step, mm_per_px)
            found = _detect_on_plane(frame, plane)
            finer = _finer_resolution(found, frame, plane)
            if finer is not None:
                # Thin bars (6-10 mm) look 2-3 px wide at the coarse pixel: look again, finer.
                frame = working_frame(depth, intrinsics, params, finer[1], finer[0])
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
               intrinsics: CameraIntrinsics, frame: WorkingFrame | None) -> list[Crossing]:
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


def _finer_resolution(found: _Found, frame: WorkingFrame, plane: TopLayer) -> tuple[float, int] | None:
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


MAX_HYPOTHESES = 4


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
    pairs: CrossingPairs | None = None

    @property
    def score(self) -> tuple[bool, float]:
        return (self.healthy, float(sum(c.confidence for c in self.crossings)))


def _detect_on_plane(frame: WorkingFrame, plane: TopLayer) -> _Found:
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
    # bars on 57 mm ones). Each bar's coarse width is only good to a couple of view pixels.
    slack = COARSE_WIDTH_SLACK_VIEW_PX * view.mm_per_px * intrinsics.fx / plane.depth_mm
    parts = [refine_lines(depth, intrinsics, plane, lines.take(lines.family == k), above_mm=above_full,
                          below_mm=below, width_slack_px=slack) for k in (0, 1)]
    lines = BarLines.concat([p[0] for p in parts])
    line_error = np.concatenate([p[1] for p in parts])
    axes = fit_axes(depth, intrinsics, plane, lines, line_error, above_mm=above_full, below_mm=below)
    pairs = pair_crossings(axes, plane, depth, intrinsics, view, band_v, clutter_v | trimmed_v, side_v, foot_v,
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


COARSE_WIDTH_SLACK_VIEW_PX = 2.0
"""How far (view px) a bar's coarse width may be off: the block means lose up to a block at each flank
(mixed with the floor, out of the band), the nearest-pixel remap to the view gains or loses a pixel,
and the distance transform reads a strip 2 px wide as 1.5. A 12 mm bar, 4 view px, has been measured at
1.4 (its crossings were lost: ``vision.grid.bar_axis.refine_lines`` judged every profile too wide)."""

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


__all__ = ["COARSE_WIDTH_SLACK_VIEW_PX", "MAX_HYPOTHESES", "MIN_CROSSING_DEG", "MIN_FAMILY_PX", "NO_PAIRS",
           "PX_PER_BAR", "SHEET_TOLERANCE_MM", "SIDE_FOOT_MM", "THINNEST_BAR_MM", "GridParams", "depth_noise_mm",
           "detect_grid", "sparse_step"]
