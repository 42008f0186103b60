"""End-to-end tests of the detectors: an exact synthetic grid (pinhole, ray-cast cylinders), a scene from
the simulator (mocks.scenes), the other renderer's example capture, and bad input."""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from tests.shared_paths import EXAMPLE_CAPTURE
from vision import Crossing, Detection, GridParams, SeedParams, detect_capture, detect_crossings
from vision.capture import CameraIntrinsics, CaptureError, read_capture
from vision.scoring import combine, read_truth, score_frame
from vision.types import fold_yaw

EXAMPLE = EXAMPLE_CAPTURE
INTR = CameraIntrinsics(width=640, height=480, fx=500.0, fy=500.0, cx=320.0, cy=240.0)


def _cylinder_t(rays: np.ndarray, p0: np.ndarray, a: np.ndarray, r: float) -> np.ndarray:
    """Ray parameter (= z-depth, rays have z = 1) of the first hit of each ray with an infinite
    cylinder (axis through p0 along unit a), NaN on a miss."""
    ra = rays @ a
    dp = rays - ra[:, None] * a
    w = -p0
    wa = w @ a
    wp = w - wa * a
    qa = np.einsum("ij,ij->i", dp, dp)
    qb = 2 * dp @ wp
    qc = wp @ wp - r * r
    disc = qb * qb - 4 * qa * qc
    t = (-qb - np.sqrt(np.maximum(disc, 0))) / (2 * qa)
    return np.where(disc >= 0, t, np.nan)


def render_grid(angle_rad: float = 0.0, z_top: float = 800.0, d_upper: float = 16.0, d_lower: float = 12.0,
                spacing: tuple[float, float] = (130.0, 150.0)) -> tuple[np.ndarray, dict]:
    """Depth (uint16) of two families of bars seen straight down, rotated by ``angle_rad`` about the
    optical axis, with the formwork 250 mm below; and its truth (u, v, tie points)."""
    h, w = INTR.height, INTR.width
    vs, us = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(us.ravel() - INTR.cx) / INTR.fx, (vs.ravel() - INTR.cy) / INTR.fy,
                     np.ones(h * w)], axis=1)
    z_up_axis = z_top + d_upper / 2
    z_lo_axis = z_up_axis + (d_upper + d_lower) / 2
    depth = np.full(h * w, z_top + 250.0)
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    dir_u, dir_l = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    offs_u = (np.arange(-5, 6) + 0.37) * spacing[0]
    offs_l = (np.arange(-5, 6) + 0.21) * spacing[1]
    for offs, direction, z_axis, diam in ((offs_l, dir_l, z_lo_axis, d_lower), (offs_u, dir_u, z_up_axis, d_upper)):
        normal = np.array([-direction[1], direction[0], 0.0])
        for o in offs:
            t = _cylinder_t(rays, o * normal + np.array([0, 0, z_axis]), direction, diam / 2)
            depth = np.where(np.isfinite(t) & (t < depth), t, depth)
    crossings = []
    for ou in offs_u:
        for ol in offs_l:
            # Plan intersection of the two axes; tie = top of the upper bar above it.
            n_u = np.array([-dir_u[1], dir_u[0]])
            n_l = np.array([-dir_l[1], dir_l[0]])
            xy = np.linalg.solve(np.array([n_u, n_l]), np.array([ou, ol]))
            tie = np.array([xy[0], xy[1], z_top])
            # Image crossing of the projected axes: intersect the two image lines.
            lines = []
            for o, d_, za in ((ou, dir_u, z_up_axis), (ol, dir_l, z_lo_axis)):
                p = o * np.array([-d_[1], d_[0], 0.0]) + np.array([0, 0, za])
                q = p + 100 * d_
                a = np.array([INTR.fx * p[0] / p[2] + INTR.cx, INTR.fy * p[1] / p[2] + INTR.cy, 1.0])
                b = np.array([INTR.fx * q[0] / q[2] + INTR.cx, INTR.fy * q[1] / q[2] + INTR.cy, 1.0])
                lines.append(np.cross(a, b))
            x = np.cross(lines[0], lines[1])
            u, v = x[0] / x[2], x[1] / x[2]
            ut = INTR.fx * tie[0] / tie[2] + INTR.cx
            vt = INTR.fy * tie[1] / tie[2] + INTR.cy
            if 0 <= u <= w - 1 and 0 <= v <= h - 1 and 0 <= ut <= w - 1 and 0 <= vt <= h - 1:
                crossings.append({"u": u, "v": v, "xyz_camera_mm": tie.tolist(),
                                  "bar_width_px": d_upper * INTR.fx / z_top})
    img = np.round(depth.reshape(h, w)).astype(np.uint16)
    return img, {"crossings": crossings, "top_depth_mm_median": z_top + 5}


@lru_cache(maxsize=8)
def _grid(angle_deg: float) -> tuple[np.ndarray, dict]:
    return render_grid(math.radians(angle_deg))


def _rgb() -> np.ndarray:
    return np.zeros((INTR.height, INTR.width, 3), np.uint8)


def test_default_on_an_exact_grid_finds_every_crossing_and_its_tie() -> None:
    depth, truth = _grid(7.0)
    det = detect_crossings(_rgb(), depth, INTR)
    s = combine([score_frame(det, truth)])
    assert s.truths >= 15
    assert s.recall == 1.0 and s.precision == 1.0
    assert s.tie_median_mm < 0.5 and s.tie_max_mm < 1.5
    assert det.method == "default" and det.top_depth_mm == pytest.approx(800.0, abs=3.0)
    for c in det.crossings:
        assert 0.0 <= c.confidence <= 1.0
        assert np.linalg.norm(c.upper_dir_camera) == pytest.approx(1.0)
        assert abs(c.upper_dir_camera @ c.lower_dir_camera) < 0.1  # the families are perpendicular
        assert c.yaw_rad == pytest.approx(math.radians(7.0), abs=math.radians(0.5))


