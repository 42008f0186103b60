"""Construction heuristics for an open tie path: the seed's greedy, nearest neighbour, serpentines.

Orders are lists of point indices (0..N-1). A cost matrix ``cost`` is (N+1, N+1) in seconds with node
0 the start and node i+1 the point i (see ``motion.move_cost.move_time_matrix``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


def greedy_manhattan(points_mm: NDArray[np.float64], start_mm: NDArray[np.float64]) -> list[int]:
    """The seed's order: from ``start_mm``, repeatedly go to the nearest unvisited point by Manhattan
    distance (all coordinates). Ties go to the lowest index."""
    n = len(points_mm)
    if n == 0:
        return []
    # Row 0 holds the distances from the start, row i+1 those from point i.
    nodes = np.vstack([start_mm[None, :], points_mm])
    remaining = np.abs(nodes[:, None, :] - points_mm[None, :, :]).sum(axis=-1)
    here = 0
    order: list[int] = []
    for _ in range(n):
        nxt = int(np.argmin(remaining[here]))  # argmin returns the first minimum: lowest index
        order.append(nxt)
        remaining[:, nxt] = np.inf
        here = nxt + 1
    return order


def nearest_neighbour(cost: NDArray[np.float64]) -> list[int]:
    """Greedy by move time from the start (node 0)."""
    n = cost.shape[0] - 1
    remaining = cost[:, 1:].copy()
    here = 0
    order: list[int] = []
    for _ in range(n):
        nxt = int(np.argmin(remaining[here]))
        order.append(nxt)
        remaining[:, nxt] = np.inf
        here = nxt + 1
    return order


def grid_angle_rad(points_xy: NDArray[np.float64]) -> float:
    """The dominant direction of the layout in plan, modulo pi/2, from its nearest-neighbour vectors.

    A mat's crossings sit on two roughly perpendicular families of bars, so the vectors between
    nearest crossings point along the bars; their angles averaged on the 4-fold circle give the grid's
    rotation in the base frame. Returns 0 for fewer than 3 points.
    """
    if len(points_xy) < 3:
        return 0.0
    _, idx = cKDTree(points_xy).query(points_xy, k=2)
    vec = points_xy[idx[:, 1]] - points_xy
    length = np.hypot(vec[:, 0], vec[:, 1])
    keep = length > 1e-9
    if not np.any(keep):
        return 0.0
    phi = np.arctan2(vec[keep, 1], vec[keep, 0])
    return float(np.angle(np.exp(4j * phi).sum()) / 4.0)


def _rows(cross: NDArray[np.float64], tolerance: float) -> list[NDArray[np.intp]]:
    """Group point indices into rows: sorted by the cross coordinate, a gap above ``tolerance`` starts a row."""
    by_cross = np.argsort(cross, kind="stable")
    gaps = np.diff(cross[by_cross])
    breaks = np.flatnonzero(gaps > tolerance) + 1
    return list(np.split(by_cross, breaks))


def serpentines(points_mm: NDArray[np.float64], start_mm: NDArray[np.float64]) -> list[list[int]]:
    """Boustrophedon orders along both axes of the layout's own grid, from each end, in each sense.

    Rows are found by gaps in the cross coordinate larger than half the median nearest-neighbour
    spacing, so jittered grids still form clean rows. Sixteen candidates; the caller keeps the best.
    """
    n = len(points_mm)
    if n < 3:
        return [list(range(n))]
    xy = points_mm[:, :2]
    theta = grid_angle_rad(xy)
    nn_dist, _ = cKDTree(xy).query(xy, k=2)
    tolerance = 0.5 * float(np.median(nn_dist[:, 1]))
    out: list[list[int]] = []
    # On skip-tie patterns the nearest neighbours lie on the diagonals, whose mean direction on the
    # 4-fold circle is the grid's own rotated by pi/4; trying both covers either case.
    for angle in (theta, theta + np.pi / 4):
        c, s = np.cos(angle), np.sin(angle)
        u = xy[:, 0] * c + xy[:, 1] * s
        w = -xy[:, 0] * s + xy[:, 1] * c
        for along, cross in ((u, w), (w, u)):
            rows = _rows(cross, tolerance)
            rows = [r[np.argsort(along[r], kind="stable")] for r in rows]
            for row_order in (rows, rows[::-1]):
                for first_forward in (True, False):
                    order: list[int] = []
                    for k, row in enumerate(row_order):
                        forward = first_forward == (k % 2 == 0)
                        order.extend(int(i) for i in (row if forward else row[::-1]))
                    out.append(order)
    return out
