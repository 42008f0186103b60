"""Local search for an open tie path: 2-opt and Or-opt on neighbour lists, and an iterated version.

The path runs from a fixed start to a free end. To treat both ends uniformly, a dummy end node E with
zero cost to every node is appended, so every position of the path has a successor; the start stays at
position 0 and E at the last position, and no move touches either. Moves are scanned with first
improvement and pruned by the usual neighbour-list gain criterion. Pure Python on lists: scalar
look-ups in lists are several times faster than in numpy arrays.

Costs are a (N+1, N+1) matrix in seconds, node 0 the start, node i+1 the point i; orders are lists of
point indices 0..N-1.
"""

from __future__ import annotations

import itertools
from collections import deque
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

_EPS = 1e-9


class _OpenPath:
    def __init__(self, cost: NDArray[np.float64], order: list[int], neighbours: int) -> None:
        n = cost.shape[0] - 1
        self.n = n
        full = np.zeros((n + 2, n + 2))
        full[: n + 1, : n + 1] = cost
        self.C: list[list[float]] = full.tolist()
        self.tour: list[int] = [0, *(i + 1 for i in order), n + 1]
        self.pos: list[int] = [0] * (n + 2)
        self._reindex(0, n + 1)
        k = max(1, min(neighbours, n))
        ranked = np.argsort(cost + np.diag(np.full(n + 1, np.inf)), axis=1)[:, :k]
        self.neigh: list[list[int]] = ranked.tolist()
        self.touched: tuple[int, ...] = ()

    def _reindex(self, lo: int, hi: int) -> None:
        tour, pos = self.tour, self.pos
        for idx in range(lo, hi + 1):
            pos[tour[idx]] = idx

    def _reverse(self, lo: int, hi: int) -> None:
        self.tour[lo : hi + 1] = self.tour[lo : hi + 1][::-1]
        self._reindex(lo, hi)

    def two_opt(self, a: int) -> bool:
        C, tour, pos = self.C, self.tour, self.pos
        i = pos[a]
        b = tour[i + 1]
        c_ab = C[a][b]
        for c in self.neigh[a]:
            g1 = c_ab - C[a][c]
            if g1 <= _EPS:
                break
            j = pos[c]
            d = tour[j + 1]
            if g1 + C[c][d] - C[b][d] > _EPS:
                if j > i:
                    self._reverse(i + 1, j)
                else:
                    self._reverse(j + 1, i)
                self.touched = (a, b, c, d)
                return True
        if a == 0:
            return False
        b = tour[i - 1]
        c_ab = C[a][b]
        for c in self.neigh[a]:
            g1 = c_ab - C[a][c]
            if g1 <= _EPS:
                break
            if c == 0:
                continue
            j = pos[c]
            d = tour[j - 1]
            if g1 + C[c][d] - C[b][d] > _EPS:
                if j > i:
                    self._reverse(i, j - 1)
                else:
                    self._reverse(j, i - 1)
                self.touched = (a, b, c, d)
                return True
        return False

    def or_opt(self, a: int) -> bool:
        """Move the segment of 1-3 points starting at ``a`` elsewhere, either way round."""
        C, tour, pos, n = self.C, self.tour, self.pos, self.n
        i = pos[a]
        if i == 0:
            return False
        for length in (1, 2, 3):
            last = i + length - 1
            if last > n:
                return False
            p, q = tour[i - 1], tour[last + 1]
            s1, s2 = a, tour[last]
            gain = C[p][s1] + C[s2][q] - C[p][q]
            if gain <= _EPS:
                continue
            for end, other in ((s1, s2), (s2, s1)):
                for c in self.neigh[end]:
                    if C[c][end] >= gain:
                        break
                    jc = pos[c]
                    if i <= jc <= last:
                        continue
                    # c then `end`: insert into edge (c, succ c) with `end` next to c.
                    if c != self.n + 1:
                        y = tour[jc + 1]
                        if not (i <= jc + 1 <= last) and gain - (C[c][end] + C[other][y] - C[c][y]) > _EPS:
                            self._move(i, last, jc, reverse=(end == s2))
                            self.touched = (p, q, s1, s2, c, y)
                            return True
                    # `end` then c: insert into edge (pred c, c).
                    if c != 0:
                        x = tour[jc - 1]
                        if not (i <= jc - 1 <= last) and gain - (C[x][other] + C[end][c] - C[x][c]) > _EPS:
                            self._move(i, last, jc - 1, reverse=(end == s1))
                            self.touched = (p, q, s1, s2, x, c)
                            return True
        return False

    def _move(self, lo: int, hi: int, after: int, *, reverse: bool) -> None:
        """Cut tour[lo..hi] and put it back right after the node now at position ``after``."""
        tour = self.tour
        anchor = tour[after]
        seg = tour[lo : hi + 1]
        if reverse:
            seg.reverse()
        del tour[lo : hi + 1]
        k = tour.index(anchor) + 1
        tour[k:k] = seg
        self._reindex(min(lo, k), max(hi, k + len(seg) - 1))

    def order(self) -> list[int]:
        return [v - 1 for v in self.tour[1:-1]]

    def cost(self) -> float:
        C, tour = self.C, self.tour
        return sum(C[u][v] for u, v in itertools.pairwise(tour))

    def improve_from(self, nodes: Iterable[int]) -> None:
        """Local search driven by a queue of nodes (don't-look bits): only the ends of changed edges
        are re-examined, which is what makes many kicks affordable."""
        end = self.n + 1
        queue = deque(v for v in nodes if v != end)
        queued = set(queue)
        while queue:
            a = queue.popleft()
            queued.discard(a)
            while self.two_opt(a) or self.or_opt(a):
                for v in self.touched:
                    if v != end and v not in queued:
                        queue.append(v)
                        queued.add(v)

    def double_bridge(self, rng: np.random.Generator, window: int) -> tuple[int, ...]:
        """Swap two adjacent segments inside a random window of the interior (A B C D -> A C B D);
        returns the nodes at the six cut ends."""
        n, tour = self.n, self.tour
        span = min(window, n)
        lo = int(rng.integers(1, n - span + 2))
        p1, p2, p3 = sorted(int(v) for v in rng.choice(np.arange(lo + 1, lo + span + 1), 3, replace=False))
        p1 -= 1  # segments B = tour[p1:p2], C = tour[p2:p3], with lo <= p1 < p2 < p3 <= lo + span
        ends = (tour[p1 - 1], tour[p1], tour[p2 - 1], tour[p2], tour[p3 - 1], tour[p3])
        tour[p1:p3] = tour[p2:p3] + tour[p1:p2]
        self._reindex(p1, p3 - 1)
        return ends


