"""Unit tests of the seed pipeline's stages (range filter, hole filling, skeleton, Hough, merging,
intersection and confidence)."""

from __future__ import annotations

from collections import Counter

import cv2
import numpy as np
import pytest

from vision.seed.depth_fill import bilateral_fill
from vision.seed.hough import HashAccumulator, HoughParams, hough_segments, hough_segments_cv2
from vision.seed.intersect import confidence, intersect_segments, segment_distance
from vision.seed.merge import can_merge, merge_segments
from vision.seed.range_filter import apply_range, auto_d0, range_mask
from vision.seed.skeleton import prune_spurs, skeleton


def test_range_mask_keeps_only_the_band_and_valid_pixels() -> None:
    depth = np.array([[0, 799, 800, 850], [900, 901, 1200, 860]], np.uint16)
    mask = range_mask(depth, d0_mm=850, below_mm=50, above_mm=50)
    assert mask.tolist() == [[False, False, True, True], [True, False, False, True]]
    assert apply_range(depth, mask).tolist() == [[0, 0, 800, 850], [900, 0, 0, 860]]


def test_range_mask_rejects_nonsense() -> None:
    depth = np.ones((2, 2), np.uint16)
    with pytest.raises(ValueError, match="D0"):
        range_mask(depth, 0.0, 10, 10)
    with pytest.raises(ValueError, match=">= 0"):
        range_mask(depth, 100.0, -1, 10)


def test_auto_d0_finds_the_nearest_big_mode() -> None:
    rng = np.random.default_rng(0)
    near = rng.normal(880, 3, 3000)
    far = rng.normal(1100, 3, 20000)
    depth = np.concatenate([near, far]).astype(np.uint16).reshape(1, -1)
    assert abs(auto_d0(depth) - 880) < 6


def test_bilateral_fill_fills_flat_holes_with_the_surface_depth() -> None:
    depth = np.full((20, 20), 900, np.uint16)
    depth[8:11, 8:11] = 0
    out = bilateral_fill(depth)
    assert np.all(out[8:11, 8:11] == 900)


def test_bilateral_fill_keeps_edges_sharp() -> None:
    depth = np.full((20, 20), 1100, np.uint16)
    depth[:, :10] = 900  # a bar edge at column 10
    depth[5:15, 9:11] = 0  # holes straddling the edge
    out = bilateral_fill(depth)
    filled = out[5:15, 9:11]
    assert set(np.unique(filled).tolist()) <= {900, 1100}  # never a blend such as 1000
    assert np.all(out[5:15, 9] == 900) and np.all(out[5:15, 10] == 1100)


def test_bilateral_fill_leaves_isolated_regions_empty() -> None:
    depth = np.zeros((30, 30), np.uint16)
    depth[0, 0] = 900
    out = bilateral_fill(depth, radius=3)
    assert out[20, 20] == 0 and out[1, 1] == 900


def test_prune_removes_spurs_and_keeps_the_line() -> None:
    img = np.zeros((40, 80), bool)
    img[20, 5:75] = True  # the bar's skeleton
    img[12:20, 40] = True  # a spur of 8 px
    pruned = prune_spurs(img, 10)
    assert not pruned[12:19, 40].any()
    assert pruned[20, 5:75].all()


def test_skeleton_of_a_thick_bar_is_thin() -> None:
    mask = np.zeros((40, 100), bool)
    mask[15:25, 5:95] = True
    sk = skeleton(mask, spur_px=5)
    assert sk[:, 20:80].sum(axis=0).max() == 1
    assert sk.sum() > 60


def _two_lines() -> np.ndarray:
    img = np.zeros((200, 240), np.uint8)
    cv2.line(img, (10, 30), (220, 60), 1, 1)
    cv2.line(img, (60, 190), (120, 10), 1, 1)
    return img.astype(bool)


def _on_line(seg: np.ndarray, a: tuple[int, int], b: tuple[int, int], tol: float, cover: float) -> bool:
    """Both ends of seg within tol px of the line a-b, and seg covering at least ``cover`` of it."""
    a_, b_ = np.array(a, float), np.array(b, float)
    d = (b_ - a_) / np.linalg.norm(b_ - a_)
    n = np.array([-d[1], d[0]])
    ends = seg.reshape(2, 2)
    if np.max(np.abs((ends - a_) @ n)) > tol:
        return False
    return bool(abs(float((ends[1] - ends[0]) @ d)) >= cover * np.linalg.norm(b_ - a_))


@pytest.mark.parametrize("finder", [hough_segments, hough_segments_cv2])
def test_hough_finds_known_lines(finder) -> None:  # type: ignore[no-untyped-def]
    segs = merge_segments(finder(_two_lines(), HoughParams(threshold=20, min_length_px=30, max_gap_px=3)))
    assert len(segs) == 2
    assert any(_on_line(s, (10, 30), (220, 60), 2.0, 0.85) for s in segs)
    assert any(_on_line(s, (60, 190), (120, 10), 2.0, 0.85) for s in segs)


