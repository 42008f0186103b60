"""Find the mat's top layer in one depth frame without a hand-set depth.

Why a plane and not a depth range: with the camera tilted up to 15 degrees the top layer's depth
varies by more than the 150 mm gap down to the bottom mat across a 70-degree view, so one range can't
separate them. Every layer (formwork, bottom mat, top mat, the tops of boxes lying on it) is parallel,
so one plane fit gives the normal; heights along it then separate the layers into modes.

Heights ``h = n . X`` (mm) are measured along the unit normal ``n`` that points from the mat towards
the camera, so nearer layers have larger h. All points are camera frame, mm.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from vision.grid.stats import order_statistic, spread

# The band kept around the top of the upper bars, mm along the normal (docs/vision.md, "Physical
# ranges"). Below: measured per frame (``band_below_mm``): the top mat's surfaces reach from the upper
# bars' tops down to the lower bars' silhouettes, d_upper + r_lower (1 + sin(view angle)) below them:
# 9 mm for 6 mm bars on 6 mm bars, 109 mm for 57 mm on 57 mm seen 53 degrees off the normal; the bottom
# mat's tops lie at least 125 mm below them on any mat whose layers are 150 mm or more apart.
BAND_BELOW_MAX_MM = 110.0
BAND_BELOW_MIN_MM = 20.0
# Above: the plane's offset error and depth noise (widened to 4 sigma where the depth is noisier).
BAND_ABOVE_MM = 12.0
# Clutter rises this much above the band: a tie's pigtail stands up to 25 mm above the bar it is
# twisted on, so clutter starts above that (and lower clutter -- a glove, an offcut -- is told from bars
# by its shape, see pipeline).
CLUTTER_ABOVE_MM = 15.0
BAND_BELOW_MM = 55.0
"""The band's lower limit where none was measured (tests, single-bar helpers)."""
UPPER_TO_LOWER_TOPS_MM = 60.0
"""The upper bars' tops lie one upper diameter above the lower bars' tops: at most 57 mm (#18 bars)."""


class TopLayerNotFound(ValueError):
    """No depth mode looks like a bar grid (too few points, or only compact blobs)."""


