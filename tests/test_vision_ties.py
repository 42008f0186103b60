"""Tied or untied: the simulator draws a tie's wire where asked, the default detector finds the same
crossings with or without it, and tells tied crossings from untied ones where the camera resolves the
wire, erring towards "untied"."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from bench.vision import TiedScore, score_tied
from calibration.transforms import make_transform, rot_z
from mocks.mat import Mat, MatSpec, build_mat
from mocks.render_shading import Lighting
from mocks.render_ties import tie_wire, ties_in_view
from mocks.renderer import RenderedView, render_mat
from mocks.tof_artefacts import MATERIAL_TIE_WIRE, ToFArtefacts
from vision import detect_crossings, prepare_camera
from vision.capture import CameraIntrinsics
from vision.grid.pipeline import detect_grid
from vision.grid.ties import UNJUDGED_CONFIDENCE, TieEvidence, tie_decision
from vision.types import Crossing, Detection

INTR = CameraIntrinsics(1280, 720, 914.0, 914.0, 640.0, 360.0, (-0.05, 0.01, 0.0, 0.0, 0.0))
LIGHT = Lighting((0.35, 0.25, 0.9))


@lru_cache(maxsize=1)
def _mat() -> Mat:
    return build_mat(MatSpec(length_x_mm=1000, width_y_mm=800, upper_diameter_mm=16, lower_diameter_mm=12,
                             upper_spacing_mm=150, lower_spacing_mm=170, clutter_count=0, seed=5, skew_deg=8.0))


def _camera(mat: Mat) -> np.ndarray:
    return make_transform(rot_z(0.35) @ np.diag([1.0, -1.0, -1.0]), [500.0, 400.0, mat.tie_height_mm + 650.0])


@lru_cache(maxsize=2)
def _view(tied_every: int) -> tuple[RenderedView, tuple[int, ...]]:
    """The mat seen from 650 mm (about 0.7 mm a pixel at the crossings), every ``tied_every``-th crossing
    tied (0: none)."""
    mat = _mat()
    tied = tuple(range(0, len(mat.crossings), tied_every)) if tied_every else ()
    view = render_mat(mat, _camera(mat), INTR, ToFArtefacts.standard(), np.random.default_rng(4), LIGHT, tied=tied)
    return view, tied


def _detect(view: RenderedView) -> Detection:
    prepare_camera(INTR)
    return detect_crossings(view.rgb, view.depth, INTR)


def test_the_wire_is_drawn_at_tied_crossings_only_and_the_truth_says_which() -> None:
    view, tied = _view(2)
    truth = view.truth["crossings"]
    assert truth and all(c["tied"] == (c["crossing_index"] in tied) for c in truth)
    assert view.truth["tied_crossing_indices"] == sorted(tied)
    assert view.gbuffer is not None
    wire = view.gbuffer.material == MATERIAL_TIE_WIRE
    owners = set(np.unique(view.gbuffer.object_index[wire]).tolist())
    assert owners and owners <= set(tied)
    # The wire stands on the crossing: within a pigtail's reach of its tie point in the image.
    for c in truth:
        if c["tied"]:
            near = view.gbuffer.object_index[max(int(c["v"]) - 40, 0):int(c["v"]) + 40,
                                             max(int(c["u"]) - 40, 0):int(c["u"]) + 40]
            assert np.any(near == c["crossing_index"])


def test_a_tie_looks_the_same_from_every_view() -> None:
    mat = _mat()
    a, b = tie_wire(mat, 3), tie_wire(mat, 3)
    assert np.array_equal(a.start_mm, b.start_mm) and a.albedo == b.albedo
    assert not np.array_equal(tie_wire(mat, 4).start_mm, a.start_mm)
    # Its wire wraps the crossing: every piece within a pigtail's length and the bars' size of it.
    reach = np.linalg.norm(a.start_mm - mat.crossings[3].tie_point_mm, axis=1)
    assert reach.max() < 25.0 + 2 * 16.0 + 5.0 and 0.6 <= a.radius_mm <= 0.8


def test_naming_a_crossing_the_mat_does_not_have_is_an_error() -> None:
    mat = _mat()
    with pytest.raises(ValueError, match="not crossings of this mat"):
        render_mat(mat, _camera(mat), INTR, ToFArtefacts.none(), np.random.default_rng(0), LIGHT,
                   tied=[len(mat.crossings)])
    with pytest.raises(ValueError, match="not crossings"):
        ties_in_view(mat, [-1], np.eye(4), INTR)


def test_the_wire_does_not_move_or_lose_crossings() -> None:
    bare, _ = _view(0)
    tied, _ = _view(1)
    found_bare, found_tied = _detect(bare), _detect(tied)
    assert len(found_bare.crossings) >= 12
    assert len(found_tied.crossings) == len(found_bare.crossings)
    moved = np.linalg.norm(found_bare.xyz_camera_mm[:, None] - found_tied.xyz_camera_mm[None], axis=2).min(axis=1)
    assert np.max(moved) < 0.5


def test_tied_crossings_are_told_from_untied_ones_at_this_resolution() -> None:
    view, _ = _view(2)
    score = score_tied(_detect(view), view.truth)
    assert score.total >= 12
    assert score.false_tied == 0
    assert score.missed_tie_rate <= 0.2
    assert score.accuracy >= 0.9


def test_a_bare_mat_has_no_ties() -> None:
    view, _ = _view(0)
    det = _detect(view)
    assert not any(c.tied for c in det.crossings)
    assert max(c.tied_confidence for c in det.crossings) < 0.5


def test_what_cannot_be_judged_is_reported_untied() -> None:
    """Strong evidence beside clutter, or where little of the upper bar was seen, is not trusted."""
    strong = np.full(3, 200.0)
    evidence = TieEvidence(colour_mm2=strong, looked_mm2=strong, usable=np.array([1.0, 1.0, 0.1]),
                           near_clutter=np.array([False, True, False]), resolution_mm=np.ones(3))
    tied, confidence = tie_decision(evidence)
    assert tied.tolist() == [True, False, False]
    assert confidence[0] > 0.99 and np.all(confidence[1:] <= UNJUDGED_CONFIDENCE)
    none = TieEvidence(np.zeros(1), np.zeros(1), np.ones(1), np.zeros(1, bool), np.ones(1))
    assert tie_decision(none)[1][0] == 0.0


def test_without_colour_every_crossing_is_untied() -> None:
    view, _ = _view(1)
    prepare_camera(INTR)
    det = detect_grid(view.depth, INTR)  # no rgb
    assert det.crossings and not any(c.tied or c.tied_confidence > 0 for c in det.crossings)


def test_the_bench_counts_both_errors_apart() -> None:
    truth = {"crossings": [{"u": 10.0, "v": 10.0, "xyz_camera_mm": [0, 0, 1], "tied": True},
                           {"u": 50.0, "v": 10.0, "xyz_camera_mm": [0, 0, 1], "tied": False},
                           {"u": 90.0, "v": 10.0, "xyz_camera_mm": [0, 0, 1], "tied": False}]}
    z = np.zeros(3)

    def crossing(u: float, tied: bool) -> Crossing:
        return Crossing(u, 10.0, 1.0, z, 0.0, z, z, tied=tied, tied_confidence=float(tied))

    det = Detection((crossing(10.5, False), crossing(50.0, True), crossing(90.0, False), crossing(300.0, True)),
                    None, "default")
    assert score_tied(det, truth) == TiedScore(tied_right=0, untied_right=1, false_tied=1, missed_tie=1)
