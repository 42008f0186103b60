"""The default detector's choice of top layer among several depth sheets, and its clutter margin:
planks lying on the grid (their tops form a long, thin sheet nearer than the bars' tops) must not be
taken for the top layer, and crossings close to them are left for the gun's clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest

import vision.grid.pipeline as grid_pipeline
from tests.test_vision_detect import INTR, _rgb, render_grid
from vision import Detection, GridParams, detect_crossings
from vision.clearance import ClearanceParams
from vision.scoring import combine, score_frame


def _with_planks(depth: np.ndarray, planks: list[tuple[float, float, float]], width_mm: float,
                 top_mm: float) -> np.ndarray:
    """Depth with flat planks (tops at ``top_mm``, ``width_mm`` wide) along image lines given as
    (u0, v0, angle_rad), running across the whole frame: long clutter, not a compact box."""
    out = depth.copy()
    vs, us = np.mgrid[0:INTR.height, 0:INTR.width].astype(float)
    half_px = 0.5 * width_mm * INTR.fx / top_mm
    for u0, v0, ang in planks:
        dist = np.abs(-(us - u0) * math.sin(ang) + (vs - v0) * math.cos(ang))
        out[dist <= half_px] = np.uint16(round(top_mm))
    return out


def _plank_scene() -> tuple[np.ndarray, dict, np.ndarray, np.ndarray]:
    depth, truth = render_grid(math.radians(7.0))
    # Two planks 40 mm above the bars' tops (more than a bar's diameter: the upper-to-lower gap), in
    # directions of neither family.
    planks = [(150.0, 0.0, math.radians(62.0)), (640.0, 120.0, math.radians(145.0))]
    depth = _with_planks(depth, planks, width_mm=45.0, top_mm=760.0)
    # Truth: the crossings clearly outside the gun's clearance (60 mm in plan); those within 45 mm of
    # a plank must not be reported; in between, either way.
    clear = _with_planks(np.zeros_like(depth), planks, width_mm=45.0 + 2 * 75.0, top_mm=760.0) == 0
    blocked = _with_planks(np.zeros_like(depth), planks, width_mm=45.0 + 2 * 45.0, top_mm=760.0) > 0
    kept = [c for c in truth["crossings"] if clear[round(c["v"]), round(c["u"])]]
    return depth, {**truth, "crossings": kept}, clear, blocked


def _at(mask: np.ndarray, det: Detection) -> np.ndarray:
    return np.array([bool(mask[round(c.v), round(c.u)]) for c in det.crossings], dtype=bool)


GUN_CLEARANCE = GridParams(clutter_margin_mm=ClearanceParams().radius_mm)  # what the cell passes


def test_planks_over_the_grid_are_not_taken_for_the_top_layer() -> None:
    depth, truth, clear, blocked = _plank_scene()
    assert len(truth["crossings"]) >= 8
    det = detect_crossings(_rgb(), depth, INTR, "default", GUN_CLEARANCE)
    assert not np.any(_at(blocked, det))
    in_clear = Detection(tuple(c for c, k in zip(det.crossings, _at(clear, det), strict=True) if k),
                         det.top_depth_mm, det.method)
    s = combine([score_frame(in_clear, truth)])
    assert det.top_depth_mm == pytest.approx(800.0, abs=5.0)
    assert s.recall >= 0.9 and s.precision >= 0.9
    assert s.tie_median_mm < 1.0


def test_planks_need_the_other_hypotheses(monkeypatch: pytest.MonkeyPatch) -> None:
    """With only the first sheet tried, the planks' tops win and the grid is lost: the test above
    exercises the hypotheses, not a lucky first guess."""
    depth, truth, _, _ = _plank_scene()
    monkeypatch.setattr(grid_pipeline, "MAX_HYPOTHESES", 1)
    det = detect_crossings(_rgb(), depth, INTR, "default", GUN_CLEARANCE)
    assert combine([score_frame(det, truth)]).recall < 0.5


def test_by_default_crossings_beside_clutter_are_reported() -> None:
    """Vision reports what it sees; the gun's clearance is the cell's to apply. Crossings next to a
    plank but not under it come back by default and go with the clearance."""
    depth, _, _, blocked = _plank_scene()
    plain = detect_crossings(_rgb(), depth, INTR)
    cell = detect_crossings(_rgb(), depth, INTR, "default", GUN_CLEARANCE)
    assert np.any(_at(blocked, plain)) and not np.any(_at(blocked, cell))
    assert {(round(c.u), round(c.v)) for c in cell.crossings} <= {(round(c.u), round(c.v)) for c in plain.crossings}


def test_crossings_near_clutter_respect_the_clearance() -> None:
    depth, _, _, _ = _plank_scene()
    near = detect_crossings(_rgb(), depth, INTR, "default", GridParams(clutter_margin_mm=20.0))
    far = detect_crossings(_rgb(), depth, INTR, "default", GridParams(clutter_margin_mm=110.0))
    assert len(far.crossings) < len(near.crossings)


def test_one_noisy_pixel_at_a_tie_does_not_hide_it() -> None:
    """A flying pixel 30 mm nearer right at each tie point: the hidden-tie test reads the median of
    the tie pixel's neighbourhood, so the crossings stay."""
    depth, truth = render_grid(math.radians(7.0))
    noisy = depth.copy()
    for c in truth["crossings"]:
        z = np.asarray(c["xyz_camera_mm"], dtype=float)
        u = INTR.fx * z[0] / z[2] + INTR.cx
        v = INTR.fy * z[1] / z[2] + INTR.cy
        noisy[round(v), round(u)] = np.uint16(round(z[2] - 30.0))
    det = detect_crossings(_rgb(), noisy, INTR)
    s = combine([score_frame(det, truth)])
    assert s.recall == 1.0 and s.precision == 1.0


