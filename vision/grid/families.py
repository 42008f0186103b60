"""Coarse bar lines of the top layer: two families of parallel strips in the plane view.

Works on the top-layer mask resampled onto the plane (``vision.grid.plane_view.PlaneView``), where every
bar of a family is a straight strip of one direction and one width, wherever it lies and however the
camera is tilted. Pixel units here are that view's pixels.

A family is found from the centre lines of its strips, not from its area: the ridge of the mask's
distance transform across the family's direction (one pixel per column of strip, however wide the
strip), voted into a narrow Hough accumulator (offset x a few degrees around the family's direction).
Collinear pieces of one bar, however short (a thin bar seen only in the gaps between thick bars over
it, a bar broken by drop-outs), vote for the same line; the other family's centre lines cross the
accumulator's lines at 60 degrees or more and only add a flat floor. A directional opening instead
needs a kernel longer than the other family's bars are wide and shorter than the gaps between them,
which doesn't exist when a thin family lies under a dense thick one (43 mm bars at 86 mm leave 43 mm
gaps).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.signal import find_peaks

from vision.grid.stats import grouped_median, order_statistic

MIN_FAMILY_SEPARATION_DEG = 40.0
"""Bars cross at 60 to 120 degrees (docs/vision.md): two families' directions differ by 60 degrees or
more; this leaves room for the estimate's error."""
ANGLE_SPAN_DEG = 3.0
ANGLE_STEP_DEG = 0.5
"""The accumulator spans the family's direction +- ANGLE_SPAN_DEG: the dominant direction's error
(half a degree) and how far one bar of a mat strays from its family (placing jitter, about a degree)."""
MIN_LENGTH_WIDTHS = 6.0
"""A bar shows along at least six of its widths (shorter strips are clutter or a bar's stub)."""
MIN_COVER = 0.25
"""Its centre line's ridge covers at least a quarter of its seen extent: crossings and holes break the
ridge, but a bar of one family is hidden by the other's bars on at most about half its length (the
clear spacing is at least one diameter)."""
MIN_ON_MASK = 0.6
"""Along its line, at least this share of the pixels that show the mat (returned depth, not hidden by
nearer clutter) is top layer (bars crossing it count: they lie on it or under it). A line a degree or
two across a family runs through its bars' ridges for a while each and collects votes from many of
them, but runs over gaps most of its length."""


@dataclass(frozen=True)
class CoarseBar:
    """A bar found in the plane view: centroid and unit direction (view px), its extent along the
    direction relative to the centroid, its width (view px) and how many ridge pixels support it.
    ``family`` is 0 or 1."""

    family: int
    centroid: NDArray[np.float64]
    direction: NDArray[np.float64]
    t_min: float
    t_max: float
    width_px: float
    pixels: int


def dominant_directions(mask: NDArray[np.uint8], min_separation_deg: float = MIN_FAMILY_SEPARATION_DEG,
                        exclude: NDArray[np.uint8] | None = None) -> tuple[float, float]:
    """The two dominant line directions (radians, in [0, pi)) of a binary mask, from the histogram of
    edge orientations weighted by gradient magnitude (see ``orientation_histogram``); the second at
    least ``min_separation_deg`` from the first.

    Raises:
        ValueError: the mask has no edges.
    """
    smooth = orientation_histogram(mask, exclude)
    first = int(np.argmax(smooth))
    return float(np.radians(first + 0.5)), _second_direction(smooth, first, min_separation_deg)


def _second_direction(smooth: NDArray[np.float64], first: int, min_separation_deg: float) -> float:
    dist = np.abs((np.arange(180) - first + 90) % 180 - 90)
    return float(np.radians(int(np.argmax(np.where(dist >= min_separation_deg, smooth, -1.0))) + 0.5))


@dataclass(frozen=True)
class _Edges:
    """Edge pixels of a mask at half resolution: their direction (whole degrees, [0, 180)), gradient
    magnitude and (x, y) at half resolution."""

    degrees: NDArray[np.int64]
    weight: NDArray[np.float32]
    x: NDArray[np.int64]
    y: NDArray[np.int64]


