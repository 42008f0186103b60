"""A bar broken by drop-out still yields its crossings; and a bar the family finder missed is
hypothesised from its family's spacing and confirmed in the top-layer mask (missing_bars)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.test_vision_detect import INTR, render_grid
from vision import detect_crossings
from vision.grid.families import CoarseBar
from vision.grid.missing_bars import missing_bars
from vision.scoring import combine, score_frame


def _drop_out_bar(depth: np.ndarray, angle_rad: float, offset_mm: float, z_mm: float,
                  half_width_px: float, period_px: float, hole_px: float) -> np.ndarray:
    """Zero (no return) the pixels of one upper bar in stripes across it: ``hole_px`` of every
    ``period_px`` along it, so no piece is longer than period - hole."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    u0 = INTR.cx + INTR.fx * (-s * offset_mm) / z_mm
    v0 = INTR.cy + INTR.fy * (c * offset_mm) / z_mm
    vs, us = np.mgrid[0:INTR.height, 0:INTR.width].astype(float)
    across = -(us - u0) * s + (vs - v0) * c
    along = (us - u0) * c + (vs - v0) * s
    hit = (np.abs(across) <= half_width_px) & (np.mod(along, period_px) < hole_px)
    out = depth.copy()
    out[hit] = 0
    return out


def _bar_truth(truth: dict, angle_rad: float, offset_mm: float) -> dict:
    """The truth crossings lying on the upper bar at ``offset_mm``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    on = [t for t in truth["crossings"]
          if abs(-s * t["xyz_camera_mm"][0] + c * t["xyz_camera_mm"][1] - offset_mm) < 5.0]
    return {**truth, "crossings": on}


@pytest.fixture(scope="module")
def broken_bar() -> tuple[np.ndarray, dict, dict]:
    angle = math.radians(7.0)
    depth, truth = render_grid(angle)
    offset = 0.37 * 130.0  # the middle upper bar (render_grid's layout)
    # Bar 16 mm at 800 mm: 10 px wide. Pieces of 1.5 widths (the opening keeps 3 widths and more).
    broken = _drop_out_bar(depth, angle, offset, 800.0, 6.5, 25.0, 10.0)
    return broken, truth, _bar_truth(truth, angle, offset)


def test_a_bar_broken_by_drop_out_still_yields_its_crossings(broken_bar: tuple[np.ndarray, dict, dict]) -> None:
    depth, truth, on_bar = broken_bar
    assert len(on_bar["crossings"]) >= 3
    det = detect_crossings(np.zeros((INTR.height, INTR.width, 3), np.uint8), depth, INTR)
    assert combine([score_frame(det, on_bar)]).recall == 1.0
    whole = combine([score_frame(det, truth)])
    assert whole.precision == 1.0 and whole.recall == 1.0
    assert whole.tie_max_mm < 2.0


def _family_masks(with_middle_bar: bool) -> tuple[np.ndarray, np.ndarray, list[CoarseBar]]:
    """A plane-view mask of five horizontal 6 px bars 40 px apart and four vertical ones; the coarse
    bars found, all but the middle horizontal one. With ``with_middle_bar``, that bar is in the mask
    but broken: no return over half of it."""
    band = np.zeros((240, 400), np.uint8)
    holes = np.zeros_like(band)
    rows = [40, 80, 120, 160, 200]
    for y in rows:
        if y != 120 or with_middle_bar:
            band[y - 3:y + 3, 10:390] = 1
    holes[117:123, 10:390:20] = 1
    holes[117:123, 11:390:20] = 1
    band &= 1 - holes
    for x in (60, 160, 260, 360):
        band[10:230, x - 3:x + 3] = 1
    found = [CoarseBar(0, np.array([200.0, float(y)]), np.array([1.0, 0.0]), -190.0, 190.0, 6.0, 380)
             for y in rows if y != 120]
    found += [CoarseBar(1, np.array([float(x), 120.0]), np.array([0.0, 1.0]), -110.0, 110.0, 6.0, 220)
              for x in (60, 160, 260, 360)]
    return band, holes, found


def test_a_bar_missed_in_a_familys_gap_is_hypothesised_and_confirmed() -> None:
    band, holes, found = _family_masks(with_middle_bar=True)
    extra = missing_bars(found, band, holes)
    assert len(extra) == 1
    assert extra[0].family == 0 and extra[0].centroid[1] == pytest.approx(119.5, abs=1.5)
    assert extra[0].t_max - extra[0].t_min > 300


def test_no_bar_is_made_up_where_the_gap_is_empty() -> None:
    band, holes, found = _family_masks(with_middle_bar=False)
    assert missing_bars(found, band, holes) == []
