"""Test programs on the rig (issue 11, part 2): the firmware loads program files and plays the
one the bench PC selects by id; the bench PC's hold and resume, ProgramStop and a block end's
pause act on it as a test controller does; ProgramStatus reports it; `hil sim/run --program`
and the firmware's --program run the same file; bad files are refused naming the key (exit 2)."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from dbc import BenchCodec
from dbc.frames import ProgramStatus
from firmware_py.program import ProgramLibrary, load_program, read_program
from hil.bus_run import bench_frames, run_on_bus
from hil.closed_loop import controller_config_for
from hil.in_process import run_in_process, run_scenario
from hil.run_arguments import with_program
from hil.scenarios import get_scenario
from benchio.bench_file import load_bench

ROOT = Path(__file__).resolve().parent.parent
DT = 1e-3
PROGRAM = """id = 42
name = "cyclic block test"
[[segment]]
type = "block"
repeat = 1
end = "{end}"
[[segment.segment]]
type = "cyclic"
mean_kn = 5.0
amplitude_kn = 20.0
frequency_hz = 2.0
cycles = 8
[[segment]]
type = "ramp"
to_kn = 0.0
time_s = 0.5
"""


def program_file(tmp_path, end: str = "continue") -> Path:
    path = tmp_path / f"test-{end}.toml"
    path.write_text(PROGRAM.format(end=end))
    return path


def w(s: float) -> float:
    return 0.5 - 0.5 * math.cos(math.pi * min(max(s, 0.0), 1.0))


def rig_run(path: Path, n: int, changes: dict[int, dict], record: bool = False):
    """ff on the spring bench ACTIVE on the program ``path`` (selected by its id), with the bench
    PC's command changed at the given samples."""
    scenario, problem = with_program(get_scenario("ff-sine"), str(path))
    assert problem is None
    config = controller_config_for(scenario)
    command, reference = bench_frames(scenario, config)
    commands, cmd = {}, command
    for k in sorted(changes):
        cmd = dataclasses.replace(cmd, **changes[k])
        commands[k] = cmd
    programs = ProgramLibrary([read_program(path)])
    return run_in_process(config, load_bench(scenario.bench_file), command=command, reference=reference,
                          n_samples=n, commands=commands, record_frames=record, programs=programs)


def test_the_selected_program_file_plays_and_its_blend_fades_into_it(tmp_path):
    path = program_file(tmp_path)
    program = load_program(path, dt=DT)
    run = rig_run(path, 3000, {})
    assert run.first_out.name == "NONE"
    f_ref = run.trace.f_ref
    blend = round(1.0 / DT)  # the bumpless start's blend: the program's own values after it
    assert np.allclose(f_ref[blend:3000], [program.value(k)[0] for k in range(blend, 3000)], atol=1e-6)
    assert abs(run.trace.f_fb[2000:] - f_ref[2000:]).mean() < 500.0  # and the loop follows it


def test_hold_then_active_goes_on_where_the_program_was_held(tmp_path):
    program = load_program(program_file(tmp_path), dt=DT)
    run = rig_run(program_file(tmp_path), 2600, {1200: dict(hold=True), 1500: dict(hold=False)})
    f_ref = run.trace.f_ref  # the commands act in the sample they are sent in
    assert np.allclose(f_ref[:1200][1000:], [program.value(k)[0] for k in range(1000, 1200)], atol=1e-6)
    assert np.all(f_ref[1200:1500] == f_ref[1199])  # HOLD holds the setpoint of the moment
    # ... and ACTIVE again goes on from the program's next sample
    assert np.allclose(f_ref[1500:2500], [program.value(k)[0] for k in range(1200, 2200)], atol=1e-6)


def test_program_stop_tapers_to_zero_and_its_release_tapers_back_in(tmp_path):
    """ProgramStop at sample 2100: the program plays on tapering to 0 N over the stop taper (its
    position stays); released at 3500, the second before the stop plays again rising from 0, and
    the program goes on from where it stopped. The cycles of the tapers are not the program's."""
    program = load_program(program_file(tmp_path), dt=DT)
    n = round(1.0 / DT)  # the stop taper (safety.stop_taper_s)
    run = rig_run(program_file(tmp_path), 5200, {2100: dict(stop_program=True), 3500: dict(stop_program=False)},
                  record=True)
    f_ref = run.trace.f_ref
    value = lambda k: program.value(k)[0]  # noqa: E731
    assert np.allclose(f_ref[2100:3100], [value(2100 + t) * (1 - w(t / n)) for t in range(n)], atol=1e-6)
    assert np.all(f_ref[3100:3500] == 0.0)
    assert np.allclose(f_ref[3500:4500], [value(1100 + t) * w(t / n) for t in range(n)], atol=1e-6)
    assert np.allclose(f_ref[4500:5200], [value(2100 + k) for k in range(700)], atol=1e-6)
    assert run.first_out.name == "NONE"
    codec = BenchCodec()
    statuses = [codec.decode(m, check_counter=False) for m in run.frames
                if m.arbitration_id == codec.frame_id(ProgramStatus)]
    states = [s.state for s in statuses]
    assert states[0] == "running" and {"taper_out", "stopped", "taper_in"} <= set(states)
    assert {s.program_id for s in statuses} == {42}
    stopped = [s.cycles for s in statuses if s.state in ("taper_out", "stopped", "taper_in")]
    assert set(stopped) == {program.cycles_done(2100)} == {4}  # 2.1 s at 2 Hz: the tapers not counted
    assert statuses[-1].cycles == program.cycles_done(2100 + 600)  # the last status, at sample 5100


