"""Where to stand the arm's base so that it reaches the whole mat, with the fewest moves.

A mat larger than the arm's reach is tied from several base placements: a cart moved by hand, a base
set by crane, or a carriage on a rail. The plan samples the mat's top at its tie height, asks the reach
model which samples each candidate placement reaches (``reach``: tie poses, in the candidate's base
frame), and covers them with the fewest placements (an exact set cover, solved as an integer program).
After the first, a placement must overlap what the earlier ones reach by ``min_overlap_fraction`` of its
own reach, so that it can be re-localised on crossings already mapped (``calibration.relocalization``).
A part of the mat no candidate reaches is an error, naming where.

Frames: the mat frame (the first placement's base frame, or a site frame), mm, rad.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import Bounds, LinearConstraint, milp

from motion.poses import inverse, transform_points

Reach = Callable[[NDArray[np.float64]], NDArray[np.bool_]]
"""(N, 3) tie points in a base frame -> (N,) whether the arm reaches each, tool down, with its approach."""


class PlacementError(ValueError):
    """No set of the candidate placements reaches the whole mat; the message says where it falls short."""


@dataclass(frozen=True)
class Placement:
    """One base placement: its pose ``T_mat_base`` (4x4, mm) and how much of the mat it reaches alone."""

    index: int
    T_mat_base: NDArray[np.float64]
    covers_fraction: float


def base_pose(x_mm: float, y_mm: float, yaw_rad: float, z_mm: float = 0.0) -> NDArray[np.float64]:
    """A level base at (x, y, z) of the mat frame, turned by ``yaw_rad`` about its z axis."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x_mm, y_mm, z_mm)
    return T


def mat_samples(outline_xy_mm: ArrayLike, top_z_mm: float, spacing_mm: float = 50.0) -> NDArray[np.float64]:
    """Points on a grid over the mat's outline (a convex or concave polygon), at its tie height."""
    poly = np.asarray(outline_xy_mm, dtype=float).reshape(-1, 2)
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    xs, ys = np.meshgrid(np.arange(lo[0] + spacing_mm / 2, hi[0], spacing_mm),
                         np.arange(lo[1] + spacing_mm / 2, hi[1], spacing_mm))
    pts = np.column_stack([xs.ravel(), ys.ravel()])
    inside = _inside_polygon(pts, poly)
    return np.column_stack([pts[inside], np.full(int(inside.sum()), top_z_mm)])


def plan_placements(samples_mat_mm: ArrayLike, candidates: Sequence[NDArray[np.float64]], reach: Reach,
                    min_overlap_fraction: float = 0.15, first: int | None = None) -> tuple[Placement, ...]:
    """The fewest candidate placements that reach every sample, each overlapping the earlier; with
    ``first``, that candidate is the first placement (where the base stands when the job starts).

    Raises:
        PlacementError: some samples are out of every candidate's reach, or the candidates can't be
            chained with enough overlap.
    """
    samples = np.asarray(samples_mat_mm, dtype=float).reshape(-1, 3)
    if not len(candidates):
        raise PlacementError("there are no candidate placements")
    covers = np.array([reach(transform_points(inverse(T), samples)) for T in candidates])
    unreachable = ~covers.any(axis=0)
    if unreachable.any():
        where = samples[unreachable]
        raise PlacementError(f"{int(unreachable.sum())} of {len(samples)} points of the mat are out of every "
                             f"placement's reach, e.g. around ({where[0, 0]:.0f}, {where[0, 1]:.0f}) mm; "
                             "add placements (a longer rail, another side of the mat)")
    chosen = _fewest(covers, min_overlap_fraction, first)
    n = len(samples)
    return tuple(Placement(i, np.array(candidates[c]), float(covers[c].sum() / n)) for i, c in enumerate(chosen))


def _fewest(covers: NDArray[np.bool_], min_overlap: float, first: int | None) -> list[int]:
    """The fewest placements covering every sample (an exact set cover, scipy's MILP/HiGHS), ordered so
    each overlaps the ones before it; if that cover can't be chained, the next fewest are tried, and
    then a cover grown one chained placement at a time.

    Raises:
        PlacementError: no chained cover exists among the candidates.
    """
    n_candidates = len(covers)
    constraint = LinearConstraint(covers.T.astype(float), lb=1.0, ub=np.inf)
    lower = np.zeros(n_candidates)
    if first is not None:
        lower[first] = 1.0
    cuts: list[LinearConstraint] = []
    fewest = None
    for _ in range(12):
        result = milp(np.ones(n_candidates), constraints=[constraint, *cuts], integrality=np.ones(n_candidates),
                      bounds=Bounds(lower, 1), options={"time_limit": 20.0})
        if result.x is None:
            break
        picked = [int(i) for i in np.flatnonzero(result.x > 0.5)]
        fewest = fewest or len(picked)
        if len(picked) > fewest + 2:
            break
        order = _chain(picked, covers, min_overlap, first)
        if order is not None:
            return order
        # This cover can't be chained: forbid exactly it and look for the next.
        row = np.zeros(n_candidates)
        row[picked] = 1.0
        cuts.append(LinearConstraint(row[None, :], lb=-np.inf, ub=len(picked) - 1))
    greedy = _greedy_chain(covers, min_overlap, first)
    if greedy is not None:
        return _pruned(greedy, covers, min_overlap, first)
    raise PlacementError("the placements that reach the whole mat overlap too little (less than "
                         f"{min_overlap:.0%}) to be re-localised one after another: add candidates in between")


