"""The ``rebar-cell detect`` sub-command: JSON output, overlays, bad captures, atomic writing."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import pytest

from cell.detect_command import add_detect_parser, run_detect
from tests.shared_paths import EXAMPLE_CAPTURE

EXAMPLE = EXAMPLE_CAPTURE


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="rebar-cell")
    add_detect_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


@pytest.fixture()
def capture(tmp_path: Path) -> Path:
    if not EXAMPLE.is_dir():
        pytest.skip("shared example capture not present")
    dst = tmp_path / "cap"
    shutil.copytree(EXAMPLE, dst)
    return dst


def test_detect_writes_json_and_overlays(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "out" / "det.json"
    args = _parse(["detect", str(capture), "--json", str(out), "--overlay", str(tmp_path / "ov")])
    assert args.func is run_detect
    assert run_detect(args) == 0
    data = json.loads(out.read_text())
    (entry,) = data["captures"]
    assert entry["capture"] == str(capture)
    assert entry["time_ms"] > 0
    assert len(entry["crossings"]) >= 55
    c = entry["crossings"][0]
    assert set(c) == {"u", "v", "confidence", "xyz_camera_mm", "yaw_deg", "tied", "tied_confidence"}
    assert isinstance(c["tied"], bool) and 0.0 <= c["tied_confidence"] <= 1.0
    assert len(c["xyz_camera_mm"]) == 3 and -90 < c["yaw_deg"] <= 90
    assert len(list((tmp_path / "ov").glob("*.png"))) == 1


def test_seed_method_is_selectable(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "seed.json"
    assert run_detect(_parse(["detect", str(capture), "--json", str(out), "--method", "seed"])) == 0
    assert json.loads(out.read_text())["captures"][0]["crossings"]


def test_a_bad_capture_is_named_and_nothing_is_written(capture: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(capture, broken)
    (broken / "camera.json").write_text("{not json")
    out = tmp_path / "det.json"
    code = run_detect(_parse(["detect", str(capture), str(broken), "--json", str(out)]))
    assert code != 0
    assert "broken" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob(".det.json*"))


def test_a_missing_capture_folder_fails_cleanly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "det.json"
    assert run_detect(_parse(["detect", str(tmp_path / "nope"), "--json", str(out)])) == 2
    assert "nope" in capsys.readouterr().err and not out.exists()


def test_existing_output_is_kept_when_a_capture_is_bad(tmp_path: Path) -> None:
    out = tmp_path / "det.json"
    out.write_text('{"captures": []}')
    assert run_detect(_parse(["detect", str(tmp_path / "nope"), "--json", str(out)])) == 2
    assert out.read_text() == '{"captures": []}'
