"""The sim renderer draws exact geometry through the real lens, and its truth matches what it draws."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from scipy.optimize import brentq

from calibration.transforms import apply, invert, make_transform, rot_x
from mocks.mat import GUN_CLEARANCE_MM, ClutterBox, Layer, Mat, MatSpec, build_mat
from mocks.render_shading import Lighting
from mocks.renderer import RenderedView, render_mat
from mocks.tof_artefacts import (
    MATERIAL_BOTTOM_BAR,
    MATERIAL_CLUTTER,
    MATERIAL_FORMWORK,
    MATERIAL_TOP_BAR,
    SurfaceInfo,
    ToFArtefacts,
)
from motion.poses import tool_down_pose
from vision.capture import CameraIntrinsics

# Strong barrel distortion so that pinhole mistakes show up as several pixels at the image edge.
INTR = CameraIntrinsics(width=320, height=240, fx=230.0, fy=230.6, cx=163.0, cy=118.5,
                        distortion=(-0.16, 0.05, 0.0006, -0.0004, -0.01))
LIGHT = Lighting((0.3, 0.2, 0.93))


@pytest.fixture(scope="module")
def mat() -> Mat:
    spec = MatSpec(length_x_mm=1400, width_y_mm=1000, clutter_count=0, seed=11, angle_jitter_deg=0.8)
    return build_mat(spec, make_transform(np.eye(3), [300.0, -200.0, -600.0]))


@pytest.fixture(scope="module")
def T_base_camera(mat: Mat) -> np.ndarray:
    T_mat_cam = tool_down_pose([700.0, 500.0, mat.tie_height_mm + 650.0], 0.4)
    T_mat_cam = T_mat_cam @ make_transform(rot_x(np.radians(6.0)), [0, 0, 0])
    return mat.T_base_mat @ T_mat_cam


@pytest.fixture(scope="module")
def clean(mat: Mat, T_base_camera: np.ndarray) -> RenderedView:
    return render_mat(mat, T_base_camera, INTR, ToFArtefacts.none(), np.random.default_rng(0), lighting=LIGHT)


def _pixel_ray_camera(u: float, v: float) -> np.ndarray:
    """An independent pixel -> ray: OpenCV's iterative undistortion, run to convergence."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-14)
    xy = cv2.undistortPoints(np.array([[[u, v]]], float), INTR.K, INTR.dist_coeffs, criteria=crit).ravel()
    return np.array([xy[0], xy[1], 1.0])


def _cylinder_depth(C: np.ndarray, D: np.ndarray, start: np.ndarray, end: np.ndarray, r: float) -> float:
    """z-depth (D has z = 1 in camera) of the first point of C + tD within r of the axis, by root finding."""
    a = (end - start) / np.linalg.norm(end - start)

    def dist(t: float) -> float:
        p = C + t * D - start
        return float(np.linalg.norm(p - (p @ a) * a)) - r

    # Closest approach of the ray to the axis, then the entry root before it.
    w = C - start
    dp, wp = D - (D @ a) * a, w - (w @ a) * a
    t_close = -(wp @ dp) / (dp @ dp)
    assert dist(t_close) < 0, "sample pixel's ray does not pass through the bar"
    return brentq(dist, 1.0, t_close, xtol=1e-9)


def test_bar_depth_equals_analytic_cylinder_depth(mat: Mat, T_base_camera: np.ndarray,
                                                   clean: RenderedView) -> None:
    gbuf = clean.gbuffer
    assert gbuf is not None
    T_mat_cam = invert(mat.T_base_mat) @ T_base_camera
    rng = np.random.default_rng(3)
    rows, cols = np.nonzero(gbuf.material == MATERIAL_TOP_BAR)
    picks = rng.choice(len(rows), 40, replace=False)
    for k in picks:
        v, u = int(rows[k]), int(cols[k])
        bar = mat.bars[gbuf.object_index[v, u]]
        D = T_mat_cam[:3, :3] @ _pixel_ray_camera(u, v)
        z = _cylinder_depth(T_mat_cam[:3, 3], D, bar.start_mm, bar.end_mm, bar.diameter_mm / 2)
        assert gbuf.depth_mm[v, u] == pytest.approx(z, abs=1e-3)
        assert abs(int(clean.depth[v, u]) - z) <= 0.5 + 1e-6


