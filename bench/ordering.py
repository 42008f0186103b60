"""Benchmark of tie orderings: cost against the best known order, and planning time.

Run ``python -m bench.ordering`` (``--quick`` for fewer, smaller instances). For every layout family it
prints, per ordering, the mean and max of cost / best-known cost (cost = total trapezoidal move time)
and the mean planning time; then the same overall, the planning time of ``order_ties`` on 250
points next to the seed's in the same process, and the estimated time per tie of a station's whole
tie path (order x blending).

Best known: the exact optimum (Held-Karp) for N <= 11, otherwise LKH with full trials, the subgradient
ascent and several runs, and never above the best order any method found.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import rot_z
from motion import lkh
from motion.move_cost import MoveProfile
from motion.ordering import cost_matrix, open_path_cost, order_seed, order_ties
from motion.path_time import estimate_path_time
from motion.poses import tool_down_pose
from motion.tie_motion import TieMotionParams, plan_tie_path
from motion.tour_heuristics import nearest_neighbour, serpentines
from motion.tour_search import improve_open_path

PROFILE = MoveProfile(250.0, 1200.0)
Layout = Callable[[np.random.Generator, int], NDArray[np.float64]]


def _grid(rng: np.random.Generator, target: int) -> tuple[NDArray[np.float64], int, int]:
    pitch = rng.uniform(100.0, 220.0, size=2)
    while abs(pitch[0] - pitch[1]) < 20.0:
        pitch = rng.uniform(100.0, 220.0, size=2)
    aspect = rng.uniform(0.5, 2.0)
    nx = max(3, round(np.sqrt(target * aspect)))
    ny = max(3, round(target / nx))
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    xy = np.stack([ii.ravel() * pitch[0], jj.ravel() * pitch[1]], axis=1)
    return xy, nx, ny


def _place(rng: np.random.Generator, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotate and shift a plan layout into the base frame and give it the mat's height (slightly tilted)."""
    xy = xy @ rot_z(rng.uniform(-np.pi, np.pi))[:2, :2].T + rng.uniform(-300, 300, size=2)
    tilt = rng.normal(0.0, 0.01, size=2)
    z = -300.0 + xy @ tilt
    return np.column_stack([xy, z])