def improve_open_path(cost: NDArray[np.float64], order: list[int], *, neighbours: int = 10,
                      max_passes: int = 100) -> list[int]:
    """2-opt + Or-opt to a local optimum (or ``max_passes`` full scans); never returns a worse order."""
    if len(order) < 3:
        return list(order)
    path = _OpenPath(cost, order, neighbours)
    for _ in range(max_passes):
        improved = False
        for a in range(path.n + 1):
            while path.two_opt(a) or path.or_opt(a):
                improved = True
        if not improved:
            break
    return path.order()


def iterated_local_search(cost: NDArray[np.float64], order: list[int], *, kicks: int, window: int = 30,
                          seed: int = 0, neighbours: int = 10) -> list[int]:
    """Improve ``order`` by 2-opt + Or-opt, then ``kicks`` rounds of: a local double-bridge kick,
    local search around it, keep it if the path got cheaper, else undo. Deterministic for a seed;
    never returns a worse order. The classic remedy for 2-opt/Or-opt's local optima without LKH."""
    start = improve_open_path(cost, order, neighbours=neighbours)
    if len(start) < 8 or kicks <= 0:
        return start
    path = _OpenPath(cost, start, neighbours)
    rng = np.random.default_rng(seed)
    best_tour, best_cost = path.tour[:], path.cost()
    for _ in range(kicks):
        path.improve_from(path.double_bridge(rng, window))
        now = path.cost()
        if now < best_cost - _EPS:
            best_tour, best_cost = path.tour[:], now
        else:
            path.tour = best_tour[:]
            path._reindex(0, path.n + 1)
    return path.order()
