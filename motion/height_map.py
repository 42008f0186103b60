"""What stands on the mat, as seen: the highest surface in each cell of a plan grid (base frame, mm).

A move between two neighbouring ties can stay low (one blended up-over-down hop) only if nothing stands
higher between them than the bars it passes over. The map is built from the depth of every capture
(points in the base frame), keeps per cell a robust top (the k-th highest point, so a few flying pixels
can't raise it), and answers how high the gun's nose must be to pass along a segment with a given
clearance radius. A cell no capture has seen is unknown, and a hop over unknown ground is refused (the
caller then goes up to its travel height instead). A ToF drops pixels where depth jumps (a bar's edge),
so a cell or two can go unseen amid seen ones: such a small hole takes the highest top seen around it
(``HOLE_REACH_CELLS``); anything of a size that could hide an object stays unknown.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

KEEP_POINTS = 3
"""Per cell, the height kept is the third highest point seen: one or two flying pixels don't count."""
HOLE_REACH_CELLS = 2
"""An unseen cell with most of the cells within this many of it seen takes their highest top."""


@dataclass
class HeightMap:
    """A grid of ``cell_mm`` squares from ``origin_xy_mm`` (base XY, mm), ``shape`` (ny, nx). ``tops``
    holds, per cell, the ``KEEP_POINTS`` highest z seen (base, mm; -inf where fewer were seen)."""

    origin_xy_mm: NDArray[np.float64]
    cell_mm: float
    shape: tuple[int, int]
    tops: NDArray[np.float64] = field(init=False)

    def __post_init__(self) -> None:
        if not self.cell_mm > 0 or min(self.shape) < 1:
            raise ValueError(f"a height map needs a positive cell and shape, got {self.cell_mm} and {self.shape}")
        self.origin_xy_mm = np.asarray(self.origin_xy_mm, dtype=float).reshape(2)
        self.tops = np.full((*self.shape, KEEP_POINTS), -np.inf)
        self._filled: NDArray[np.float64] | None = None

    @classmethod
    def covering(cls, outline_xy_mm: ArrayLike, cell_mm: float = 10.0, margin_mm: float = 200.0) -> HeightMap:
        """A map over an outline's bounding box grown by ``margin_mm``."""
        outline = np.asarray(outline_xy_mm, dtype=float).reshape(-1, 2)
        lo, hi = outline.min(axis=0) - margin_mm, outline.max(axis=0) + margin_mm
        nx, ny = (int(np.ceil(v)) for v in (hi - lo) / cell_mm)
        return cls(lo, float(cell_mm), (max(ny, 1), max(nx, 1)))

    def add_points(self, points_base_mm: ArrayLike) -> None:
        """Fold (N, 3) base-frame points into the map (points outside it are ignored). Only the cells the
        points fall in are touched: a frame costs the same on a 6 m mat as on a 1 m one."""
        pts = np.asarray(points_base_mm, dtype=float).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        ij = np.floor((pts[:, :2] - self.origin_xy_mm) / self.cell_mm).astype(int)
        ny, nx = self.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        ij, z = ij[inside], pts[inside, 2]
        if not len(z):
            return
        flat = ij[:, 1] * nx + ij[:, 0]
        order = np.lexsort((-z, flat))
        flat, z = flat[order], z[order]
        first = np.r_[True, flat[1:] != flat[:-1]]
        rank = np.arange(len(flat)) - np.maximum.accumulate(np.where(first, np.arange(len(flat)), 0))
        keep = rank < KEEP_POINTS
        touched = flat[first]  # sorted, one per cell
        candidates = np.full((len(touched), KEEP_POINTS), -np.inf)
        candidates[np.searchsorted(touched, flat[keep]), rank[keep]] = z[keep]
        rows, cols = np.divmod(touched, nx)
        merged = np.sort(np.concatenate([self.tops[rows, cols], candidates], axis=1), axis=1)[:, ::-1]
        self.tops[rows, cols] = merged[:, :KEEP_POINTS]
        self._filled = None

    def top_mm(self) -> NDArray[np.float64]:
        """(ny, nx) the robust top per cell (base z, mm); NaN where the cell is unknown."""
        top = self.tops[..., KEEP_POINTS - 1]
        return np.where(np.isfinite(top), top, np.nan)

    def top_with_small_holes_filled_mm(self) -> NDArray[np.float64]:
        """``top_mm`` with each small hole (an unknown cell most of whose neighbourhood is known) at the
        highest top of that neighbourhood; NaN where too much around is unknown too."""
        if self._filled is None:
            self._filled = self._filled_window(0, self.shape[0], 0, self.shape[1])
        return self._filled

    def _filled_window(self, j0: int, j1: int, i0: int, i1: int) -> NDArray[np.float64]:
        """Rows ``j0:j1``, columns ``i0:i1`` of ``top_with_small_holes_filled_mm``, computed from that window
        and the cells within ``HOLE_REACH_CELLS`` of it only (so a query costs what its window does)."""
        reach = HOLE_REACH_CELLS
        a0, b0 = max(0, j0 - reach), max(0, i0 - reach)
        top = self.tops[a0:j1 + reach, b0:i1 + reach, KEEP_POINTS - 1]
        known = np.isfinite(top)
        size = 2 * reach + 1
        # Counted exactly (a running mean's rounding would make "most" differ from window to window).
        around_known = ndimage.correlate(known.astype(np.int32), np.ones((size, size), np.int32), mode="constant")
        around_top = ndimage.maximum_filter(np.where(known, top, -np.inf), size=size, mode="constant", cval=-np.inf)
        fillable = ~known & (around_known * 5 > 3 * size * size)  # more than 60 % of the neighbourhood known
        filled = np.where(known, top, np.where(fillable, around_top, np.nan))
        return filled[j0 - a0:j1 - a0, i0 - b0:i1 - b0]

    def highest_along(self, a_xy_mm: ArrayLike, b_xy_mm: ArrayLike, radius_mm: float) -> float:
        """The highest known surface within ``radius_mm`` of the plan segment a-b (base z, mm); +inf if any
        cell there is unknown (a hop must not pass over ground nobody has seen)."""
        a, b = np.asarray(a_xy_mm, dtype=float)[:2], np.asarray(b_xy_mm, dtype=float)[:2]
        lo = np.minimum(a, b) - radius_mm
        hi = np.maximum(a, b) + radius_mm
        i0, j0 = np.floor((lo - self.origin_xy_mm) / self.cell_mm).astype(int)
        i1, j1 = np.floor((hi - self.origin_xy_mm) / self.cell_mm).astype(int)
        ny, nx = self.shape
        if i0 < 0 or j0 < 0 or i1 >= nx or j1 >= ny:
            return float("inf")
        ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1))
        centres = self.origin_xy_mm + (np.stack([ii, jj], axis=-1) + 0.5) * self.cell_mm
        near = _distance_to_segment(centres.reshape(-1, 2), a, b) <= radius_mm + self.cell_mm * 0.7072
        tops = self._filled_window(j0, j1 + 1, i0, i1 + 1).reshape(-1)[near]
        if not len(tops) or np.any(np.isnan(tops)):
            return float("inf")
        return float(np.max(tops))


def _distance_to_segment(points: NDArray[np.float64], a: NDArray[np.float64],
                         b: NDArray[np.float64]) -> NDArray[np.float64]:
    ab = b - a
    t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.asarray(np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