def grid_unequal(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    return _place(rng, _grid(rng, n)[0])


def grid_jitter(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    xy = _grid(rng, n)[0]
    return _place(rng, xy + rng.normal(0.0, rng.uniform(3.0, 10.0), size=xy.shape))


def grid_missing(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    xy = _grid(rng, n)[0]
    keep = rng.random(len(xy)) >= rng.uniform(0.05, 0.15)
    return _place(rng, xy[keep] + rng.normal(0.0, 3.0, size=(int(keep.sum()), 2)))


def skip_tie(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    xy, nx, ny = _grid(rng, int(n * 1.8))
    i, j = np.divmod(np.arange(nx * ny), ny)
    perimeter = (i == 0) | (j == 0) | (i == nx - 1) | (j == ny - 1)
    return _place(rng, xy[perimeter | ((i + j) % 2 == 0)])


def two_patches(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    a, _, _ = _grid(rng, n // 2)
    b, _, _ = _grid(rng, n - n // 2)
    gap = rng.uniform(300.0, 700.0)
    b = b + np.array([a[:, 0].max() + gap, rng.uniform(-200.0, 200.0)])
    return _place(rng, np.vstack([a, b]))


def random_points(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    return _place(rng, rng.uniform([0.0, 0.0], [1600.0, 1000.0], size=(n, 2)))


LAYOUTS: dict[str, Layout] = {
    "grid, unequal pitch": grid_unequal,
    "grid + jitter": grid_jitter,
    "grid, 5-15% missing": grid_missing,
    "skip-tie pattern": skip_tie,
    "two patches": two_patches,
    "random points": random_points,
}


def held_karp(cost: NDArray[np.float64]) -> list[int]:
    """Exact open path from node 0 over all nodes (bitmask DP), vectorised over subsets."""
    n = cost.shape[0] - 1
    full = 1 << n
    dp = np.full((full, n), np.inf)
    parent = np.full((full, n), -1, dtype=np.intp)
    for j in range(n):
        dp[1 << j, j] = cost[0, j + 1]
    pts = cost[1:, 1:]
    for mask in range(1, full):
        row = dp[mask]
        if not np.isfinite(row).any():
            continue
        for k in range(n):
            if mask & (1 << k):
                continue
            cand = row + pts[:, k]
            j = int(np.argmin(cand))
            nm = mask | (1 << k)
            if cand[j] < dp[nm, k]:
                dp[nm, k] = cand[j]
                parent[nm, k] = j
    last = int(np.argmin(dp[full - 1]))
    order, mask = [], full - 1
    while last >= 0:
        order.append(last)
        prev = int(parent[mask, last])
        mask ^= 1 << last
        last = prev
    return order[::-1]


def best_known(cost: NDArray[np.float64]) -> float:
    n = cost.shape[0] - 1
    if n <= 11:
        return open_path_cost(cost, held_karp(cost))
    strong = lkh.LkhSettings(max_trials=max(n, 100), runs=5, candidates=6, subgradient=True)
    return open_path_cost(cost, lkh.lkh_open_path(cost, strong))


def _methods(pts: NDArray[np.float64], start: NDArray[np.float64]) -> dict[str, Callable[[], list[int]]]:
    def best_serpentine() -> list[int]:
        cost = cost_matrix(pts, start, PROFILE)
        return min(serpentines(pts, start), key=lambda o: open_path_cost(cost, o))

    def nn_local_search() -> list[int]:
        cost = cost_matrix(pts, start, PROFILE)
        return improve_open_path(cost, nearest_neighbour(cost))

    return {
        "seed (Manhattan greedy)": lambda: order_seed(pts, start),
        "best serpentine": best_serpentine,
        "NN + 2-opt/Or-opt": nn_local_search,
        "order_ties, no LKH": lambda: order_ties(pts, start, use_lkh=False),
        "order_ties (default)": lambda: order_ties(pts, start),
    }


@dataclass
class _Stats:
    ratios: list[float]
    times_ms: list[float]


def run(instances: int, sizes: tuple[int, int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    overall: dict[str, _Stats] = {}
    print(f"{'layout':<22} {'ordering':<24} {'mean ratio':>10} {'max ratio':>10} {'mean ms':>8}")
    for name, layout in LAYOUTS.items():
        per: dict[str, _Stats] = {}
        for k in range(instances):
            n = int(np.linspace(sizes[0], sizes[1], instances)[k]) if instances > 1 else sizes[1]
            pts = layout(rng, n)
            centre = pts.mean(axis=0)
            start = centre + np.array([*rng.uniform(-900, 900, size=2), 150.0])
            cost = cost_matrix(pts, start, PROFILE)
            results = {}
            for label, method in _methods(pts, start).items():
                t0 = time.perf_counter()
                order = method()
                dt = (time.perf_counter() - t0) * 1e3
                assert sorted(order) == list(range(len(pts))), label
                results[label] = (open_path_cost(cost, order), dt)
            ref = min(best_known(cost), *(c for c, _ in results.values()))
            for label, (c, dt) in results.items():
                for table in (per, overall):
                    s = table.setdefault(label, _Stats([], []))
                    s.ratios.append(c / ref)
                    s.times_ms.append(dt)
        for label, s in per.items():
            print(f"{name:<22} {label:<24} {np.mean(s.ratios):>10.4f} {np.max(s.ratios):>10.4f} "
                  f"{np.mean(s.times_ms):>8.1f}")
        print()
    for label, s in overall.items():
        print(f"{'OVERALL':<22} {label:<24} {np.mean(s.ratios):>10.4f} {np.max(s.ratios):>10.4f} "
              f"{np.mean(s.times_ms):>8.1f}")


def run_small(instances: int, seed: int) -> None:
    """Ratios against the exact optimum (Held-Karp) on small instances of every layout (9-11 points)."""
    rng = np.random.default_rng(seed)
    stats: dict[str, _Stats] = {}
    for k in range(instances):
        for layout in LAYOUTS.values():
            pts = layout(rng, 11)
            pts = pts[: 9 + k % 3]
            start = pts.mean(axis=0) + np.array([*rng.uniform(-600, 600, size=2), 150.0])
            cost = cost_matrix(pts, start, PROFILE)
            exact = open_path_cost(cost, held_karp(cost))
            for label, method in _methods(pts, start).items():
                s = stats.setdefault(label, _Stats([], []))
                s.ratios.append(open_path_cost(cost, method()) / exact)
    print(f"\nsmall instances, 9-11 points, against the exact optimum ({instances * len(LAYOUTS)} instances)")
    for label, st in stats.items():
        print(f"{'SMALL (exact)':<22} {label:<24} {np.mean(st.ratios):>10.4f} {np.max(st.ratios):>10.4f}")


def time_250(repeats: int, seed: int) -> None:
    """Planning time of order_ties on 250 points of each layout, next to the seed's, same process."""
    rng = np.random.default_rng(seed)
    print(f"\nplanning time, 250 points ({repeats} runs per layout; wall median and min, CPU median;"
          " the machine is shared, so CPU time is the steadier figure)")
    worst_wall = worst_cpu = 0.0
    for name, layout in LAYOUTS.items():
        pts = layout(rng, 250)
        while len(pts) < 250:
            pts = np.vstack([pts, layout(rng, 250)])
        pts = pts[:250]
        start = pts.mean(axis=0) + np.array([800.0, 0.0, 150.0])
        wall: dict[str, list[float]] = {}
        cpu: dict[str, list[float]] = {}
        for label, fn in (("seed", order_seed), ("default", order_ties)):
            for _ in range(repeats):
                t0, c0 = time.perf_counter(), time.process_time()
                fn(pts, start)
                wall.setdefault(label, []).append((time.perf_counter() - t0) * 1e3)
                cpu.setdefault(label, []).append((time.process_time() - c0) * 1e3)
        w, c = float(np.median(wall["default"])), float(np.median(cpu["default"]))
        worst_wall, worst_cpu = max(worst_wall, w), max(worst_cpu, c)
        print(f"  {name:<22} default wall {w:6.1f} ms (min {min(wall['default']):5.1f})  CPU {c:5.1f} ms   "
              f"seed wall {np.median(wall['seed']):4.1f} ms   default/seed {w / np.median(wall['seed']):5.1f}x")
    print(f"  worst layout: wall median {worst_wall:.1f} ms, CPU median {worst_cpu:.1f} ms")


def tie_cycle(seed: int) -> None:
    """Time per tie of a whole station's tie path: seed order and style (every waypoint a stop) versus
    the default order with blends, on the trapezoid model (``motion.path_time``), gun dwell 0.8 s."""
    rng = np.random.default_rng(seed)
    params = TieMotionParams()
    print("\ntie cycle, one station (grid 130 x 160 mm, 8 x 5 crossings, jitter 2 mm), per tie:")
    xy, _, _ = _grid_fixed(8, 5, 130.0, 160.0)
    pts = np.column_stack([xy + rng.normal(0.0, 2.0, xy.shape), np.full(len(xy), -332.0)])
    yaws = np.full(len(pts), np.radians(91.5))
    start = tool_down_pose([pts[:, 0].mean() + 400.0, pts[:, 1].mean(), -332.0 + 400.0], 0.0)
    rows = [("seed order, stop at every waypoint", order_seed(pts, start[:3, 3]), False),
            ("seed order, blended", order_seed(pts, start[:3, 3]), True),
            ("default order, stop at every waypoint", order_ties(pts, start[:3, 3]), False),
            ("default order, blended", order_ties(pts, start[:3, 3]), True)]
    baseline = None
    for label, order, blended in rows:
        path = plan_tie_path(pts[order], yaws[order], start, params)
        est = estimate_path_time(path, start[:3, 3], blended=blended, tie_dwell_s=params.tie_dwell_s)
        baseline = baseline or est.per_tie_s
        print(f"  {label:<40} {est.per_tie_s:5.2f} s/tie (motion {est.motion_s / est.ties:4.2f} s)  "
              f"{est.per_tie_s / baseline:5.3f} x seed")


def _grid_fixed(nx: int, ny: int, px: float, py: float) -> tuple[NDArray[np.float64], int, int]:
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return np.stack([ii.ravel() * px + 400.0, jj.ravel() * py - 300.0], axis=1), nx, ny


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=5, help="instances per layout")
    parser.add_argument("--quick", action="store_true", help="3 instances of 20-120 points per layout")
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    if not lkh.available():
        raise SystemExit("bench.ordering needs elkai (LKH) for the best-known costs: pip install elkai")
    if args.quick:
        run(3, (20, 120), args.seed)
        run_small(2, args.seed)
        time_250(3, args.seed)
    else:
        run(args.instances, (20, 250), args.seed)
        run_small(5, args.seed)
        time_250(7, args.seed)
    tie_cycle(args.seed)


if __name__ == "__main__":
    main()
