"""Bars the family finder missed (long depth drop-outs, sunlit patches, bars thinned by noise), hypothesised
on each family's spacing and confirmed along their whole line in the top-layer mask.

Works in the plane view (vision.grid.plane_view.PlaneView), view pixels. Once a family's
direction and spacing are known from the bars found, a missing bar can only lie in a gap between found
bars wider than about 1.5 spacings, or one spacing beyond the outermost. Each hypothesis is accepted
when, counting only pixels that returned depth (no-return pixels say nothing), a strip half a bar wide
along its whole line is at least half top layer and 0.25 more so than 1.5 to 2.5 widths beside it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vision.grid.families import CoarseBar

GAP_SPACINGS = 1.5        # a gap this many spacings wide may hide a bar
MIN_CENTRE_FRACTION = 0.5  # of the valid pixels on the hypothesised bar, at least this many are top layer
MIN_CONTRAST = 0.25        # ... and this much more than 1.5 to 2.5 widths beside it
MIN_VALID_WIDTHS = 6.0     # at least this many bar widths of the line returned depth
SEARCH_STEP_PX = 4.0       # samples along a hypothesised line this far apart while searching (view px)
ROW_STEP_PX = 2.0          # ... and when testing the line found


def _offsets_at(centroids: NDArray[np.float64], dirs: NDArray[np.float64], d: NDArray[np.float64],
                n: NDArray[np.float64], t: float) -> NDArray[np.float64]:
    """Normal offsets (view px along n) of bar lines (centroid + s dir) where they meet the
    along-position t (along d)."""
    cos = dirs @ d
    cos = np.where(np.abs(cos) > 1e-6, cos, 1e-6)
    s = (t - centroids @ d) / cos
    return np.asarray((centroids + s[:, None] * dirs) @ n, dtype=np.float64)


def _strip_profile(band: NDArray[np.uint8], holes: NDArray[np.uint8], p0: NDArray[np.float64],
                   p1: NDArray[np.float64], us: NDArray[np.float64], step: float = 2.0
                   ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Samples ``step`` px apart along p0..p1 (rows) at normal offsets ``us`` (columns, px): which returned
    depth (valid) and which of those are top layer."""
    hv, wv = band.shape
    length = float(np.linalg.norm(p1 - p0))
    d = (p1 - p0) / max(length, 1e-9)
    nrm = np.array([-d[1], d[0]])
    ts = np.arange(0.0, max(length, 1.0), step, dtype=np.float32)
    d32, n32, u32 = d.astype(np.float32), nrm.astype(np.float32), us.astype(np.float32)
    x = np.rint(np.float32(p0[0]) + ts[:, None] * d32[0] + u32[None, :] * n32[0]).astype(np.int32)
    y = np.rint(np.float32(p0[1]) + ts[:, None] * d32[1] + u32[None, :] * n32[1]).astype(np.int32)
    inside = (x >= 0) & (x < wv) & (y >= 0) & (y < hv)
    xc, yc = np.clip(x, 0, wv - 1), np.clip(y, 0, hv - 1)
    valid = inside & (holes[yc, xc] == 0)
    return valid, valid & (band[yc, xc] > 0)


