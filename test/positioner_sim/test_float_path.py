"""The written-out float equations give the generic equations' bits, run as Python by the single
simulator and compiled by numba for the batch: any preset, any drive sequence, fault and drive
source, stepped side by side and compared exactly; the single simulator's sensor noise, drawn many
steps at once, is the seed's stream of one draw a step."""

from __future__ import annotations

import dataclasses
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from positioner_sim import model
from positioner_sim.model import ActuatorBatch, ActuatorSim, DriveSource, Faults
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
def test_the_float_path_as_python_and_compiled_steps_exactly_as_the_generic_equations(
    name, drive_sequence, steps_each, fault, source, seed
):
    params = load_preset(name)
    fast, compiled, generic = (ActuatorSim(params, seed=seed) for _ in range(3))
    assert fast._engine.integrate.substeps is model._substeps
    assert compiled.compile()  # numba: a dependency
    assert compiled._engine.integrate.substeps is not model._substeps
    generic._engine.integrate = model._integrate
    sims = (fast, compiled, generic)
    for sim in sims:
        sim.set_faults(fault)
    for k, drive in enumerate(drive_sequence):
        if k == len(drive_sequence) // 2:
            for sim in sims:
                sim.set_drive_source(source)
        for sim in sims:
            sim.set_drive(drive)
        for _ in range(steps_each):
            readings = [sim.advance(PERIOD_S) for sim in sims]
            assert readings[0] == readings[1] == readings[2]
            assert bits(fast) == bits(compiled) == bits(generic)


@settings(max_examples=25, deadline=None)
@given(
    names=st.lists(st.sampled_from(preset_names()), min_size=1, max_size=6),
    drive_sequence=drives,
    steps_each=st.integers(1, 120),
    fault_list=st.lists(faults, min_size=6, max_size=6),
    sources=st.lists(st.sampled_from(list(DriveSource)), min_size=6, max_size=6),
    seed=st.integers(0, 2**31 - 1),
)
def test_the_compiled_batch_steps_exactly_as_the_generic_equations(
    names, drive_sequence, steps_each, fault_list, sources, seed
):
    params = [load_preset(name) for name in names]
    compiled, generic = ActuatorBatch(params, seed=seed), ActuatorBatch(params, seed=seed)
    assert isinstance(compiled._engine.integrate, model._CompiledIntegrator)  # numba: a dependency
    generic._engine.integrate = model._integrate
    for batch in (compiled, generic):
        batch.set_faults(fault_list[: len(names)])
    for k, drive in enumerate(drive_sequence):
        if k == len(drive_sequence) // 2:
            for batch in (compiled, generic):
                batch.set_drive_source(sources[: len(names)])
        drives_now = [drive * (-1) ** i for i in range(len(names))]
        for _ in range(steps_each):
            ours, theirs = (
                compiled.advance(PERIOD_S, drives_now),
                generic.advance(PERIOD_S, drives_now),
            )
            for field in dataclasses.fields(ours):
                ours_bits = getattr(ours, field.name).tobytes()
                assert ours_bits == getattr(theirs, field.name).tobytes(), field.name
            for name in ('y_m', 'v_m_s', 'p_pa', 'spool'):
                ours_bits = getattr(compiled._engine.state, name).tobytes()
                assert ours_bits == getattr(generic._engine.state, name).tobytes(), name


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
