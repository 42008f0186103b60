"""The ToF depth model: its fit against synthetic board views with a known error, its file form, its
application to depth images, and the camera wrapper that applies it to every frame."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from calibration.board import BoardObservation, BoardSpec
from calibration.depth_fit import BoardSurface, DepthSamples, board_plane_samples, fit_depth_model
from calibration.depth_model import DepthCalibrationError, DepthModel, normalised_pixel_grid
from calibration.depth_points import points_from_depth
from calibration.transforms import apply, make_transform, rot_x
from drivers.depth_correction import DepthCorrectedCamera, corrected_camera
from mocks.rig import default_intrinsics
from vision.capture import CameraIntrinsics, Capture

INTR = default_intrinsics()


def _sensor(z: np.ndarray, x: np.ndarray, y: np.ndarray, *, offset: float = 4.0, scale: float = 0.008,
            wiggle: float = 1.5, period: float = 330.0, tilt: tuple[float, float] = (0.0012, -0.0008)) -> np.ndarray:
    """What a ToF with these errors reports for true z at normalised (x, y): range errors along the ray,
    and a registration tilt in z."""
    L = np.sqrt(1 + x * x + y * y)
    r = z * L
    measured_range = r * (1 + scale) + offset + wiggle * np.sin(2 * np.pi * r / period + 0.7)
    return measured_range / L + z * (tilt[0] * x + tilt[1] * y)


def _views(rng: np.random.Generator, n_per: int = 1500, **errors: object) -> list[DepthSamples]:
    """Tilted planes from 550 to 1050 mm at the image centre and towards its corners, as the depth views
    plan them; 1 mm of pixel noise, whole-mm output, 0.05 mm of plane error per view."""
    views = []
    for k, dist in enumerate(np.arange(550.0, 1051.0, 60.0)):
        for cx, cy in ((0.0, 0.0), (-0.3, -0.2), (0.3, -0.2), (0.3, 0.2), (-0.3, 0.2)):
            n = np.array([0.2 * np.cos(k + cx), 0.2 * np.sin(k + cy), 1.0])
            n /= np.linalg.norm(n)
            x = cx + rng.uniform(-0.15, 0.15, n_per)
            y = cy + rng.uniform(-0.1, 0.1, n_per)
            z = dist / (n[0] * x + n[1] * y + n[2])
            d = np.rint(_sensor(z, x, y, **errors) + rng.normal(0.0, 1.0, n_per))  # type: ignore[arg-type]
            views.append(DepthSamples(d, x, y, z + rng.normal(0.0, 0.05)))
    return views


def test_fit_removes_offset_scale_wiggling_and_tilt() -> None:
    fit = fit_depth_model(_views(np.random.default_rng(1)))
    assert "spline" in fit.chosen and "tilt" in fit.chosen  # the wiggling and the tilt both pay
    z = np.arange(600.0, 1001.0, 25.0)
    for x, y in ((0.0, 0.0), (0.3, 0.2), (-0.3, 0.15)):
        err = fit.model.correct_mm(_sensor(z, np.full_like(z, x), np.full_like(z, y)), x, y) - z
        assert np.max(np.abs(err)) < 0.25, (x, y, np.round(err, 2))
    assert fit.model.sensor_scale == pytest.approx(1.008, abs=5e-4)
    assert fit.model.tilt == pytest.approx((-0.0012, 0.0008), abs=2e-4)
    assert fit.view_bias_max_mm < 0.3 and np.max(np.abs(fit.line_only_view_bias_mm)) > 1.0


def test_a_sensor_without_wiggling_or_tilt_gets_the_straight_line() -> None:
    fit = fit_depth_model(_views(np.random.default_rng(2), wiggle=0.0, tilt=(0.0, 0.0)))
    assert fit.chosen == "line" and fit.model.tilt == (0.0, 0.0) and not fit.model.knots_mm
    assert fit.model.sensor_offset_mm == pytest.approx(4.0, abs=0.3)
    assert fit.model.sensor_scale == pytest.approx(1.008, abs=3e-4)


def test_too_few_views_or_too_narrow_a_range_is_refused() -> None:
    views = _views(np.random.default_rng(3))
    with pytest.raises(DepthCalibrationError, match="at least 6 board views"):
        fit_depth_model(views[:4])
    near = [v for v in views if np.median(v.depth_mm) < 640]
    with pytest.raises(DepthCalibrationError, match="several heights"):
        fit_depth_model(near, min_views=3)


def test_the_model_round_trips_and_malformed_ones_are_refused() -> None:
    model = fit_depth_model(_views(np.random.default_rng(4))).model
    again = DepthModel.from_json(model.to_json())
    d = np.array([600.0, 777.0, 1040.0])
    assert np.allclose(again.correct_mm(d, 0.2, -0.1), model.correct_mm(d, 0.2, -0.1))
    bad = model.to_json()
    bad["line"] = [0.0, 3.0]
    with pytest.raises(DepthCalibrationError, match="scale 3.0 is not plausible"):
        DepthModel.from_json(bad)
    with pytest.raises(DepthCalibrationError, match="missing field.*tilt"):
        DepthModel.from_json({k: v for k, v in model.to_json().items() if k != "tilt"})
    with pytest.raises(DepthCalibrationError, match="knots_mm must be a list of numbers"):
        DepthModel.from_json({**model.to_json(), "knots_mm": ["a"]})


def test_beyond_the_calibrated_range_the_correction_continues_as_its_straight_line() -> None:
    model = fit_depth_model(_views(np.random.default_rng(5))).model
    hi = model.range_mm[1]
    a1 = model.line[1]
    far = np.array([hi + 100.0, hi + 300.0])
    step = model.f(far[1:]) - model.f(far[:1])
    assert step == pytest.approx(a1 * 200.0)  # the line's slope out there
    assert abs(float(model.f(np.array([hi + 1e-6]))[0] - model.f(np.array([hi]))[0])) < 1e-3  # continuous


def test_correct_image_keeps_no_return_and_matches_the_pointwise_correction() -> None:
    model = fit_depth_model(_views(np.random.default_rng(6))).model
    depth = np.full((INTR.height, INTR.width), 700, np.uint16)
    depth[:10, :10] = 0
    out = model.correct_image(depth, model.pixel_maps(INTR))
    assert out.dtype == np.uint16 and np.all(out[:10, :10] == 0)
    rays = normalised_pixel_grid(INTR)
    for v, u in ((360, 640), (100, 1200), (700, 50)):
        expected = model.correct_mm(700.0, rays[v, u, 0], rays[v, u, 1])
        assert abs(int(out[v, u]) - float(expected)) <= 0.5 + 1e-9
    with pytest.raises(DepthCalibrationError, match="does not match the pixel maps"):
        model.correct_image(depth[:100], model.pixel_maps(INTR))
    assert np.array_equal(DepthModel.identity().correct_image(depth, DepthModel.identity().pixel_maps(INTR)), depth)


def _plane_depth(T_camera_board: np.ndarray) -> np.ndarray:
    """The exact z (uint16, whole mm) of the board plane at every pixel."""
    rays = normalised_pixel_grid(INTR)
    n = T_camera_board[:3, 2]
    z = (n @ T_camera_board[:3, 3]) / (rays[..., 0] * n[0] + rays[..., 1] * n[1] + n[2])
    return np.rint(z).astype(np.uint16)


def _board_view(T_camera_board: np.ndarray) -> BoardObservation:
    board = BoardSpec()
    import cv2

    pts = board.corner_points()
    rvec, _ = cv2.Rodrigues(T_camera_board[:3, :3])
    px, _ = cv2.projectPoints(pts, rvec, T_camera_board[:3, 3], INTR.K, INTR.dist_coeffs)
    return BoardObservation(pts, np.asarray(px, dtype=np.float64).reshape(-1, 2))


def test_board_samples_reference_the_plane_and_a_bowed_surface() -> None:
    T = make_transform(rot_x(np.radians(180 + 10)), [-160.0, 100.0, 700.0])
    obs = _board_view(T)
    samples = board_plane_samples(obs, _plane_depth(T), INTR, T)
    assert len(samples) > 500
    assert np.max(np.abs(samples.depth_mm - samples.z_ref_mm)) <= 0.5 + 1e-6
    corners = BoardSpec().corner_points().copy()
    corners[:, 2] = -0.4  # the sheet 0.4 mm nearer the camera (board z points away from it here)
    surface = BoardSurface.from_corners(corners, 9, 6)
    bowed = board_plane_samples(obs, _plane_depth(T), INTR, T, surface=surface)
    assert np.median(bowed.z_ref_mm - samples.z_ref_mm) == pytest.approx(0.4 / abs(T[2, 2]), abs=0.02)
    with pytest.raises(DepthCalibrationError, match="does not match the intrinsics"):
        board_plane_samples(obs, _plane_depth(T)[:100], INTR, T)


def test_points_from_depth_follow_the_pixels_ray() -> None:
    T = make_transform(rot_x(np.radians(180)), [-160.0, 100.0, 650.0])
    obs = _board_view(T)
    cam = points_from_depth(obs.image_points, _plane_depth(T), INTR)
    truth = apply(T, BoardSpec().corner_points())
    assert np.max(np.linalg.norm(cam - truth, axis=1)) < 0.6
    empty = np.zeros((INTR.height, INTR.width), np.uint16)
    assert np.all(np.isnan(points_from_depth(obs.image_points[:2], empty, INTR)))


class _FixedCamera:
    """A CameraPort stub serving one frame; counts enters and exits."""

    def __init__(self, depth: np.ndarray, intrinsics: CameraIntrinsics = INTR) -> None:
        self.frame = Capture(rgb=np.zeros((*depth.shape, 3), np.uint8), depth=depth, intrinsics=intrinsics,
                             serial="CAM-1")
        self.entered = self.exited = 0

    @property
    def serial(self) -> str:
        return "CAM-1"

    def capture(self) -> Capture:
        return self.frame

    def __enter__(self) -> _FixedCamera:
        self.entered += 1
        return self

    def __exit__(self, *exc: object) -> None:
        self.exited += 1


def test_the_camera_wrapper_corrects_every_frame_and_passes_the_rest_through() -> None:
    model = DepthModel(line=(-4.0, 1.0 / 1.008), range_mm=(400.0, 1200.0))
    depth = np.full((INTR.height, INTR.width), 709, np.uint16)
    depth[0, 0] = 0
    inner = _FixedCamera(depth)
    camera = DepthCorrectedCamera(inner, model, INTR)
    with camera as opened:
        frame = opened.capture()
    assert inner.entered == inner.exited == 1 and camera.serial == "CAM-1" and camera.frames_corrected == 1
    centre = frame.depth[int(INTR.cy), int(INTR.cx)]
    assert centre == round((709 - 4.0) / 1.008)
    assert frame.depth[0, 0] == 0 and frame.rgb is inner.frame.rgb and inner.frame.depth[5, 5] == 709
    smaller = replace(INTR, width=640, height=360, cx=320.0, cy=180.0, fx=INTR.fx / 2, fy=INTR.fy / 2)
    half = _FixedCamera(np.full((360, 640), 709, np.uint16), smaller)
    assert DepthCorrectedCamera(half, model, INTR).capture().depth.shape == (360, 640)  # its own size's rays
    assert corrected_camera(inner, None) is inner and corrected_camera(inner, DepthModel.identity()) is inner
