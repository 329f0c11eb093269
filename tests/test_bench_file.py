"""The bench file: derived values, and refusal of broken files naming the key (exit status 2)."""

import math
import subprocess
import sys

import pytest

from benchio.bench_file import DEFAULT_BENCH, BenchFileError, load_bench


def test_areas_are_derived_from_the_diameters(bench):
    assert bench.area_a == pytest.approx(math.pi * 0.08**2 / 4)
    assert bench.area_b == pytest.approx(math.pi * (0.08**2 - 0.04**2) / 4)
    assert bench.alpha == pytest.approx(0.75)
    assert bench.k_v == pytest.approx((100e-3 / 60) / math.sqrt(35e5))
    assert bench.p_s == 250e5 and bench.beta == 8000e5


def test_matched_valve_file_changes_sigma_only(bench, matched_bench):
    assert matched_bench.sigma == pytest.approx(bench.alpha)
    assert matched_bench.k_vb == pytest.approx(bench.alpha * bench.k_v)
    assert matched_bench.replace(sigma=1.0) == bench


def _broken(tmp_path, text):
    path = tmp_path / "bench.toml"
    path.write_text(text)
    return path


def _default_text():
    return DEFAULT_BENCH.read_text()


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda t: t.replace("stroke_mm = 700.0", ""), "cylinder.stroke_mm"),
        (lambda t: t.replace("moving_mass_kg = 730.0", 'moving_mass_kg = "heavy"'), "mechanics.moving_mass_kg"),
        (lambda t: t.replace("chamber_volume_a_at_center_l = 1.910", "chamber_volume_a_at_center_l = -1.0"),
         "cylinder.chamber_volume_a_at_center_l"),
        (lambda t: t.replace("flow_path_ratio = 1.0", "flow_path_ratio = 0.0"), "valve.flow_path_ratio"),
        (lambda t: t.replace("flow_path_ratio = 1.0", "flow_path_ratio = true"), "valve.flow_path_ratio"),
        (lambda t: t.replace("damping = 1.0 ", "dampnig = 1.0 "), "valve.dampnig"),
        (lambda t: t.replace("chamber_volume_a_at_center_l = 1.910", "chamber_volume_a_at_center_l = 1.0"),
         "cylinder.chamber_volume_a_at_center_l"),
        (lambda t: t.replace("low_pressure_bar = 30.0", ""), "supply.low_pressure_bar"),
        (lambda t: t.replace("low_pressure_bar = 30.0", "low_pressure_bar = 300.0"), "supply.low_pressure_bar"),
        (lambda t: t.replace("low_pressure_bar = 30.0", "low_pressure_bar = 1.0"), "supply.low_pressure_bar"),
        (lambda t: t.replace("power_time_constant_s = 0.3", "power_time_constant_s = 0.0"),
         "supply.power_time_constant_s"),
        (lambda t: t.replace("loss_time_constant_s = 0.03", ""), "supply.loss_time_constant_s"),
        (lambda t: t.replace("loss_time_constant_s = 0.03", "loss_time_constant_ms = 30.0"),
         "supply.loss_time_constant_ms"),
        (lambda t: t.replace("external_a_m3_per_s_pa = 0.0", "external_a_m3_per_s_pa = -1e-12"),
         "leakage.external_a_m3_per_s_pa"),
        (lambda t: t.replace("external_b_m3_per_s_pa = 0.0", ""), "leakage.external_b_m3_per_s_pa"),
    ],
)
def test_broken_file_names_the_key(tmp_path, edit, key):
    path = _broken(tmp_path, edit(_default_text()))
    with pytest.raises(BenchFileError) as info:
        load_bench(path)
    assert info.value.key == key
    assert key in str(info.value)


def test_power_unit_and_external_leakage_keys_are_read_in_si(bench):
    assert (bench.p_low, bench.tau_power, bench.tau_loss) == (30e5, 0.3, 0.03)
    assert (bench.c_a_ext, bench.c_b_ext) == (0.0, 0.0)


def test_replace_keeps_the_low_pressure_between_tank_and_supply(bench):
    assert bench.replace(p_s=100e5).p_low == 30e5
    with pytest.raises(BenchFileError) as info:
        bench.replace(p_s=20e5)
    assert info.value.key == "supply.low_pressure_bar"


def test_cli_refuses_broken_file_with_status_2(tmp_path):
    path = _broken(tmp_path, _default_text().replace("flow_path_ratio = 1.0", "flow_path_ratio = -0.75"))
    result = subprocess.run(
        [sys.executable, "-m", "plant_sim", "step", "--valve", "0.1", "--bench", str(path)],
        capture_output=True, text=True,
    )
    assert result.returncode == 2
    assert "valve.flow_path_ratio" in result.stderr
    assert "Traceback" not in result.stderr


def test_invalid_toml_is_refused(tmp_path):
    with pytest.raises(BenchFileError, match="not valid TOML"):
        load_bench(_broken(tmp_path, "[cylinder\n"))
