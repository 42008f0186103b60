"""The default detector's defences against what broke it on hard and wide scenes: ToF flying pixels
around tall clutter, a thin family seen only between the bars of a dense thick one, lines running
across a family's ridges, noisy sheets tilting the plane, and the grouped median its axis fits lean
on."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tests.test_vision_detect import INTR, _rgb, render_grid
from vision import detect_crossings
from vision.grid.families import find_bars
from vision.grid.stats import grouped_median
from vision.grid.top_layer import _refine_plane, ransac_plane

BOX = (420, 540, 150, 330)  # u0, u1, v0, v1: the top face of a box, seen near the frame's right side
BOX_TOP_MM = 650.0          # 150 mm above the bars' tops (render_grid puts them at 800 mm)


def _box_scene(flying: bool) -> tuple[np.ndarray, list[dict]]:
    """render_grid with a tall box; with ``flying``, a fringe of ToF flying pixels round its silhouette
    (depths mixed between the box's and the mat's). Returns the depth and the truth crossings that lie 75-120 mm in
    plan from the box's footprint (clear of the gun's 60 mm, visible beside the box)."""
    depth, truth = render_grid(math.radians(4.0))
    u0, u1, v0, v1 = BOX
    if flying:  # a 3 px fringe where most pixels mix the box's depth and the mat's (ToF edge blur)
        rng = np.random.default_rng(7)
        ring = depth[v0 - 3:v1 + 4, u0 - 3:u1 + 4]
        mixed = rng.uniform(BOX_TOP_MM, 800.0, ring.shape)
        ring[:] = np.where(rng.random(ring.shape) < 0.8, np.round(mixed), ring).astype(np.uint16)
    depth[v0:v1 + 1, u0:u1 + 1] = np.uint16(BOX_TOP_MM)
    # The footprint is the top face dropped onto the mat: its plan rectangle.
    x0, x1 = ((u - INTR.cx) / INTR.fx * BOX_TOP_MM for u in (u0, u1))
    y0, y1 = ((v - INTR.cy) / INTR.fy * BOX_TOP_MM for v in (v0, v1))
    band = []
    for c in truth["crossings"]:
        x, y, _ = c["xyz_camera_mm"]
        dist = math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1))
        hidden = u0 - 2 <= c["u"] <= u1 + 2 and v0 - 2 <= c["v"] <= v1 + 2
        if 75.0 <= dist <= 120.0 and not hidden:
            band.append(c)
    return depth, band


def _found(depth: np.ndarray, wanted: list[dict]) -> int:
    det = detect_crossings(_rgb(), depth, INTR)
    return sum(any(math.hypot(d.u - c["u"], d.v - c["v"]) < 5.0 for d in det.crossings) for c in wanted)


def test_flying_pixels_round_a_tall_box_do_not_grow_its_footprint() -> None:
    """Dropped where they are, flying pixels on the far side of a tall box land up to 50 mm beyond its
    footprint here and take crossings 75 mm clear of it; each takes its neighbourhood's nearest depth
    (without that, this test fails)."""
    clean, wanted = _box_scene(flying=False)
    assert len(wanted) >= 2
    assert _found(clean, wanted) == len(wanted)
    noisy, _ = _box_scene(flying=True)
    assert _found(noisy, wanted) == len(wanted)


def test_a_thin_family_under_a_dense_thick_one_is_found() -> None:
    """43 mm bars at 86 mm over 10 mm bars: the thin bars show only in 43 mm gaps, as long as the thick
    bars are wide. No directional opening separates them (its kernel would have to be longer and
    shorter than 43 mm at once); their centre lines still line up."""
    mask = np.zeros((400, 600), np.uint8)
    thick_rows = list(range(20, 400, 28))        # 14 px wide, 28 px apart (the plane view at 3 mm)
    thin_cols = list(range(30, 600, 45))         # 4 px wide
    for y in thick_rows:
        mask[y - 7:y + 7, :] = 1
    for x in thin_cols:
        mask[:, x - 2:x + 2] = 1
    bars = find_bars(mask)
    by_width = sorted(bars, key=lambda b: b.width_px)
    thin = [b for b in by_width if b.width_px < 8]
    thick = [b for b in by_width if b.width_px >= 8]
    assert sorted(round(b.centroid[0]) for b in thin) == pytest.approx([x - 0.5 for x in thin_cols], abs=1.5)
    assert len(thick) >= len(thick_rows) - 2  # the outermost, cut by the view's edge, may go
    for b in thin:
        assert abs(b.direction[0]) < 0.01 and b.t_max - b.t_min > 350


def test_a_line_across_a_familys_ridges_is_not_a_bar() -> None:
    """A line two degrees across many thin parallel bars runs along each one's ridge for a while and
    collects as many votes as a short bar, but lies over gaps most of its length."""
    mask = np.zeros((300, 800), np.uint8)
    rows = list(range(15, 300, 18))
    for y in rows:
        mask[y - 2:y + 2, :] = 1
    mask[:, 395:405] = 1  # one bar of the other family
    bars = [b for b in find_bars(mask) if b.width_px < 6]
    assert len(bars) == len(rows)
    for b in bars:
        assert abs(b.direction[1]) < np.sin(np.radians(0.3))


def test_a_lone_strip_is_a_bar() -> None:
    mask = np.zeros((120, 400), np.uint8)
    mask[40:43, 20:380] = 1
    mask[10:110, 200:204] = 1
    bars = find_bars(mask)
    strip = [b for b in bars if abs(b.direction[0]) > 0.9]
    assert len(strip) == 1 and strip[0].centroid[1] == pytest.approx(41.0, abs=1.0)
    assert strip[0].t_max - strip[0].t_min == pytest.approx(360.0, abs=4.0)


def test_refit_of_a_noisy_sheet_finds_its_tilt() -> None:
    """Points of a plane tilted 5 degrees, with 6 mm noise (a sunlit frame): a fixed 4 mm window clips
    the residuals; the noise-scaled refit recovers the plane's normal to a small fraction of a degree."""
    rng = np.random.default_rng(3)
    tilt = math.radians(5.0)
    n_true = np.array([0.0, math.sin(tilt), -math.cos(tilt)])
    xy = rng.uniform(-500, 500, size=(4000, 2))
    z = (800.0 + xy[:, 1] * math.sin(tilt)) / math.cos(tilt) + rng.normal(0.0, 6.0, 4000)
    P = np.column_stack([xy, z])
    n0, d0, _ = ransac_plane(P, threshold_mm=4.0, rng=np.random.default_rng(0), iterations=30)
    n1, _ = _refine_plane(P, n0, d0)
    ref = n_true if n_true @ n1 > 0 else -n_true
    err = math.degrees(math.acos(min(1.0, float(n1 @ ref))))
    assert err < 0.1