def _pruned(order: list[int], covers: NDArray[np.bool_], min_overlap: float, first: int | None) -> list[int]:
    """``order`` less every placement the others cover for (still chained), latest first."""
    kept = list(order)
    for c in reversed(order[1:]):
        trial = [k for k in kept if k != c]
        if covers[trial].any(axis=0).all():
            chained = _chain(trial, covers, min_overlap, first)
            if chained is not None:
                kept = chained
    return kept


def _greedy_chain(covers: NDArray[np.bool_], min_overlap: float, first: int | None) -> list[int] | None:
    """A chained cover built one placement at a time (the one reaching the most not yet reached, among
    those overlapping what is), when no fewest cover chains: a few more moves, but a plan."""
    start = first if first is not None else int(np.argmax(covers.sum(axis=1)))
    order, covered = [start], covers[start].copy()
    while not covered.all():
        overlap = (covers & covered).sum(axis=1) / np.maximum(covers.sum(axis=1), 1)
        gain = np.where(overlap >= min_overlap, (covers & ~covered).sum(axis=1), 0)
        best = int(np.argmax(gain))
        if gain[best] == 0:
            return None
        order.append(best)
        covered |= covers[best]
    return order


def _chain(placements: list[int], covers: NDArray[np.bool_], min_overlap: float,
           first: int | None = None) -> list[int] | None:
    """An order of ``placements`` (``first``, else the largest reach, first) in which each overlaps the
    union before it."""
    left = sorted(placements, key=lambda c: (c != first, -covers[c].sum()))
    order = [left.pop(0)]
    covered = covers[order[0]].copy()
    while left:
        fits = [c for c in left if (covers[c] & covered).sum() / max(covers[c].sum(), 1) >= min_overlap]
        if not fits:
            return None
        nxt = max(fits, key=lambda c: (covers[c] & ~covered).sum())
        order.append(nxt)
        left.remove(nxt)
        covered |= covers[nxt]
    return order


def rail_candidates(start_mm: ArrayLike, end_mm: ArrayLike, yaw_rad: float,
                    step_mm: float = 50.0) -> list[NDArray[np.float64]]:
    """Base poses along a straight rail from ``start_mm`` to ``end_mm`` (mat frame), all at one yaw."""
    a, b = np.asarray(start_mm, dtype=float).reshape(3), np.asarray(end_mm, dtype=float).reshape(3)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step_mm)) + 1)
    points = [a + t * (b - a) for t in np.linspace(0.0, 1.0, n)]
    return [base_pose(float(p[0]), float(p[1]), yaw_rad, float(p[2])) for p in points]


def around_candidates(outline_xy_mm: ArrayLike, standoff_mm: float, base_z_mm: float,
                      step_mm: float = 100.0) -> list[NDArray[np.float64]]:
    """Base poses beside every edge of the mat's outline, ``standoff_mm`` outside it, facing the mat (the
    base's +x across the edge, into the mat): where a cart can stand on the formwork around it."""
    poly = np.asarray(outline_xy_mm, dtype=float).reshape(-1, 2)
    centre = poly.mean(axis=0)
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        edge = b - a
        length = float(np.linalg.norm(edge))
        if length < 1e-6:
            continue
        along = edge / length
        normal = np.array([along[1], -along[0]])
        if normal @ (centre - a) > 0:
            normal = -normal  # the outward normal
        yaw = float(np.arctan2(-normal[1], -normal[0]))  # facing back into the mat
        for t in np.arange(0.0, length + 1e-6, step_mm):
            x, y = a + t * along + standoff_mm * normal
            out.append(base_pose(float(x), float(y), yaw, base_z_mm))
    return out


def over_candidates(outline_xy_mm: ArrayLike, base_z_mm: float, step_mm: float = 250.0,
                    yaws_rad: Sequence[float] = (0.0, np.pi / 2, np.pi, -np.pi / 2)) -> list[NDArray[np.float64]]:
    """Base poses over the mat, on a grid of ``step_mm``, at each of ``yaws_rad``: where a crane can set
    the base (on its stand over the mat) when the mat is too wide to reach from its sides."""
    poly = np.asarray(outline_xy_mm, dtype=float).reshape(-1, 2)
    grid = mat_samples(poly, base_z_mm, step_mm)
    return [base_pose(float(x), float(y), float(yaw), base_z_mm) for x, y, _ in grid for yaw in yaws_rad]


def _inside_polygon(points: NDArray[np.float64], poly: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Even-odd rule, vectorised over the points."""
    x, y = points[:, 0][:, None], points[:, 1][:, None]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    x1, y1 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    crosses = ((y0 > y) != (y1 > y)) & (x < (x1 - x0) * (y - y0) / np.where(y1 != y0, y1 - y0, 1e-12) + x0)
    return np.asarray(crosses.sum(axis=1) % 2 == 1)