def test_drop_outs_over_the_bars_are_bridged() -> None:
    """Heavy speckle drop-out (a quarter of the pixels give no return, in small blobs): the bars are
    still found whole and every crossing with them."""
    depth, truth = render_grid(math.radians(7.0))
    rng = np.random.default_rng(3)
    holes = np.zeros(depth.shape, np.uint8)
    for y, x in zip(rng.integers(0, INTR.height, 3000), rng.integers(0, INTR.width, 3000), strict=True):
        holes[max(0, y - 2): y + 3, max(0, x - 2): x + 3] = 1
    assert 0.15 < holes.mean() < 0.35
    speckled = np.where(holes > 0, 0, depth).astype(np.uint16)
    det = detect_crossings(_rgb(), speckled, INTR)
    s = combine([score_frame(det, truth)])
    assert s.recall >= 0.95 and s.precision >= 0.95
    assert s.tie_median_mm < 1.0


@pytest.mark.parametrize("corner", [(0, 0), (1, 0), (0, 1), (1, 1)])
def test_a_close_look_at_a_corner_of_the_mat_finds_its_crossings(corner: tuple[int, int]) -> None:
    """From 450 mm above a corner crossing (how the cell looks at one tie) the frame holds three or four
    upper bars, whose tops alone span less than half of it, and half of it is formwork: the top layer is
    both families of bars together. Before, the formwork was taken for it at two of these four corners of
    a bench.faults world's mat; in that world, a real tie at such a corner was tied twice."""
    from mocks.cell_plugin import SimWorldSettings
    from mocks.renderer import render_mat
    from mocks.tof_artefacts import ToFArtefacts
    from motion.poses import tool_down_pose

    rig = SimWorldSettings(mat_seed=862310, mat_size_mm=(700.0, 450.0), clutter_count=0).rig()
    mat = rig.build_mat()
    tops = np.array([(mat.T_base_mat @ np.array([*c.tie_point_mm, 1.0]))[:3] for c in mat.crossings])
    x = tops[:, 0].max() if corner[0] else tops[:, 0].min()
    y = tops[:, 1].max() if corner[1] else tops[:, 1].min()
    target = tops[np.argmin(np.hypot(tops[:, 0] - x, tops[:, 1] - y))]
    intr = rig.intrinsics
    view = render_mat(mat, tool_down_pose(target + [0.0, 0.0, 450.0], 0.0), intr, ToFArtefacts.standard(),
                      np.random.default_rng(1))
    det = detect_crossings(view.rgb, view.depth, intr)
    s = combine([score_frame(det, view.truth)])
    assert s.truths >= 4 and s.recall >= 0.75 and s.precision == 1.0
