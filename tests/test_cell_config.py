"""Configuration: defaults run the sim; each device kind validates its own keys; types are strict; a real
arm needs its site described; unknown keys, wrong types and missing files are clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from cell.compose import REGISTRY, load_config, parse_config
from cell.config import ConfigError
from cell.registry import BuildContext, DeviceRegistry
from drivers.settings import McuGunSettings, RelayGunSettings, URArmSettings

SITE = ('[envelope]\nbox_min_mm = [150.0, -800.0, -420.0]\nbox_max_mm = [1250.0, 800.0, 800.0]\n'
        '[mat]\noutline_base_mm = [[300.0, -400.0], [1000.0, -400.0], [1000.0, 400.0]]\ntop_z_mm = -330.0\n')


def test_no_file_means_the_simulated_cell() -> None:
    config = load_config(None)
    assert config == parse_config({})
    assert config.camera.kind == config.arm.kind == config.gun.kind == "sim"
    assert config.is_fully_simulated and config.envelope is None and config.mat is None


def test_a_valid_file_overrides_defaults_and_picks_the_kinds_model(tmp_path: Path) -> None:
    path = tmp_path / "cell.toml"
    path.write_text('[arm]\nkind = "ur"\nhost = "127.0.0.5"\n[motion]\nblend_mm = 5.0\n[gun]\nkind = "relay"\n'
                    'port = "/dev/ttyUSB0"\n' + SITE)
    config = load_config(path)
    assert isinstance(config.arm, URArmSettings) and isinstance(config.gun, RelayGunSettings)
    assert (config.arm.host, config.motion.blend_mm, config.gun.pulse_s) == ("127.0.0.5", 5.0, 0.35)
    assert not config.is_fully_simulated
    assert parse_config(config.model_dump(mode="json")) == config  # a run's snapshot reads back the same


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[arm]\nhots = "x"\n', r"arm\.hots: unknown key"),
        ("[motion]\ntravel_speed_mm_s = -3\n", r"motion\.travel_speed_mm_s: .*greater than 0"),
        ('[motion]\nblend_mm = "wide"\n', r"motion\.blend_mm"),
        ('[motion]\ntravel_speed_mm_s = "250"\n', r"motion\.travel_speed_mm_s: Input should be a valid number"),
        ("[motion]\ntravel_speed_mm_s = inf\n", r"motion\.travel_speed_mm_s: Input should be a finite number"),
        ("[motion]\nat_pose_tolerance_mm = 1000\n", r"at_pose_tolerance_mm: Input should be less than or equal to 2"),
        ("[sim]\nmat_seed = true\n", r"sim\.mat_seed: Input should be a valid integer"),
        ('[gun]\nkind = "mcu"\n', r"gun\.port: Field required"),
        ('[gun]\nkind = "relay"\nport = "/dev/x"\nack_timeout_s = 1.0\n', r"gun\.ack_timeout_s: unknown key"),
        ('[gun]\nkind = "laser"\n', r"gun\.kind = 'laser' is unknown; the kinds are mcu, relay, sim, sim-mcu"),
        ("[envelope]\nbox_min_mm = [0, 0, 0]\nbox_max_mm = [1, -1, 1]\n", "must lie below"),
        ("[envelope]\nbox_min_mm = [0, 0, 0]\nbox_max_mm = [1, 1, 1]\nmin_height_above_mat_mm = -500\n",
         r"min_height_above_mat_mm: Input should be greater than or equal to -20"),
        ('[nonsense]\nx = 1\n', r"nonsense: unknown key"),
        ('[arm]\nkind = "ur"\nhost = "10.0.0.2"\n', r"real arm: the configuration must describe its site with "
                                                    r"\[envelope\] and \[mat\]"),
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
    with pytest.raises(ConfigError, match="is a folder"):
        load_config(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_a_registry_without_the_simulator_has_no_defaults_and_no_sim_section() -> None:
    """The real kinds alone: the cell can't start without naming its devices, and [sim] is unknown."""
    from cell.device_kinds import register_real_kinds

    real = DeviceRegistry()
    register_real_kinds(real)
    assert real.kinds("gun") == ("mcu", "relay") and "sim" not in REGISTRY.kinds("arm")[:1]
    with pytest.raises(ConfigError, match=r"camera: Field required"):
        real.parse({})
    with pytest.raises(ConfigError, match=r"sim"):
        real.parse({"sim": {"mat_seed": 3}})


def test_a_kind_registers_once_and_must_fit_its_role() -> None:
    registry = DeviceRegistry()

    def build(settings: object, context: BuildContext) -> object:
        return settings

    registry.register("gun", McuGunSettings, build)
    with pytest.raises(ValueError, match="registered twice"):
        registry.register("gun", McuGunSettings, build)
    with pytest.raises(ValueError, match="must subclass CameraSettings"):
        registry.register("camera", McuGunSettings, build)