def test_formwork_depth_is_the_plane(mat: Mat, T_base_camera: np.ndarray, clean: RenderedView) -> None:
    gbuf = clean.gbuffer
    assert gbuf is not None
    T_mat_cam = invert(mat.T_base_mat) @ T_base_camera
    rows, cols = np.nonzero(gbuf.material == MATERIAL_FORMWORK)
    for k in np.linspace(0, len(rows) - 1, 25).astype(int):
        v, u = int(rows[k]), int(cols[k])
        D = T_mat_cam[:3, :3] @ _pixel_ray_camera(u, v)
        t = -T_mat_cam[2, 3] / D[2]
        assert gbuf.depth_mm[v, u] == pytest.approx(t, abs=1e-3)


def test_all_four_layers_are_visible(clean: RenderedView) -> None:
    gbuf = clean.gbuffer
    assert gbuf is not None
    assert np.count_nonzero(gbuf.material == MATERIAL_BOTTOM_BAR) > 200
    assert np.count_nonzero(gbuf.material == MATERIAL_TOP_BAR) > 2000


def test_truth_crossings_land_on_their_upper_bar(mat: Mat, clean: RenderedView) -> None:
    gbuf = clean.gbuffer
    assert gbuf is not None
    crossings = clean.truth["crossings"]
    assert len(crossings) >= 15
    for c in crossings:
        u, v = round(c["u"]), round(c["v"])
        assert gbuf.material[v, u] == MATERIAL_TOP_BAR
        assert gbuf.object_index[v, u] == mat.crossings[c["crossing_index"]].upper_bar


def test_truth_tie_point_projects_to_u_tie(mat: Mat, T_base_camera: np.ndarray, clean: RenderedView) -> None:
    T_cam_mat = invert(invert(mat.T_base_mat) @ T_base_camera)
    for c in clean.truth["crossings"]:
        xyz = np.array(c["xyz_camera_mm"])
        pix, _ = cv2.projectPoints(xyz.reshape(1, 1, 3), np.zeros(3), np.zeros(3), INTR.K, INTR.dist_coeffs)
        assert pix.ravel() == pytest.approx([c["u_tie"], c["v_tie"]], abs=1e-3)
        tie = mat.crossings[c["crossing_index"]].tie_point_mm
        assert xyz == pytest.approx(apply(T_cam_mat, tie), abs=1e-2)
        assert c["bar_width_px"] == pytest.approx(
            INTR.fx * mat.bars[mat.crossings[c["crossing_index"]].upper_bar].diameter_mm / xyz[2], rel=0.25)


def test_truth_crossing_is_where_projected_axes_meet(mat: Mat, T_base_camera: np.ndarray,
                                                     clean: RenderedView) -> None:
    """Independent check: densely projected axis polylines intersect at the truth (u, v)."""
    T_cam_mat = invert(invert(mat.T_base_mat) @ T_base_camera)
    for c in clean.truth["crossings"][:8]:
        cr = mat.crossings[c["crossing_index"]]
        curves = []
        for bar_i in (cr.upper_bar, cr.lower_bar):
            bar = mat.bars[bar_i]
            s0 = (cr.tie_point_mm - bar.start_mm) @ bar.direction
            s = np.linspace(s0 - 40, s0 + 40, 801)
            pts = apply(T_cam_mat, bar.start_mm + s[:, None] * bar.direction)
            pix, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), INTR.K, INTR.dist_coeffs)
            curves.append(pix.reshape(-1, 2))
        gap = np.linalg.norm(curves[0][:, None, :] - curves[1][None, :, :], axis=2)
        i, j = np.unravel_index(np.argmin(gap), gap.shape)
        meet = (curves[0][i] + curves[1][j]) / 2
        assert meet == pytest.approx([c["u"], c["v"]], abs=0.05)


def test_distortion_matches_projectpoints_at_the_image_edge(mat: Mat, T_base_camera: np.ndarray,
                                                            clean: RenderedView) -> None:
    """Points on top of the bars, projected with cv2.projectPoints, land on those bars' pixels,
    including near the corners where the pinhole projection is several pixels off."""
    gbuf = clean.gbuffer
    assert gbuf is not None
    T_cam_mat = invert(invert(mat.T_base_mat) @ T_base_camera)
    checked, pinhole_off = 0, 0
    for i, bar in enumerate(mat.bars):
        if bar.layer != Layer.TOP_UPPER:
            continue
        s = np.linspace(0, 1, 400)[:, None]
        tops = bar.start_mm + s * (bar.end_mm - bar.start_mm) + [0, 0, bar.diameter_mm / 2]
        cam = apply(T_cam_mat, tops)
        pix, _ = cv2.projectPoints(cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), INTR.K, INTR.dist_coeffs)
        pix = pix.reshape(-1, 2)
        pin = (cam[:, :2] / cam[:, 2:3]) * [INTR.fx, INTR.fy] + [INTR.cx, INTR.cy]
        r = np.hypot(pix[:, 0] - INTR.cx, pix[:, 1] - INTR.cy)
        for (u, v), (pu, pv), z, rad in zip(pix, pin, cam[:, 2], r, strict=True):
            col, row = round(u), round(v)
            if not (3 <= col < INTR.width - 3 and 3 <= row < INTR.height - 3) or rad < 120:
                continue
            assert gbuf.object_index[row, col] == i
            assert gbuf.depth_mm[row, col] == pytest.approx(z, abs=1.0)
            checked += 1
            pinhole_off += np.hypot(pu - u, pv - v) > 3.0
    assert checked > 50
    assert pinhole_off > 20  # the test would catch a renderer that ignored the distortion


