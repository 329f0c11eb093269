"""The firmware node's safety behaviour, frame by frame, on python-can's in-process virtual bus.

The node's timeouts take the time as an argument (``handle(msg, now)``, ``check_timeouts(now)``),
so these tests set the clock; no test waits for real time. Only ``run()``, the outer loop, reads
the clock itself.
"""

from __future__ import annotations

import io
import itertools
import math
import time

import can
import pytest

from dbc import BenchCodec, BenchCommand, BenchReference, ControllerStatus, TransducerSample, ValveCommand
from firmware_py.controller_config import load_controller_config
from firmware_py.node import (
    FAULT_BENCH_PC_TIMEOUT,
    FAULT_NON_FINITE,
    FAULT_SENSOR_TIMEOUT,
    FirmwareNode,
)
from plant_sim.model import null_pressures

_channels = itertools.count()


@pytest.fixture
def rig(bench):
    """(node, bench-side bus, bench-side codec): the node in realtime mode on a private channel."""
    channel = f"node-test-{next(_channels)}"
    node_bus = can.Bus(interface="virtual", channel=channel)
    bench_bus = can.Bus(interface="virtual", channel=channel)
    config = load_controller_config().with_bench(bench)
    node = FirmwareNode(node_bus, config, mode="realtime", log=io.StringIO())
    yield node, bench_bus, BenchCodec()
    node_bus.shutdown()
    bench_bus.shutdown()


def _rest_sample(bench, k, **changes):
    p_a, p_b = null_pressures(bench)
    values = dict(sample_index=k, p_a=p_a, p_b=p_b, p_s=bench.p_s, p_t=bench.p_t, x_p=0.0, v_p=0.0, x_v=0.0,
                  f_cell=0.0)
    values.update(changes)
    return TransducerSample(**values)


def _deliver(node, bus, messages, now):
    for msg in messages:
        bus.send(msg)
    while (msg := node.bus.recv(0.0)) is not None:
        node.handle(msg, now)


def _sent(bus, codec):
    frames = []
    while (msg := bus.recv(0.0)) is not None:
        frames.append(codec.decode(msg, check_counter=False))
    return frames


def _enable(node, bus, codec, now=0.0, law="pi"):
    _deliver(node, bus, [codec.encode(BenchReference(amplitude=0.0, frequency=1.0)),
                         codec.encode(BenchCommand(enable=True, law=law, reference_mode="scenario",
                                                   scenario_id=1))], now)


def _commands(frames):
    return [f for f in frames if isinstance(f, ValveCommand)]


def test_standby_answers_every_sample_with_valve_zero_driver_off(rig, bench):
    node, bus, codec = rig
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 0)), now=0.0)
    [cmd] = _commands(_sent(bus, codec))
    assert cmd == ValveCommand(u_v=0.0, enable=False, sample_index=0)


def test_enabled_node_steps_once_per_sample_and_echoes_its_index(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    for k in range(3):
        _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, k)), now=0.001 * k)
    cmds = _commands(_sent(bus, codec))
    assert [c.sample_index for c in cmds] == [0, 1, 2]
    assert all(c.enable for c in cmds)
    assert node.samples == 3


def test_a_repeated_sample_gets_the_same_answer_without_a_second_step(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 0)), now=0.0)
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 0)), now=0.5)
    first, again = _commands(_sent(bus, codec))
    assert first == again and node.samples == 1


def test_no_valid_sample_for_three_periods_commands_valve_zero_and_a_fault(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 0)), now=0.0)
    _sent(bus, codec)
    node.check_timeouts(now=0.0025)  # 2.5 periods: still fine
    assert node.state == "running"
    node.check_timeouts(now=0.0031)
    frames = _sent(bus, codec)
    assert node.state == "fault" and node.fault_code == FAULT_SENSOR_TIMEOUT
    assert _commands(frames)[-1] == ValveCommand(u_v=0.0, enable=False, sample_index=0)
    status = [f for f in frames if isinstance(f, ControllerStatus)][-1]
    assert status.state == "fault" and status.fault_code == FAULT_SENSOR_TIMEOUT


def test_corrupted_sensor_frames_are_dropped_and_never_acted_on(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    hydraulic, motion, force = codec.encode_sensors(_rest_sample(bench, 0))
    hydraulic.data[3] ^= 0x10  # a flipped bit: the CRC no longer matches
    _deliver(node, bus, [hydraulic, motion, force], now=0.0)
    assert _commands(_sent(bus, codec)) == []
    assert node.frame_errors >= 1 and node.state == "running"
    assert "dropped" in node.log.getvalue()
    node.check_timeouts(now=0.01)  # nothing valid came, and the loop has not started yet:
    assert node.state == "running"  # the sensor timeout counts from the loop's first sample


def test_a_non_finite_reading_latches_a_fault_with_valve_zero(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 0)), now=0.0)
    _sent(bus, codec)
    node.on_sample(_rest_sample(bench, 1, p_a=math.nan))  # as if a decoder let one through
    cmds = _commands(_sent(bus, codec))
    assert cmds and all(c == ValveCommand(u_v=0.0, enable=False, sample_index=1) for c in cmds)
    assert node.state == "fault" and node.fault_code == FAULT_NON_FINITE
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 2)), now=0.002)
    [cmd] = _commands(_sent(bus, codec))
    assert cmd.u_v == 0.0 and not cmd.enable  # latched until the bench PC resets it


