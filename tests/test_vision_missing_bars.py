"""A bar the directional opening cannot see (its depth broken into pieces shorter than the opening's
kernel by drop-out) is recovered from its family's spacing, and its crossings are found."""

from __future__ import annotations

import math

import numpy as np
import pytest

import vision.grid.pipeline as pipeline
from tests.test_vision_detect import INTR, render_grid
from vision import detect_crossings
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


def test_without_the_hypotheses_that_bar_is_lost(broken_bar: tuple[np.ndarray, dict, dict],
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """The scene above really needs the missing-bar stage (else the first test proves nothing)."""
    depth, _, on_bar = broken_bar
    monkeypatch.setattr(pipeline, "missing_bars", lambda *args: [])
    det = detect_crossings(np.zeros((INTR.height, INTR.width, 3), np.uint8), depth, INTR)
    assert combine([score_frame(det, on_bar)]).recall < 0.5
