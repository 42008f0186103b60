"""The capture format: round trip, the other renderer's example, and every kind of bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.shared_paths import EXAMPLE_CAPTURE
from vision.capture import CameraIntrinsics, Capture, CaptureError, read_capture, write_capture
from vision.scoring import read_truth

EXAMPLE = EXAMPLE_CAPTURE


def _capture(width: int = 64, height: int = 48) -> Capture:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    depth = rng.integers(500, 1500, (height, width), dtype=np.uint16)
    depth[0, 0] = 0
    intr = CameraIntrinsics(width, height, 50.0, 51.0, width / 2, height / 2, (0.01, -0.02, 0.0, 0.0, 0.0))
    return Capture(rgb, depth, intr, serial="S1", timestamp_s=12.5, T_base_camera=np.eye(4))


def test_round_trip(tmp_path: Path) -> None:
    original = _capture()
    folder = write_capture(tmp_path / "c0", original, sidecars={"truth.json": {"crossings": []}})
    loaded = read_capture(folder)
    np.testing.assert_array_equal(loaded.rgb, original.rgb)
    np.testing.assert_array_equal(loaded.depth, original.depth)
    assert loaded.intrinsics == original.intrinsics
    assert (loaded.serial, loaded.timestamp_s) == ("S1", 12.5)
    assert read_truth(folder) == {"crossings": []}  # a sidecar, never a field of the capture
    assert not hasattr(loaded, "truth")
    np.testing.assert_array_equal(loaded.T_base_camera, np.eye(4))


def test_write_never_overwrites_and_leaves_no_partial_folder(tmp_path: Path) -> None:
    write_capture(tmp_path / "c0", _capture())
    with pytest.raises(FileExistsError):
        write_capture(tmp_path / "c0", _capture())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c0"]


@pytest.mark.skipif(not EXAMPLE.is_dir(), reason="shared example capture not present")
def test_reads_the_other_renderers_example() -> None:
    capture = read_capture(EXAMPLE)
    assert capture.rgb.shape == (480, 640, 3) and capture.depth.dtype == np.uint16
    truth = read_truth(EXAMPLE)
    assert truth is not None and len(truth["crossings"]) > 0
    assert capture.T_base_camera is None


def _saved(tmp_path: Path) -> Path:
    return write_capture(tmp_path / "c", _capture())


def test_missing_file(tmp_path: Path) -> None:
    folder = _saved(tmp_path)
    (folder / "depth.png").unlink()
    with pytest.raises(CaptureError, match="missing depth.png"):
        read_capture(folder)


def test_not_a_folder(tmp_path: Path) -> None:
    with pytest.raises(CaptureError, match="no such directory"):
        read_capture(tmp_path / "nothing")


def test_depth_of_wrong_dtype(tmp_path: Path) -> None:
    folder = _saved(tmp_path)
    cv2.imwrite(str(folder / "depth.png"), np.full((48, 64), 100, np.uint8))
    with pytest.raises(CaptureError, match="uint16"):
        read_capture(folder)


def test_rgb_with_one_channel(tmp_path: Path) -> None:
    folder = _saved(tmp_path)
    cv2.imwrite(str(folder / "rgb.png"), np.zeros((48, 64), np.uint8))
    with pytest.raises(CaptureError, match="3 channels"):
        read_capture(folder)


def test_sizes_differ(tmp_path: Path) -> None:
    folder = _saved(tmp_path)
    cv2.imwrite(str(folder / "rgb.png"), np.zeros((40, 64, 3), np.uint8))
    with pytest.raises(CaptureError, match="registered at the same size"):
        read_capture(folder)


def test_all_zero_depth(tmp_path: Path) -> None:
    folder = _saved(tmp_path)
    cv2.imwrite(str(folder / "depth.png"), np.zeros((48, 64), np.uint16))
    with pytest.raises(CaptureError, match="all zeros"):
        read_capture(folder)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.pop("fx"), "missing field"),
        (lambda d: d.update(fx=-5.0), "focal lengths must be positive"),
        (lambda d: d.update(width=0), "width and height must be positive"),
        (lambda d: d.update(cx=1e6), "principal point"),
        (lambda d: d.update(fy="big"), "fy must be a number"),
        (lambda d: d.update(distortion=[0.1, 0.2]), "distortion needs"),
        (lambda d: d.update(width=32), "camera.json says 32x48"),
    ],
)
def test_nonsensical_camera_json(tmp_path: Path, change, message: str) -> None:  # type: ignore[no-untyped-def]
    folder = _saved(tmp_path)
    data = json.loads((folder / "camera.json").read_text())
    change(data)
    (folder / "camera.json").write_text(json.dumps(data))
    with pytest.raises(CaptureError, match=message):
        read_capture(folder)


def test_camera_json_not_json(tmp_path: Path) -> None:
    folder = _saved(tmp_path)
    (folder / "camera.json").write_text("{width: 3")
    with pytest.raises(CaptureError, match="not valid JSON"):
        read_capture(folder)


def test_extra_fields_are_ignored(tmp_path: Path) -> None:
    folder = _saved(tmp_path)
    data = json.loads((folder / "camera.json").read_text())
    data["model"] = "future field"
    (folder / "camera.json").write_text(json.dumps(data))
    assert read_capture(folder).intrinsics.width == 64


def test_copy_of_example_without_truth_still_reads(tmp_path: Path) -> None:
    if not EXAMPLE.is_dir():
        pytest.skip("shared example capture not present")
    target = tmp_path / "example"
    shutil.copytree(EXAMPLE, target)
    (target / "truth.json").unlink()
    assert read_capture(target).depth.shape == (480, 640) and read_truth(target) is None


def test_sidecars_are_written_with_the_capture_and_checked(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="sidecar name"):
        write_capture(tmp_path / "c1", _capture(), sidecars={"pose.json": {}})
    assert not (tmp_path / "c1").exists() and not list(tmp_path.iterdir())
    folder = write_capture(tmp_path / "c2", _capture(), sidecars={"truth.json": [1, 2]})
    with pytest.raises(CaptureError, match="expected a JSON object"):
        read_truth(folder)
    (folder / "truth.json").write_text("{not json")
    with pytest.raises(CaptureError, match="not valid JSON"):
        read_truth(folder)
