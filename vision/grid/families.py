"""Coarse bar lines of the top layer: two families of near-parallel bars in an undistorted mask.

Works on the top-layer mask resampled into an undistorted pinhole view (vision.camera_model
.UndistortedView), where bars are straight. Pixel units here are that view's pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class CoarseBar:
    """A bar found in the undistorted view: centroid and unit direction (view px), its extent along the
    direction relative to the centroid, and its mean width (view px). ``family`` is 0 or 1."""

    family: int
    centroid: NDArray[np.float64]
    direction: NDArray[np.float64]
    t_min: float
    t_max: float
    width_px: float
    pixels: int


def dominant_directions(mask: NDArray[np.uint8], min_separation_deg: float = 30.0) -> tuple[float, float]:
    """The two dominant line directions (radians, in [0, pi)) of a binary mask, from the histogram of
    edge orientations weighted by gradient magnitude.

    Raises:
        ValueError: the mask has no edges.
    """
    # Half resolution (area mean), then round off the pixel staircase.
    half = cv2.resize(mask.astype(np.float32), (mask.shape[1] // 2, mask.shape[0] // 2), interpolation=cv2.INTER_AREA)
    m = cv2.GaussianBlur(half, (0, 0), 0.75)
    gx = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(m, cv2.CV_32F, 0, 1, ksize=3)
    mag, grad_deg = cv2.cartToPolar(gx, gy, angleInDegrees=True)  # about 0.3 degrees: bins are 1
    sel = mag > 0.05 * float(mag.max()) if mag.size else mag > 0
    if not np.any(sel):
        raise ValueError("mask has no edges")
    # Edge direction is perpendicular to the gradient.
    edge_deg = (grad_deg[sel] + 90.0).astype(np.int64) % 180
    hist = np.bincount(edge_deg, weights=mag[sel], minlength=180)
    kernel = np.exp(-0.5 * (np.arange(-6, 7) / 2.0) ** 2)
    smooth = np.convolve(np.concatenate([hist[-6:], hist, hist[:6]]), kernel, mode="same")[6:-6]
    first = int(np.argmax(smooth))
    dist = np.abs((np.arange(180) - first + 90) % 180 - 90)
    masked = np.where(dist >= min_separation_deg, smooth, -1.0)
    second = int(np.argmax(masked))
    return float(np.radians(first + 0.5)), float(np.radians(second + 0.5))


def line_kernel(angle_rad: float, length: int) -> NDArray[np.uint8]:
    """A 1-px digital line of ``length`` px at ``angle_rad`` (image x right, y down), as a kernel."""
    half = length // 2
    k = np.zeros((2 * half + 1, 2 * half + 1), np.uint8)
    dx, dy = np.cos(angle_rad) * half, np.sin(angle_rad) * half
    cv2.line(k, (round(half - dx), round(half - dy)), (round(half + dx), round(half + dy)),
             1, 1)
    return k


_COORDS: dict[tuple[int, ...], tuple[NDArray[np.float64], NDArray[np.float64]]] = {}


def _pixel_coords(shape: tuple[int, ...], step: int = 1) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Flattened x and y (in units of ``step`` px) of every ``step``-th pixel of an image (cached)."""
    key = (*shape, step)
    if key not in _COORDS:
        ys, xs = np.mgrid[0:shape[0]:step, 0:shape[1]:step] // step
        _COORDS[key] = (xs.ravel().astype(np.float64), ys.ravel().astype(np.float64))
    return _COORDS[key]


def _line_from_moments(m: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                      NDArray[np.float64], NDArray[np.float64]]:
    """Centroids (K, 2), unit directions (K, 2) and the two variances (K,), (K,) of K pixel sets given
    their moment sums m = (K, 6): count, sum x, sum y, sum xx, sum xy, sum yy."""
    n = np.maximum(m[:, 0], 1.0)
    cx, cy = m[:, 1] / n, m[:, 2] / n
    sxx = m[:, 3] / n - cx * cx
    sxy = m[:, 4] / n - cx * cy
    syy = m[:, 5] / n - cy * cy
    tr, dt = sxx + syy, sxx * syy - sxy * sxy
    disc = np.sqrt(np.maximum(tr * tr / 4 - dt, 0.0))
    l1, l2 = tr / 2 + disc, np.maximum(tr / 2 - disc, 0.0)
    ang = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    return np.stack([cx, cy], axis=1), np.stack([np.cos(ang), np.sin(ang)], axis=1), l1, l2


