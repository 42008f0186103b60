"""ReplayCamera over capture folders, and `rebar-cell record` recording from it."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from cell.record_command import add_record_parser, next_index, run_record
from drivers.errors import DeviceNotConnectedError, DeviceNotFoundError, DeviceTimeoutError
from drivers.ports import CameraPort
from drivers.replay_camera import ReplayCamera, ReplayExhaustedError
from tests.shared_paths import EXAMPLE_CAPTURE
from vision.capture import CameraIntrinsics, Capture, CaptureError, read_capture, write_capture

EXAMPLE = EXAMPLE_CAPTURE
INTR = CameraIntrinsics(32, 24, 30.0, 30.0, 16.0, 12.0, (0.01, -0.02, 0.0, 0.0, 0.0))


def make_capture(value: int, serial: str = "OAK-TEST-1") -> Capture:
    rgb = np.full((24, 32, 3), value, np.uint8)
    depth = np.full((24, 32), 1000 + value, np.uint16)
    return Capture(rgb=rgb, depth=depth, intrinsics=INTR, serial=serial, timestamp_s=100.0 + value)


@pytest.fixture
def source(tmp_path: Path) -> Path:
    root = tmp_path / "source"
    for name, value in (("b", 2), ("a", 1), ("c", 3)):
        write_capture(root / name, make_capture(value))
    (root / ".staging.xyz").mkdir()  # a half-written capture is never served
    return root


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_record_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["record", *argv])


def test_replay_serves_sorted_folders_then_is_exhausted(source: Path) -> None:
    with ReplayCamera(source) as camera:
        assert isinstance(camera, CameraPort)
        assert camera.serial == "OAK-TEST-1"
        values = [int(camera.capture().rgb[0, 0, 0]) for _ in range(3)]
        with pytest.raises(ReplayExhaustedError, match="no more captures") as info:
            camera.capture()
    assert values == [1, 2, 3]
    assert isinstance(info.value, DeviceTimeoutError)


def test_replay_loops(source: Path) -> None:
    with ReplayCamera(source, loop=True) as camera:
        values = [int(camera.capture().rgb[0, 0, 0]) for _ in range(5)]
    assert values == [1, 2, 3, 1, 2]


def test_replay_keeps_the_recorded_fields(source: Path) -> None:
    with ReplayCamera([source / "c", source / "a"]) as camera:
        first = camera.capture()
    assert first.timestamp_s == 103.0 and first.intrinsics == INTR
    np.testing.assert_array_equal(first.depth, np.full((24, 32), 1003, np.uint16))


def test_replay_of_a_single_capture_folder() -> None:
    with ReplayCamera(EXAMPLE) as camera:
        capture = camera.capture()
        with pytest.raises(ReplayExhaustedError):
            camera.capture()
    assert capture.depth.shape == (480, 640) and capture.serial


def test_replay_errors(tmp_path: Path, source: Path) -> None:
    with pytest.raises(DeviceNotFoundError, match="not a folder"):
        ReplayCamera(tmp_path / "nope").__enter__()
    (tmp_path / "empty").mkdir()
    with pytest.raises(DeviceNotFoundError, match="no capture folders"):
        ReplayCamera(tmp_path / "empty").__enter__()
    with pytest.raises(DeviceNotFoundError, match="missing"):
        ReplayCamera([source / "a", tmp_path / "gone"]).__enter__()
    with pytest.raises(DeviceNotConnectedError):
        ReplayCamera(source).capture()
    (source / "d").mkdir()
    (source / "d" / "camera.json").write_text("{not json")
    with ReplayCamera([source / "a", source / "d"]) as camera:
        camera.capture()
        with pytest.raises(CaptureError, match="missing rgb.png"):
            camera.capture()


def test_record_from_replay_writes_numbered_captures(tmp_path: Path, source: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    args = parse([str(out), "--count", "2", "--camera", "replay", "--source", str(source)])
    assert run_record(args) == 0
    assert sorted(p.name for p in out.iterdir()) == ["0000", "0001"]
    recorded = read_capture(out / "0001")
    original = read_capture(source / "b")
    np.testing.assert_array_equal(recorded.rgb, original.rgb)
    np.testing.assert_array_equal(recorded.depth, original.depth)
    assert recorded.serial == original.serial and recorded.intrinsics == original.intrinsics
    assert "recorded 2 frame(s)" in capsys.readouterr().out
    # Recording again continues the numbering, never overwriting.
    assert run_record(parse([str(out), "--camera", "replay", "--source", str(source)])) == 0
    assert sorted(p.name for p in out.iterdir()) == ["0000", "0001", "0002"]
    assert next_index(out) == 3


def test_record_keeps_what_it_saved_when_the_camera_runs_out(tmp_path: Path, source: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    args = parse([str(out), "--count", "5", "--camera", "replay", "--source", str(source)])
    assert run_record(args) == 1
    assert sorted(p.name for p in out.iterdir()) == ["0000", "0001", "0002"]
    assert "3 of 5 frames saved" in capsys.readouterr().err


def test_record_argument_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run_record(parse([str(tmp_path / "o"), "--camera", "replay"])) == 2
    assert "--source" in capsys.readouterr().err
    assert run_record(parse([str(tmp_path / "o"), "--camera", "replay", "--source", str(tmp_path / "x")])) == 1
    with pytest.raises(SystemExit):
        parse([str(tmp_path / "o"), "--count", "0"])


def test_record_interval_is_respected(tmp_path: Path, source: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sleeps: list[float] = []
    monkeypatch.setattr("cell.record_command.time.sleep", sleeps.append)
    args = parse([str(tmp_path / "o"), "--count", "3", "--interval", "0.5", "--camera", "replay",
                  "--source", str(source)])
    assert run_record(args) == 0
    assert sleeps == [0.5, 0.5]
