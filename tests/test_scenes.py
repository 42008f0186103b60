"""Random scenes, the dataset writer, and the sim camera port."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calibration.transforms import invert, rotation_angle_deg
from drivers.errors import DeviceNotConnectedError
from drivers.ports import CameraPort
from mocks.mat import MatSpec, build_mat
from mocks.renderer import RenderedView
from mocks.rig import SimRig
from mocks.scenes import (
    ASTM_A615_DIAMETERS_MM,
    EN_10080_DIAMETERS_MM,
    INDEX_FILE,
    MIN_BAR_PX,
    MIN_RANGE_MM,
    generate_suite,
    main,
    random_intrinsics,
    random_scene,
    random_tied,
)
from mocks.sim_camera import MatScene, SceneRenderer, SimCamera
from mocks.tof_artefacts import ToFArtefacts
from motion.poses import tool_down_pose
from vision.capture import CameraIntrinsics, read_capture
from vision.scoring import read_truth


@pytest.mark.parametrize("suite", ["standard", "hard"])
def test_random_scenes_stay_in_their_ranges(suite: str) -> None:
    rng = np.random.default_rng(8)
    for _ in range(12):
        mat, T_base_camera, intr, art = random_scene(rng, suite)
        T_mat_camera = invert(mat.T_base_mat) @ T_base_camera
        height = T_mat_camera[2, 3] - mat.tie_height_mm
        assert 500.0 <= height <= 1100.0
        # Optical axis (camera z) against straight down (mat -z).
        tilt = np.degrees(np.arccos(-T_mat_camera[2, 2]))
        assert tilt <= 12.0 + 1e-9
        assert (intr.width, intr.height) in ((1280, 720), (640, 480))
        s = mat.spec
        assert 10.0 <= s.upper_diameter_mm <= 32.0 and 10.0 <= s.lower_diameter_mm <= 32.0
        assert 100.0 <= s.upper_spacing_mm <= 300.0 and 100.0 <= s.lower_spacing_mm <= 300.0
        assert 150.0 <= s.bottom_drop_mm <= 260.0
        assert art.hard_suite is (suite == "hard")
        # The camera looks at the mat: its optical axis meets the top mat inside the mat's footprint.
        reach = height / -T_mat_camera[2, 2]
        hit = T_mat_camera[:3, 3] + reach * T_mat_camera[:3, 2]
        assert 0 < hit[0] < s.length_x_mm and 0 < hit[1] < s.width_y_mm


def test_wide_scenes_cover_the_physical_range() -> None:
    """The wide suite draws what docs/vision.md promises: bar sizes 6-57 mm per family, spacings
    50-400 mm (never under the clear spacing), crossings at 60-120 degrees, 400-1500 mm, tilt to 15
    degrees, clutter from a few mm to a few hundred (never nearer the camera than its range)."""
    rng = np.random.default_rng(21)
    diameters, skews, heights, clutter_heights = set(), [], [], []
    sizes = set(EN_10080_DIAMETERS_MM + ASTM_A615_DIAMETERS_MM)
    for _ in range(60):
        mat, T_base_camera, intr, art = random_scene(rng, "wide")
        s = mat.spec
        T_mat_camera = invert(mat.T_base_mat) @ T_base_camera
        height = T_mat_camera[2, 3] - mat.tie_height_mm
        assert 400.0 - 1e-9 <= height <= 1500.0
        assert np.degrees(np.arccos(-T_mat_camera[2, 2])) <= 15.0 + 1e-9
        assert {s.upper_diameter_mm, s.lower_diameter_mm} <= sizes
        for d, spacing in ((s.upper_diameter_mm, s.upper_spacing_mm), (s.lower_diameter_mm, s.lower_spacing_mm)):
            assert max(50.0, d + max(25.0, d)) - 1e-9 <= spacing <= 400.0
        # A station low enough to resolve the thinnest bar.
        assert min(s.upper_diameter_mm, s.lower_diameter_mm) * intr.fx / height >= MIN_BAR_PX - 1e-9
        assert abs(s.skew_deg) <= 30.0 and not art.hard_suite
        for box in mat.clutter:
            assert box.size_mm[2] <= max(3.0, height - MIN_RANGE_MM) + 1e-9
            clutter_heights.append(box.size_mm[2])
        diameters |= {s.upper_diameter_mm, s.lower_diameter_mm}
        skews.append(abs(s.skew_deg))
        heights.append(height)
    assert {6.0, 40.0} <= diameters and max(diameters) >= 43.0
    assert max(skews) > 20.0 and min(heights) < 600.0 and max(heights) > 1300.0
    assert min(clutter_heights) < 10.0 and max(clutter_heights) > 100.0


def test_a_share_of_crossings_is_tied() -> None:
    rng = np.random.default_rng(3)
    mat, _, _, _ = random_scene(rng, "standard")
    shares = [len(random_tied(np.random.default_rng(k), mat, "standard")) / len(mat.crossings) for k in range(20)]
    assert min(shares) < 0.25 and max(shares) > 0.75


def test_random_lens_distortion_is_monotonic_and_varied() -> None:
    rng = np.random.default_rng(2)
    k1 = [random_intrinsics(rng).distortion[0] for _ in range(40)]
    assert min(k1) < -0.03 and max(k1) > 0.03  # both barrel and pincushion


def test_unknown_suite_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown scene suite 'sunny'.*standard, hard"):
        random_scene(np.random.default_rng(0), "sunny")
    with pytest.raises(ValueError, match="unknown scene suite"):
        generate_suite("sunny", tmp_path / "x", count=1)
    assert not (tmp_path / "x").exists()


def test_dataset_reads_back_with_truth(tmp_path: Path) -> None:
    out = tmp_path / "ds"
    paths = generate_suite("standard", out, count=2, seed=5)
    index = json.loads((out / INDEX_FILE).read_text())
    assert index["count"] == 2 and len(index["scenes"]) == 2
    assert index["total_crossings"] == sum(e["crossings"] for e in index["scenes"])
    for path, entry in zip(paths, index["scenes"], strict=True):
        cap = read_capture(path)
        truth = read_truth(path)
        assert truth is not None
        assert len(truth["crossings"]) == entry["crossings"]
        assert truth["suite"] == "standard"
        assert (cap.intrinsics.width, cap.intrinsics.height) == (entry["width"], entry["height"])
        assert cap.T_base_camera is not None and cap.T_base_flange is not None
        assert np.allclose(cap.T_base_flange @ SimRig().T_flange_camera, cap.T_base_camera)
        assert np.allclose(np.array(truth["T_base_camera"]), cap.T_base_camera)
        assert np.mean(cap.depth > 0) > 0.8
    # Same seed, same scene: regenerating one is reproducible.
    again = generate_suite("standard", tmp_path / "again", count=1, seed=5)
    assert np.array_equal(read_capture(again[0]).rgb, read_capture(paths[0]).rgb)


def test_dataset_never_overwrites(tmp_path: Path) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "something").write_text("x")
    with pytest.raises(FileExistsError, match="not empty"):
        generate_suite("hard", tmp_path / "full", count=1)
    assert main(["--suite", "hard", "--out", str(tmp_path / "full"), "--count", "1"]) == 2


# --- the sim camera ------------------------------------------------------------------------------

def _camera(clock_value: float = 12.5) -> tuple[SimCamera, np.ndarray, SimRig]:
    rig = SimRig(intrinsics=CameraIntrinsics(width=160, height=120, fx=120.0, fy=120.0, cx=80.0, cy=60.0,
                                             distortion=(-0.05, 0.01, 0.0, 0.0, 0.0)))
    mat = build_mat(MatSpec(clutter_count=0), rig.T_base_mat)
    T_mat_flange = tool_down_pose([600.0, 400.0, mat.tie_height_mm + 700.0], 0.2)
    flange = rig.T_base_mat @ T_mat_flange
    cam = SimCamera(MatScene(mat, ToFArtefacts.standard()), lambda: flange, rig.T_flange_camera, rig.intrinsics,
                    serial="SIM-1", clock=lambda: clock_value, seed=3)
    return cam, flange, rig


def test_sim_camera_is_a_camera_port() -> None:
    cam, _, _ = _camera()
    assert isinstance(cam, CameraPort)
    assert isinstance(MatScene(build_mat(MatSpec())), SceneRenderer)
    assert cam.serial == "SIM-1"


def test_sim_camera_refuses_capture_when_closed() -> None:
    cam, _, _ = _camera()
    with pytest.raises(DeviceNotConnectedError, match="not open"):
        cam.capture()
    with cam:
        cam.capture()
    with pytest.raises(DeviceNotConnectedError):
        cam.capture()


def test_sim_camera_renders_from_flange_times_hand_eye() -> None:
    cam, flange, rig = _camera()
    seen: list[np.ndarray] = []

    class Spy:
        def render(self, T_base_camera: np.ndarray, intrinsics: CameraIntrinsics,
                   rng: np.random.Generator) -> RenderedView:
            seen.append(T_base_camera)
            return cam_scene.render(T_base_camera, intrinsics, rng)

    cam_scene = cam._scene
    spy_cam = SimCamera(Spy(), lambda: flange, rig.T_flange_camera, rig.intrinsics, serial="SIM-1",
                        clock=lambda: 12.5, seed=3)
    with spy_cam:
        cap = spy_cam.capture()
    expected = flange @ rig.T_flange_camera
    assert np.allclose(seen[0], expected)
    assert cap.T_base_camera is None  # the true camera pose is the simulator's, never the capture's
    assert cap.T_base_flange is not None and np.allclose(cap.T_base_flange, flange)
    assert rotation_angle_deg(expected[:3, :3], flange[:3, :3]) > 1.0  # hand-eye is not identity
    assert cap.serial == "SIM-1" and cap.timestamp_s == 12.5
    assert cap.intrinsics == rig.intrinsics
    assert spy_cam.last_truth is not None and spy_cam.last_truth["crossings"]


def test_sim_camera_noise_is_seeded() -> None:
    a, _, _ = _camera()
    b, _, _ = _camera()
    with a, b:
        fa, fb = a.capture(), b.capture()
        fa2 = a.capture()
    assert np.array_equal(fa.depth, fb.depth)
    assert not np.array_equal(fa.depth, fa2.depth)  # a new frame has new noise
