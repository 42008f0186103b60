"""Open-path ordering with LKH (Helsgaun's Lin-Kernighan heuristic) through the ``elkai`` package.

LKH solves closed symmetric tours. An open path from a fixed start with a free end becomes one by adding
a dummy node E, free to reach from every node, whose edge to the start is cheaper than its other edges
by more than any single edge: re-routing a Hamiltonian path to begin at the start costs at most one edge,
so the optimal tour reads start -> ... -> last -> E -> start and dropping E leaves the optimal open path.
The bonus is expressed as an offset on every other edge, because LKH wants non-negative weights and its
candidate sets are blind to a constant offset. (LKH's FIXED_EDGES_SECTION would be the direct way, but
it segfaults inside elkai 2.0.1; elkai also accepts only FULL_MATRIX weights.)

Costs go to LKH as integers: LKH is integer-valued and multiplies internally by its PRECISION of 100,
so entries are scaled to at most 1e4 (a resolution of 0.01 % of the longest move; the caller's final
2-opt/Or-opt polish works on the exact float costs), well inside 32 bits.

``elkai`` is optional: ``available()`` says whether it imports, and callers fall back to local search.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

_SCALE_MAX = 10_000
_TABLE_MAX_WIDTH = 5  # entries stay below 2 * (_SCALE_MAX + 1) + 1 < 1e5


@dataclass(frozen=True)
class LkhSettings:
    """LKH effort. ``max_trials`` None means LKH's default (one trial per node); ``runs`` independent
    runs keep the best; ``candidates`` is MAX_CANDIDATES; ``subgradient`` enables the ascent that
    sharpens candidate sets (slower to set up, better on hard instances); ``move_type`` is the order
    of LKH's basic k-opt move. ``seed`` fixes LKH's random generator so the result is reproducible.

    The defaults were tuned with ``python -m bench.ordering`` on 250-point layouts: 3-opt basic moves
    with 5 trials reach ~0.1 % of the best known in ~20 ms; the 5-opt default is slower and no better
    at this effort once the result is polished with 2-opt/Or-opt."""

    max_trials: int | None = 5
    runs: int = 1
    candidates: int = 6
    subgradient: bool = False
    move_type: int = 3
    seed: int = 1


def available() -> bool:
    try:
        import elkai._elkai  # noqa: F401
    except ImportError:
        return False
    return True


def lkh_open_path(cost: NDArray[np.float64], settings: LkhSettings = LkhSettings()) -> list[int]:
    """Order the points of ``cost`` ((N+1, N+1) seconds, node 0 the start, N >= 1) as an open path.

    Returns point indices 0..N-1.

    Raises:
        ImportError: elkai is not installed.
        RuntimeError: LKH returned something that is not a tour through every node.
    """
    from elkai import _elkai

    n = cost.shape[0] - 1
    m = n + 2
    top = float(np.max(cost)) if cost.size else 0.0
    scale = _SCALE_MAX / top if top > 0 else 1.0
    full = np.zeros((m, m), dtype=np.int64)
    full[: n + 1, : n + 1] = np.rint(cost * scale).astype(np.int64)
    # Raise every point-to-point edge (the start included) by B and the dummy's edges to 2B, except
    # dummy-start at 0: every tour has exactly N point-to-point edges, so this only makes dummy-start
    # 2B cheaper than any other dummy edge (see the module docstring).
    offset = int(full.max()) + 1
    full[: n + 1, : n + 1] += offset
    full[m - 1, :] = 2 * offset
    full[:, m - 1] = 2 * offset
    full[0, m - 1] = full[m - 1, 0] = 0
    np.fill_diagonal(full, 0)
    body = _format_matrix(full)
    problem = (
        f"TYPE : TSP\nDIMENSION : {m}\nEDGE_WEIGHT_TYPE : EXPLICIT\nEDGE_WEIGHT_FORMAT : FULL_MATRIX\n"
        "EDGE_WEIGHT_SECTION\n" + body + "EOF\n"
    )
    params = [f"RUNS = {settings.runs}", f"SEED = {settings.seed}", f"MAX_CANDIDATES = {settings.candidates}",
              f"SUBGRADIENT = {'YES' if settings.subgradient else 'NO'}", f"MOVE_TYPE = {settings.move_type}",
              "TRACE_LEVEL = 0"]
    if settings.max_trials is not None:
        params.append(f"MAX_TRIALS = {settings.max_trials}")
    params.append("PROBLEM_FILE = :stdin:")
    raw = [int(v) - 1 for v in _elkai.solve_problem("\n".join(params) + "\n", problem)]
    if sorted(raw) != list(range(m)):
        raise RuntimeError(f"LKH returned an invalid tour of {len(raw)} nodes for {m}")
    k = raw.index(0)
    seq = raw[k:] + raw[:k]
    forward = [v - 1 for v in seq[1:] if v != m - 1]
    backward = [v - 1 for v in seq[:0:-1] if v != m - 1]
    if seq[-1] == m - 1:
        return forward
    if seq[1] == m - 1:
        return backward
    # LKH stopped short of the optimum and left the dummy elsewhere: read the tour both ways from the
    # start and keep the cheaper open path.
    return min(forward, backward, key=lambda o: _open_cost(cost, o))


@functools.cache
def _digit_table(width: int) -> NDArray[np.uint8]:
    """ASCII zero-padded decimal digits of 0 .. 10**width - 1, one row per value."""
    values = np.arange(10**width, dtype=np.int64)[:, None]
    powers = 10 ** np.arange(width - 1, -1, -1, dtype=np.int64)
    return ((values // powers) % 10 + ord("0")).astype(np.uint8)


def _format_matrix(full: NDArray[np.int64]) -> str:
    """Non-negative integer matrix as text, one row a line, every entry zero-padded to one width.

    Looks the digits up in a table instead of formatting 60 000 ints one by one in Python, which cost
    more than LKH itself at 250 points. LKH reads entries with ``%d``, so leading zeros are fine.
    """
    width = max(1, len(str(int(full.max())))) if full.size else 1
    chars = np.empty((*full.shape, width + 1), dtype=np.uint8)
    chars[..., :width] = _digit_table(width)[full] if width <= _TABLE_MAX_WIDTH else _digits(full, width)
    chars[..., width] = ord(" ")
    chars[:, -1, width] = ord("\n")
    return chars.tobytes().decode("ascii")


def _digits(full: NDArray[np.int64], width: int) -> NDArray[np.uint8]:
    powers = 10 ** np.arange(width - 1, -1, -1, dtype=np.int64)
    return ((full[..., None] // powers) % 10 + ord("0")).astype(np.uint8)


def _open_cost(cost: NDArray[np.float64], order: list[int]) -> float:
    seq = np.asarray([0, *(i + 1 for i in order)])
    return float(cost[seq[:-1], seq[1:]].sum())