def _clip_to_view(a: NDArray[np.float64], b: NDArray[np.float64], shape: tuple[int, ...]
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The part of the infinite line through a, b inside the view (Liang-Barsky), or None."""
    hv, wv = shape[:2]
    d = b - a
    t0, t1 = -1e9, 1e9
    for k, hi in ((0, wv - 1.0), (1, hv - 1.0)):
        if abs(d[k]) < 1e-9:
            if not (0.0 <= a[k] <= hi):
                return None
            continue
        ta, tb = (0.0 - a[k]) / d[k], (hi - a[k]) / d[k]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    if t1 <= t0:
        return None
    return a + t0 * d, a + t1 * d


def missing_bars(bars: list[CoarseBar], band: NDArray[np.uint8], holes: NDArray[np.uint8]) -> list[CoarseBar]:
    """Bars of each family the opening missed, hypothesised in the family's gaps and beside its
    outermost bars, kept when the top-layer mask supports them along their whole line (see module)."""
    out: list[CoarseBar] = []
    for fam in (0, 1):
        fb = [b for b in bars if b.family == fam]
        if len(fb) < 3:
            continue
        ref = fb[int(np.argmax([b.t_max - b.t_min for b in fb]))].direction
        dirs = np.array([b.direction if b.direction @ ref >= 0 else -b.direction for b in fb])
        d = dirs.mean(axis=0)
        d /= np.linalg.norm(d)
        n = np.array([-d[1], d[0]])
        w = float(np.median([b.width_px for b in fb]))
        ends = np.array([b.centroid + t * b.direction for b in fb for t in (b.t_min, b.t_max)])
        along = ends @ d
        along.sort()
        ta, tb = float(along[along.size // 4]), float(along[(3 * along.size) // 4])
        if tb - ta < 4 * w:
            continue
        cen = np.array([b.centroid for b in fb])
        raw = np.array([b.direction for b in fb])
        oa, ob = _offsets_at(cen, raw, d, n, ta), _offsets_at(cen, raw, d, n, tb)
        order = np.argsort(0.5 * (oa + ob))
        oa, ob = oa[order], ob[order]
        gaps = np.diff(0.5 * (oa + ob))
        real = gaps[gaps > 2.0 * w]
        if real.size < 2:
            continue
        spacing = float(np.median(real))
        hyps: list[tuple[float, float, float]] = []  # (offset at ta, offset at tb, search radius)
        for i, g in enumerate(gaps):
            if g > GAP_SPACINGS * spacing:
                k = round(g / spacing)
                for j in range(1, max(k, 2)):
                    f = j / max(k, 2)
                    hyps.append((oa[i] + f * (oa[i + 1] - oa[i]), ob[i] + f * (ob[i + 1] - ob[i]),
                                 0.25 * spacing))
        for end, nxt in ((0, 1), (-1, -2)):
            sa, sb = oa[end] - oa[nxt], ob[end] - ob[nxt]
            if not (0.7 * spacing <= 0.5 * abs(sa + sb) <= 1.3 * spacing):
                sa = sb = np.sign(0.5 * (sa + sb)) * spacing
            hyps.append((oa[end] + sa, ob[end] + sb, 0.2 * spacing))
        for ha, hb, radius in hyps:
            found = _confirm(band, holes, fam, d, n, ta, tb, ha, hb, radius, w)
            if found is not None:
                out.append(found)
    return out


def _confirm(band: NDArray[np.uint8], holes: NDArray[np.uint8], fam: int, d: NDArray[np.float64],
             n: NDArray[np.float64], ta: float, tb: float, ha: float, hb: float, radius: float,
             w: float) -> CoarseBar | None:
    """The best-supported bar line within ``radius`` px of the hypothesis (offsets ha at ta, hb at tb),
    or None when none is supported (see module)."""
    seg = _clip_to_view(ta * d + ha * n, tb * d + hb * n, band.shape)
    if seg is None:
        return None
    p0, p1 = seg
    reach = int(np.ceil(radius + 1.0 * w)) + 2
    us = np.arange(-reach, reach + 1, dtype=np.float64)
    valid, top = _strip_profile(band, holes, p0, p1, us, SEARCH_STEP_PX)
    v_col = valid.sum(axis=0).astype(np.float64)
    t_col = top.sum(axis=0).astype(np.float64)
    # The hypothesis' direction is the family's mean: find the strongest column, then fit the line to
    # the top-layer pixels near it (perspective turns the bars of a family a little).
    half = max(1, round(0.5 * w))
    ks = np.arange(reach - int(radius), reach + int(radius) + 1)
    cv_, ct_ = np.r_[0.0, np.cumsum(v_col)], np.r_[0.0, np.cumsum(t_col)]
    win_v = cv_[ks + half + 1] - cv_[ks - half]
    win_t = ct_[ks + half + 1] - ct_[ks - half]
    enough = win_v * SEARCH_STEP_PX >= MIN_VALID_WIDTHS * w * (2 * half + 1)
    if not np.any(enough):
        return None
    k0 = int(ks[np.argmax(np.where(enough, win_t / np.maximum(win_v, 1.0), -1.0))])
    rows, cols = np.nonzero(top[:, k0 - half - 1:k0 + half + 2])
    if rows.size < 5:
        return None
    rr, uu = SEARCH_STEP_PX * rows.astype(np.float64), us[cols + k0 - half - 1]
    rm, um = float(rr.mean()), float(uu.mean())
    var = float(((rr - rm) ** 2).sum())
    slope = float(((rr - rm) * (uu - um)).sum()) / var if var > 0 else 0.0
    icpt = um - slope * rm
    length = float(np.linalg.norm(p1 - p0))
    dd = (p1 - p0) / max(length, 1e-9)
    nrm = np.array([-dd[1], dd[0]])
    seg = _clip_to_view(p0 + icpt * nrm, p1 + (icpt + slope * length) * nrm, band.shape)
    if seg is None:
        return None
    p0, p1 = seg
    side_in, side_out = max(half + 2, round(1.5 * w)), max(half + 3, round(2.5 * w))
    us = np.arange(-side_out, side_out + 1, dtype=np.float64)
    valid, top = _strip_profile(band, holes, p0, p1, us, ROW_STEP_PX)
    v_col = valid.sum(axis=0).astype(np.float64)
    t_col = top.sum(axis=0).astype(np.float64)
    k = side_out
    n_valid = float(v_col[k - half:k + half + 1].sum())
    if n_valid * ROW_STEP_PX < MIN_VALID_WIDTHS * w * (2 * half + 1):
        return None
    centre = float(t_col[k - half:k + half + 1].sum()) / n_valid
    sides = np.r_[0:side_out - side_in + 1, k + side_in:k + side_out + 1]
    side = float(t_col[sides].sum()) / max(float(v_col[sides].sum()), 1.0)
    if centre < MIN_CENTRE_FRACTION or centre - side < MIN_CONTRAST:
        return None
    on = np.flatnonzero(top[:, k - half:k + half + 1].any(axis=1))
    lo, hi = ROW_STEP_PX * float(on[0]), ROW_STEP_PX * float(on[-1])
    if hi - lo < MIN_VALID_WIDTHS * w:
        return None
    dd = (p1 - p0) / np.linalg.norm(p1 - p0)
    c = p0 + 0.5 * (lo + hi) * dd
    return CoarseBar(fam, c, dd, -0.5 * (hi - lo), 0.5 * (hi - lo), w, int(top[:, k - half:k + half + 1].sum()))