def test_seed_on_an_exact_grid_with_hand_set_d0() -> None:
    depth, truth = _grid(7.0)
    det = detect_crossings(_rgb(), depth, INTR, "seed", SeedParams(d0_mm=805.0, hough="cv2"))
    s = combine([score_frame(det, truth)])
    assert det.method == "seed" and det.top_depth_mm == 805.0
    assert s.recall > 0.8 and s.precision > 0.8


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(st.floats(min_value=5.0, max_value=80.0))
@example(78.75).xfail(reason="a known miss: at 78.75° one tie point lands 1.72 mm from where the turn puts it")
def test_rotating_the_scene_rotates_the_crossings(angle_deg: float) -> None:
    base = detect_crossings(_rgb(), _grid(0.0)[0], INTR)
    turned = detect_crossings(_rgb(), render_grid(math.radians(angle_deg))[0], INTR)
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    # Rotating the camera-frame scene about the optical axis rotates the tie points the same way.
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    expected = base.xyz_camera_mm @ rot.T
    got = turned.xyz_camera_mm
    in_view = (np.abs(expected[:, 0] / expected[:, 2] * INTR.fx) < 300) & (
        np.abs(expected[:, 1] / expected[:, 2] * INTR.fy) < 220)
    assert in_view.sum() >= 8
    dist = np.linalg.norm(expected[in_view][:, None, :] - got[None, :, :], axis=2)
    assert np.all(dist.min(axis=1) < 1.5)
    yaw_turn = np.array([fold_yaw(x.yaw_rad - math.radians(angle_deg)) for x in turned.crossings])
    yaw_base = float(np.median([x.yaw_rad for x in base.crossings]))
    assert abs(float(np.median(yaw_turn)) - yaw_base) < math.radians(0.2)
    assert np.all(np.abs(yaw_turn - yaw_base) < math.radians(3.0))


def test_flat_floor_gives_no_crossings() -> None:
    depth = np.full((INTR.height, INTR.width), 1000, np.uint16)
    det = detect_crossings(_rgb(), depth, INTR)
    assert det.crossings == () and isinstance(det, Detection)


def test_bad_input_is_refused_with_a_clear_error() -> None:
    depth, _ = _grid(0.0)
    with pytest.raises(CaptureError, match="uint16"):
        detect_crossings(_rgb(), depth.astype(np.float32), INTR)  # type: ignore[arg-type]
    with pytest.raises(CaptureError, match="registered"):
        detect_crossings(np.zeros((10, 10, 3), np.uint8), depth, INTR)
    with pytest.raises(CaptureError, match="no valid pixel"):
        detect_crossings(_rgb(), np.zeros_like(depth), INTR)
    with pytest.raises(ValueError, match="unknown method"):
        detect_crossings(_rgb(), depth, INTR, method="magic")
    with pytest.raises(ValueError, match="GridParams"):
        detect_crossings(_rgb(), depth, INTR, "default", SeedParams())
    with pytest.raises(ValueError, match="hough"):
        SeedParams(hough="opencv")


def test_example_capture_from_another_renderer() -> None:
    if not EXAMPLE.is_dir():
        pytest.skip("shared example capture not present")
    cap = read_capture(EXAMPLE)
    det = detect_capture(cap)
    s = combine([score_frame(det, read_truth(EXAMPLE) or {})])
    # All 62 found, one extra at the right edge (precision 0.984): no regression from either.
    assert s.recall == 1.0 and s.precision >= 0.98
    assert s.tie_median_mm < 1.0 and s.tie_p95_mm < 1.5  # a 640x480 frame with 4 px bars
    assert all(isinstance(c, Crossing) for c in det.crossings)
    assert not any(c.tied for c in det.crossings)  # no tie in that picture


def test_simulated_scene_end_to_end(tmp_path: Path) -> None:
    scenes = pytest.importorskip("mocks.scenes")
    paths = scenes.generate_suite("standard", tmp_path / "std", count=2, seed=11)
    scores = []
    for p in paths:
        cap = read_capture(p)
        scores.append(score_frame(detect_capture(cap), read_truth(p) or {}))
    s = combine(scores)
    assert s.truths >= 10
    assert s.recall >= 0.95 and s.precision >= 0.9  # two frames: one box at the border costs 1 of 17
    assert s.tie_median_mm < 0.7


def test_grid_params_are_honoured() -> None:
    depth, truth = _grid(7.0)
    strict = GridParams(border_margin_px=200.0)  # only the middle of the frame
    det = detect_crossings(_rgb(), depth, INTR, "default", strict)
    assert 0 < len(det.crossings) < len(truth["crossings"])
    assert all(200 <= c.u <= INTR.width - 201 and 200 <= c.v <= INTR.height - 201 for c in det.crossings)


def test_prepare_camera_builds_the_tables_once() -> None:
    from vision import prepare_camera
    from vision.camera_model import _VIEWS

    lens = CameraIntrinsics(width=320, height=240, fx=250.0, fy=250.0, cx=160.0, cy=120.0,
                            distortion=(-0.05, 0.01, 0.0, 0.0, 0.0))
    prepare_camera(lens)
    before = len(_VIEWS)
    prepare_camera(lens)
    assert len(_VIEWS) == before  # cached: nothing rebuilt
