"""Stages 6 and 7 of the seed: intersect segment pairs and score them.

Confidence (paper): beta = |sin theta| / (1 + d_AB^2 + d_CD^2), theta the angle between segments AB and
CD, d_AB (d_CD) the distance from the intersection point to segment AB (CD): zero when it lies on the
segment, else the distance to the nearer end. Distances are normalised by the bar width in pixels
(so d = 1 means one bar width beyond the end); the seed estimates the bar width as mask area divided
by skeleton length.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def segment_distance(p: NDArray[np.float64], seg: NDArray[np.float64]) -> float:
    """Euclidean distance (px) from point p to the closed segment seg = (x1, y1, x2, y2)."""
    a, b = seg[:2], seg[2:]
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def confidence(sin_theta: float, d_ab: float, d_cd: float) -> float:
    """beta = |sin theta| / (1 + d_AB^2 + d_CD^2), with d in bar widths."""
    return abs(sin_theta) / (1.0 + d_ab * d_ab + d_cd * d_cd)


def intersect_segments(segments: NDArray[np.float64], bar_width_px: float, min_angle_deg: float = 30.0,
                       tolerance_widths: float = 1.0) -> list[tuple[float, float, float, int, int]]:
    """All crossings of segment pairs: (x, y, beta, i, j).

    A pair counts when the angle between them is at least ``min_angle_deg`` and the intersection lies
    within both segments, up to ``tolerance_widths`` bar widths beyond their ends.
    """
    out = []
    n = len(segments)
    sin_min = np.sin(np.radians(min_angle_deg))
    for i in range(n):
        a = segments[i]
        da = a[2:] - a[:2]
        for j in range(i + 1, n):
            c = segments[j]
            dc = c[2:] - c[:2]
            cross = da[0] * dc[1] - da[1] * dc[0]
            la, lc = np.linalg.norm(da), np.linalg.norm(dc)
            if la == 0 or lc == 0:
                continue
            sin_t = cross / (la * lc)
            if abs(sin_t) < sin_min:
                continue
            w = c[:2] - a[:2]
            t = (w[0] * dc[1] - w[1] * dc[0]) / cross
            p = a[:2] + t * da
            d_ab = segment_distance(p, a) / bar_width_px
            d_cd = segment_distance(p, c) / bar_width_px
            if d_ab > tolerance_widths or d_cd > tolerance_widths:
                continue
            out.append((float(p[0]), float(p[1]), confidence(sin_t, d_ab, d_cd), i, j))
    return out
