"""The firmware stands alone (issue 10): it needs dbc, benchio and its own package, never hil,
plant_sim or the analysis libraries, and installs from the wheel with only the `firmware` extra."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benches" / "aau_back_to_back.toml"
SAMPLES = 400

# Run a module as __main__ with packages made unimportable (an ImportError naming the package).
_BLOCKED_RUN = textwrap.dedent('''
    import importlib.abc, runpy, sys
    BLOCKED = {"hil", "plant_sim", "numpy", "scipy", "control", "matplotlib", "can_remote", "canmatrix"}
    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked: the firmware must not need it")
    sys.meta_path.insert(0, Blocker())
    sys.argv = ["firmware_py", *sys.argv[1:]]
    runpy.run_module("firmware_py", run_name="__main__", alter_sys=True)
''')


def _lockstep_against_a_plant(firmware_cmd: list[str], channel: str, tmp_path: Path, env=None) -> tuple[dict, dict]:
    """The firmware command on ``channel`` in lockstep against a plant of the full environment
    for SAMPLES samples: (plant stats, firmware stats)."""
    fw_stats, plant_stats = tmp_path / "fw.json", tmp_path / "plant.json"
    firmware = subprocess.Popen([*firmware_cmd, "--bus", channel, "--mode", "lockstep", "--bench", str(BENCH),
                                 "--samples", str(SAMPLES), "--stats", str(fw_stats)],
                                cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        plant = subprocess.run([sys.executable, "-m", "plant_sim", "serve", "--bus", channel, "--mode", "lockstep",
                                "--bench", str(BENCH), "--samples", str(SAMPLES), "--stats", str(plant_stats)],
                               cwd=ROOT, capture_output=True, text=True, timeout=180)
        _, fw_err = firmware.communicate(timeout=60)
    finally:
        if firmware.poll() is None:
            firmware.kill()
            firmware.wait()
    assert plant.returncode == 0, plant.stderr
    assert firmware.returncode == 0, fw_err
    return json.loads(plant_stats.read_text()), json.loads(fw_stats.read_text())


def test_the_firmware_runs_with_hil_plant_sim_and_the_analysis_libraries_unimportable(tmp_path):
    blocked = [sys.executable, "-c", _BLOCKED_RUN]
    probe = subprocess.run([*blocked, "--help"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert probe.returncode == 0 and "--bus" in probe.stdout, probe.stderr
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    plant, firmware = _lockstep_against_a_plant(blocked, f"local:layering-{os.getpid()}", tmp_path, env=env)
    assert plant["samples"] == SAMPLES and plant["commands"] == SAMPLES
    assert firmware["samples"] == SAMPLES


def test_the_wheel_with_only_the_firmware_extra_runs_the_firmware_against_a_plant(tmp_path):
    """Build the wheel, install it with the `firmware` extra alone into a fresh virtual
    environment (PyPI), and run its console script on a bus against a plant of this environment."""
    wheels = tmp_path / "wheels"
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--disable-pip-version-check",
                            "-w", str(wheels), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    (wheel,) = wheels.glob("force_bench-*.whl")
    env_dir = tmp_path / "firmware-only"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    install = subprocess.run([str(py), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
                              f"{wheel}[firmware]"], capture_output=True, text=True, timeout=900)
    assert install.returncode == 0, install.stderr[-3000:]
    absent = subprocess.run([str(py), "-c", "import importlib.util as u; print([m for m in ('numpy', 'scipy', "
                             "'control', 'matplotlib') if u.find_spec(m)])"], capture_output=True, text=True)
    assert absent.stdout.strip() == "[]", absent  # only the firmware's dependencies came
    script = env_dir / "bin" / "force-bench-firmware"
    helped = subprocess.run([str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert helped.returncode == 0 and "--profile" in helped.stdout, helped.stderr
    clean_env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    plant, firmware = _lockstep_against_a_plant([str(script)], f"local:wheel-{os.getpid()}", tmp_path, env=clean_env)
    assert plant["samples"] == SAMPLES and plant["commands"] == SAMPLES
    assert firmware["samples"] == SAMPLES


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-v"]))


_DAQ_BLOCKED = textwrap.dedent('''
    import importlib, importlib.abc, pkgutil, sys
    BLOCKED = {"hil", "plant_sim", "scipy", "control", "matplotlib", "can_remote", "canmatrix"}
    class Blocker(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                raise ImportError(f"{name} is blocked: the data acquisition must not need it")
    sys.meta_path.insert(0, Blocker())
    import daq
    for module in pkgutil.iter_modules(daq.__path__):
        importlib.import_module(f"daq.{module.name}")
    print("ok")
''')


def test_the_data_acquisition_needs_neither_hil_nor_plant_sim_nor_the_analysis_libraries():
    """daq/ runs on the rig's bench PC beside the deployed firmware (extra `daq`)."""
    result = subprocess.run([sys.executable, "-c", _DAQ_BLOCKED], capture_output=True, text=True, cwd=ROOT,
                            timeout=60)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr
