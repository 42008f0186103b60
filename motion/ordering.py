"""The order in which the gun visits the crossings of one station: an open path from where the arm is.

The objective is the total rest-to-rest move time of the trapezoidal profile (``motion.move_cost``),
because that is what the cell spends, and Manhattan or plain Euclidean length misrank orders for an arm
moving in straight lines. ``order_ties`` builds several candidates (the seed's greedy, nearest
neighbour by time, serpentines along the layout's own grid in every direction), runs LKH when
``elkai`` is installed (else an iterated 2-opt/Or-opt local search), polishes with 2-opt + Or-opt,
and returns the cheapest, so it is never worse than the seed. Tiny instances are solved exactly.

Points are (N, 2) or (N, 3) in the base frame, mm; ``start_mm`` has the same width.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motion import lkh
from motion.move_cost import MoveProfile, move_time_matrix
from motion.tour_heuristics import greedy_manhattan, nearest_neighbour, serpentines
from motion.tour_search import improve_open_path, iterated_local_search

EXACT_MAX_POINTS = 7
POLISHED_CANDIDATES = 2
# LKH trials scale as this budget / N (at least 5): small layouts get many cheap trials, 250 points
# get 6, which keeps them near 25 ms (see bench/ordering.py).
LKH_TRIAL_BUDGET = 1500
# Without LKH: kicks of the iterated local search (see bench/ordering.py for the trade-off).
ILS_KICKS_PER_POINT = 2
ILS_MAX_KICKS = 500


def validate_points(points_mm: ArrayLike, start_mm: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Check and convert the inputs of an ordering.

    Raises:
        ValueError: ``points_mm`` is not (N, 2) or (N, 3), ``start_mm`` does not match its width,
            or a value is not finite.
    """
    try:
        pts = np.asarray(points_mm, dtype=float)
        start = np.asarray(start_mm, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"points and start must be numeric arrays: {exc}") from exc
    if pts.ndim == 1 and pts.size == 0:
        pts = pts.reshape(0, start.size if start.ndim == 1 and start.size in (2, 3) else 2)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise ValueError(f"points_mm must be an (N, 2) or (N, 3) array, got shape {pts.shape}")
    if start.shape != (pts.shape[1],):
        raise ValueError(f"start_mm must have shape ({pts.shape[1]},) to match points_mm, got {start.shape}")
    if not np.all(np.isfinite(pts)):
        bad = int(np.flatnonzero(~np.isfinite(pts).all(axis=1))[0])
        raise ValueError(f"points_mm[{bad}] is not finite: {pts[bad].tolist()}")
    if not np.all(np.isfinite(start)):
        raise ValueError(f"start_mm is not finite: {start.tolist()}")
    return pts, start


def open_path_cost(cost: NDArray[np.float64], order: list[int]) -> float:
    """Sum of move times along ``order`` from node 0 of ``cost`` ((N+1, N+1), node i+1 = point i)."""
    if not order:
        return 0.0
    seq = np.asarray([0, *(i + 1 for i in order)])
    return float(cost[seq[:-1], seq[1:]].sum())


def cost_matrix(points_mm: NDArray[np.float64], start_mm: NDArray[np.float64],
                profile: MoveProfile) -> NDArray[np.float64]:
    """(N+1, N+1) move times (s); node 0 is the start, node i+1 the point i."""
    nodes = np.vstack([start_mm[None, :], points_mm])
    return move_time_matrix(nodes, nodes, profile)


def order_seed(points_mm: ArrayLike, start_mm: ArrayLike) -> list[int]:
    """The seed's ordering, kept faithfully: greedy nearest unvisited point by Manhattan distance.

    Raises:
        ValueError: bad shapes or non-finite values (see ``validate_points``).
    """
    pts, start = validate_points(points_mm, start_mm)
    return greedy_manhattan(pts, start)


def _exact(cost: NDArray[np.float64]) -> list[int]:
    n = cost.shape[0] - 1
    perms = np.array(list(itertools.permutations(range(1, n + 1))), dtype=np.intp)
    total = cost[0, perms[:, 0]] + cost[perms[:, :-1], perms[:, 1:]].sum(axis=1)
    return [int(v) - 1 for v in perms[int(np.argmin(total))]]


def order_ties(points_mm: ArrayLike, start_mm: ArrayLike, speed_mm_s: float = 250.0,
               accel_mm_s2: float = 1200.0, *, use_lkh: bool = True,
               lkh_settings: lkh.LkhSettings | None = None) -> list[int]:
    """The visiting order (a permutation of range(N)) that minimises the total move time.

    ``points_mm`` (N, 2|3) and ``start_mm`` (2|3,) are in the base frame, mm. The path starts at
    ``start_mm`` and ends wherever is best. ``use_lkh=False`` skips LKH (heuristics + local search only).

    Raises:
        ValueError: bad shapes, non-finite values, or a speed/acceleration that is not positive.
    """
    profile = MoveProfile(speed_mm_s, accel_mm_s2)
    pts, start = validate_points(points_mm, start_mm)
    n = len(pts)
    if n <= 1:
        return list(range(n))
    cost = cost_matrix(pts, start, profile)
    if n <= EXACT_MAX_POINTS:
        return _exact(cost)

    nn = nearest_neighbour(cost)
    candidates = [greedy_manhattan(pts, start), nn, *serpentines(pts, start)]
    with_lkh = use_lkh and lkh.available()
    if with_lkh:
        settings = lkh_settings or lkh.LkhSettings(max_trials=int(np.clip(LKH_TRIAL_BUDGET // n, 5, n)))
        try:
            candidates.append(lkh.lkh_open_path(cost, settings))
        except (RuntimeError, TypeError, ValueError):
            # LKH is an optimiser, not a dependency of correctness: the heuristics below still give
            # an order no worse than the seed's.
            with_lkh = False
    costs = [open_path_cost(cost, c) for c in candidates]
    ranked = sorted(range(len(candidates)), key=costs.__getitem__)
    if with_lkh:
        starts = [candidates[ranked[0]]]
    else:
        # Without LKH, polish a few starts: local search from one start falls into that start's
        # basin; nearest neighbour is the best basin on irregular layouts, serpentines on grids.
        starts = [candidates[i] for i in ranked[:POLISHED_CANDIDATES]]
        if nn not in starts:
            starts.append(nn)
    polished = [improve_open_path(cost, c) for c in starts]
    if not with_lkh:
        best = min(polished, key=lambda o: open_path_cost(cost, o))
        polished.append(iterated_local_search(cost, best, kicks=min(ILS_MAX_KICKS, ILS_KICKS_PER_POINT * n)))
    return min([*polished, *candidates], key=lambda o: open_path_cost(cost, o))
