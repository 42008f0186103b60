"""The seed detector (Li et al. 2025), faithfully: range filter at a hand-set D0, bilateral hole filling,
skeleton, Hough segments, merging, pairwise intersection with the paper's confidence, and the 3D point
as the crossing pixel plus the depth read there (paper Eq. 10), back-projected with K after undistorting.

It works in the distorted image throughout (as the paper does), so lens curvature bends its lines.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from skimage.morphology import skeletonize

from vision.camera_model import undistort_pixels
from vision.capture import CameraIntrinsics
from vision.seed.depth_fill import bilateral_fill
from vision.seed.hough import HoughParams, hough_segments, hough_segments_cv2
from vision.seed.intersect import intersect_segments
from vision.seed.merge import merge_segments
from vision.seed.range_filter import apply_range, auto_d0, range_mask
from vision.seed.skeleton import binarize, prune_spurs
from vision.types import Crossing, Detection, fold_yaw, unit


@dataclass(frozen=True)
class SeedParams:
    """Seed knobs. ``d0_mm`` None means the simple automatic D0 (histogram mode); ``hough`` is "dict"
    (the paper's hash-map accumulator, pure Python) or "cv2" (cv2.HoughLinesP)."""

    d0_mm: float | None = None
    below_mm: float = 50.0
    above_mm: float = 60.0
    hough: str = "dict"
    hough_params: HoughParams = field(default_factory=HoughParams)
    spur_px: int = 10
    merge_angle_deg: float = 3.0
    merge_offset_px: float = 4.0
    merge_gap_px: float = 80.0
    min_angle_deg: float = 30.0
    tolerance_widths: float = 1.0
    # Gaps and offsets in bar widths (the bar width measured in the frame, see detect_seed); the px
    # figures above are floors. An upper bar hides the lower bar's skeleton over about its own width
    # at every crossing, so a gap bridged in the Hough stage must outreach one width, and merged
    # pieces of a bar may lie off each other's lines by a fraction of a width (skeleton wobble, lens
    # curvature). Spurs of a skeleton grow with the bar's width too (pruned up to ``spur_widths`` of
    # it). None keeps the px figures as they are.
    gap_widths: float | None = 1.5
    spur_widths: float | None = 1.0
    offset_widths: float | None = 0.5

    def __post_init__(self) -> None:
        if self.hough not in ("dict", "cv2"):
            raise ValueError(f"hough must be 'dict' or 'cv2', got {self.hough!r}")


def detect_seed(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
                params: SeedParams | None = None) -> Detection:
    """Run the seed pipeline on one registered depth frame (uint16 mm)."""
    p = params or SeedParams()
    d0 = p.d0_mm if p.d0_mm is not None else auto_d0(depth)
    mask = range_mask(depth, d0, p.below_mm, p.above_mm)
    filtered = apply_range(depth, mask)
    # Fill raw holes whose nearest valid neighbour is in range (see depth_fill).
    raw_holes = depth == 0
    filled = bilateral_fill(np.where(raw_holes | mask, depth, np.uint16(65535)).astype(np.uint16), raw_holes)
    filled[filled == 65535] = 0
    filled = np.where(mask | (raw_holes & (filled > 0)), filled, 0).astype(np.uint16)
    filled = apply_range(filled, range_mask(filled, d0, p.below_mm, p.above_mm)) if filled.any() else filled
    binary = binarize(filled)
    raw = skeletonize(binary)
    spur = p.spur_px
    if p.spur_widths is not None and raw.any():  # spurs of a thick bar's skeleton grow with its width
        spur = max(spur, round(p.spur_widths * float(binary.sum()) / int(raw.sum())))
    skel = prune_spurs(raw, spur)
    skel_len = int(skel.sum())
    if skel_len == 0:
        return Detection((), float(d0), "seed")
    bar_width = max(1.0, float(binary.sum()) / skel_len)
    find = hough_segments if p.hough == "dict" else hough_segments_cv2
    hough = p.hough_params
    if p.gap_widths is not None:
        hough = replace(hough, max_gap_px=max(hough.max_gap_px, round(p.gap_widths * bar_width)))
    offset = p.merge_offset_px if p.offset_widths is None else max(p.merge_offset_px, p.offset_widths * bar_width)
    segments = find(skel, hough)
    del filtered
    segments = merge_segments(segments, p.merge_angle_deg, offset, p.merge_gap_px)
    found = intersect_segments(segments, bar_width, p.min_angle_deg, p.tolerance_widths)
    found.sort(key=lambda c: -c[2])
    kept: list[tuple[float, float, float, int, int]] = []
    for c in found:  # one crossing per place: the most confident
        if all((c[0] - k[0]) ** 2 + (c[1] - k[1]) ** 2 > bar_width ** 2 for k in kept):
            kept.append(c)
    crossings = []
    for x, y, beta, i, j in kept:
        z = _depth_at(filled, x, y)
        if z <= 0:
            continue
        xy = undistort_pixels(np.array([[x, y]]), intrinsics)[0]
        point = z * np.array([xy[0], xy[1], 1.0])
        di, zi = _segment_dir_depth(filled, intrinsics, segments[i])
        dj, zj = _segment_dir_depth(filled, intrinsics, segments[j])
        upper, lower = (di, dj) if zi <= zj else (dj, di)
        crossings.append(Crossing(u=x, v=y, confidence=float(np.clip(beta, 0, 1)), xyz_camera_mm=point,
                                  yaw_rad=fold_yaw(float(np.arctan2(upper[1], upper[0]))),
                                  upper_dir_camera=upper, lower_dir_camera=lower))
    return Detection(tuple(crossings), float(d0), "seed")


def _depth_at(depth: NDArray[np.uint16], x: float, y: float) -> float:
    """The depth at the pixel (Eq. 10), or the median of the valid 3x3 neighbours when it is missing."""
    h, w = depth.shape
    i, j = round(x), round(y)
    if not (0 <= i < w and 0 <= j < h):
        return 0.0
    if depth[j, i] > 0:
        return float(depth[j, i])
    win = depth[max(0, j - 1): j + 2, max(0, i - 1): i + 2]
    valid = win[win > 0]
    return float(np.median(valid)) if valid.size else 0.0


def _segment_dir_depth(depth: NDArray[np.uint16], intrinsics: CameraIntrinsics,
                       seg: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """3D unit direction of a segment (its end points back-projected at their depths) and its median depth."""
    t = np.linspace(0.0, 1.0, 21)
    pts = seg[:2][None, :] + t[:, None] * (seg[2:] - seg[:2])[None, :]
    z = np.array([_depth_at(depth, x, y) for x, y in pts])
    zmed = float(np.median(z[z > 0])) if np.any(z > 0) else float("inf")
    ends = undistort_pixels(seg.reshape(2, 2), intrinsics)
    zz = zmed if np.isfinite(zmed) else 1.0
    a = zz * np.array([ends[0, 0], ends[0, 1], 1.0])
    b = zz * np.array([ends[1, 0], ends[1, 1], 1.0])
    return unit(b - a), zmed