def test_a_block_end_that_holds_pauses_the_program_until_the_bench_pc_resumes_it(tmp_path):
    path = program_file(tmp_path, end="hold")
    program = load_program(path, dt=DT)
    end = round(8 / 2.0 / DT)  # 8 cycles at 2 Hz
    run = rig_run(path, end + 1200, {end + 500: dict(hold=True), end + 600: dict(hold=False)})
    f_ref = run.trace.f_ref
    assert np.all(f_ref[end:end + 500] == f_ref[end - 1])  # paused at the block's end
    assert np.all(f_ref[end + 500:end + 600] == f_ref[end - 1])  # HOLD: still that value
    assert np.allclose(f_ref[end + 600:end + 1100], [program.value(end + k)[0] for k in range(500)], atol=1e-6)


def test_hil_run_on_the_bus_plays_the_file_as_the_in_process_run_does():
    scenario, problem = with_program(get_scenario("comp1-sine"), str(ROOT / "programs" / "seed-steps.toml"))
    assert problem is None and scenario.reference.program_id == 2
    duration = 0.6
    result = run_on_bus(scenario, bus=f"local:prog-{os.getpid()}", mode="lockstep", duration_s=duration,
                        announce=lambda _: None)
    local = run_scenario(scenario, duration_s=duration)
    np.testing.assert_array_equal(result.trace.u_v, local.trace.u_v)
    assert result.metrics["first_out"] == "none"


def _run(*args, timeout=120):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT, timeout=timeout)


def test_a_broken_or_clashing_program_file_is_refused_naming_it_with_status_2(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text(PROGRAM.format(end="explode"))
    for args in (["-m", "hil", "sim", "ff-sine", "--program", str(broken)],
                 ["-m", "firmware_py", "--bus", "local:never", "--mode", "lockstep", "--program", str(broken)]):
        result = _run(*args)
        assert result.returncode == 2, result.stderr
        assert "segment[0].end" in result.stderr and "Traceback" not in result.stderr
    clash = tmp_path / "clash.toml"
    clash.write_text((ROOT / "programs" / "seed-sine.toml").read_text())
    result = _run("-m", "firmware_py", "--bus", "local:never", "--mode", "lockstep",
                  "--programs", str(ROOT / "programs"), "--program", str(clash))
    assert result.returncode == 2 and "key 'id'" in result.stderr and "seed-sine.toml" in result.stderr


def _seed_sine_run(reference, n: int):
    path = ROOT / "programs" / "seed-sine.toml"
    scenario, problem = with_program(get_scenario("ff-sine"), str(path))
    assert problem is None
    config = controller_config_for(scenario)
    command, _ = bench_frames(scenario, config)
    command = dataclasses.replace(command, program_parameters=True)
    return run_in_process(config, load_bench(scenario.bench_file), command=command, reference=reference,
                          n_samples=n, programs=ProgramLibrary([read_program(path)]))


def test_the_bench_pc_sets_a_programs_parameters_when_it_starts_it():
    """BenchCommand.ProgramParameters = 1: BenchReference's amplitude, frequency and offset are the
    program's [parameters] (seed-sine.toml: a 20 kN, 2 Hz sine about 5 kN instead of its 30, 1, 0)."""
    from dbc import BenchReference

    run = _seed_sine_run(BenchReference(amplitude=20e3, frequency=2.0, offset=5e3), 3000)
    assert run.first_out.name == "NONE"
    blend = round(1.0 / DT)
    k = np.arange(blend, 3000)
    assert np.allclose(run.trace.f_ref[blend:3000], 5e3 + 20e3 * np.sin(2 * np.pi * 2.0 * k * DT), atol=1e-6)


def test_parameters_the_program_refuses_refuse_the_start_and_leave_the_loop_holding():
    from dbc import BenchReference
    from dbc.vocabulary import BenchState

    run = _seed_sine_run(BenchReference(amplitude=20e3, frequency=0.0, offset=0.0), 1500)
    assert run.first_out.name == "NONE"
    assert np.all(run.trace.f_ref[1100:] == run.trace.f_ref[1100])  # never ACTIVE: the force held
    assert run.states[-1] == BenchState.HOLD and BenchState.ACTIVE not in set(run.states)
    assert "refused activate: config" in run.log and "frequency" in run.log
