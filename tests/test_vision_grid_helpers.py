"""The default detector's small numeric helpers agree with the library routines they replace."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vision.grid.families import find_bars
from vision.grid.pipeline import _distance_at, _median_of_valid


def _random_mask(rng: np.random.Generator) -> np.ndarray:
    mask = np.zeros((90, 140), np.uint8)
    for _ in range(4):
        x, y = int(rng.integers(0, 140)), int(rng.integers(0, 90))
        w, h = int(rng.integers(2, 25)), int(rng.integers(2, 25))
        cv2.rectangle(mask, (x, y), (x + w, y + h), 1, -1)
    cv2.circle(mask, (139, 10), 6, 1, -1)  # touches the border
    return mask


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_distance_at_points_matches_an_exact_distance_transform(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mask = _random_mask(rng)
    ix = rng.integers(0, mask.shape[1], 300)
    iy = rng.integers(0, mask.shape[0], 300)
    wanted = rng.random(300) < 0.8
    got = _distance_at(mask, ix, iy, wanted)
    exact = cv2.distanceTransform((mask == 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[iy, ix]
    np.testing.assert_allclose(got[wanted], exact[wanted], atol=1e-3)
    assert np.all(got[~wanted] == 0.0)
    assert np.all(got[wanted & (mask[iy, ix] > 0)] == 0.0)


def test_distance_to_an_empty_mask_is_infinite() -> None:
    mask = np.zeros((20, 30), np.uint8)
    d = _distance_at(mask, np.array([3, 10]), np.array([4, 5]), np.array([True, True]))
    assert np.all(np.isinf(d))


def test_median_of_valid_ignores_no_returns() -> None:
    rng = np.random.default_rng(3)
    v = rng.uniform(400.0, 900.0, (500, 9))
    v[rng.random(v.shape) < 0.4] = 0.0
    v[0] = 0.0  # a row with no return at all
    got = _median_of_valid(v)
    ref = np.array([np.median(r[r > 0]) if np.any(r > 0) else 0.0 for r in v])
    np.testing.assert_allclose(got, ref)
    assert got[0] == 0.0


def test_bar_extents_cover_each_bar() -> None:
    """Two crossing bars in a mask: each is found with the extent it has in the mask."""
    mask = np.zeros((120, 200), np.uint8)
    mask[55:61, 20:180] = 1   # horizontal, 160 px long
    mask[10:110, 97:103] = 1  # vertical, 100 px long
    bars = find_bars(mask)
    lengths = sorted(round(b.t_max - b.t_min) for b in bars)
    assert len(bars) == 2
    assert abs(lengths[0] - 100) <= 3 and abs(lengths[1] - 160) <= 3