def test_hash_hough_recovers_line_ends() -> None:
    segs = merge_segments(hough_segments(_two_lines(), HoughParams(threshold=20, min_length_px=30, max_gap_px=3)))
    ends = sorted(tuple(np.round(s).astype(int)) for s in segs)
    assert any(np.allclose(e, (10, 30, 220, 60), atol=3) or np.allclose(e, (220, 60, 10, 30), atol=3) for e in ends)


def test_hash_accumulator_holds_only_voted_cells() -> None:
    acc = HashAccumulator(n_theta=180, rho_res=1.0)
    assert isinstance(acc.cells, Counter) and len(acc) == 0
    count, _ = acc.vote(10, 10)
    assert count == 1 and len(acc) == 180  # one cell per theta, nothing else stored
    count, t_idx = acc.vote(150, 10)
    assert count == 2 and t_idx == 90  # both on the horizontal line y = 10 (normal at 90 degrees)
    acc.unvote(150, 10)
    acc.unvote(10, 10)
    assert len(acc) == 0


def test_hough_ignores_scattered_noise() -> None:
    rng = np.random.default_rng(1)
    img = rng.random((120, 120)) < 0.01
    assert len(hough_segments(img, HoughParams(threshold=25, min_length_px=40))) == 0


def test_merge_joins_collinear_pieces_but_not_parallel_neighbours() -> None:
    a = np.array([0.0, 0.0, 100.0, 1.0])
    b = np.array([130.0, 1.3, 250.0, 2.5])
    c = np.array([0.0, 30.0, 250.0, 31.0])  # parallel, 30 px away: another bar
    assert can_merge(a, b, 3.0, 4.0, 60.0)
    assert not can_merge(a, c, 3.0, 4.0, 60.0)
    merged = merge_segments(np.array([a, b, c]))
    assert len(merged) == 2
    long = merged[np.argmax(np.linalg.norm(merged[:, 2:] - merged[:, :2], axis=1))]
    assert np.linalg.norm(long[2:] - long[:2]) > 245


def test_merge_respects_the_gap_limit() -> None:
    a = np.array([0.0, 0.0, 50.0, 0.0])
    b = np.array([200.0, 0.0, 250.0, 0.0])
    assert len(merge_segments(np.array([a, b]), max_gap_px=60.0)) == 2


def test_confidence_formula() -> None:
    assert confidence(1.0, 0.0, 0.0) == 1.0
    assert confidence(np.sin(np.radians(30)), 0.0, 0.0) == pytest.approx(0.5)
    assert confidence(1.0, 1.0, 1.0) == pytest.approx(1 / 3)
    assert confidence(-1.0, 0.0, 2.0) == pytest.approx(0.2)


def test_intersections_within_segments_with_normalised_distances() -> None:
    segs = np.array([[0.0, 50.0, 100.0, 50.0], [50.0, 0.0, 50.0, 100.0], [110.0, 0.0, 110.0, 100.0],
                     [0.0, 60.0, 100.0, 62.0]])
    found = intersect_segments(segs, bar_width_px=5.0, min_angle_deg=30.0, tolerance_widths=1.0)
    pairs = {(i, j) for _, _, _, i, j in found}
    assert (0, 1) in pairs and (1, 3) in pairs
    assert (0, 2) not in pairs  # 10 px = 2 bar widths beyond segment 0's end
    assert (0, 3) not in pairs  # near parallel: fails the angle test
    x, y, beta, _, _ = next(f for f in found if f[3:] == (0, 1))
    assert (x, y) == pytest.approx((50.0, 50.0)) and beta == pytest.approx(1.0)
    assert segment_distance(np.array([105.0, 50.0]), segs[0]) == pytest.approx(5.0)


def test_seed_gaps_scale_with_the_bar_width() -> None:
    """Wide bars (about 25 px): each upper bar hides the lower bar's skeleton over its own width, more
    than the fixed 6 px Hough gap. With gaps and offsets in bar widths the lower bars stay whole."""
    from tests.test_vision_detect import INTR, _rgb, render_grid
    from vision import SeedParams, detect_crossings
    from vision.scoring import combine, score_frame

    depth, truth = render_grid(0.3, z_top=600.0, d_upper=30.0, d_lower=28.0, spacing=(160.0, 170.0))
    fixed = SeedParams(d0_mm=610.0, hough="cv2", gap_widths=None, offset_widths=None)
    scaled = SeedParams(d0_mm=610.0, hough="cv2")
    r_fixed = combine([score_frame(detect_crossings(_rgb(), depth, INTR, "seed", fixed), truth)]).recall
    r_scaled = combine([score_frame(detect_crossings(_rgb(), depth, INTR, "seed", scaled), truth)]).recall
    assert r_scaled >= 0.8 and r_scaled > r_fixed
