"""The actuator physics: response shapes, friction, stops, faults, API (Table 2:
test/positioner_lab)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from positioner_lab.virtual import identify_actuator
from positioner_sim.errors import SimError
from positioner_sim.model import (
    ActuatorBatch,
    ActuatorSim,
    DriveSource,
    Faults,
    params_from_geometry,
    with_overrides,
)
from positioner_sim.presets import load_preset, preset_names, preset_table

PERIOD_S = 0.0025
SMALL = 'AT63SR5 Air Torque'  # the fastest preset keeps the tests short


def run(sim: ActuatorSim, seconds: float) -> np.ndarray:
    """Rows (time, travel_mm, chamber_kpa, supply_kpa) sampled every 2.5 ms."""
    rows = []
    for _ in range(round(seconds / PERIOD_S)):
        r = sim.advance(PERIOD_S)
        rows.append((sim.time_s, r.travel_mm, r.chamber_pressure_kpa, r.supply_pressure_kpa))
    return np.array(rows)


def forced(sim: ActuatorSim, source: DriveSource, seconds: float) -> np.ndarray:
    sim.set_drive_source(source)
    return run(sim, seconds)


def load_info(name: str):
    return next(i for i in preset_table() if i.name == name)


def r_squared(y: np.ndarray, fit: np.ndarray) -> float:
    return 1 - np.sum((y - fit) ** 2) / np.sum((y - y.mean()) ** 2)


@pytest.mark.parametrize(
    'name', ['AT63SR5 Air Torque', '3271 Samson', '37-9 Masoneilan', 'R1-400 Polna']
)
def test_charging_is_exponential_like_and_discharging_linear_like(name):
    info = load_info(name)
    sim = ActuatorSim(load_preset(name), noise=False)
    x1 = forced(sim, DriveSource.DISCHARGE, 0.1)[-1, 1]
    charge = forced(sim, DriveSource.CHARGE, 8 * info.t_up_s)
    x2 = charge[-1, 1]
    discharge = forced(sim, DriveSource.DISCHARGE, 4 * info.t_down_s)

    up = (charge[:, 1] - x1) / (x2 - x1)
    moving = (up > 0.05) & (up < 0.95)
    t, f = charge[moving, 0] - charge[moving, 0][0], up[moving]

    def exponential(t, asymptote, tau, t0):
        return asymptote * (1 - np.exp(-(t - t0) / tau))

    coeffs, _ = curve_fit(exponential, t, f, p0=(1.0, info.t_up_s, 0.0), maxfev=10000)
    assert r_squared(f, exponential(t, *coeffs)) > 0.999
    assert r_squared(f, np.polyval(np.polyfit(t, f, 1), t)) < 0.997  # visibly curved
    assert coeffs[0] < 3  # decelerating towards an asymptote near the end of travel

    down = (discharge[:, 1] - x1) / (x2 - x1)
    band = (down < 0.95) & (down > 0.35)
    t, f = discharge[band, 0], down[band]
    assert r_squared(f, np.polyval(np.polyfit(t, f, 1), t)) > 0.999


def hysteresis_width(params, sweep_s: float) -> float:
    """Travel gap between rising and falling branches at equal pressure, fraction of x1..x2.

    The chamber pressure follows a slow triangle (P-control of the drive on the pressure).
    """
    sim = ActuatorSim(params, noise=False)
    lo_kpa, hi_kpa = params.bench_kpa
    top_kpa = hi_kpa + 0.1 * (hi_kpa - lo_kpa)
    n = round(sweep_s / PERIOD_S)
    branches = []
    for ramp in (np.linspace(0, top_kpa, n), np.linspace(top_kpa, 0, n)):
        rows = []
        for setpoint_kpa in ramp:
            sim.set_drive(2 * (setpoint_kpa - sim.read().chamber_pressure_kpa) / (hi_kpa - lo_kpa))
            r = sim.advance(PERIOD_S)
            rows.append((r.chamber_pressure_kpa, r.travel_mm))
        branches.append(np.array(sorted(rows)))
    (p_up, x_up), (p_down, x_down) = (b.T for b in branches)
    travel_range = abs(x_up[-1] - x_up[0])
    grid = np.linspace(lo_kpa + 0.3 * (hi_kpa - lo_kpa), lo_kpa + 0.7 * (hi_kpa - lo_kpa), 40)
    return float(
        np.mean(np.abs(np.interp(grid, p_down, x_down) - np.interp(grid, p_up, x_up)))
        / travel_range
    )


@pytest.mark.parametrize('hysteresis', [0.0, 0.02, 0.05, 0.1])
def test_hysteresis_width_matches_configured_value(hysteresis):
    params = with_overrides(load_preset(SMALL), hysteresis=hysteresis)
    np.testing.assert_allclose(hysteresis_width(params, 20.0), hysteresis, rtol=0.1, atol=0.003)


def test_hysteresis_of_the_37_9_is_the_ten_percent_of_fig_18():
    np.testing.assert_allclose(
        hysteresis_width(load_preset('37-9 Masoneilan'), 40.0), 0.10, rtol=0.1
    )


@pytest.mark.parametrize('name', preset_names())
def test_stem_rests_on_assembly_stops_inside_the_rated_stroke(name):
    params = load_preset(name)
    sim = ActuatorSim(params, noise=False)
    discharged = forced(sim, DriveSource.DISCHARGE, 0.05)[-1, 1]
    charged = forced(sim, DriveSource.CHARGE, 6 * load_info(name).t_up_s)[-1, 1]
    closed_end = params.stroke_mm if params.action == 'normal' else 0.0
    quantum = params.sensor_span_mm / 4095
    np.testing.assert_allclose(
        [abs(discharged - closed_end), abs(charged - closed_end)],
        [params.stop_discharged_mm, params.stop_charged_mm],
        atol=quantum,
    )
    assert 0 < min(discharged, charged) and max(discharged, charged) < params.stroke_mm


@pytest.mark.parametrize(('action', 'direction'), [('normal', -1), ('reverse', +1)])
def test_charging_moves_travel_down_for_normal_and_up_for_reverse_action(action, direction):
    params = with_overrides(load_preset(SMALL), action=action)
    sim = ActuatorSim(params, noise=False)
    before = forced(sim, DriveSource.DISCHARGE, 0.05)[-1, 1]
    after = forced(sim, DriveSource.CHARGE, 1.0)[-1, 1]
    assert math.copysign(1, after - before) == direction
    assert abs(after - before) > 0.9 * params.stroke_mm


def test_drive_sources_override_the_controller_drive():
    sim = ActuatorSim(load_preset(SMALL), noise=False)
    sim.set_drive(-0.4)
    sim.set_drive_source(DriveSource.CHARGE)
    charged = sim.advance(1.0)
    assert charged.drive == 1.0 and charged.drive_source == DriveSource.CHARGE
    np.testing.assert_allclose(charged.chamber_pressure_kpa, 600, rtol=0.01)
    sim.set_drive_source(DriveSource.HOLD)
    held = run(sim, 1.0)
    assert sim.read().drive == 0.0
    np.testing.assert_allclose(held[:, 2], 600, rtol=0.01)
    sim.set_drive_source(DriveSource.DISCHARGE)
    assert sim.advance(1.0).chamber_pressure_kpa < 1.0
    sim.set_drive_source(DriveSource.CONTROLLER)
    assert sim.advance(PERIOD_S).drive == -0.4


def test_controller_drive_is_clipped_and_non_finite_drive_rejected():
    sim = ActuatorSim(load_preset(SMALL), noise=False)
    sim.set_drive(7.0)
    assert sim.advance(PERIOD_S).drive == 1.0
    for bad in (math.nan, math.inf):
        with pytest.raises(SimError, match='drive u=(nan|inf) must be finite'):
            sim.set_drive(bad)
    batch = ActuatorBatch([load_preset(SMALL)] * 3, noise=False)
    with pytest.raises(SimError, match=r'actuators \[1\] got \[nan\]'):
        batch.advance(PERIOD_S, np.array([0.0, math.nan, 0.5]))


def test_supply_loss_gives_no_pressure_rise_and_a_drop_lowers_it():
    sim = ActuatorSim(load_preset(SMALL), noise=False)
    sim.set_faults(Faults(supply_factor=0.0))
    lost = forced(sim, DriveSource.CHARGE, 1.0)
    np.testing.assert_allclose(lost[:, 2:], 0.0, atol=0.01)
    sim.set_faults(Faults(supply_factor=0.5))
    dropped = run(sim, 1.0)
    np.testing.assert_allclose(dropped[-1, 2:], [300.0, 300.0], rtol=0.01)


def test_stuck_stem_does_not_move_while_pressure_changes():
    sim = ActuatorSim(load_preset(SMALL), noise=False)
    sim.set_drive(0.3)
    run(sim, 0.04)
    sim.set_faults(Faults(stuck=True))
    rows = np.vstack(
        [forced(sim, DriveSource.CHARGE, 0.5), forced(sim, DriveSource.DISCHARGE, 0.5)]
    )
    assert np.ptp(rows[:, 1]) == 0.0
    assert np.ptp(rows[:, 2]) > 500


def test_frozen_sensor_holds_travel_reading_while_stem_moves():
    sim = ActuatorSim(load_preset(SMALL), seed=3)
    last = sim.advance(PERIOD_S).travel_mm
    sim.set_faults(Faults(frozen_sensor=True))
    rows = forced(sim, DriveSource.CHARGE, 0.5)
    assert np.all(rows[:, 1] == last)
    sim.set_faults(Faults())
    assert abs(sim.advance(PERIOD_S).travel_mm - last) > 10


def test_noise_burst_multiplies_sensor_noise():
    def spread(faults: Faults) -> np.ndarray:
        sim = ActuatorSim(load_preset(SMALL), seed=11)
        sim.set_faults(faults)
        return run(sim, 2.0)[:, 1:].std(axis=0)

    quiet, burst = spread(Faults()), spread(Faults(noise_factor=10.0))
    params = load_preset(SMALL)
    np.testing.assert_allclose(quiet[1:], params.pressure_noise_kpa, rtol=0.1)
    np.testing.assert_allclose(burst / quiet, 10.0, rtol=0.2)


def test_leak_makes_chamber_pressure_decay_on_hold():
    def held(faults: Faults) -> np.ndarray:
        sim = ActuatorSim(load_preset(SMALL), noise=False)
        forced(sim, DriveSource.CHARGE, 1.0)
        sim.set_faults(faults)
        return forced(sim, DriveSource.HOLD, 2.0)[:, 2]

    tight, leaking = held(Faults()), held(Faults(leak_conductance_dm3_s_bar=0.01))
    np.testing.assert_allclose(tight, tight[0], rtol=1e-6)
    assert leaking[-1] < 0.8 * leaking[0]
    assert np.all(np.diff(leaking) <= 0)


def test_same_seed_gives_identical_readings_and_another_seed_differs():
    def trace(seed: int) -> np.ndarray:
        sim = ActuatorSim(load_preset(SMALL), seed=seed)
        sim.set_drive(0.5)
        return run(sim, 0.2)

    np.testing.assert_array_equal(trace(5), trace(5))
    assert not np.array_equal(trace(5), trace(6))


def test_batch_runs_the_same_equations_as_the_single_simulator():
    names = ['AT63SR5 Air Torque', 'R250 Polna', '37-13 Masoneilan']
    params = [load_preset(n) for n in names]
    drives = np.array([0.8, -0.3, 0.05])
    batch = ActuatorBatch(params, noise=False)
    sims = [ActuatorSim(p, noise=False) for p in params]
    for u, sim in zip(drives, sims):
        sim.set_drive(u)
    for _ in range(200):
        batch_reading = batch.advance(PERIOD_S, drives)
    singles = [run(sim, 200 * PERIOD_S)[-1] for sim in sims]
    np.testing.assert_allclose(batch_reading.travel_mm, [s[1] for s in singles], rtol=1e-9)
    np.testing.assert_allclose(
        batch_reading.chamber_pressure_kpa, [s[2] for s in singles], rtol=1e-9
    )


def test_batch_faults_and_drive_sources_apply_per_actuator():
    batch = ActuatorBatch([load_preset(SMALL)] * 3, noise=False)
    batch.set_drive_source([DriveSource.CHARGE, DriveSource.CHARGE, DriveSource.HOLD])
    batch.set_faults([Faults(), Faults(supply_factor=0.0), Faults()])
    for _ in range(400):
        reading = batch.advance(PERIOD_S, 0.0)
    np.testing.assert_allclose(reading.chamber_pressure_kpa, [600.0, 0.0, 0.0], atol=6.0)
    np.testing.assert_array_equal(reading.drive, [1.0, 1.0, 0.0])
    with pytest.raises(SimError, match='2 Faults given for 3 actuators'):
        batch.set_faults([Faults(), Faults()])
    with pytest.raises(SimError, match=r'drive sources \[0, 7\]'):
        batch.set_drive_source([0, 7, 0])


def test_geometry_defaults_track_table2_within_a_factor_of_two():
    for info in preset_table():
        params = params_from_geometry(
            stroke_mm=info.stroke_mm,
            area_cm2=info.area_cm2,
            volume_dm3=info.volume_dm3,
            supply_kpa=info.supply_kpa,
            bench_kpa=info.bench_kpa,
            action=info.action,
        )
        result = identify_actuator(params, noise=False)
        ratios = np.array([result.t_up_s / info.t_up_s, result.t_down_s / info.t_down_s])
        assert np.all((ratios > 0.5) & (ratios < 2)), (info.name, ratios)


def test_invalid_parameters_are_rejected_with_the_values_named():
    good = load_preset(SMALL)
    with pytest.raises(SimError, match=r"stroke_mm=-1\.0 must be > 0"):
        with_overrides(good, stroke_mm=-1.0)
    with pytest.raises(SimError, match=r'bench_kpa=\(100\.0, 20\.0\) must be \(low, high\)'):
        params_from_geometry(
            stroke_mm=20, area_cm2=100, volume_dm3=0.2, supply_kpa=140, bench_kpa=[100, 20]
        )
    with pytest.raises(SimError, match=r"drive source 9 must be one of"):
        ActuatorSim(good).set_drive_source(9)
    with pytest.raises(SimError, match="action='sideways'"):
        with_overrides(good, action='sideways')
    with pytest.raises(SimError, match=r'hysteresis=0\.2 must lie in \[0, 0\.1\]'):
        with_overrides(good, hysteresis=0.2)
    with pytest.raises(SimError, match=r'supply_kpa=300\.0 cannot push the stem'):
        with_overrides(good, supply_kpa=300.0)
    with pytest.raises(SimError, match=r"unknown actuator parameters \['colour'\]"):
        params_from_geometry(
            stroke_mm=20, area_cm2=100, volume_dm3=0.2, supply_kpa=140, colour='red'
        )
    with pytest.raises(SimError, match=r'supply_factor=1\.5 must lie in \[0, 1\]'):
        ActuatorSim(good).set_faults(Faults(supply_factor=1.5))
    with pytest.raises(SimError, match=r'substep_s=0\.005 is not stable'):
        ActuatorSim(good, substep_s=0.005)
    with pytest.raises(SimError, match=r'dt_s=-0\.1 must be finite and >= 0'):
        ActuatorSim(good).advance(-0.1)
