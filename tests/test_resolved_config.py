"""The resolved configuration a runner hands the firmware: written and read back to the same value."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py.controller_config import ConfigError
from firmware_py.resolved_config import read_resolved_config, write_resolved_config
from hil.closed_loop import controller_config_for
from hil.scenarios import SCENARIOS

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenarios_configuration_reads_back_identical(name, tmp_path):
    config = controller_config_for(SCENARIOS[name], supply_pa=100e5)
    assert read_resolved_config(write_resolved_config(config, tmp_path / "c.json")) == config


def _broken(tmp_path, edit) -> Path:
    config = controller_config_for(SCENARIOS["ff-sine"])
    path = write_resolved_config(config, tmp_path / "c.json")
    document = json.loads(path.read_text())
    edit(document["config"])
    path.write_text(json.dumps(document))
    return path


@pytest.mark.parametrize("edit, key", [
    (lambda c: c["force_pi"].pop("kp"), "force_pi.kp"),
    (lambda c: c["safety"]["force"].update(upper_action="explode"), "safety.force.upper_action"),
    (lambda c: c.update(dt="fast"), "dt"),
    (lambda c: c["limits"].update(spare=1.0), "limits.spare"),
    (lambda c: c["safety"]["supply_window"].update(high=[0.9]), "safety.supply_window.high"),
])
def test_a_broken_file_names_the_key(tmp_path, edit, key):
    with pytest.raises(ConfigError) as info:
        read_resolved_config(_broken(tmp_path, edit))
    assert info.value.key == key


def test_the_firmware_refuses_a_broken_file_with_status_2_naming_the_key(tmp_path):
    path = _broken(tmp_path, lambda c: c.update(law="pid"))
    done = subprocess.run([sys.executable, "-m", "firmware_py", "--bus", "local:resolved-x", "--resolved-config",
                           str(path)], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert done.returncode == 2 and "law" in done.stderr and "Traceback" not in done.stderr, done.stderr
