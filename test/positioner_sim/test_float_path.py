"""The single simulator's written-out float path gives the generic equations' bits: any preset, any
drive sequence, fault and drive source, stepped side by side and compared exactly; its sensor
noise, drawn many steps at once, is the seed's stream of one draw a step."""

from __future__ import annotations

import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from positioner_sim import model
from positioner_sim.model import ActuatorSim, DriveSource, Faults
from positioner_sim.presets import load_preset, preset_names

PERIOD_S = 0.0025

faults = st.builds(
    Faults,
    supply_factor=st.sampled_from([1.0, 0.6, 0.0]),
    stuck=st.booleans(),
    frozen_sensor=st.booleans(),
    noise_factor=st.sampled_from([1.0, 5.0]),
    leak_conductance_dm3_s_bar=st.sampled_from([0.0, 0.02]),
    breakaway_factor=st.sampled_from([1.0, 3.0]),
)
drives = st.lists(
    st.floats(-1.0, 1.0, allow_nan=False) | st.sampled_from([0.0, 0.02, -0.02, 1.0, -1.0]),
    min_size=1,
    max_size=12,
)


def bits(sim: ActuatorSim) -> bytes:
    state = sim._engine.state
    return struct.pack('<4d', state.y_m, state.v_m_s, state.p_pa, state.spool)


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(preset_names()),
    drive_sequence=drives,
    steps_each=st.integers(1, 120),
    fault=faults,
    source=st.sampled_from(list(DriveSource)),
    seed=st.integers(0, 2**31 - 1),
)
def test_the_float_path_steps_exactly_as_the_generic_equations(
    name, drive_sequence, steps_each, fault, source, seed
):
    params = load_preset(name)
    fast, generic = ActuatorSim(params, seed=seed), ActuatorSim(params, seed=seed)
    assert fast._engine.integrate is model._integrate_floats
    generic._engine.integrate = model._integrate
    for sim in (fast, generic):
        sim.set_faults(fault)
    for k, drive in enumerate(drive_sequence):
        if k == len(drive_sequence) // 2:
            for sim in (fast, generic):
                sim.set_drive_source(source)
        for sim in (fast, generic):
            sim.set_drive(drive)
        for _ in range(steps_each):
            assert fast.advance(PERIOD_S) == generic.advance(PERIOD_S)
            assert bits(fast) == bits(generic)


def test_noise_drawn_many_steps_at_once_is_the_stream_of_one_draw_a_step(monkeypatch):
    params = load_preset('AT63SR5 Air Torque')
    blocked = ActuatorSim(params, seed=7)
    monkeypatch.setattr(model, '_NOISE_ROWS', 1)  # a draw of one row of three a step
    stepwise = ActuatorSim(params, seed=7)
    for sim in (blocked, stepwise):
        sim.set_drive(0.3)
    readings = [(blocked.advance(PERIOD_S), stepwise.advance(PERIOD_S)) for _ in range(1000)]
    assert all(a == b for a, b in readings)  # past two refills of the 400-step block
    assert len({a.chamber_pressure_kpa for a, _ in readings[-50:]}) > 1  # noise, not a constant