def test_clutter_box_occludes_crossings(mat: Mat, T_base_camera: np.ndarray, clean: RenderedView) -> None:
    target = clean.truth["crossings"][len(clean.truth["crossings"]) // 2]
    cr = mat.crossings[target["crossing_index"]]
    box = ClutterBox(np.array([cr.tie_point_mm[0], cr.tie_point_mm[1], mat.tie_height_mm]), (120.0, 90.0, 80.0),
                     0.3, (30, 160, 220))
    cluttered = dataclasses.replace(mat, clutter=(box,))
    view = render_mat(cluttered, T_base_camera, INTR, ToFArtefacts.none(), np.random.default_rng(0),
                      lighting=LIGHT)
    gbuf = view.gbuffer
    assert gbuf is not None
    listed = {c["crossing_index"] for c in view.truth["crossings"]}
    assert cr.index not in listed
    assert view.truth["occluded_crossings"] >= 1
    u, v = round(target["u_tie"]), round(target["v_tie"])
    assert gbuf.material[v, u] == MATERIAL_CLUTTER
    # The box's top face is 80 mm above the tie point, nearer to the camera.
    assert gbuf.depth_mm[v, u] < target["xyz_camera_mm"][2] - 40
    assert len(listed) >= len(clean.truth["crossings"]) - 6


def test_truth_is_json_and_has_the_example_fields(clean: RenderedView) -> None:
    import json

    truth = json.loads(json.dumps(clean.truth))
    for key in ("crossings", "T_mat_camera", "T_base_camera", "top_depth_mm_median", "rebar_diameters_mm",
                "hard", "occluded_crossings"):
        assert key in truth
    for key in ("u", "v", "xyz_camera_mm", "u_tie", "v_tie", "bar_width_px", "crossing_index"):
        assert key in truth["crossings"][0]
    assert truth["rebar_diameters_mm"] == [12, 16]
    assert truth["hard"] is False


def test_images_are_registered_and_plausible(clean: RenderedView) -> None:
    assert clean.rgb.shape == (240, 320, 3) and clean.rgb.dtype == np.uint8
    assert clean.depth.shape == (240, 320) and clean.depth.dtype == np.uint16
    assert np.all(clean.depth > 0)  # a clean render of a scene that fills the view has no holes
    gbuf = clean.gbuffer
    assert gbuf is not None
    bars = clean.rgb[gbuf.material == MATERIAL_TOP_BAR].astype(float)
    # Rust is red-brown: red channel above blue on average (BGR order).
    assert bars[:, 2].mean() > bars[:, 0].mean() + 20
    assert clean.rgb.std() > 15


def test_camera_below_formwork_is_rejected(mat: Mat) -> None:
    with pytest.raises(ValueError, match="above the formwork"):
        render_mat(mat, mat.T_base_mat @ tool_down_pose([500, 500, -50]), INTR, ToFArtefacts.none(),
                   np.random.default_rng(0))


# --- ToF artefacts -------------------------------------------------------------------------------

def _flat(depth_mm: float, shape: tuple[int, int] = (300, 400), material: int = MATERIAL_FORMWORK,
          specular: float = 0.0) -> tuple[np.ndarray, SurfaceInfo, np.ndarray]:
    depth = np.full(shape, depth_mm)
    surface = SurfaceInfo(np.full(shape, material, np.uint8), np.full(shape, specular, np.float32),
                          np.ones(shape, np.float32))
    return depth, surface, np.full((*shape, 3), 255, np.uint8)


def test_artefact_noise_follows_range() -> None:
    art = ToFArtefacts.standard()
    for z in (600.0, 1400.0):
        depth, surface, rgb = _flat(z)
        out = art.apply(depth, surface, rgb, np.random.default_rng(1))
        valid = out > 0
        assert np.std(out[valid] - z) == pytest.approx(float(art.noise_sigma_mm(z)), rel=0.08)
        assert abs(np.mean(out[valid] - z)) < 0.05


def test_artefact_dropouts_match_their_fractions() -> None:
    depth, surface, rgb = _flat(1000.0, (600, 800))
    art = dataclasses.replace(ToFArtefacts.standard(), clump_dropout_fraction=0.0)
    zeros = np.mean(art.apply(depth, surface, rgb, np.random.default_rng(2)) == 0)
    assert zeros == pytest.approx(art.dropout_fraction, rel=0.15)
    assert np.mean(ToFArtefacts.hard().apply(depth, surface, rgb, np.random.default_rng(2)) == 0) > 0.03


def test_clean_artefacts_change_nothing() -> None:
    depth, surface, rgb = _flat(900.0)
    out = ToFArtefacts.none().apply(depth, surface, rgb, np.random.default_rng(0))
    assert np.array_equal(out, depth)


def test_flying_pixels_lie_between_foreground_and_background() -> None:
    depth, surface, rgb = _flat(1500.0, (100, 100))
    depth[:, :50] = 1000.0
    art = dataclasses.replace(ToFArtefacts.none(), flying_pixel_probability=1.0)
    out = art.apply(depth, surface, rgb, np.random.default_rng(0))
    edge = out[:, 49:51]
    assert np.all((edge >= 1000.0) & (edge <= 1500.0))
    assert np.mean((edge > 1001.0) & (edge < 1499.0)) > 0.9
    assert np.array_equal(out[:, :48], depth[:, :48]) and np.array_equal(out[:, 52:], depth[:, 52:])


def test_glints_on_bars_drop_out_but_not_on_formwork() -> None:
    art = ToFArtefacts.standard()
    for material, expect_hole in ((MATERIAL_TOP_BAR, True), (MATERIAL_FORMWORK, False)):
        depth, surface, rgb = _flat(800.0, (50, 50), material=material, specular=0.95)
        out = dataclasses.replace(art, dropout_fraction=0.0, clump_dropout_fraction=0.0).apply(
            depth, surface, rgb, np.random.default_rng(0))
        assert np.all(out == 0) if expect_hole else np.all(out > 0)


def test_sunlit_patches_are_large_blobs() -> None:
    depth, surface, rgb = _flat(1000.0, (480, 640))
    art = dataclasses.replace(ToFArtefacts.none(), sunlit_patches=2)
    lost = art.apply(depth, surface, rgb, np.random.default_rng(5)) == 0
    n, _, stats, _ = cv2.connectedComponentsWithStats(lost.astype(np.uint8))
    assert 1 <= n - 1 <= 4
    assert stats[1:, cv2.CC_STAT_AREA].max() > 3000


def test_hard_render_loses_more_depth_than_standard(mat: Mat, T_base_camera: np.ndarray) -> None:
    lost = {}
    for name, art in (("standard", ToFArtefacts.standard()), ("hard", ToFArtefacts.hard())):
        view = render_mat(mat, T_base_camera, INTR, art, np.random.default_rng(4), lighting=LIGHT)
        lost[name] = float(np.mean(view.depth == 0))
        assert view.truth["hard"] is (name == "hard")
    assert 0.002 < lost["standard"] < 0.1
    assert lost["hard"] > 2 * lost["standard"]


def test_bad_artefact_knobs_are_rejected() -> None:
    with pytest.raises(ValueError, match="dropout_fraction"):
        ToFArtefacts(dropout_fraction=1.5)
    with pytest.raises(ValueError, match="same size|share one size"):
        depth, surface, rgb = _flat(1000.0, (10, 10))
        ToFArtefacts.standard().apply(depth[:5], surface, rgb, np.random.default_rng(0))


def test_shadows_fall_where_the_sun_ray_meets_a_caster(mat: Mat) -> None:
    from mocks.render_shadows import shadow_factor

    sun = np.array([0.3, 0.2, 0.93])
    sun /= np.linalg.norm(sun)
    bar = next(b for b in mat.bars if b.layer == Layer.TOP_UPPER)
    box = ClutterBox(np.array([300.0, 300.0, mat.tie_height_mm]), (100.0, 80.0, 60.0), 0.2, (30, 160, 220))
    lone = dataclasses.replace(mat, bars=(bar,), clutter=(box,))
    mid = (bar.start_mm + bar.end_mm) / 2
    on_floor = mid - (mid[2] / sun[2]) * sun  # the sun ray from here grazes the bar's axis
    across = np.array([-bar.direction[1], bar.direction[0], 0.0])
    box_top = box.centre_mm + np.array([0, 0, 60.0])
    under_box = box_top - (box_top[2] / sun[2]) * sun
    points = np.array([on_floor, on_floor + across * bar.diameter_mm * 3, on_floor - across * bar.diameter_mm * 3,
                       under_box, under_box + np.array([400.0, 0, 0])])
    origin = np.array([0.0, 0.0, 2000.0])
    n = len(points)
    lit = shadow_factor(np.full(n, MATERIAL_FORMWORK, np.uint8), np.full(n, -1, np.int32), np.ones(n),
                        points - origin, origin, lone, sun)
    assert lit == pytest.approx([0.0, 1.0, 1.0, 0.0, 1.0], abs=0.02)
    # The same floor point is lit if the bar is not there.
    bare = dataclasses.replace(lone, bars=(), clutter=())
    assert shadow_factor(np.full(n, MATERIAL_FORMWORK, np.uint8), np.full(n, -1, np.int32), np.ones(n),
                         points - origin, origin, bare, sun) == pytest.approx(np.ones(n))


def test_neighbouring_bars_of_one_layer_that_touch_are_both_drawn(mat: Mat, T_base_camera: np.ndarray) -> None:
    """Two bars of one layer crossing in an X (heavy jitter): each shows up right next to the crossing."""
    z = next(b for b in mat.bars if b.layer == Layer.TOP_UPPER).start_mm[2]
    centre = np.array([700.0, 500.0, z])
    bars = []
    for angle in (0.25, -0.25):
        d = np.array([np.cos(angle), np.sin(angle), 0.0])
        bars.append(dataclasses.replace(mat.bars[0], layer=Layer.TOP_UPPER, start_mm=centre - 600 * d,
                                        end_mm=centre + 600 * d, diameter_mm=16.0))
    x_mat = dataclasses.replace(mat, bars=tuple(bars), clutter=(), crossings=())
    view = render_mat(x_mat, T_base_camera, INTR, ToFArtefacts.none(), np.random.default_rng(0), lighting=LIGHT)
    gbuf = view.gbuffer
    assert gbuf is not None
    T_cam_mat = invert(invert(mat.T_base_mat) @ T_base_camera)
    for i, bar in enumerate(bars):
        for along in (-60.0, -35.0, 35.0, 60.0):
            top = centre + along * bar.direction + np.array([0, 0, 8.0])
            pix, _ = cv2.projectPoints(apply(T_cam_mat, top).reshape(1, 1, 3), np.zeros(3), np.zeros(3), INTR.K,
                                       INTR.dist_coeffs)
            u, v = np.round(pix.ravel()).astype(int)
            assert gbuf.object_index[v, u] == i


def test_crossings_beside_clutter_are_listed_but_not_tieable(mat: Mat, T_base_camera: np.ndarray,
                                                             clean: RenderedView) -> None:
    """A low box 30 mm (in plan) from a crossing: the picture still shows the crossing, so the truth
    lists it, flagged as one the gun's nose (60 mm) can't reach; crossings far from the box stay tieable."""
    target = clean.truth["crossings"][len(clean.truth["crossings"]) // 2]
    cr = mat.crossings[target["crossing_index"]]
    box = ClutterBox(np.array([cr.tie_point_mm[0] + 80.0, cr.tie_point_mm[1], mat.tie_height_mm]),
                     (100.0, 100.0, 25.0), 0.0, (30, 160, 220))
    assert box.plan_distance_mm(cr.tie_point_mm[None, :2])[0] == pytest.approx(30.0)
    crossings = tuple(dataclasses.replace(c, occluded=bool(box.plan_distance_mm(c.tie_point_mm[None, :2])[0]
                                                           <= GUN_CLEARANCE_MM)) for c in mat.crossings)
    cluttered = dataclasses.replace(mat, clutter=(box,), crossings=crossings)
    view = render_mat(cluttered, T_base_camera, INTR, ToFArtefacts.none(), np.random.default_rng(0),
                      lighting=LIGHT)
    listed = {c["crossing_index"]: c for c in view.truth["crossings"]}
    assert cr.index in listed and listed[cr.index]["tieable"] is False
    far = [c for i, c in listed.items() if box.plan_distance_mm(mat.crossings[i].tie_point_mm[None, :2])[0] > 200]
    assert far and all(c["tieable"] for c in far)