def find_bars(mask: NDArray[np.uint8], bar_width_px: float, min_length_px: float | None = None,
              kernel_angles_deg: tuple[float, ...] = (-10.0, 0.0, 10.0)) -> list[CoarseBar]:
    """Split the top-layer mask into two families by directional opening and fit a line to each bar.

    ``bar_width_px`` is the expected apparent bar width in this view. The opening's line kernel is three
    widths long: it removes the other family (whose extent along this direction is about one width)
    and keeps bars within about +-15 degrees of its angle; ``kernel_angles_deg`` around the dominant
    direction cover the fan of directions that perspective gives one family. Bar fragments broken by
    occlusion or holes are merged when collinear, tested both ways (the paper's bidirectional
    projection). Component statistics come from moment sums (np.bincount), so the cost doesn't grow
    with the number of bars.

    Raises:
        ValueError: the mask has no edges (no bars).
    """
    theta = dominant_directions(mask)
    length = int(max(7, round(3.0 * bar_width_px))) | 1
    runs = [_family_bars(mask, fam, ang, length, bar_width_px, min_length_px, kernel_angles_deg)
            for fam, ang in enumerate(theta)]
    bars = [runs[0][0], runs[1][0]]
    # Families of very different diameters: a kernel sized for the mean width is too long for the thin
    # family (its pieces between crossings vanish). Take the thick family out of the mask, then open
    # what is left with a kernel sized for the thin bars.
    for fam in (0, 1):
        other = bars[1 - fam]
        if not other:
            continue
        w_other = float(np.median([b.width_px for b in other]))
        w_own = float(np.median([b.width_px for b in bars[fam]])) if bars[fam] else w_other / 2
        if w_other < 1.5 * w_own and bars[fam]:
            continue
        # Even when the kernel stays as long, the thick bars must go: where one is a little wider than
        # the kernel it survives this family's opening and joins neighbouring thin bars into ladders.
        thick = 1 - np.asarray(cv2.dilate(runs[1 - fam][1], np.ones((3, 3), np.uint8)), dtype=np.uint8)
        short = int(max(5, round(3.0 * min(w_own, bar_width_px)))) | 1
        width = min(w_own, bar_width_px)
        if short < length - 2:
            opened = _open_family(mask & thick, theta[fam], short, kernel_angles_deg)
            bars[fam] = _bars_of_family(opened, fam, theta[fam], short, width, 2.0 * length)
        else:  # the same kernel: what it kept, less the thick bars
            bars[fam] = _bars_of_family(runs[fam][1] & thick, fam, theta[fam], length, width, 2.0 * length)
    return bars[0] + bars[1]


def _open_family(mask: NDArray[np.uint8], ang: float, length: int,
                 kernel_angles_deg: tuple[float, ...]) -> NDArray[np.uint8]:
    """The union of the mask's openings with ``length``-px line kernels at ``ang`` + each delta."""
    opened = np.zeros_like(mask)
    for delta in kernel_angles_deg:
        opened |= np.asarray(cv2.morphologyEx(mask, cv2.MORPH_OPEN, line_kernel(ang + np.radians(delta), length)),
                             dtype=np.uint8)
    return opened


def _family_bars(mask: NDArray[np.uint8], fam: int, ang: float, length: int, bar_width_px: float,
                 min_length_px: float | None, kernel_angles_deg: tuple[float, ...]
                 ) -> tuple[list[CoarseBar], NDArray[np.uint8]]:
    """The bars of one family (directional opening at ``ang`` with a ``length``-px line kernel, then
    ``_bars_of_family``) and the opened mask."""
    opened = _open_family(mask, ang, length, kernel_angles_deg)
    return _bars_of_family(opened, fam, ang, length, bar_width_px, min_length_px), opened


