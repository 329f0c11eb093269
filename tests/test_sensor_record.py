"""One sensor record from the bus to the step (issue 10): the readings are declared once, in
dbc.frames.SensorSample, and every table of readings follows from it."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from benchio import io_profile
from dbc import BenchCodec, SampleAssembler
from dbc.codec import SENSOR_FIELDS
from dbc.frames import READINGS, SI_UNITS, SensorSample, TransducerSample, sensor_sample_of, transducer_sample_of
from firmware_py.detectors import SENSOR_BITS
from plant_sim import faults
from plant_sim.simulator import PlantSimulator
from benchio.bench_file import load_bench

CODEC = BenchCodec()


def test_every_table_of_readings_is_sensor_samples_fields_in_its_order():
    names = tuple(f.name for f in dataclasses.fields(SensorSample))
    assert READINGS == names == tuple(SI_UNITS)
    assert sorted(SENSOR_FIELDS) == sorted(names)  # each carried by exactly one sensor frame
    assert SENSOR_BITS == {name: i for i, name in enumerate(names)}  # the DBC's InvalidSensors bits
    assert io_profile.READINGS == names and tuple(faults.SENSORS) == names
    assert [f.name for f in dataclasses.fields(TransducerSample)] == [*names, "sample_index"]


def test_a_transducer_sample_is_the_steps_input_with_its_index():
    t = TransducerSample(p_a=1.0, p_b=2.0, p_s=3.0, p_t=4.0, x_p=5.0, v_p=6.0, x_v=7.0, f_cell=8.0,
                         sample_index=9)
    assert isinstance(t, SensorSample)
    assert sensor_sample_of(t) == SensorSample(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    assert transducer_sample_of(t, 10) == dataclasses.replace(t, sample_index=10)
    with pytest.raises(TypeError):
        SensorSample(1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)  # every reading is required


def test_the_plants_sample_gives_the_readings_by_name():
    s = PlantSimulator(load_bench()).sample()
    got = sensor_sample_of(s)
    assert all(getattr(got, name) == getattr(s, name) for name in READINGS)


readings = st.floats(-1.0, 1.0, allow_nan=False)


@given(st.integers(0, 65535), st.tuples(*[readings] * len(READINGS)))
def test_the_assembled_sample_has_each_reading_where_sensor_sample_has_it(k, scaled):
    """Through the codec and the assembler, each reading comes back in its own place (the frames
    carry them in another order: p_t travels with the force)."""
    lo_hi = [CODEC.sensor_range(name) for name in READINGS]
    values = {name: lo + (hi - lo) * (x + 1) / 2 for name, (lo, hi), x in zip(READINGS, lo_hi, scaled)}
    sent = CODEC.quantise_sensors(TransducerSample(sample_index=k, **values))
    assembler, out = SampleAssembler(), None
    receiver = BenchCodec()
    for msg in CODEC.encode_sensors(sent):
        out = assembler.add(receiver.decode(msg))
    assert out == sent
