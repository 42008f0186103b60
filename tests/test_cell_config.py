"""Configuration: defaults run the sim; unknown keys, wrong types and missing files are clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from cell.config import CellConfig, ConfigError, load_config


def test_no_file_means_the_simulated_cell() -> None:
    config = load_config(None)
    assert config == CellConfig()
    assert config.camera.kind == config.arm.kind == config.gun.kind == "sim"


def test_a_valid_file_overrides_defaults(tmp_path: Path) -> None:
    path = tmp_path / "cell.toml"
    path.write_text('[arm]\nkind = "ur"\nhost = "127.0.0.5"\n[motion]\nblend_mm = 5.0\n')
    config = load_config(path)
    assert (config.arm.kind, config.arm.host, config.motion.blend_mm) == ("ur", "127.0.0.5", 5.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[arm]\nhots = "x"\n', r"arm\.hots: unknown key"),
        ("[motion]\ntravel_speed_mm_s = -3\n", r"motion\.travel_speed_mm_s: .*greater than 0"),
        ('[motion]\nblend_mm = "wide"\n', r"motion\.blend_mm"),
        ('[gun]\nkind = "mcu"\n', r"needs gun\.port"),
        ("[envelope]\nbox_min_mm = [0, 0, 0]\nbox_max_mm = [1, -1, 1]\n", "must lie below"),
        ('[nonsense]\nx = 1\n', r"nonsense: unknown key"),
    ],
)
def test_bad_configs_name_the_fault(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "cell.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_config(path)


def test_missing_and_malformed_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
