"""Stage 4 of the seed: progressive probabilistic Hough transform with a hash-map accumulator.

As in the paper, the accumulator is a dict holding only the (rho, theta) cells that received votes,
so memory follows the number of votes, not the size of the (rho, theta) plane. The algorithm is the
progressive probabilistic Hough transform (Matas, Galambos and Kittler 2000): points vote in random
order; when a cell reaches the threshold, the line through the voting point is followed along the
image (bridging gaps up to ``max_gap_px``), its pixels are removed, and their votes are withdrawn.
``hough_segments_cv2`` runs OpenCV's HoughLinesP with the same parameters, for comparison and speed.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from operator import itemgetter

import cv2
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class HoughParams:
    rho_px: float = 1.0
    theta_deg: float = 1.0
    threshold: int = 40          # votes needed to accept a cell
    min_length_px: float = 40.0  # shorter segments are dropped
    max_gap_px: int = 6          # gaps bridged while following a line
    seed: int = 0                # order of the random voting


class HashAccumulator:
    """A sparse (rho, theta) accumulator: a dict (collections.Counter) from cell key to votes."""

    def __init__(self, n_theta: int, rho_res: float) -> None:
        self.n_theta = n_theta
        self.rho_res = rho_res
        theta = np.arange(n_theta) * (np.pi / n_theta)
        self.cos = np.cos(theta)
        self.sin = np.sin(theta)
        self.cells: Counter[int] = Counter()

    def keys(self, x: float, y: float) -> list[int]:
        rho = np.rint((x * self.cos + y * self.sin) / self.rho_res).astype(np.int64)
        return (rho * self.n_theta + np.arange(self.n_theta)).tolist()

    def vote(self, x: float, y: float) -> tuple[int, int]:
        """Add one point's votes; return (best count among its cells, that cell's theta index)."""
        keys = self.keys(x, y)
        self.cells.update(keys)
        counts = itemgetter(*keys)(self.cells)
        best = int(np.argmax(counts))
        return int(counts[best]), best

    def unvote(self, x: float, y: float) -> None:
        self.cells.subtract(self.keys(x, y))

    def __len__(self) -> int:
        return sum(1 for v in self.cells.values() if v > 0)


def hough_segments(points_mask: NDArray[np.bool_], params: HoughParams | None = None) -> NDArray[np.float64]:
    """Line segments (N, 4) as x1, y1, x2, y2 (px) found in a binary image (e.g. a skeleton)."""
    p = params or HoughParams()
    mask = points_mask.astype(bool).copy()
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    order = np.random.default_rng(p.seed).permutation(xs.size)
    n_theta = round(180.0 / p.theta_deg)
    acc = HashAccumulator(n_theta, p.rho_px)
    voted = np.zeros_like(mask)
    segments: list[tuple[float, float, float, float]] = []
    for idx in order.tolist():
        x0, y0 = int(xs[idx]), int(ys[idx])
        if not mask[y0, x0]:
            continue
        count, t_idx = acc.vote(x0, y0)
        voted[y0, x0] = True
        if count < p.threshold:
            continue
        # Follow the line through (x0, y0): direction perpendicular to the normal (cos t, sin t).
        theta = t_idx * np.pi / n_theta
        dx, dy = -np.sin(theta), np.cos(theta)
        ends = []
        for sign in (1.0, -1.0):
            ends.append(_walk(mask, x0, y0, sign * dx, sign * dy, p.max_gap_px, w, h))
        (xa, ya), (xb, yb) = ends
        good = np.hypot(xa - xb, ya - yb) >= p.min_length_px
        _clear(mask, voted, acc, xa, ya, xb, yb, good, w, h)
        if good:
            segments.append((float(xb), float(yb), float(xa), float(ya)))
    return np.array(segments, dtype=np.float64).reshape(-1, 4)


def _walk(mask: NDArray[np.bool_], x0: int, y0: int, dx: float, dy: float, max_gap: int, w: int,
          h: int) -> tuple[int, int]:
    """Last set pixel met walking from (x0, y0) along (dx, dy), within a 3-px corridor."""
    step = 1.0 / max(abs(dx), abs(dy))
    sx, sy = dx * step, dy * step
    side = (0, 1) if abs(dx) >= abs(dy) else (1, 0)  # corridor across the major axis
    x, y = float(x0), float(y0)
    last = (x0, y0)
    gap = 0
    while True:
        x += sx
        y += sy
        i, j = round(x), round(y)
        if not (0 <= i < w and 0 <= j < h):
            break
        hit = mask[j, i]
        if not hit:
            for k in (-1, 1):
                ii, jj = i + k * side[0], j + k * side[1]
                if 0 <= ii < w and 0 <= jj < h and mask[jj, ii]:
                    hit = True
                    break
        if hit:
            gap = 0
            last = (i, j)
        else:
            gap += 1
            if gap > max_gap:
                break
    return last


def _clear(mask: NDArray[np.bool_], voted: NDArray[np.bool_], acc: HashAccumulator, xa: int, ya: int,
           xb: int, yb: int, withdraw: bool, w: int, h: int) -> None:
    """Remove the pixels of the segment's corridor from the pool; withdraw their votes if it was kept."""
    n = int(max(abs(xa - xb), abs(ya - yb))) + 1
    xsl = np.rint(np.linspace(xb, xa, n)).astype(np.int64)
    ysl = np.rint(np.linspace(yb, ya, n)).astype(np.int64)
    horizontal = abs(xa - xb) >= abs(ya - yb)
    for k in (-1, 0, 1):
        xx = xsl if horizontal else xsl + k
        yy = ysl + k if horizontal else ysl
        ok = (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
        xx, yy = xx[ok], yy[ok]
        hit = mask[yy, xx]
        if withdraw:
            for x, y in zip(xx[hit & voted[yy, xx]].tolist(), yy[hit & voted[yy, xx]].tolist(), strict=True):
                acc.unvote(x, y)
        mask[yy[hit], xx[hit]] = False


def hough_segments_cv2(points_mask: NDArray[np.bool_], params: HoughParams | None = None) -> NDArray[np.float64]:
    """The same stage by cv2.HoughLinesP (OpenCV's accumulator is a dense array)."""
    p = params or HoughParams()
    lines = cv2.HoughLinesP(points_mask.astype(np.uint8) * 255, p.rho_px, np.radians(p.theta_deg), p.threshold,
                            minLineLength=p.min_length_px, maxLineGap=p.max_gap_px)
    if lines is None:
        return np.zeros((0, 4))
    return lines.reshape(-1, 4).astype(np.float64)