def _bars_of_family(opened: NDArray[np.uint8], fam: int, ang: float, length: int, bar_width_px: float,
                    min_length_px: float | None) -> list[CoarseBar]:
    """Bars from a family's opened mask: components, moment lines, strip test, collinear merging."""
    min_len = 2.0 * length if min_length_px is None else min_length_px
    bars: list[CoarseBar] = []
    n_lab, labels = cv2.connectedComponents(opened, connectivity=8)
    if n_lab <= 1:
        return bars
    # Moments from every other pixel in each direction: plenty for a coarse line, four times cheaper.
    lab = np.ascontiguousarray(labels[::2, ::2]).ravel()
    xs_f, ys_f = _pixel_coords(labels.shape, 2)
    bar_width_px = bar_width_px / 2.0
    length_eff = length / 2.0
    on = lab > 0
    lab_on, x_on, y_on = lab[on], xs_f[on], ys_f[on]
    m = np.stack([np.bincount(lab_on, w, n_lab) for w in
                  (None, x_on, y_on, x_on * x_on, x_on * y_on, y_on * y_on)], axis=1)[1:].astype(np.float64)
    c, d, l1, l2 = _line_from_moments(m)
    ang_d = np.arctan2(d[:, 1], d[:, 0]) % np.pi
    off = np.abs((ang_d - ang + np.pi / 2) % np.pi - np.pi / 2)
    good = (m[:, 0] >= length_eff * bar_width_px * 0.8) & (l1 >= 9.0 * l2) & (off <= np.radians(25.0))
    idx = np.flatnonzero(good)
    if idx.size == 0:
        return bars
    # Extent of each component along its own line, from its pixels' projections.
    t = (x_on - c[lab_on - 1, 0]) * d[lab_on - 1, 0] + (y_on - c[lab_on - 1, 1]) * d[lab_on - 1, 1]
    lo_all = np.full(n_lab, np.inf)
    hi_all = np.full(n_lab, -np.inf)
    lab_i = np.asarray(lab_on, dtype=np.intp)
    np.minimum.at(lo_all, lab_i, t)  # per-label extremes (ufunc.at: fast since numpy 1.25)
    np.maximum.at(hi_all, lab_i, t)
    t_min, t_max = lo_all[idx + 1], hi_all[idx + 1]
    # A strip's spread across its line is its width (sqrt(12 var)), which is also its area over its
    # length. Two bars joined by a piece of a crossing bar (a ladder) are elongated too, but spread far
    # wider than their area says: their line runs between the bars, over nothing.
    area_width = m[idx, 0] / np.maximum(t_max - t_min, 1.0)
    strip = np.sqrt(12.0 * l2[idx]) <= 2.0 * area_width + 1.0
    idx, t_min, t_max = idx[strip], t_min[strip], t_max[strip]
    if idx.size == 0:
        return bars
    c, d, m = c[idx], d[idx], m[idx]
    e0, e1 = c + t_min[:, None] * d, c + t_max[:, None] * d
    # Each piece's own width sets how far off its line a piece of the same bar may be: a family's
    # diameter may be three times the frame's mean.
    offset = np.maximum(0.75, 0.6 * np.maximum(area_width[strip], bar_width_px))
    group = _merge_collinear(e0, e1, c, d, offset)
    n_groups = int(group.max()) + 1
    mom = np.zeros((n_groups, 6))
    np.add.at(mom, group, m)
    cc, dd, _, _ = _line_from_moments(mom)
    # Each group's extent along its line, from its pieces' ends.
    t0 = np.einsum("ij,ij->i", e0 - cc[group], dd[group])
    t1 = np.einsum("ij,ij->i", e1 - cc[group], dd[group])
    lo = np.full(n_groups, np.inf)
    hi = np.full(n_groups, -np.inf)
    np.minimum.at(lo, group, np.minimum(t0, t1))
    np.maximum.at(hi, group, np.maximum(t0, t1))
    lo, hi = 2.0 * lo - 1.0, 2.0 * hi + 1.0  # back to full view pixels
    for g in np.flatnonzero(hi - lo >= min_len):
        width = 4.0 * float(mom[g, 0]) / max(float(hi[g] - lo[g]), 1.0)  # each moment pixel stands for 4
        bars.append(CoarseBar(fam, 2.0 * cc[g], dd[g], float(lo[g]), float(hi[g]), width, int(4 * mom[g, 0])))
    return bars


def _merge_collinear(e0: NDArray[np.float64], e1: NDArray[np.float64], centres: NDArray[np.float64],
                     dirs: NDArray[np.float64], max_offset_px: NDArray[np.float64],
                     max_angle_deg: float = 3.0) -> NDArray[np.int64]:
    """Group collinear fragments (end points e0, e1, centres, unit directions: (k, 2) each); return
    each one's group, 0 .. G-1 in order of first appearance.
    ``max_offset_px`` (per fragment): how far another piece's ends may lie off its line (a pair uses
    the smaller of its two)."""
    k = e0.shape[0]
    if k < 2:
        return np.zeros(k, np.int64)
    lengths = np.linalg.norm(e1 - e0, axis=1)
    nrm = np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)
    parallel = np.abs(dirs @ dirs.T) >= np.cos(np.radians(max_angle_deg))
    # off[i, j]: largest distance of j's ends from i's line; lever[i, j]: their farthest reach along it.
    n_c = np.einsum("ij,ij->i", nrm, centres)[:, None]
    d_c = np.einsum("ij,ij->i", dirs, centres)[:, None]
    off = np.maximum(np.abs(nrm @ e0.T - n_c), np.abs(nrm @ e1.T - n_c))
    lever = np.maximum(np.abs(dirs @ e0.T - d_c), np.abs(dirs @ e1.T - d_c))
    longer = lengths[:, None] >= lengths[None, :]
    # The shorter piece's ends lie near the longer one's line, and the longer one's ends near the
    # shorter one's line, with a tolerance growing with the lever arm (its direction is less sure).
    pair_offset = np.minimum(max_offset_px[:, None], max_offset_px[None, :])
    tol = pair_offset + lever * np.tan(np.radians(max_angle_deg))
    ok_ij = np.where(longer, off <= pair_offset, off <= tol)
    ok = parallel & ok_ij & ok_ij.T
    # Connected components: every piece takes the smallest index among its neighbours until nothing
    # changes (a group is a handful of pieces, so a few rounds; far cheaper than a sparse graph here).
    np.fill_diagonal(ok, True)
    label = np.arange(k)
    while True:
        new = np.where(ok, label[None, :], k).min(axis=1)
        if np.array_equal(new, label):
            break
        label = new
    return np.asarray(np.unique(label, return_inverse=True)[1], dtype=np.int64).reshape(-1)
