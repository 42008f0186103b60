"""A row of crossings is found wherever its bar falls on the coarse pixel grid, the outermost row of a mat
next to the frame's edge included, and the bar ends beyond it give no crossing.

The default detector's coarse stages see a 12 mm bar about 4 px wide; by where it falls on their grid, a
bar's coarse strip is 2 px or 3 px across and its coarse width 1.4 or 3.3 px. The profile fit used to
judge every full-resolution profile against that width, so a bar measured at 1.4 px had all its
profiles "too wide" and was dropped with all its crossings: a whole row, never tied and never reported.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from calibration.transforms import apply, invert, make_transform, rot_z
from mocks.mat import Layer, Mat, MatSpec, build_mat
from mocks.render_shading import Lighting
from mocks.renderer import RenderedView, render_mat
from mocks.tof_artefacts import ToFArtefacts
from tests.test_vision_detect import INTR as GRID_INTR
from tests.test_vision_detect import render_grid
from vision import detect_crossings, prepare_camera
from vision.camera_model import distort_normalised
from vision.capture import CameraIntrinsics
from vision.grid.bar_axis import BarLines, refine_lines
from vision.grid.top_layer import TopLayer
from vision.scoring import combine, score_frame, truth_arrays

INTR = CameraIntrinsics(1280, 720, 914.0, 915.0, 644.0, 358.0, (-0.06, 0.048, 0.0, 0.0, -0.0116))
LIGHT = Lighting((0.35, 0.25, 0.9))
HEIGHT_MM = 650.0
"""Camera above the tie points: 0.7 mm a pixel, a 12 mm bar about 16 px (4 coarse px) wide."""
SHIFTS_MM = (620.3, 621.6, 622.9, 624.2, 625.5)
"""Camera positions along the mat (x) that move the outermost row across more than one coarse pixel
(3 mm): its bar falls on every phase of the coarse grid. Before the fix, four of these five frames lost
the outermost row."""


@lru_cache(maxsize=1)
def _mat() -> Mat:
    """A small mat (800 x 600 mm): five 16 mm bars along x over 12 mm rows along y, 150 mm apart; the
    bars along x carry on past the outermost row (165 mm: its bar lies 125 mm in from the mat's edge,
    they overhang it by 40), and the rows past the outermost bars."""
    return build_mat(MatSpec(length_x_mm=800, width_y_mm=600, upper_diameter_mm=16, lower_diameter_mm=12,
                             upper_spacing_mm=125, lower_spacing_mm=150, clutter_count=0, seed=5))


def _camera(x_mm: float) -> np.ndarray:
    """Straight down, the mat's x running up the image: the mat's far edge (x = 800 mm) lies near the
    top of the frame, with the upper bars' ends in view."""
    mat = _mat()
    return make_transform(rot_z(-np.pi / 2) @ np.diag([1.0, -1.0, -1.0]), [x_mm, 300.0, mat.tie_height_mm + HEIGHT_MM])


@lru_cache(maxsize=len(SHIFTS_MM))
def _view(x_mm: float) -> RenderedView:
    return render_mat(_mat(), _camera(x_mm), INTR, ToFArtefacts.standard(), np.random.default_rng(4), LIGHT)


def _upper_bar_ends_v(x_mm: float) -> np.ndarray:
    """Image rows (px) of the upper bars' ends at the mat's far edge (their tops)."""
    mat = _mat()
    T_camera_mat = invert(_camera(x_mm))
    ends = [max(b.start_mm, b.end_mm, key=lambda p: p[0]) for b in mat.bars if b.layer == Layer.TOP_UPPER]
    tops = np.array(ends) + [0.0, 0.0, mat.spec.upper_diameter_mm / 2]
    cam = apply(T_camera_mat, tops)
    return distort_normalised(cam[:, :2] / cam[:, 2:3], INTR)[:, 1]


@pytest.mark.parametrize("x_mm", SHIFTS_MM)
def test_the_outermost_row_is_found_wherever_it_falls_on_the_pixel_grid(x_mm: float) -> None:
    view = _view(x_mm)
    prepare_camera(INTR)
    det = detect_crossings(view.rgb, view.depth, INTR)
    t_uv, _, radius = truth_arrays(view.truth)
    # The scene is what it claims: the outermost row a few hundred px below the frame's top, the ends of
    # the bars crossing it in view between the two.
    top_row = t_uv[:, 1] < t_uv[:, 1].min() + 30.0
    assert int(top_row.sum()) == 5 and t_uv[top_row, 1].max() < 320.0
    ends_v = _upper_bar_ends_v(x_mm)
    assert np.all((ends_v > 10.0) & (ends_v < t_uv[:, 1].min() - 100.0))
    s = combine([score_frame(det, view.truth)])
    assert s.truths == 15
    assert s.recall == 1.0, f"found {len(det.crossings)} of {s.truths}"
    assert s.precision == 1.0
    # Every row, the outermost first, each crossing of it found where it is.
    d_uv = det.uv
    for uv, r in zip(t_uv, radius, strict=True):
        assert np.min(np.linalg.norm(d_uv - uv, axis=1)) <= r
    # Nothing where the bars run on past the outermost row and end: a bar end crosses nothing.
    assert not np.any(d_uv[:, 1] < t_uv[:, 1].min() - radius.max())
    assert s.tie_median_mm < 1.0


def test_a_bar_whose_coarse_width_is_half_its_own_keeps_its_line() -> None:
    """The profile fit judges profiles against the bar's own measured width: a coarse width half the
    bar's (within the slack the coarse pixel allows) no longer drops it; with no slack it still does
    (the coarse width then bounds what the profiles may measure)."""
    z_top = 800.0
    depth, _ = render_grid(0.0, z_top=z_top, d_upper=16.0, d_lower=12.0)
    plane = TopLayer(np.array([0.0, 0.0, -1.0]), -z_top, z_top)
    f = GRID_INTR.fx
    true_px = 16.0 * f / z_top  # 10 px
    # The upper bars run along x at y = (k + 0.37) * 130 mm (render_grid); take the one nearest the middle.
    y = 0.37 * 130.0 / (z_top + 8.0)
    bars = BarLines(point=np.array([[0.0, y]]), direction=np.array([[1.0, 0.0]]), s_min=np.array([-0.5]),
                    s_max=np.array([0.5]), width_px=np.array([0.5 * true_px]), family=np.array([0]))
    slack = 2.0 * 3.0 * f / z_top  # two coarse pixels of 3 mm
    kept, _ = refine_lines(depth, GRID_INTR, plane, bars, width_slack_px=slack)
    assert len(kept) == 1
    assert kept.width_px[0] == pytest.approx(true_px, abs=1.5)
    assert abs((kept.point[0, 1] - y) * f) < 1.0  # the centre line where it is (to the pixel: an axis-aligned bar)
    dropped, _ = refine_lines(depth, GRID_INTR, plane, bars)
    assert len(dropped) == 0
