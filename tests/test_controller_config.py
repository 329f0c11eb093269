"""controller.toml: SI conversion, choices, and refusal of broken files naming the key."""

import math

import pytest

from firmware_py import DEFAULT_CONTROLLER_CONFIG, LAWS, ConfigError, ControllerConfig, load_controller_config
from firmware_py.controller_config import BAR


@pytest.fixture(scope="module")
def config():
    return load_controller_config()


def test_defaults_are_converted_to_si(config):
    assert config.dt == 1e-3 and config.rate_hz == 1000.0
    assert config.law == "comp1" and config.switch == "spool" and config.feedback == "pressure"
    assert config.force_pi.kp == 6.5e-6 and config.force_pi.ki == 9.8e-4  # table 5.2
    assert config.dp_min == 5 * BAR and config.constant_p_a is None
    assert config.area_a == pytest.approx(math.pi * 0.08**2 / 4)
    assert config.alpha == pytest.approx(0.75)
    assert config.k_v == pytest.approx((100e-3 / 60) / math.sqrt(35 * BAR))
    assert config.k_vc == config.k_v and config.sigma == 1.0
    assert config.ff_lead == pytest.approx(5.8e-3) and config.ff_model == "chambers"


def test_config_error_is_a_value_error_naming_the_key():
    error = ConfigError("loop.law", "bad")
    assert isinstance(error, ValueError) and error.key == "loop.law" and "loop.law" in str(error)


@pytest.mark.parametrize("law", LAWS)
def test_with_law_picks_a_controller_by_name(config, law):
    assert config.with_law(law).law == law


def test_with_law_refuses_an_unknown_law(config):
    with pytest.raises(ConfigError) as info:
        config.with_law("pid")
    assert info.value.key == "loop.law"


def test_with_changes_refuses_unknown_fields(config):
    with pytest.raises(ConfigError, match="gain_kp"):
        config.with_changes(gain_kp=1.0)


def test_with_bench_takes_the_matched_sigma(config, matched_bench):
    assert config.with_bench(matched_bench).sigma == pytest.approx(0.75)


def test_a_config_can_be_built_in_code_and_is_validated(config):
    with pytest.raises(ConfigError) as info:
        config.with_changes(dt=0.01)
    assert info.value.key == "loop.rate_hz"
    with pytest.raises(ConfigError) as info:
        config.with_changes(dp_min=-1.0)
    assert info.value.key == "compensator.dp_min_bar"
    assert isinstance(config.with_changes(dt=0.5e-3), ControllerConfig)


def broken(tmp_path, old: str, new: str):
    text = DEFAULT_CONTROLLER_CONFIG.read_text()
    assert old in text
    path = tmp_path / "controller.toml"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize("old, new, key", [
    ("kp_per_n = 6.5e-6", "", "gains.pi.kp_per_n"),  # missing
    ("kp_per_n = 6.5e-6", 'kp_per_n = "fast"', "gains.pi.kp_per_n"),  # wrong type
    ("kp_per_n = 6.5e-6", "kp_per_n = true", "gains.pi.kp_per_n"),  # a bool is not a number
    ("kp_per_n = 6.5e-6", "kp_per_n = -1.0", "gains.pi.kp_per_n"),  # bad value
    ('law = "comp1"', 'law = "pid"', "loop.law"),
    ('switch = "spool"', "switch = 1", "loop.switch"),
    ("rate_hz = 1000.0", "rate_hz = 100.0", "loop.rate_hz"),
    ("rate_hz = 1000.0", "rate_hz = 1000.0\nrate_khz = 1.0", "loop.rate_khz"),  # unknown (misspelt)
    ("dp_min_bar = 5.0", "dp_min_bar = 0.0", "compensator.dp_min_bar"),
    ("rod_diameter_mm = 40.0", "rod_diameter_mm = 90.0", "bench.rod_diameter_mm"),
    ("tank_pressure_bar = 1.0", "tank_pressure_bar = 300.0", "bench.tank_pressure_bar"),
    ("tracking_per_s = 150.0", "tracking_per_s = 5000.0", "gains.pi.tracking_per_s"),
    ('model = "chambers"', 'model = "exact"', "gains.ff.model"),
    ("pressure_bar = 400.0", "pressure_bar = nan", "limits.pressure_bar"),
    ('feedback = "pressure"', 'feedback = "cell"', "loop.feedback"),  # not tuned yet: refused, said why
    ("idle_force_kn = 0.5", "idle_force_kn = 5.0", "safety.specimen_break.idle_force_kn"),  # not below drop_arm
])
def test_broken_files_raise_config_error_naming_the_key(tmp_path, old, new, key):
    with pytest.raises(ConfigError) as info:
        load_controller_config(broken(tmp_path, old, new))
    assert info.value.key == key
    assert key in str(info.value)


def test_constant_p_a_is_optional_and_converted(tmp_path):
    path = broken(tmp_path, "# constant_p_a_bar = 105.0", "constant_p_a_bar = 105.0")
    assert load_controller_config(path).constant_p_a == pytest.approx(105 * BAR)


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_controller_config(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop\n")
    with pytest.raises(ConfigError, match="TOML"):
        load_controller_config(bad)


def test_overrides_are_applied_and_validated():
    assert load_controller_config(law="ff").law == "ff"
    with pytest.raises(ConfigError):
        load_controller_config(feedback="strain gauge")