def test_a_silent_bench_pc_stops_the_loop(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec, now=0.0)
    faulted_at = None
    for k in range(600):  # samples keep coming every 1 ms; the bench PC said nothing after t = 0
        now = 0.001 * k
        _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, k)), now=now)
        node.check_timeouts(now)
        if node.state == "fault":
            faulted_at = now
            break
    assert node.fault_code == FAULT_BENCH_PC_TIMEOUT
    assert faulted_at == pytest.approx(0.5, abs=0.0015)
    assert _commands(_sent(bus, codec))[-1].u_v == 0.0


def test_fault_reset_by_the_bench_pc_returns_to_standby(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    node.on_sample(_rest_sample(bench, 0, p_a=math.nan))
    assert node.state == "fault"
    _deliver(node, bus, [codec.encode(BenchCommand(enable=False, law="pi", reset_fault=True))], now=0.1)
    assert node.state == "standby" and node.fault_code == 0


def test_shutdown_sends_valve_zero_and_stopped(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 0)), now=0.0)
    _sent(bus, codec)
    node.shutdown()
    frames = _sent(bus, codec)
    assert _commands(frames)[-1] == ValveCommand(u_v=0.0, enable=False, sample_index=0)
    assert [f for f in frames if isinstance(f, ControllerStatus)][-1].state == "stopped"


def test_firmware_cli_refuses_a_broken_config_naming_the_key(tmp_path):
    import subprocess
    import sys

    from firmware_py.controller_config import DEFAULT_CONTROLLER_CONFIG

    broken = tmp_path / "controller.toml"
    broken.write_text(DEFAULT_CONTROLLER_CONFIG.read_text().replace("rate_hz = 1000.0", 'rate_hz = "fast"'))
    result = subprocess.run([sys.executable, "-m", "firmware_py", "--bus", "remote:127.0.0.1:9", "--config",
                             str(broken)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert "rate_hz" in result.stderr and "Traceback" not in result.stderr


def test_disabling_the_loop_commands_valve_zero_at_once_and_for_repeats(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    for k in range(3):
        _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, k, p_a=60e5)), now=0.001 * k)
    assert _commands(_sent(bus, codec))[-1].u_v != 0.0  # the loop was pushing
    _deliver(node, bus, [codec.encode(BenchCommand(enable=False, law="pi"))], now=0.003)
    assert _commands(_sent(bus, codec)) == [ValveCommand(u_v=0.0, enable=False, sample_index=2)]
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 2, p_a=60e5)), now=0.004)  # a repeat
    assert _commands(_sent(bus, codec)) == [ValveCommand(u_v=0.0, enable=False, sample_index=2)]
    assert node.state == "standby"


def test_a_sample_index_going_backwards_is_a_fault_not_a_crash(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    for k in (100, 101, 102):
        _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, k)), now=0.001 * k)
    _sent(bus, codec)
    _deliver(node, bus, codec.encode_sensors(_rest_sample(bench, 0)), now=0.2)
    assert node.state == "fault"
    assert all(c.u_v == 0.0 and not c.enable for c in _commands(_sent(bus, codec)))


def test_after_a_fault_reset_enable_must_go_low_before_the_loop_runs_again(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec)
    node.on_sample(_rest_sample(bench, 0, p_a=math.nan))
    assert node.state == "fault"
    both = BenchCommand(enable=True, law="pi", reset_fault=True, reference_mode="scenario", scenario_id=1)
    _deliver(node, bus, [codec.encode(both)], now=0.1)
    assert node.state == "standby"  # reset, but not re-armed by the same (level) Enable
    _deliver(node, bus, [codec.encode(BenchCommand(enable=True, law="pi", reference_mode="scenario",
                                                   scenario_id=1))], now=0.2)
    assert node.state == "standby"
    _deliver(node, bus, [codec.encode(BenchCommand(enable=False, law="pi"))], now=0.3)
    _enable(node, bus, codec, now=0.4)
    assert node.state == "running"


def test_an_exception_in_the_loop_ends_in_valve_zero_and_a_stopped_status(rig, bench):
    node, bus, codec = rig
    _enable(node, bus, codec, now=time.monotonic())  # run() reads the real clock

    class BrokenLaw:
        def reset(self, f_measured=0.0):
            pass

        def step(self, *args):
            raise ZeroDivisionError("a bug in the law")

    node.controller = BrokenLaw()
    for msg in codec.encode_sensors(_rest_sample(bench, 0)):
        bus.send(msg)
    assert node.run() == 1
    frames = _sent(bus, codec)
    assert _commands(frames)[-1] == ValveCommand(u_v=0.0, enable=False, sample_index=0)
    assert [f for f in frames if isinstance(f, ControllerStatus)][-1].state == "stopped"
    assert "ZeroDivisionError" in node.log.getvalue()
