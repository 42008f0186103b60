"""The height map: robust tops per cell, unknown ground refused, the highest surface along a hop."""

from __future__ import annotations

import numpy as np
import pytest

from motion.height_map import HeightMap


def _flat(z: float = 0.0) -> HeightMap:
    hm = HeightMap.covering([[0.0, 0.0], [400.0, 300.0]], cell_mm=10.0, margin_mm=50.0)
    xs, ys = np.meshgrid(np.arange(-45.0, 450.0, 3.0), np.arange(-45.0, 350.0, 3.0))
    hm.add_points(np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)]))
    return hm


def test_a_flat_mat_is_as_high_as_its_top_everywhere() -> None:
    hm = _flat(-330.0)
    assert np.nanmax(hm.top_mm()) == pytest.approx(-330.0) and not np.any(np.isnan(hm.top_mm()))
    assert hm.highest_along([50.0, 50.0], [300.0, 200.0], 40.0) == pytest.approx(-330.0)


def test_a_box_between_two_ties_raises_the_hop_but_not_beside_it() -> None:
    hm = _flat(0.0)
    xs, ys = np.meshgrid(np.arange(180.0, 220.0, 2.0), np.arange(100.0, 140.0, 2.0))
    hm.add_points(np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, 120.0)]))
    assert hm.highest_along([50.0, 120.0], [350.0, 120.0], 30.0) == pytest.approx(120.0)
    assert hm.highest_along([50.0, 250.0], [350.0, 250.0], 30.0) == pytest.approx(0.0)
    # The nose's radius reaches the box from a line that passes 40 mm beside it.
    assert hm.highest_along([50.0, 180.0], [350.0, 180.0], 45.0) == pytest.approx(120.0)


def test_two_flying_pixels_do_not_raise_a_cell_but_three_real_points_do() -> None:
    hm = _flat(0.0)
    hm.add_points([[100.5, 100.5, 300.0], [101.0, 101.0, 280.0]])
    assert hm.highest_along([90.0, 100.0], [110.0, 100.0], 5.0) == pytest.approx(0.0)
    hm.add_points([[102.0, 102.0, 250.0]])
    assert hm.highest_along([90.0, 100.0], [110.0, 100.0], 5.0) == pytest.approx(250.0)


def test_ground_nobody_has_seen_is_refused() -> None:
    hm = HeightMap.covering([[0.0, 0.0], [400.0, 300.0]], cell_mm=10.0, margin_mm=50.0)
    hm.add_points([[x, 55.0, 0.0] for x in np.arange(0.0, 400.0, 1.0) for _ in range(3)])  # one row of cells
    assert hm.highest_along([20.0, 55.0], [380.0, 55.0], 2.0) == pytest.approx(0.0)
    assert hm.highest_along([0.0, 55.0], [390.0, 55.0], 30.0) == float("inf")  # rows beside it unseen
    assert hm.highest_along([0.0, 55.0], [900.0, 55.0], 2.0) == float("inf")  # off the map


def _flat_map_seen_except(holes: list[tuple[int, int]]) -> HeightMap:
    """A 300 x 300 mm map of 10 mm cells, every cell seen at z = 0 but the ``holes`` (cell i, j)."""
    hm = HeightMap.covering([[0.0, 0.0], [300.0, 300.0]], cell_mm=10.0, margin_mm=0.0)
    points = [[x + 5.0, y + 5.0, 0.0] for x in range(0, 300, 10) for y in range(0, 300, 10)
              if (x // 10, y // 10) not in holes]
    hm.add_points([p for p in points for _ in range(3)])
    return hm


def test_a_dropped_out_cell_amid_seen_ones_takes_the_highest_around_but_a_large_unseen_patch_stays_unknown() -> None:
    hm = _flat_map_seen_except([(15, 15)])  # one cell at a bar's edge, its pixels dropped
    hm.add_points([[165.0, 155.0, 40.0]] * 3)  # the bar beside it stands 40 mm high
    assert hm.highest_along([100.0, 155.0], [200.0, 155.0], 2.0) == pytest.approx(40.0)
    patch = [(i, j) for i in range(10, 20) for j in range(10, 20)]  # 100 mm square: it could hide a box
    assert _flat_map_seen_except(patch).highest_along([100.0, 155.0], [200.0, 155.0], 2.0) == float("inf")


def test_a_hop_is_judged_on_its_own_window_exactly_as_on_the_whole_map() -> None:
    """``highest_along`` fills small holes from its window alone: the answer must be the whole map's."""
    rng = np.random.default_rng(7)
    hm = HeightMap.covering([[0.0, 0.0], [1500.0, 1000.0]], cell_mm=10.0, margin_mm=50.0)
    for _ in range(3):  # frames seen ever more densely along x: unknown ground, small holes, full cover
        n = 60_000
        points = np.column_stack([rng.uniform(-50, 1550, n), rng.uniform(-50, 1050, n), rng.normal(0, 20, n)])
        hm.add_points(points[rng.uniform(0, 1500, n) < points[:, 0]])
    filled = hm.top_with_small_holes_filled_mm()
    answers = {"finite": 0, "unknown": 0}
    for _ in range(200):
        a = rng.uniform([0.0, 0.0], [1500.0, 1000.0])
        b = np.clip(a + rng.normal(0, 60, 2), [0.0, 0.0], [1500.0, 1000.0])  # the window stays on the map
        radius = float(rng.uniform(5, 40))
        lo, hi = np.minimum(a, b) - radius, np.maximum(a, b) + radius
        i0, j0 = np.floor((lo - hm.origin_xy_mm) / hm.cell_mm).astype(int)
        i1, j1 = np.floor((hi - hm.origin_xy_mm) / hm.cell_mm).astype(int)
        jj, ii = np.mgrid[j0:j1 + 1, i0:i1 + 1]
        centres = hm.origin_xy_mm + (np.stack([ii, jj], axis=-1) + 0.5) * hm.cell_mm
        t = np.clip(((centres - a) @ (b - a)) / max(float((b - a) @ (b - a)), 1e-12), 0.0, 1.0)
        near = np.linalg.norm(centres - (a + t[..., None] * (b - a)), axis=-1) <= radius + hm.cell_mm * 0.7072
        tops = filled[jj, ii][near]
        expected = float("inf") if np.any(np.isnan(tops)) else float(np.max(tops))
        assert hm.highest_along(a, b, radius) == expected
        answers["unknown" if expected == float("inf") else "finite"] += 1
    assert min(answers.values()) > 20  # both kinds of answer were put to the test
