"""Properties of the simulator core for any input (hypothesis): any preset, any finite drive
sequence, any drive source, any valid faults, any time steps: the readings stay finite and
physical; invalid input raises SimError and changes nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from positioner_sim.model import ActuatorBatch, ActuatorSim, DriveSource, Faults, SimError
from positioner_sim.presets import load_preset, preset_table

PRESETS = [info.name for info in preset_table()]
finite = st.floats(allow_nan=False, allow_infinity=False)
faults = st.builds(
    Faults,
    supply_factor=st.floats(0.0, 1.0),
    stuck=st.booleans(),
    frozen_sensor=st.booleans(),
    noise_factor=st.floats(0.0, 10.0),
    leak_conductance_dm3_s_bar=st.floats(0.0, 1.0),
)
step = st.tuples(
    st.floats(0.0, 0.02),  # dt_s
    finite,  # the controller's drive, clipped to [-1, 1]
    st.sampled_from(list(DriveSource)),
    st.one_of(st.none(), faults),
)  # new faults at this step (None: keep them)


def assert_physical(sim: ActuatorSim, reading, active: Faults) -> None:
    p = sim.params
    noise_kpa = 6.0 * p.pressure_noise_kpa * active.noise_factor + 1e-9  # six sigma
    assert 0.0 <= reading.travel_mm <= p.sensor_span_mm
    assert -noise_kpa - 1.0 <= reading.chamber_pressure_kpa <= 1.05 * p.supply_kpa + noise_kpa
    assert reading.supply_pressure_kpa == pytest.approx(
        active.supply_factor * p.supply_kpa, abs=noise_kpa
    )
    assert -1.0 <= reading.drive <= 1.0


@settings(max_examples=80, deadline=None)
@given(
    preset=st.sampled_from(PRESETS),
    seed=st.integers(0, 2**32 - 1),
    steps=st.lists(step, max_size=60),
)
def test_any_finite_drive_sequence_keeps_the_readings_finite_and_physical(preset, seed, steps):
    sim = ActuatorSim(load_preset(preset), seed=seed)
    active, elapsed_s = Faults(), 0.0
    for dt_s, drive, source, new_faults in steps:
        if new_faults is not None:
            try:
                sim.set_faults(new_faults)
                active = new_faults
            except (
                SimError
            ) as err:  # a leak too fast for the sub-step of a small chamber: refused, nothing set
                assert 'not stable' in str(err)
        sim.set_drive(drive)
        sim.set_drive_source(source)
        reading = sim.advance(dt_s)
        elapsed_s += dt_s
        assert_physical(sim, reading, active)
        assert reading == sim.read()
    assert sim.time_s == pytest.approx(elapsed_s, abs=1e-9)


non_finite = st.sampled_from([math.nan, math.inf, -math.inf])
negative = st.floats(max_value=-1e-300, allow_infinity=False)
INVALID = {  # the values refused, and the call that refuses them
    'drive': (non_finite, lambda sim, value: sim.set_drive(value)),
    'dt': (st.one_of(non_finite, negative), lambda sim, value: sim.advance(value)),
    'source': (
        st.integers().filter(lambda n: n not in set(DriveSource)),
        lambda sim, value: sim.set_drive_source(value),
    ),
    'supply': (
        st.one_of(non_finite, negative, st.floats(min_value=1.0 + 1e-9)),
        lambda sim, value: sim.set_faults(Faults(supply_factor=value)),
    ),
    'noise': (
        st.one_of(st.just(math.nan), negative),
        lambda sim, value: sim.set_faults(Faults(noise_factor=value)),
    ),
    'leak': (
        # too fast for every preset's chamber: the largest (37-13 Masoneilan, R1000 Polna) still
        # integrate 50 dm3/(s bar); hypothesis found 38-13 Masoneilan taking 20
        st.one_of(st.just(math.nan), negative, st.floats(min_value=100.0)),
        lambda sim, value: sim.set_faults(Faults(leak_conductance_dm3_s_bar=value)),
    ),
}


def started(preset: str) -> ActuatorSim:
    sim = ActuatorSim(load_preset(preset), noise=False)
    sim.set_drive(0.5)
    sim.advance(0.05)
    return sim


@pytest.mark.filterwarnings(
    'ignore:overflow encountered:RuntimeWarning'
)  # a leak of 1e308: refused all the same
@settings(max_examples=150, deadline=None)
@given(preset=st.sampled_from(PRESETS), case=st.sampled_from(sorted(INVALID)), data=st.data())
def test_invalid_input_raises_sim_error_and_changes_nothing(preset, case, data):
    values, call = INVALID[case]
    value = data.draw(values, label=case)
    sim = started(preset)
    before, time_s = sim.read(), sim.time_s
    with pytest.raises(SimError):
        call(sim, value)
    assert sim.read() == before and sim.time_s == time_s
    assert sim.advance(0.01) == started(preset).advance(0.01)  # as if the bad input had never come


@settings(max_examples=60, deadline=None)
@given(
    presets=st.lists(st.sampled_from(PRESETS), min_size=1, max_size=4),
    drives=st.lists(st.lists(finite, min_size=4, max_size=4), max_size=40),
    dt_s=st.floats(0.0, 0.01),
)
def test_a_batch_keeps_every_reading_finite_and_within_the_sensor_span(presets, drives, dt_s):
    batch = ActuatorBatch([load_preset(name) for name in presets])
    spans = np.array([p.sensor_span_mm for p in batch.params])
    for drive in drives:
        reading = batch.advance(dt_s, np.array(drive[: len(presets)]))
        for field in ('travel_mm', 'chamber_pressure_kpa', 'supply_pressure_kpa', 'drive'):
            assert np.all(np.isfinite(getattr(reading, field))), field
        assert np.all((reading.travel_mm >= 0.0) & (reading.travel_mm <= spans))
        assert np.all(np.abs(reading.drive) <= 1.0)
