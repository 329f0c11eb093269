"""Fault injection through the public API: plant faults against the physics, sensor and bus
faults against the truth, schedule parsing and its errors, determinism."""

import dataclasses
import functools
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import BenchCodec, TransducerSample, ValveCommand
from dbc.database import load_database
from dbc.e2e_protection import crc_is_valid
from benchio.bench_file import BAR, L_PER_MIN
from plant_sim.faults import KINDS, SENSORS, Fault, FaultInjector, FaultSchedule, FaultScheduleError
from plant_sim.model import null_pressures
from plant_sim.simulator import BatchPlant, PlantSimulator, rest_state

DT = 1e-3
DB = load_database()
ID = {m.name: m.frame_id for m in DB.messages}
DATA_ID = {m.name: int(m.dbc.attributes["E2EDataID"].value) for m in DB.messages}


def _injector(*texts, dt=DT, seed=0):
    return FaultInjector(FaultSchedule.from_cli(texts), dt=dt, seed=seed)


def _reading(k):
    """A made-up transducer sample that changes every k (SI)."""
    return TransducerSample(sample_index=k, p_a=80e5 + 20e5 * math.sin(1e-3 * k), p_b=100e5 + 20e5 * math.cos(k),
                            p_s=250e5, p_t=1e5, x_p=0.1 * math.sin(7e-4 * k), v_p=0.05 * math.sin(k),
                            x_v=0.01 * math.cos(k), f_cell=5e3 * math.sin(0.3 * k))


_CODEC = BenchCodec()


@functools.cache
def _sensor_frames(k):
    return tuple(_CODEC.encode_sensors(_reading(k)))


def _frames(k):
    """Sample k's three sensor frames as the plant sends them (the same message objects each call)."""
    return list(_sensor_frames(k))


def _names(messages):
    return [DB.get_message_by_frame_id(m.arbitration_id).name if m.arbitration_id in ID.values()
            else hex(m.arbitration_id) for m in messages]


# --- plant faults ---------------------------------------------------------------------------

def test_specimen_break_releases_a_preloaded_spring_as_f_over_m_predicts(bench):
    """Held at x0 against the spring by the chamber pressures; the break leaves F = -k_s x0 unbalanced."""
    b = bench.replace(b_v=0.0, f_c=0.0, f_s=0.0)  # no friction: the first instant is F/M alone
    x0 = -0.05
    p_a, p_b = null_pressures(b, p_l=-b.k_s * x0 / b.area_a)  # F_L = -k_s x0 (eqs 4.25, 4.35-4.36)
    dt = 1e-4
    plant = PlantSimulator(b, dt=dt, state=rest_state(b, x_p=x0, p_a=p_a, p_b=p_b))
    plant.step(0.0)
    assert abs(plant.state[3]) < 1e-9  # in equilibrium before the break
    injector = _injector("specimen_break@0.0001", dt=dt)
    injector.before_step(1, plant, 0.0)
    assert (plant.bench.k_s, plant.bench.b_p) == (0.0, 0.0)
    sample = plant.step(0.0)
    assert sample.f_cell == 0.0
    force = b.k_s * x0  # p_B A_B - p_A A_A, now unopposed (toward -x_p)
    # v(dt) = F/M dt (1 - k_h dt^2 / 6M): the hydraulic spring's correction is 4e-5 here
    assert sample.v_p == pytest.approx(force / b.mass * dt, rel=8.5e-5)  # measured 4.2e-5


def test_specimen_break_is_permanent_and_zeroes_the_cell_force(bench):
    plant = PlantSimulator(bench)
    injector = _injector("specimen_break@0.05")
    forces = []
    for k in range(200):
        forces.append(plant.step(injector.before_step(k, plant, 0.1)).f_cell)
    assert all(f != 0.0 for f in forces[1:50]) and all(f == 0.0 for f in forces[50:])