def _edges(mask: NDArray[np.uint8]) -> _Edges:
    # Half resolution (area mean), then round off the pixel staircase.
    half = cv2.resize(mask.astype(np.float32), (max(mask.shape[1] // 2, 1), max(mask.shape[0] // 2, 1)),
                      interpolation=cv2.INTER_AREA)
    m = cv2.GaussianBlur(half, (0, 0), 0.75)
    gx = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(m, cv2.CV_32F, 0, 1, ksize=3)
    mag, grad_deg = cv2.cartToPolar(gx, gy, angleInDegrees=True)  # about 0.3 degrees: bins are 1
    ys, xs = np.nonzero(mag > 0.05 * float(mag.max())) if mag.size else (np.zeros(0, np.int64),) * 2
    # Edge direction is perpendicular to the gradient.
    return _Edges((grad_deg[ys, xs] + 90.0).astype(np.int64) % 180, np.asarray(mag[ys, xs], dtype=np.float32),
                  xs, ys)


def _histogram(edges: _Edges, exclude: NDArray[np.uint8] | None) -> NDArray[np.float64]:
    """The edges' direction histogram (1-degree bins, lightly smoothed), leaving out edges within two
    pixels of ``exclude`` (full resolution).

    Raises:
        ValueError: no edges are left.
    """
    sel = np.ones(edges.x.size, bool)
    if exclude is not None:
        near = cv2.dilate(exclude, np.ones((5, 5), np.uint8))
        sel = near[np.minimum(2 * edges.y, near.shape[0] - 1), np.minimum(2 * edges.x, near.shape[1] - 1)] == 0
    if not np.any(sel):
        raise ValueError("mask has no edges")
    hist = np.bincount(edges.degrees[sel], weights=edges.weight[sel], minlength=180)
    kernel = np.exp(-0.5 * (np.arange(-6, 7) / 2.0) ** 2)
    return np.asarray(np.convolve(np.concatenate([hist[-6:], hist, hist[:6]]), kernel, mode="same")[6:-6],
                      dtype=np.float64)


def orientation_histogram(mask: NDArray[np.uint8], exclude: NDArray[np.uint8] | None = None) -> NDArray[np.float64]:
    """Edge directions of a binary mask, 1-degree bins over [0, 180), weighted by gradient magnitude and
    lightly smoothed. Edges within two pixels of ``exclude`` are left out: what hides the mat (clutter,
    no return) or bars already found outline no bar's edge.

    Raises:
        ValueError: the mask has no edges.
    """
    return _histogram(_edges(mask), exclude)


def _ridge(dist: NDArray[np.float32], angle: float) -> NDArray[np.uint8]:
    """Pixels where the distance transform peaks across direction ``angle`` (radians): the centre lines
    of strips running that way, one pixel thick. Compared with the neighbours one step across, along the
    nearest of the eight pixel directions (within 22.5 degrees of the true normal: a strip's profile
    peaks there too). Strict on one side, so a plateau (a strip of the other family running along the
    normal) gives none."""
    k = int(np.rint(((angle + np.pi / 2) % np.pi) / (np.pi / 4))) % 4
    dx, dy = ((1, 0), (1, 1), (0, 1), (-1, 1))[k]
    padded = np.pad(dist, 1)
    h, w = dist.shape
    ahead = padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
    behind = padded[1 - dy:1 - dy + h, 1 - dx:1 - dx + w]
    return ((dist >= ahead) & (dist > behind) & (dist >= 0.9)).astype(np.uint8)


def find_bars(band: NDArray[np.uint8], unknown: NDArray[np.uint8] | None = None,
              hiding: NDArray[np.uint8] | None = None) -> list[CoarseBar]:
    """Both families of bars in a top-layer mask of the plane view (see module docstring).

    ``unknown`` marks pixels that returned no depth; small holes of it inside the band are filled
    first, so a drop-out inside a bar doesn't break its centre line. ``hiding`` marks nearer clutter.
    The outlines of both are no bars' edges.

    Raises:
        ValueError: the mask has no edges (no bars).
    """
    exclude = np.zeros_like(band)
    for m in (unknown, hiding):
        if m is not None:
            exclude |= m
    edges = _edges(band)
    smooth = _histogram(edges, exclude)
    first = int(np.argmax(smooth))
    filled = band
    if unknown is not None:
        closed = np.asarray(cv2.morphologyEx(band, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)), dtype=np.uint8)
        filled = band | (closed & unknown)
    # Beyond the array is background (OpenCV's transform would count it as foreground: a bar along the
    # view's edge would peak on the edge, outside the part seen).
    padded = cv2.copyMakeBorder(filled, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dist = np.asarray(cv2.distanceTransform(padded, cv2.DIST_L2, 3), dtype=np.float32)[1:-1, 1:-1]
    known = (1 - exclude) | filled  # no return and nearer clutter say nothing about the mat
    bars = _family(filled, known, dist, 0, float(np.radians(first + 0.5)))
    # The second family's direction from what the first leaves: a thin family's short pieces between
    # thick bars have weak edges next to the thick family's long ones (and to clutter's outline).
    found = np.zeros_like(band)
    for b in bars:
        p0, p1 = b.centroid + b.t_min * b.direction, b.centroid + b.t_max * b.direction
        cv2.line(found, (round(p0[0]), round(p0[1])), (round(p1[0]), round(p1[1])), (1,),
                 max(1, round(b.width_px + 2)))
    try:
        rest = _histogram(edges, exclude | found)
    except ValueError:
        rest = smooth
    bars += _family(filled, known, dist, 1, _second_direction(rest, first, MIN_FAMILY_SEPARATION_DEG))
    return bars


def _family(mask: NDArray[np.uint8], known: NDArray[np.uint8], dist: NDArray[np.float32], fam: int,
            ang: float, again: bool = True) -> list[CoarseBar]:
    """The bars of one family: peaks of the ridge's Hough accumulator around direction ``ang``, each
    checked and refitted to the ridge pixels along it.

    The edge histogram's direction is biased towards the pixel axes by a few degrees for bars a few
    degrees off them (a shallow edge is a staircase of axis-aligned runs): when the bars found run more
    than a degree off ``ang`` (``again``), the family is looked for once more around their direction,
    or its bars further off than ANGLE_SPAN_DEG would be lost."""
    ys, xs = np.nonzero(_ridge(dist, ang))
    if xs.size < 10:
        return []
    h, w = mask.shape
    xc, yc = xs.astype(np.float32) - np.float32(w / 2), ys.astype(np.float32) - np.float32(h / 2)
    deltas = np.radians(np.arange(-ANGLE_SPAN_DEG, ANGLE_SPAN_DEG + 1e-9, ANGLE_STEP_DEG))
    normals = ang + np.pi / 2 + deltas
    # Offsets from the view's centre: lines of one family at slightly different angles keep
    # comparable offsets there.
    r_max = int(np.ceil(np.hypot(w, h) / 2)) + 2
    rho = np.rint(np.outer(np.cos(normals), xc) + np.outer(np.sin(normals), yc)).astype(np.int32) + r_max
    n_r = 2 * r_max + 1
    acc = np.bincount((np.arange(len(deltas), dtype=np.int32)[:, None] * n_r + rho).ravel(),
                      minlength=len(deltas) * n_r).reshape(len(deltas), n_r)
    # A bar's ridge may wander over two offset bins; the best angle per offset.
    acc3 = acc[:, :-2] + acc[:, 1:-1] + acc[:, 2:]
    best_angle = np.argmax(acc3, axis=0)
    profile = acc3[best_angle, np.arange(acc3.shape[1])].astype(np.float64)
    # Bars of one family lie two widths apart or more, and show along six widths at a quarter cover.
    typical = max(2.0 * order_statistic(dist[ys, xs], 0.5) - 0.5, 1.0)
    least = max(6.0, MIN_COVER * MIN_LENGTH_WIDTHS * typical)
    peaks, _ = find_peaks(np.r_[0.0, profile, 0.0], height=least, distance=max(2, round(typical)),
                          prominence=0.5 * least)
    peaks -= 1
    if peaks.size == 0:
        return []
    peaks = peaks[np.argsort(-profile[peaks])]
    # The ridge pixels along each peak's line (within a bin of it), all peaks at once: per angle bin
    # with peaks, a table from offset to peak.
    idx_parts, group_parts = [], []
    peak_angle = best_angle[peaks]
    for a in np.unique(peak_angle).tolist():
        table = np.full(n_r + 2, -1, np.int64)
        for j in np.flatnonzero(peak_angle == a).tolist():
            r = int(peaks[j]) + 1
            table[r - 1:r + 2] = np.where(table[r - 1:r + 2] < 0, j, table[r - 1:r + 2])
        owner = table[rho[a]]
        hit = np.flatnonzero(owner >= 0)
        idx_parts.append(hit)
        group_parts.append(owner[hit])
    idx = np.concatenate(idx_parts)
    group = np.concatenate(group_parts)
    order = np.argsort(group, kind="stable")
    idx, group = idx[order], group[order]
    candidates = _fit_all(xs[idx], ys[idx], group, peaks.size, dist, mask, known, fam, ang)
    found = [b for b in candidates if b is not None]
    if again and found:
        lengths = np.array([b.t_max - b.t_min for b in found])
        d = np.array([b.direction for b in found])
        d *= np.where(d @ [np.cos(ang), np.sin(ang)] < 0, -1.0, 1.0)[:, None]
        mean = (d * lengths[:, None]).sum(axis=0)
        seen = float(np.arctan2(mean[1], mean[0]))
        if abs((seen - ang + np.pi / 2) % np.pi - np.pi / 2) > np.radians(1.0):
            return _family(mask, known, dist, fam, seen, again=False)
    accepted: list[CoarseBar] = []
    for bar in candidates:  # strongest peak first
        if bar is not None and not any(_too_close(bar, other) for other in accepted):
            accepted.append(bar)
    if not accepted:
        return []
    widths = np.array([b.width_px for b in accepted])
    typical = float(np.median(widths))
    # One family is one bar size: a strip much wider or narrower is something else (a plank, a sliver).
    # (A bar along the view's edge, half of it out of view, is half as wide.)
    return [b for b in accepted if 0.4 * typical <= b.width_px <= 2.0 * typical + 1.0]


def _too_close(a: CoarseBar, b: CoarseBar) -> bool:
    """Whether line ``b`` comes within the wider bar's width of line ``a`` (or crosses it) where their
    extents overlap: two bars of one family never do (they lie a clear spacing apart), so ``b`` is
    ``a`` seen again, or a line through the ridges of several bars."""
    n = np.array([-a.direction[1], a.direction[0]])
    ta = float(a.centroid @ a.direction)
    tb = float(b.centroid @ a.direction)
    cos = float(b.direction @ a.direction)
    lo = max(ta + a.t_min, tb + b.t_min * abs(cos))
    hi = min(ta + a.t_max, tb + b.t_max * abs(cos))
    if hi <= lo:
        return False
    offsets = []
    for t in (lo, hi):
        # b's point whose projection on a's direction is t, then its offset from a's line.
        s = (t - tb) / (cos if abs(cos) > 1e-6 else 1e-6)
        q = b.centroid + s * b.direction
        offsets.append(float((q - a.centroid) @ n))
    reach = max(a.width_px, b.width_px)
    return offsets[0] * offsets[1] <= 0 or min(abs(offsets[0]), abs(offsets[1])) < reach


def _fit_all(xs: NDArray[np.int64], ys: NDArray[np.int64], group: NDArray[np.int64], k: int,
             dist: NDArray[np.float32], mask: NDArray[np.uint8], known: NDArray[np.uint8], fam: int,
             ang: float) -> list[CoarseBar | None]:
    """A bar through each group 0..k-1 of ridge pixels (xs, ys) near one accumulator peak, or None
    where they don't make one: a least-squares line (twice, keeping the pixels within a third of a width
    of it), its width from the distance transform, its extent, and the tests of the module's constants.
    All groups at once (moment sums by np.bincount): a frame has tens of peaks per family."""
    out: list[CoarseBar | None] = [None] * k
    px, py = xs.astype(np.float64), ys.astype(np.float64)
    nominal = np.array([np.cos(ang), np.sin(ang)])
    d = np.tile(nominal, (k, 1))
    width = np.ones(k)
    for _ in range(2):
        n = np.bincount(group, minlength=k).astype(np.float64)
        nz = np.maximum(n, 1.0)
        cx, cy = np.bincount(group, px, k) / nz, np.bincount(group, py, k) / nz
        qx, qy = px - cx[group], py - cy[group]
        theta = 0.5 * np.arctan2(2.0 * np.bincount(group, qx * qy, k),
                                 np.bincount(group, qx * qx, k) - np.bincount(group, qy * qy, k))
        d = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        d *= np.where(d @ nominal < 0, -1.0, 1.0)[:, None]
        off = -qx * d[group, 1] + qy * d[group, 0]
        # A strip 2k or 2k + 1 px wide peaks at k or k + 1 px from the background.
        width = np.maximum(2.0 * np.nan_to_num(grouped_median(group, dist[ys, xs].astype(np.float64), k)) - 0.5,
                           1.0)
        keep = np.abs(off) <= np.maximum(1.0, width / 3.0)[group]
        px, py, xs, ys, group = px[keep], py[keep], xs[keep], ys[keep], group[keep]
    n = np.bincount(group, minlength=k).astype(np.float64)
    nz = np.maximum(n, 1.0)
    cx, cy = np.bincount(group, px, k) / nz, np.bincount(group, py, k) / nz
    t = (px - cx[group]) * d[group, 0] + (py - cy[group]) * d[group, 1]
    t_min, t_max = np.full(k, np.inf), np.full(k, -np.inf)
    np.minimum.at(t_min, group, t)
    np.maximum.at(t_max, group, t)
    # A strip's ridge stops about half its width short of the strip's ends.
    t_min, t_max = t_min - 0.5 * width + 0.5, t_max + 0.5 * width - 0.5
    length = t_max - t_min + 1.0
    ok = (n >= 6) & (np.abs(d[:, 0] * nominal[1] - d[:, 1] * nominal[0]) <= np.sin(np.radians(ANGLE_SPAN_DEG + 0.5)))
    ok &= (length >= MIN_LENGTH_WIDTHS * width) & (n >= MIN_COVER * length)
    cand = np.flatnonzero(ok)
    if cand.size == 0:
        return out
    # Along each line, the share of the pixels showing the mat that is top layer.
    steps = np.ceil(length[cand]).astype(np.int64)
    owner = np.repeat(np.arange(cand.size), steps)
    ts = t_min[cand][owner] + (np.arange(owner.size) - np.repeat(np.cumsum(steps) - steps, steps))
    c_of, d_of = cand[owner], d[cand[owner]]
    lx = np.clip(np.rint(cx[c_of] + ts * d_of[:, 0]).astype(np.int64), 0, mask.shape[1] - 1)
    ly = np.clip(np.rint(cy[c_of] + ts * d_of[:, 1]).astype(np.int64), 0, mask.shape[0] - 1)
    seen = known[ly, lx] > 0
    on = np.bincount(owner, seen & (mask[ly, lx] > 0), cand.size)
    n_seen = np.bincount(owner, seen, cand.size)
    for j, g in enumerate(cand.tolist()):
        if on[j] < MIN_ON_MASK * max(n_seen[j], 1.0):
            continue
        mid_t = 0.5 * (t_min[g] + t_max[g])
        mid = np.array([cx[g], cy[g]]) + mid_t * d[g]
        out[g] = CoarseBar(fam, mid, d[g].copy(), float(t_min[g] - mid_t), float(t_max[g] - mid_t), float(width[g]),
                           int(n[g]))
    return out