@pytest.mark.parametrize("seed", [0, 1])
def test_grouped_median_matches_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    groups = np.sort(rng.integers(0, 6, 700))
    values = rng.normal(size=700) * 40.0 + 900.0
    got = grouped_median(groups, values, 8)
    for k in range(8):
        if np.any(groups == k):
            assert got[k] == pytest.approx(float(np.median(values[groups == k])), abs=1e-9)
        else:
            assert math.isnan(got[k])


def test_a_bar_cut_by_the_image_border_still_gives_its_crossings() -> None:
    """A bar running along the frame's right edge, its far side out of view, shows one real edge: its
    axis lies half the family's width inside it, and the crossings on it are found where the picture
    has them (the tie points, a little nearer the edge by parallax, are still in view)."""
    depth, truth = render_grid(0.0, d_lower=25.0)
    # The first column of crossings right of the centre: on a lower (25 mm) bar.
    u_bar = min(c["u"] for c in truth["crossings"] if c["u"] > INTR.cx)
    on_bar = [c for c in truth["crossings"] if abs(c["u"] - u_bar) < 1.0]
    u_tie = max(INTR.fx * c["xyz_camera_mm"][0] / c["xyz_camera_mm"][2] + INTR.cx for c in on_bar)
    half_width = 0.5 * 25.0 * INTR.fx / (800.0 + 16.0 / 2 + (16.0 + 25.0) / 2)
    width = math.floor(u_tie) + 3
    assert width < u_bar + half_width - 1.0  # the bar's far edge is out of view
    cropped = dataclasses.replace(INTR, width=width)
    rgb = np.zeros((INTR.height, width, 3), np.uint8)
    det = detect_crossings(rgb, np.ascontiguousarray(depth[:, :width]), cropped)
    assert len(on_bar) >= 4
    for c in on_bar:
        nearest = min(math.hypot(d.u - c["u"], d.v - c["v"]) for d in det.crossings)
        assert nearest < 1.0