@dataclass(frozen=True)
class TopLayer:
    """The plane through the tops of the upper bars: points X with ``normal . X == offset_mm``.

    ``normal`` (3,) is unit and points towards the camera; ``offset_mm`` is negative (the mat is in
    front of the camera). ``depth_mm`` is the plane's depth on the optical axis.
    """

    normal: NDArray[np.float64]
    offset_mm: float
    depth_mm: float

    def height(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """Height above the plane (mm, positive towards the camera) of (..., 3) points."""
        return np.asarray(X) @ self.normal - self.offset_mm


def _fit_plane_lsq(P: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    # Scatter matrix from the raw moments (two matrix products: several times cheaper than centring
    # N x 3 points; mm-scale coordinates leave far more precision than a plane fit needs).
    total = np.ones(P.shape[0]) @ P
    c = total / P.shape[0]
    _, vecs = np.linalg.eigh(P.T @ P - np.outer(total, c))
    n = vecs[:, 0]
    if n @ c > 0:  # point the normal towards the camera (origin)
        n = -n
    return n, float(n @ c)


def ransac_plane(P: NDArray[np.float64], threshold_mm: float, rng: np.random.Generator,
                 iterations: int = 120, sample: int = 600,
                 refits: int = 2) -> tuple[NDArray[np.float64], float, NDArray[np.bool_]]:
    """Dominant plane of (N, 3) points: RANSAC on a subsample, then ``refits`` least-squares refits on
    the inliers.

    Returns (unit normal towards the camera, offset, inlier mask over all N points).

    Raises:
        TopLayerNotFound: fewer than 3 points.
    """
    n_pts = P.shape[0]
    if n_pts < 3:
        raise TopLayerNotFound("too few depth points to fit a plane")
    sub = P[rng.integers(0, n_pts, size=min(sample, n_pts))]  # repeats are harmless in a consensus count
    idx = rng.integers(0, sub.shape[0], size=(iterations, 3))
    a, b, c = sub[idx[:, 0]], sub[idx[:, 1]], sub[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-6
    normals = normals[ok] / norms[ok, None]
    if normals.shape[0] == 0:
        raise TopLayerNotFound("depth points are degenerate (collinear)")
    offsets = np.einsum("ij,ij->i", normals, a[ok])
    counts = (np.abs(sub @ normals.T - offsets) < threshold_mm).sum(axis=0)
    best = int(np.argmax(counts))
    n, d = normals[best], float(offsets[best])
    inliers = np.abs(P @ n - d) < threshold_mm
    for _ in range(refits):
        if inliers.sum() < 3:
            break
        n, d = _fit_plane_lsq(P[inliers])
        inliers = np.abs(P @ n - d) < threshold_mm
    if n @ P[inliers].mean(axis=0) > 0 if inliers.any() else False:
        n, d = -n, -d
    return n, d, inliers


def _refine_plane(P: NDArray[np.float64], n: NDArray[np.float64], d: float,
                  rounds: int = 3) -> tuple[NDArray[np.float64], float]:
    """Least-squares refits on the points within 2.5 robust sigmas of the plane (at least 4 mm): a
    fixed window narrower than the depth noise would clip the residuals and hold the fit near its
    random start, tilting it by up to a degree on noisy frames (10 mm at the frame's edge)."""
    for _ in range(rounds):
        res = P @ n - d
        sigma = 1.4826 * order_statistic(np.abs(res), 0.5)
        inliers = np.abs(res) < max(4.0, 2.5 * sigma)
        if inliers.sum() < 3:
            break
        n, d = _fit_plane_lsq(P[inliers])
    return n, d


def band_below_mm(h: NDArray[np.float32], noise_mm: float, bin_mm: float = 2.0) -> float:
    """How far below the plane (mm) the top mat's surfaces reach, from heights ``h`` (mm, valid pixels
    of the frame): scanning down from the plane, the last height still above the floor of flying
    pixels and sensor noise before the histogram stays on that floor for INNER_GAP_MAX_MM; plus 2 sigma
    of the noise and a bin. The floor is three times the lower quartile of the histogram down to 60 mm
    under the deepest band allowed (its level in the gap towards the bottom mat), or 5 % of the top
    sheet's peak, whichever is higher. Bounded to [BAND_BELOW_MIN_MM, BAND_BELOW_MAX_MM].

    Inside the top mat the heights have a gap too: nothing is seen between an upper bar's axis and the
    lower bars' tops, up to r_upper (29 mm for 57 mm bars) below its axis; the gap above the bottom mat is
    100 mm or more."""
    lo = -(BAND_BELOW_MAX_MM + 60.0)
    sel = h[(h > lo) & (h < 10.0)]
    if sel.size < 100:
        return BAND_BELOW_MAX_MM
    counts = np.bincount(((sel - lo) / bin_mm).astype(np.int64), minlength=int(np.ceil((10.0 - lo) / bin_mm)) + 1)
    top_bin = int((0.0 - lo) / bin_mm)
    peak = float(counts[max(top_bin - 4, 0):top_bin + 3].max())
    floor = float(np.percentile(counts[:max(top_bin - 5, 1)], 25))
    populated = counts > max(3.0 * floor, 0.05 * peak)
    run = int(np.ceil(INNER_GAP_MAX_MM / bin_mm))
    last = top_bin
    for b in range(top_bin, -1, -1):
        if populated[b]:
            last = b
        elif last - b >= run:
            break
    edge = (top_bin - last + 1) * bin_mm
    return float(np.clip(edge + 2.0 * noise_mm + bin_mm, BAND_BELOW_MIN_MM, BAND_BELOW_MAX_MM))


INNER_GAP_MAX_MM = 35.0


def _modes(h: NDArray[np.float64], bin_mm: float = 2.0, sigma_mm: float = 3.0, window_mm: float = 6.0,
           min_fraction: float = 0.01) -> list[float]:
    """Heights of the significant modes of h (mass within +-window_mm at least min_fraction of all
    points), nearest (largest h) first. Light smoothing keeps the upper and lower bars' tops apart
    (they differ by the upper bar's diameter, 6 mm or more; the thinnest bars' two sheets may merge
    into one, whose plane then lies a few millimetres under the upper tops, inside the band)."""
    lo, hi = float(h.min()), float(h.max())
    nb = max(3, int((hi - lo) / bin_mm) + 3)
    hist, edges = np.histogram(h, bins=nb, range=(lo - bin_mm, lo + (nb - 1) * bin_mm))
    half_k = int(np.ceil(3 * sigma_mm / bin_mm))
    kernel = np.exp(-0.5 * (np.arange(-half_k, half_k + 1) * bin_mm / sigma_mm) ** 2)
    smooth = np.convolve(np.pad(hist.astype(float), half_k), kernel / kernel.sum(), mode="valid")
    centres = 0.5 * (edges[:-1] + edges[1:])
    is_peak = np.zeros(nb, bool)
    is_peak[1:-1] = (smooth[1:-1] >= smooth[:-2]) & (smooth[1:-1] > smooth[2:])
    csum = np.concatenate([[0], np.cumsum(hist)])
    half = round(window_mm / bin_mm)
    idx = np.flatnonzero(is_peak)
    mass = csum[np.minimum(idx + half + 1, nb)] - csum[np.maximum(idx - half, 0)]
    keep = idx[mass >= min_fraction * h.size]
    return sorted((float(centres[i]) for i in keep), reverse=True)


def _not_blobs(rc: NDArray[np.int64], grid_shape: tuple[int, int]) -> NDArray[np.bool_]:
    """For grid cells ``rc`` (N, 2: row, col) of one height mode, False for those in compact blobs
    (the tops of boxes: filled, squat, and small against the frame), True for the rest (bars: long)."""
    mask = np.zeros(grid_shape, np.uint8)
    mask[rc[:, 0], rc[:, 1]] = 1
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    gh, gw = grid_shape
    bw, bh, area = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT], stats[:, cv2.CC_STAT_AREA]
    squat = np.maximum(bw, bh) < 3 * np.minimum(bw, bh)  # a box top; a piece of bar is long
    blob = (area >= 6) & (area > 0.45 * bw * bh) & squat & (bw < 0.45 * gw) & (bh < 0.45 * gh)
    blob[0] = False
    return ~blob[labels[rc[:, 0], rc[:, 1]]]


def find_top_layer(X: NDArray[np.float64], rc: NDArray[np.int64], grid_shape: tuple[int, int],
                   rng: np.random.Generator | None = None) -> TopLayer:
    """Locate the top layer among (N, 3) valid camera points ``X``, sampled on a regular grid of
    ``grid_shape`` at cells ``rc`` (N, 2: row, col): the first of ``top_layer_hypotheses``.

    Raises:
        TopLayerNotFound: nothing grid-like was found.
    """
    return next(iter(top_layer_hypotheses(X, rc, grid_shape, rng)))


def top_layer_hypotheses(X: NDArray[np.float64], rc: NDArray[np.int64], grid_shape: tuple[int, int],
                         rng: np.random.Generator | None = None,
                         window_mm: float = UPPER_TO_LOWER_TOPS_MM) -> Iterator[TopLayer]:
    """Candidate top layers, most likely first (planes are fitted lazily, as they are asked for).

    The dominant plane gives the normal. The nearest height mode whose points, once compact blobs (box
    tops) are set aside, spread over a large part of the image is the first guess for the sheet of the
    upper bars' tops; a RANSAC fit to it then gives the plane. Depth alone can't always tell that sheet
    from the tops of long clutter lying on the mat (or a single upper bar from such clutter), so the
    other elongated sheets within ``window_mm`` (the largest step from upper to lower bar tops) of the
    guess follow, nearest the guess first: the caller keeps the one whose bars make the best grid.

    Raises:
        TopLayerNotFound: nothing grid-like was found (raised when the first plane is asked for).
    """
    rng = np.random.default_rng(12345) if rng is None else rng
    if X.shape[0] < 200:
        raise TopLayerNotFound(f"only {X.shape[0]} valid depth points")
    n, _, _ = ransac_plane(X, threshold_mm=10.0, rng=rng)
    h = X @ n
    gh, gw = grid_shape
    # Candidate sheets, nearest first, judged lazily: (bar-like mass, spreads over the frame, long).
    modes = _modes(h)
    judged: dict[float, tuple[int, bool, bool]] = {}

    def sheet(mode: float) -> NDArray[np.int64]:
        sel = np.flatnonzero(np.abs(h - mode) < 6.0)
        return sel[_not_blobs(rc[sel], grid_shape)] if sel.size >= 50 else sel[:0]

    def spreads_over(sel: NDArray[np.int64]) -> tuple[bool, bool]:
        """(spreads like a grid over the frame, long) for the grid cells ``sel``."""
        su, sv = spread(rc[sel, 1]), spread(rc[sel, 0])
        return (bool(su >= 0.45 * gw and sv >= 0.45 * gh and su * sv >= 0.3 * gw * gh),
                bool(np.hypot(su / gw, sv / gh) >= 0.6))

    def judge(mode: float) -> tuple[int, bool, bool]:
        if mode not in judged:
            sel = sheet(mode)
            if sel.size < 0.01 * h.size or sel.size < 50:
                judged[mode] = (int(sel.size), False, False)
            else:
                judged[mode] = (int(sel.size), *spreads_over(sel))
        return judged[mode]

    def spreads_with_its_lower_bars(mode: float) -> bool:
        """Whether the sheet at ``mode`` and the sheets up to a bar's diameter below it spread over the frame
        together: close above the mat (a look at one tie from 450 mm), a frame holds three or four upper
        bars, which alone span less than half of it; their layer is both families of bars."""
        lower = [sheet(m2) for m2 in modes if mode - UPPER_TO_LOWER_TOPS_MM <= m2 < mode]
        return bool(lower) and spreads_over(np.concatenate([sheet(mode), *lower]))[0]

    chosen = None
    for mode in modes:
        mass, spreads, _ = judge(mode)
        if not spreads:
            continue
        # Scattered clutter tops can spread too; they are much lighter than the bar sheet just under
        # them (the tops of the upper bars lie within 60 mm of those of the lower bars).
        below = [judge(m2)[0] for m2 in modes if mode - UPPER_TO_LOWER_TOPS_MM <= m2 <= mode - 8.0 and judge(m2)[1]]
        if below and max(below) >= 3 * mass and mass < 0.03 * h.size:
            continue
        chosen = mode
        break
    # Nearer sheets that spread only together with the sheets a bar's diameter below them: the bars of a
    # close look, when the first guess is the formwork. Tried after that guess, when it makes no grid.
    heavy = max(50.0, 0.01 * h.size)
    with_lower = [m for m in modes if (chosen is None or m > chosen + window_mm) and judge(m)[0] >= heavy
                  and spreads_with_its_lower_bars(m)]
    if chosen is None and not with_lower:
        raise TopLayerNotFound("no depth layer spreads like a bar grid over the image")
    if chosen is not None:
        yield _plane_at(X, n, chosen, rng)
    for mode in with_lower:
        yield _plane_at(X, n, mode, rng)
    if chosen is None:
        return
    others = sorted((m for m in modes if m != chosen and abs(m - chosen) <= window_mm and judge(m)[2]),
                    key=lambda m: abs(m - chosen))
    for mode in others:
        yield _plane_at(X, n, mode, rng)


def _plane_at(X: NDArray[np.float64], n: NDArray[np.float64], mode: float, rng: np.random.Generator) -> TopLayer:
    """The top-layer plane through the sheet at height ``mode`` along ``n``: a RANSAC refit on it (kept
    only within 3 degrees of ``n``), its offset at the upper quartile of the sheet (the bars' tops)."""
    near = np.abs(X @ n - mode) < 8.0
    n2, d2, _ = ransac_plane(X[near], threshold_mm=4.0, rng=rng, iterations=100, refits=0)
    n2, d2 = _refine_plane(X[near], n2, d2)
    if float(n2 @ n) < np.cos(np.radians(3.0)):  # a plane across bars rather than along their tops
        n2, d2 = n, mode
    hs = X[near] @ n2 - d2
    sheet = hs[np.abs(hs) < 8.0]
    top = d2 + (order_statistic(sheet, 0.75) if sheet.size else 0.0)
    depth = float(top / n2[2]) if abs(n2[2]) > 1e-6 else float(np.median(X[near, 2]))
    return TopLayer(normal=n2, offset_mm=float(top), depth_mm=depth)