def test_stuck_spool_holds_x_v_while_u_v_changes_and_resumes(bench):
    plant = PlantSimulator(bench)
    injector = _injector("spool_stuck@0.03:until_s=0.08")
    x_v = []
    for k in range(120):
        u = 0.4 * math.sin(2 * math.pi * 10 * k * DT)
        plant.step(injector.before_step(k, plant, u))
        x_v.append(plant.state[0])
        if 30 <= k < 80:
            assert plant.spool_stuck and plant.state[1] == 0.0
    assert len(set(x_v[29:80])) == 1 and x_v[29] != 0.0  # frozen at its position at 30 ms
    assert len(set(x_v[80:90])) == 10 and not plant.spool_stuck  # moves again


def test_the_batch_path_sticks_the_spool_too(bench):
    batch, stuck, free = BatchPlant([bench, bench]), PlantSimulator(bench), PlantSimulator(bench)
    for k in range(150):
        if k == 40:
            batch.set_spool_stuck([True, False])
            stuck.set_spool_stuck(True)
        u = 0.5 * math.sin(k * 0.05)
        batch.step(u)
        stuck.step(u)
        free.step(u)
    for column, alone in ((0, stuck), (1, free)):
        got = np.array([c[column] for c in batch.state])
        assert np.allclose(got, alone.state, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("path", ["a", "b"])
def test_an_external_leak_drains_its_chamber_at_beta_over_v_times_the_leak_flow(bench, path):
    """Valve closed, at rest: dp/dt = -beta / V c (p - p_T) at the first instant."""
    flow = 2.0  # l/min at 100 bar
    c = flow * L_PER_MIN / (100 * BAR)
    dt = 1e-5
    plant = PlantSimulator(bench, dt=dt)
    _injector(f"leak_external@0:path={path},flow_l_min_at_100_bar={flow}", dt=dt).before_step(0, plant, 0.0)
    assert getattr(plant.bench, f"c_{path}_ext") == c and plant.bench.c_le == 0.0
    index, volume = (4, bench.v_a0) if path == "a" else (5, bench.v_b0)
    p0 = plant.state[index]
    plant.step(0.0)
    rate = (plant.state[index] - p0) / dt
    assert rate == pytest.approx(-bench.beta / volume * c * (p0 - bench.p_t), rel=2e-5)  # measured <= 9.2e-6
    other = plant.state[9 - index]
    assert abs(other - (rest_state(bench)[9 - index])) < 1e-3 * abs(rate * dt)  # the other barely moves


def test_the_stiffest_external_leak_the_bench_file_allows_is_integrated_stably(bench):
    """c = 1e-6 m^3/(s Pa): beta c / V_A = 4e5 1/s; the stiffness estimate takes enough sub-steps."""
    plant = PlantSimulator(bench.replace(c_a_ext=1e-6))
    samples = [plant.step(0.0) for _ in range(300)]
    assert all(math.isfinite(v) for s in samples for v in (s.p_a, s.p_b, s.x_p, s.v_p))
    # chamber A sits at tank up to the displacement flow through the leak, v_p A_A / c (< 0.02 bar)
    assert all(abs(s.p_a - bench.p_t) < 2e3 for s in samples[5:])


def test_an_internal_leak_flows_from_the_higher_to_the_lower_chamber(bench):
    dt = 1e-5
    plant = PlantSimulator(bench, dt=dt)
    _injector("leak_internal@0:flow_l_min_at_100_bar=1.5", dt=dt).before_step(0, plant, 0.0)
    c = 1.5 * L_PER_MIN / (100 * BAR)
    assert plant.bench.c_le == c
    _, _, _, _, p_a, p_b = plant.state
    plant.step(0.0)
    q_le = c * (p_a - p_b)  # eq 4.10; p_B > p_A at the null pressures, so oil flows into A
    # measured 1.25e-5, 1.24e-5 (the first instant's rate over a 10 us step)
    assert (plant.state[4] - p_a) / dt == pytest.approx(-bench.beta / bench.v_a0 * q_le, rel=2.5e-5)
    assert (plant.state[5] - p_b) / dt == pytest.approx(bench.beta / bench.v_b0 * q_le, rel=2.5e-5)


def test_supply_loss_fails_the_power_unit_in_its_window(bench):
    plant = PlantSimulator(bench)
    injector = _injector("supply_loss@0.01:until_s=0.05")
    p_s = [plant.sample().p_s]
    for k in range(100):
        p_s.append(plant.step(injector.before_step(k, plant, 0.0)).p_s)
    assert p_s[:11] == [bench.p_s] * 11
    for k in range(10, 51):  # sample k: k - 10 periods of decay
        expected = bench.p_t + (bench.p_s - bench.p_t) * math.exp(-(k - 10) * DT / bench.tau_loss)
        assert p_s[k] == pytest.approx(expected, rel=1e-12)
    assert not plant.supply.failed and p_s[51] > p_s[50]  # recovering toward "high"


@given(u=st.floats(-1, 1), rate=st.floats(-50, 50), offset=st.floats(-20, 20), k=st.integers(0, 5000))
def test_spool_drift_moves_the_null_linearly(bench, u, rate, offset, k):
    injector = _injector(f"spool_drift@0.5:rate_percent_per_s={rate!r},offset_percent={offset!r}")
    plant = PlantSimulator(bench)
    seen = injector.before_step(k, plant, u)
    expected = u if k < 500 else u + (offset / 100 + rate / 100 * (k - 500) * DT)
    assert seen == pytest.approx(expected, rel=1e-12, abs=1e-15)
    if k >= 500:
        assert injector.before_step(k, plant, float("nan")) == pytest.approx(expected - u, abs=1e-15)


def test_no_fault_leaves_the_plant_bit_identical(bench):
    def run(injector):
        plant = PlantSimulator(bench)
        out = []
        for k in range(500):
            u = 0.3 * math.sin(k * 0.03)
            if injector is not None:
                u = injector.before_step(k, plant, u)
            plant.step(u)
            out.append(plant.state)
        return out

    assert run(None) == run(_injector("sensor_offset@0.1:sensor=p_a", "frame_loss@0.2"))


# --- sensor faults --------------------------------------------------------------------------

def _readings(injector, ks):
    return [injector.sensors(k, _reading(k)) for k in ks]


def test_stuck_sensor_holds_its_value_at_onset_inside_the_window():
    injector = _injector("sensor_stuck@0.1:sensor=x_p,until_s=0.2")
    got = _readings(injector, range(300))
    assert all(got[k] == _reading(k) for k in list(range(100)) + list(range(200, 300)))
    assert all(got[k].x_p == _reading(100).x_p for k in range(100, 200))
    assert all(dataclasses.replace(got[k], x_p=0.0) == dataclasses.replace(_reading(k), x_p=0.0)
               for k in range(100, 200))  # the other readings are untouched


@given(sensor=st.sampled_from(sorted(SENSORS)), offset=st.floats(-1e3, 1e3), k=st.integers(0, 10_000))
def test_offset_adds_exactly_its_value_in_si(sensor, offset, k):
    unit, scale = SENSORS[sensor]
    injector = _injector(f"sensor_offset@0:sensor={sensor},offset_{unit}={offset!r}")
    truth = getattr(_reading(k), sensor)
    assert getattr(injector.sensors(k, _reading(k)), sensor) == truth + offset * scale


def test_drift_grows_linearly_from_onset():
    injector = _injector("sensor_drift@1.0:sensor=p_b,rate_bar_per_s=20.0,until_s=3.0")
    ks = range(900, 3100)
    error = np.array([r.p_b - _reading(k).p_b for k, r in zip(ks, _readings(injector, ks))])
    t = np.array(ks) * DT
    inside = (t >= 1.0) & (t < 3.0)
    assert np.all(error[~inside] == 0.0)
    assert np.allclose(error[inside], 20.0 * BAR * (t[inside] - 1.0), rtol=0, atol=1e-6)


def test_noise_has_its_sigma_and_is_reproducible():
    n = 20_000
    injector = _injector("sensor_noise@0:sensor=f_cell,sigma_kn=0.2", seed=7)
    noise = np.array([r.f_cell - _reading(k).f_cell for k, r in zip(range(n), _readings(injector, range(n)))])
    assert np.std(noise) == pytest.approx(200.0, rel=0.03)  # 3 sigma of a std estimate: 1.5 %
    assert abs(np.mean(noise)) < 3 * 200.0 / math.sqrt(n)
    again = _injector("sensor_noise@0:sensor=f_cell,sigma_kn=0.2", seed=7)
    assert _readings(again, range(n)[::-1])[::-1] == _readings(injector, range(n))  # any call order
    other = _injector("sensor_noise@0:sensor=f_cell,sigma_kn=0.2", seed=8)
    assert _readings(other, range(100)) != _readings(injector, range(100))


def test_dropout_is_reported_only_inside_its_window_and_suppresses_the_frame():
    injector = _injector("sensor_dropout@0.5:sensor=v_p,until_s=0.6")
    for k in (0, 499, 500, 599, 600):
        inside = 500 <= k < 600
        assert injector.dropped_sensors(k) == (frozenset({"v_p"}) if inside else frozenset())
        sent = _names(injector.outgoing(k, _frames(k)))
        assert sent == (["SensorHydraulic", "SensorForce"] if inside
                        else ["SensorHydraulic", "SensorMotion", "SensorForce"])


# --- bus faults -----------------------------------------------------------------------------

def test_frame_loss_removes_exactly_the_selected_frames_in_the_window():
    injector = _injector("frame_loss@1.2:frame=SensorMotion,until_s=1.25")
    for k in range(1190, 1260):
        frames = _frames(k)
        sent = injector.outgoing(k, frames)
        expected = [f for f in frames if not (1200 <= k < 1250 and f.arbitration_id == ID["SensorMotion"])]
        assert sent == expected


def test_every_n_loses_one_frame_in_n_and_commands_are_lost_on_reception():
    injector = _injector("frame_loss@0.1:every_n=3,until_s=0.2")
    command = _CODEC.encode(ValveCommand(u_v=0.1, sample_index=0))
    lost = [k for k in range(90, 210) if injector.incoming(k, command) is None]
    assert lost == list(range(100, 200, 3))
    assert [k for k in range(90, 210) if len(injector.outgoing(k, _frames(k))) == 0] == lost


@settings(max_examples=50)
@given(seed=st.integers(0, 2**63), k=st.integers(0, 10_000))
def test_corruption_flips_one_or_two_bits_and_the_crc_no_longer_matches(seed, k):
    injector = _injector("frame_corruption@0", seed=seed)
    frames = _frames(k)
    for before, after in zip(frames, injector.outgoing(k, frames)):
        name = DB.get_message_by_frame_id(before.arbitration_id).name
        flipped = int.from_bytes(bytes(a ^ b for a, b in zip(before.data, after.data)), "little").bit_count()
        assert flipped in (1, 2) and after.arbitration_id == before.arbitration_id
        assert crc_is_valid(bytes(before.data), DATA_ID[name])
        assert not crc_is_valid(bytes(after.data), DATA_ID[name])
    assert _names(_injector("frame_corruption@0", seed=seed).outgoing(k, frames)) == _names(frames)


def test_corruption_of_a_command_flips_the_given_number_of_bits_reproducibly():
    command = _CODEC.encode(ValveCommand(u_v=-0.4, sample_index=12))
    one = _injector("frame_corruption@0:frame=ValveCommand,bits=5", seed=3).incoming(4, command)
    two = _injector("frame_corruption@0:frame=ValveCommand,bits=5", seed=3).incoming(4, command)
    assert one.data == two.data
    diff = bytes(a ^ b for a, b in zip(command.data, one.data))
    assert int.from_bytes(diff, "little").bit_count() == 5
    assert _injector("frame_corruption@0:frame=SensorForce").incoming(4, command) is command


def test_delay_releases_frames_d_periods_later_in_order():
    injector = _injector("frame_delay@0.01:frame=SensorForce,delay_periods=3,until_s=0.013")
    sent = {k: injector.outgoing(k, _frames(k)) for k in range(8, 20)}
    for k in range(8, 20):
        own = _frames(k)[:2] if 10 <= k < 13 else _frames(k)  # SensorForce of 10..12 held back
        released = [_frames(k - 3)[2]] if 13 <= k < 16 else []  # ... and delivered 3 periods later, first
        assert sent[k] == released + own


def test_delayed_frames_of_several_periods_come_out_in_the_order_they_were_held():
    injector = _injector("frame_delay@0:delay_periods=2,until_s=0.001", "frame_delay@0.001:delay_periods=1")
    injector.outgoing(0, _frames(0))
    assert injector.outgoing(1, _frames(1)) == []
    assert injector.outgoing(2, _frames(2)) == _frames(0) + _frames(1)  # held at 0 (2 periods), at 1 (1)


def test_babbling_node_floods_the_bus_and_displaces_the_sensor_frames():
    injector = _injector("babbling_node@0.1:until_s=0.2")
    command = _CODEC.encode(ValveCommand(u_v=0.0, sample_index=0))
    sent = injector.outgoing(150, _frames(150))
    assert len(sent) == 8 and {m.arbitration_id for m in sent} == {0x010}
    assert 0x010 not in ID.values() and not any(m.is_extended_id for m in sent)
    assert injector.incoming(150, command) is None
    assert injector.outgoing(99, _frames(99)) == _frames(99) and injector.incoming(99, command) is command
    assert injector.outgoing(200, _frames(200)) == _frames(200)


@pytest.mark.parametrize("per_period, delivered, command", [
    (2, ["SensorHydraulic", "SensorMotion", "SensorForce"], True),  # 7 slots: room for all
    (4, ["SensorHydraulic", "SensorMotion"], True),  # 3 left: command, then the lowest ids
    (6, [], True),  # 1 left: the command alone
    (7, [], False),
])
def test_a_babbler_leaves_the_rest_of_the_bus_to_the_lowest_identifiers(per_period, delivered, command):
    injector = _injector(f"babbling_node@0:frames_per_period={per_period},identifier=0x005")
    assert injector.bus_capacity == 7  # 1 Mbit/s, 1 ms, 135-bit worst-case frames
    sent = injector.outgoing(3, _frames(3))
    assert _names(sent) == ["0x5"] * per_period + delivered
    valve = _CODEC.encode(ValveCommand(u_v=0.0, sample_index=3))
    assert (injector.incoming(3, valve) is valve) == command


# --- schedules ------------------------------------------------------------------------------

_EVERY_KIND = {
    "specimen_break": ("specimen_break@1.5", {}),
    "sensor_stuck": ("sensor_stuck@1.0:sensor=p_a", {"sensor": "p_a"}),
    "sensor_offset": ("sensor_offset@0.8:sensor=p_a,offset_bar=30", {"sensor": "p_a", "offset_bar": 30.0}),
    "sensor_drift": ("sensor_drift@1.0:sensor=x_p,rate_mm_per_s=2,until_s=3",
                     {"sensor": "x_p", "rate_mm_per_s": 2.0, "until_s": 3.0}),
    "sensor_noise": ("sensor_noise@0:sensor=v_p,sigma_mm_s=4", {"sensor": "v_p", "sigma_mm_s": 4.0}),
    "sensor_dropout": ("sensor_dropout@2:sensor=f_cell,until_s=2.5", {"sensor": "f_cell", "until_s": 2.5}),
    "supply_loss": ("supply_loss@1.0:until_s=2.0", {"until_s": 2.0}),
    "spool_stuck": ("spool_stuck@0.3", {}),
    "spool_drift": ("spool_drift@0.3:rate_percent_per_s=0.5", {"rate_percent_per_s": 0.5}),
    "leak_internal": ("leak_internal@1:flow_l_min_at_100_bar=0.5", {"flow_l_min_at_100_bar": 0.5}),
    "leak_external": ("leak_external@1:path=b", {"path": "b"}),
    "frame_loss": ("frame_loss@1.2:frame=SensorMotion,until_s=1.25", {"frame": "SensorMotion", "until_s": 1.25}),
    "frame_corruption": ("frame_corruption@1:frame=ValveCommand,every_n=10,bits=3",
                         {"frame": "ValveCommand", "every_n": 10, "bits": 3}),
    "frame_delay": ("frame_delay@1:delay_periods=2", {"delay_periods": 2}),
    "babbling_node": ("babbling_node@1:identifier=0x020,frames_per_period=4",
                      {"identifier": 0x020, "frames_per_period": 4}),
}


def _toml_value(value):
    return f'"{value}"' if isinstance(value, str) else repr(value)


def test_every_kind_reads_the_same_from_toml_and_from_the_cli(tmp_path):
    assert set(_EVERY_KIND) == set(KINDS)
    tables = []
    for kind, (text, params) in _EVERY_KIND.items():
        at = text.split("@")[1].split(":")[0]
        lines = [f'kind = "{kind}"', f"at_s = {float(at)!r}"] + [f"{k} = {_toml_value(v)}" for k, v in params.items()]
        tables.append("[[fault]]\n" + "\n".join(lines))
    path = tmp_path / "faults.toml"
    path.write_text("\n\n".join(tables) + "\n")
    from_toml = FaultSchedule.from_toml(path)
    from_cli = FaultSchedule.from_cli([text for text, _ in _EVERY_KIND.values()])
    assert from_toml == from_cli
    assert [f.kind for f in from_toml.faults] == list(_EVERY_KIND)
    assert from_cli.faults[3].until_s == 3.0 and from_cli.faults[12].params["every_n"] == 10
    FaultInjector(from_toml, dt=DT)  # every frame name and identifier resolves against the DBC


def test_defaults_are_filled_in():
    noise, loss, babble = FaultSchedule.from_cli(["sensor_noise@1:sensor=p_s", "frame_loss@1", "babbling_node@1"]).faults
    assert dict(noise.params) == {"sensor": "p_s", "sigma_bar": 1.0}
    assert dict(loss.params) == {"frame": "all", "every_n": 1}
    assert dict(babble.params) == {"frames_per_period": 8, "identifier": 0x010}
    assert noise.until_s is None


@pytest.mark.parametrize("table, key", [
    ('kind = "spool_stuck"', "fault[0].at_s"),
    ('kind = "spool_jam"\nat_s = 1.0', "fault[0].kind"),
    ('at_s = 1.0', "fault[0].kind"),
    ('kind = "sensor_stuck"\nat_s = 1.0\nsensor = "p_c"', "fault[0].sensor"),
    ('kind = "sensor_noise"\nat_s = 1.0\nsensor = "p_a"\nsigma_bar = -0.5', "fault[0].sigma_bar"),
    ('kind = "supply_loss"\nat_s = 2.0\nuntil_s = 1.0', "fault[0].until_s"),
    ('kind = "spool_stuck"\nat_s = 1.0\nstrength = 3.0', "fault[0].strength"),
    ('kind = "sensor_offset"\nat_s = 1.0\nsensor = "x_p"\noffset_bar = 3.0', "fault[0].offset_bar"),
    ('kind = "frame_loss"\nat_s = 1.0\nevery_n = 1.5', "fault[0].every_n"),
    ('kind = "spool_stuck"\nat_s = "soon"', "fault[0].at_s"),
    ('kind = "spool_stuck"\nat_s = -1.0', "fault[0].at_s"),
])
def test_toml_errors_name_the_key(tmp_path, table, key):
    path = tmp_path / "faults.toml"
    path.write_text(f'[[fault]]\nkind = "spool_stuck"\nat_s = 0.5\n\n[[fault]]\n{table}\n'.replace(
        '[[fault]]\nkind = "spool_stuck"\nat_s = 0.5\n\n', "", 1))
    with pytest.raises(FaultScheduleError) as info:
        FaultSchedule.from_toml(path)
    assert info.value.key == key and key in str(info.value) and str(path) in str(info.value)


def test_toml_errors_count_the_tables_and_refuse_other_keys(tmp_path):
    path = tmp_path / "faults.toml"
    path.write_text('[[fault]]\nkind = "spool_stuck"\nat_s = 0.5\n\n[[fault]]\nkind = "spool_stuck"\n')
    with pytest.raises(FaultScheduleError, match=r"fault\[1\]\.at_s"):
        FaultSchedule.from_toml(path)
    path.write_text('seed = 3\n')
    with pytest.raises(FaultScheduleError, match="seed"):
        FaultSchedule.from_toml(path)
    with pytest.raises(FaultScheduleError, match="not found"):
        FaultSchedule.from_toml(tmp_path / "missing.toml")


@pytest.mark.parametrize("text, key", [
    ("spool_stuck", None),
    ("spool_stuck@", "at_s"),
    ("spool_jam@1", "kind"),
    ("sensor_stuck@1:sensor=p_c", "sensor"),
    ("sensor_noise@1:sensor=p_a,sigma_bar=-1", "sigma_bar"),
    ("supply_loss@2:until_s=1.5", "until_s"),
    ("spool_stuck@1:strength=3", "strength"),
    ("specimen_break@1:until_s=2", "until_s"),
    ("frame_loss@1:frame=SensorTemperature", "frame"),
    ("frame_delay@1:frame=ValveCommand", "frame"),
    ("frame_loss@1:every_n=0", "every_n"),
    ("sensor_offset@1:sensor=p_a,offset_bar", "offset_bar"),
    ("sensor_offset@1:sensor=p_a,offset_bar=1,offset_bar=2", "offset_bar"),
])
def test_cli_errors_name_the_text_and_the_key(text, key):
    with pytest.raises(FaultScheduleError) as info:
        FaultSchedule.from_cli(["spool_stuck@0.1", text])
    assert info.value.key == key and text in str(info.value)


def test_a_babbler_may_not_use_a_dbc_identifier():
    with pytest.raises(FaultScheduleError, match="identifier"):
        _injector(f"babbling_node@0:identifier={ID['SensorForce']}")


def test_merged_keeps_the_order_and_times_become_samples():
    first, second = FaultSchedule.from_cli(["spool_stuck@1.2"]), FaultSchedule.from_cli(["supply_loss@0.5"])
    merged = first.merged(second)
    assert [f.kind for f in merged.faults] == ["spool_stuck", "supply_loss"]
    injector = FaultInjector(merged, dt=DT)
    assert injector.active(1199) == (second.faults[0],)
    assert injector.active(1200) == merged.faults
    assert Fault("spool_stuck", 1.2) == first.faults[0]


# --- determinism ----------------------------------------------------------------------------

@settings(max_examples=25)
@given(seed=st.integers(0, 2**64))
def test_same_schedule_and_seed_give_the_same_bits(bench, seed):
    texts = ("sensor_noise@0.01:sensor=p_a,sigma_bar=2", "frame_corruption@0.02:every_n=2",
             "babbling_node@0.04:frames_per_period=3,until_s=0.045", "spool_drift@0.01:rate_percent_per_s=20")

    def run():
        injector, plant = _injector(*texts, seed=seed), PlantSimulator(bench)
        trace = []
        for k in range(60):
            reading = injector.sensors(k, plant.sample())
            sent = injector.outgoing(k, _frames(k))
            trace.append((struct.pack("d", reading.p_a), [(m.arbitration_id, bytes(m.data)) for m in sent]))
            plant.step(injector.before_step(k, plant, 0.1))
        return trace, plant.state

    assert run() == run()
