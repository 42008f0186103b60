"""Tie ordering: the move-time model, the seed, and order_ties against the seed and exact optima."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import motion
from motion import lkh
from motion.move_cost import MoveProfile, move_time_s, path_time_s
from motion.ordering import cost_matrix, open_path_cost, order_seed, order_ties

PROFILE = MoveProfile(250.0, 1200.0)


def brute_force_cost(points: np.ndarray, start: np.ndarray) -> float:
    cost = cost_matrix(points, start, PROFILE)
    perms = np.array(list(itertools.permutations(range(1, len(points) + 1))))
    total = cost[0, perms[:, 0]] + cost[perms[:, :-1], perms[:, 1:]].sum(axis=1)
    return float(total.min())


def test_move_time_matches_the_trapezoid_and_is_continuous() -> None:
    assert float(move_time_s(100.0, PROFILE)) == pytest.approx(100 / 250 + 250 / 1200)  # 0.61 s
    assert float(move_time_s(10.0, PROFILE)) == pytest.approx(2 * np.sqrt(10 / 1200))
    knee = PROFILE.cruise_distance_mm
    below, above = move_time_s([knee - 1e-9, knee + 1e-9], PROFILE)
    assert below == pytest.approx(above, abs=1e-9)
    assert float(move_time_s(0.0, PROFILE)) == 0.0
    with pytest.raises(ValueError, match="non-negative"):
        move_time_s(-1.0, PROFILE)
    with pytest.raises(ValueError, match="speed_mm_s"):
        MoveProfile(0.0, 1200.0)


def test_path_time_uses_euclidean_hops_in_3d() -> None:
    pts = np.array([[0.0, 0.0, 100.0], [0.0, 300.0, 100.0]])
    t = path_time_s(pts, np.zeros(3), [0, 1], PROFILE)
    assert t == pytest.approx(float(move_time_s(100.0, PROFILE) + move_time_s(300.0, PROFILE)))


def test_seed_is_greedy_manhattan_with_lowest_index_on_ties() -> None:
    # From the origin (10, 0) and (5, 5) are both 10 away in Manhattan; the lower index wins.
    pts = np.array([[10.0, 0.0], [0.0, 11.0], [5.0, 5.0]])
    assert order_seed(pts, [0.0, 0.0]) == [0, 2, 1]


@pytest.mark.parametrize("n", [0, 1, 2])
def test_tiny_inputs(n: int) -> None:
    pts = np.array([[100.0, 0.0], [50.0, 0.0]])[:n]
    order = order_ties(pts, [0.0, 0.0])
    assert sorted(order) == list(range(n))
    if n == 2:
        assert order == [1, 0]  # the nearer first: the path is open, so no return is paid


def test_empty_list_of_points_is_accepted() -> None:
    assert order_ties([], [0.0, 0.0, 0.0]) == []
    assert order_seed(np.zeros((0, 3)), [0.0, 0.0, 0.0]) == []


@pytest.mark.parametrize(
    ("points", "start", "match"),
    [
        (np.zeros((5, 4)), np.zeros(4), r"\(N, 2\) or \(N, 3\)"),
        (np.zeros(5), np.zeros(2), r"\(N, 2\) or \(N, 3\)"),
        (np.zeros((5, 3)), np.zeros(2), r"start_mm must have shape \(3,\)"),
        (np.array([[0.0, 0.0], [np.nan, 1.0]]), np.zeros(2), r"points_mm\[1\] is not finite"),
        (np.zeros((3, 2)), np.array([np.inf, 0.0]), "start_mm is not finite"),
        ([["a", "b"]], np.zeros(2), "numeric"),
    ],
)
def test_bad_input_is_a_clear_value_error(points: object, start: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        order_ties(points, start)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=match):
        order_seed(points, start)  # type: ignore[arg-type]


def test_bad_speed_is_rejected() -> None:
    with pytest.raises(ValueError, match="accel_mm_s2"):
        order_ties(np.zeros((3, 2)), np.zeros(2), 250.0, -1.0)


def test_duplicates_are_kept_and_cost_nothing_extra() -> None:
    rng = np.random.default_rng(3)
    base = rng.uniform(0, 800, (15, 3))
    pts = np.vstack([base, base[:5]])  # five points twice
    order = order_ties(pts, np.zeros(3))
    assert sorted(order) == list(range(20))
    cost = cost_matrix(pts, np.zeros(3), PROFILE)
    # Each duplicate should sit next to its twin: visiting it costs (almost) nothing.
    unique_cost = open_path_cost(cost_matrix(base, np.zeros(3), PROFILE), order_ties(base, np.zeros(3)))
    assert open_path_cost(cost, order) <= unique_cost * 1.0 + 1e-9


def test_start_point_is_respected() -> None:
    line = np.column_stack([np.arange(10) * 150.0, np.zeros(10)])
    assert order_ties(line, [-200.0, 0.0]) == list(range(10))
    assert order_ties(line, [1600.0, 0.0]) == list(range(9, -1, -1))
    # From the middle, the cheaper open path goes to the nearer end first, then sweeps the rest.
    order = order_ties(line, [500.0, 0.0])
    assert order[0] in (3, 4) and sorted(order) == list(range(10))


@pytest.mark.parametrize("seed", range(6))
def test_near_optimal_against_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 8 + seed % 2  # above the exact-solver cut-off, so the heuristics are what is tested
    pts = rng.uniform(0, 1000, (n, 3)) * [1, 1, 0.1]
    start = rng.uniform(-200, 1200, 3)
    cost = open_path_cost(cost_matrix(pts, start, PROFILE), order_ties(pts, start))
    assert cost <= brute_force_cost(pts, start) * 1.005


@pytest.mark.parametrize("n", [3, 5, 7])
def test_small_instances_are_solved_exactly(n: int) -> None:
    rng = np.random.default_rng(n)
    pts = rng.uniform(0, 500, (n, 2))
    start = np.array([-50.0, 250.0])
    cost = open_path_cost(cost_matrix(pts, start, PROFILE), order_ties(pts, start))
    assert cost == pytest.approx(brute_force_cost(pts, start))


def test_lkh_open_path_is_optimal_on_a_small_instance() -> None:
    if not lkh.available():
        pytest.skip("elkai not installed")
    rng = np.random.default_rng(11)
    pts = rng.uniform(0, 1000, (9, 2))
    start = np.array([500.0, -300.0])
    cost = cost_matrix(pts, start, PROFILE)
    order = lkh.lkh_open_path(cost, lkh.LkhSettings(max_trials=50))
    assert sorted(order) == list(range(9))
    assert open_path_cost(cost, order) == pytest.approx(brute_force_cost(pts, start), rel=1e-4)


def _grid(nx: int, ny: int, px: float, py: float, angle: float) -> np.ndarray:
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    xy = np.column_stack([ii.ravel() * px, jj.ravel() * py])
    c, s = np.cos(angle), np.sin(angle)
    return xy @ np.array([[c, s], [-s, c]])


def test_rotated_grid_is_ordered_like_the_best_serpentine() -> None:
    pts = _grid(8, 6, 130.0, 200.0, np.radians(91.5))
    start = pts[0] + np.array([-100.0, -100.0])
    cost = cost_matrix(pts, start, PROFILE)
    ours = open_path_cost(cost, order_ties(pts, start))
    seed = open_path_cost(cost, order_seed(pts, start))
    # Moves of 130 mm only join crossings of one 8-crossing row, so any order needs at least 5 moves of
    # 200 mm or more between the 6 rows: 42 x 130 + 5 x 200 + the first hop, which a serpentine achieves.
    floor = float(42 * move_time_s(130.0, PROFILE) + 5 * move_time_s(200.0, PROFILE)
                  + move_time_s(np.hypot(100, 100), PROFILE))
    assert ours <= floor * 1.0001
    assert ours <= seed


def test_works_without_lkh(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(lkh, "available", lambda: False)
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 1000, (60, 2))
    start = np.zeros(2)
    cost = cost_matrix(pts, start, PROFILE)
    order = order_ties(pts, start)
    assert sorted(order) == list(range(60))
    assert open_path_cost(cost, order) <= open_path_cost(cost, order_seed(pts, start))


def test_exported_from_the_package() -> None:
    assert motion.order_ties is order_ties
    assert motion.order_seed is order_seed


layouts = st.tuples(
    st.integers(min_value=0, max_value=45),
    st.sampled_from([2, 3]),
    st.integers(min_value=0, max_value=2**31 - 1),
    st.sampled_from(["uniform", "grid", "clustered"]),
    st.booleans(),
)


@settings(max_examples=60, deadline=None)
@given(layouts)
def test_never_worse_than_the_seed_and_always_a_permutation(layout: tuple[int, int, int, str, bool]) -> None:
    n, dim, seed, kind, use_lkh = layout
    rng = np.random.default_rng(seed)
    if kind == "grid":
        side = max(1, int(np.ceil(np.sqrt(n))))
        pts2 = _grid(side, side, 150.0, 110.0, rng.uniform(0, np.pi))[:n]
        pts2 = pts2 + rng.normal(0, 4.0, pts2.shape)
    elif kind == "clustered":
        centres = rng.uniform(0, 1500, (3, 2))
        pts2 = centres[rng.integers(0, 3, n)] + rng.normal(0, 60.0, (n, 2))
    else:
        pts2 = rng.uniform(0, 1200, (n, 2))
    pts = pts2 if dim == 2 else np.column_stack([pts2, rng.normal(0, 5.0, n)])
    start = rng.uniform(-500, 1500, dim)
    order = order_ties(pts, start, use_lkh=use_lkh)
    assert sorted(order) == list(range(n))
    cost = cost_matrix(pts, start, PROFILE)
    assert open_path_cost(cost, order) <= open_path_cost(cost, order_seed(pts, start)) + 1e-9


def test_an_lkh_failure_falls_back_to_the_heuristics(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*_: object, **__: object) -> list[int]:
        raise RuntimeError("LKH returned an invalid tour")

    monkeypatch.setattr(lkh, "lkh_open_path", broken)
    rng = np.random.default_rng(8)
    pts = rng.uniform(0, 1000, (30, 3))
    order = order_ties(pts, np.zeros(3))
    cost = cost_matrix(pts, np.zeros(3), PROFILE)
    assert sorted(order) == list(range(30))
    assert open_path_cost(cost, order) <= open_path_cost(cost, order_seed(pts, np.zeros(3)))


@pytest.mark.parametrize("top", [0, 9, 12345, 20002, 1_234_567])
def test_lkh_matrix_text_reads_back_exactly(top: int) -> None:
    rng = np.random.default_rng(top)
    full = rng.integers(0, top + 1, (7, 7))
    full[0, 0] = top
    text = lkh._format_matrix(full)
    rows = text.splitlines()
    assert len(rows) == 7
    assert np.array_equal(np.array([[int(v) for v in row.split()] for row in rows]), full)


def test_iterated_local_search_keeps_a_permutation_and_only_improves() -> None:
    from motion.tour_heuristics import nearest_neighbour
    from motion.tour_search import improve_open_path, iterated_local_search

    rng = np.random.default_rng(21)
    pts = rng.uniform(0, 1500, (120, 2))
    cost = cost_matrix(pts, np.zeros(2), PROFILE)
    nn = nearest_neighbour(cost)
    local = improve_open_path(cost, nn)
    kicked = iterated_local_search(cost, nn, kicks=200, seed=3)
    assert sorted(kicked) == list(range(120))
    assert open_path_cost(cost, kicked) <= open_path_cost(cost, local) + 1e-9
    assert iterated_local_search(cost, nn, kicks=200, seed=3) == kicked  # deterministic for a seed
