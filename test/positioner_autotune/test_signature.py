"""The valve signature core in virtual time against the model's own friction and spring.

What the model says a slow sweep must show (positioner_sim.model): the spring rate is k = A (p_hi -
p_lo) / stroke, so the friction-free mid-line of travel against pressure is p(y) = p_lo + (p_hi -
p_lo) y / stroke, and at the stops y_lo, y_hi (0 % and 100 % of x1..x2) it gives the bench range
the signature reports. Break-away F_s and sliding F_c friction are set by F_s + F_c = h k (y_hi -
y_lo): the mean friction (F_s + F_c) / 2 over the area is h (p_hi - p_lo) (y_hi - y_lo) / stroke /
2 kPa, and the loop's width in travel, twice that over the spring, is h of x1..x2 (``hysteresis`` x
100 %).

Tolerances: the stick-slip rests of a slow sweep lie between the break-away and, after a slip's
overshoot, about 2 F_c - F_s; with the presets' stiction ratio 1.05 the rests' mean can sit a few %
off (F_s - F_c)/(F_s + F_c) = 2.4 % either way, and the ramp adds a small dynamic lag: 10 % on the
band and the friction. The mid-line has no friction in it and static equilibrium is exact: 1 % of
the span.
"""

from __future__ import annotations

import math

import pytest

from positioner_autotune.errors import SignatureError
from positioner_autotune.signature import PRESSURE_NOT_MEASURED, SignatureConfig, SignatureSweep
from positioner_lab.plots import plot_signature
from positioner_lab.virtual import CONTROL_PERIOD_S, signature
from positioner_sim.model import ActuatorSim, Faults, with_overrides
from positioner_sim.presets import load_preset


def model_values(params):
    """(hysteresis %, mean friction kPa, bench at y_lo and y_hi kPa) the model's parameters
    give."""
    lo, hi = params.bench_kpa
    span_kpa, stroke = hi - lo, params.stroke_mm
    travel = params.stop_charged_mm - params.stop_discharged_mm
    return (
        100 * params.hysteresis,
        params.hysteresis * span_kpa * travel / stroke / 2,
        (
            lo + span_kpa * params.stop_discharged_mm / stroke,
            lo + span_kpa * params.stop_charged_mm / stroke,
        ),
    )


@pytest.mark.parametrize(
    'preset',
    [
        'AT63SR5 Air Torque',
        '3271 Samson',
        '37-9 Masoneilan',
        'R250 Polna',
        '37-13 Masoneilan',
        'R1000 Polna',
    ],
)
def test_the_signature_measures_the_models_friction_band_and_bench_range(preset):
    params = load_preset(preset)
    report = signature(ActuatorSim(params, seed=1), area_cm2=params.area_cm2)
    band_pct, friction_kpa, (bench_lo, bench_hi) = model_values(params)
    span_kpa = params.bench_kpa[1] - params.bench_kpa[0]
    assert report.hysteresis_pct == pytest.approx(band_pct, rel=0.10)
    assert report.friction_kpa == pytest.approx(friction_kpa, rel=0.10)
    assert report.friction_n == pytest.approx(report.friction_kpa * params.area_cm2 * 0.1)
    assert report.bench_kpa[0] == pytest.approx(bench_lo, abs=0.01 * span_kpa)
    assert report.bench_kpa[1] == pytest.approx(bench_hi, abs=0.01 * span_kpa)
    # The rising branch leaves x1 at the spring plus the break-away friction, and reaches x2 above
    # the spring.
    assert bench_lo < report.travel_start_kpa < bench_lo + 2 * friction_kpa + 0.01 * span_kpa
    assert bench_hi < report.travel_end_kpa < bench_hi + 2 * friction_kpa + 0.01 * span_kpa
    # x1, x2 are the stops on the travel scale (measured from the charged end for 'normal' action).
    on_scale = (lambda y: params.stroke_mm - y) if params.action == 'normal' else (lambda y: y)
    assert (report.x1_mm, report.x2_mm) == pytest.approx(
        (on_scale(params.stop_discharged_mm), on_scale(params.stop_charged_mm)),
        abs=0.01 * params.stroke_mm,
    )
    assert report.absent_reason == ''
    assert len(report.rising.t_s) and len(report.falling.t_s)


def test_a_high_friction_valve_is_told_from_a_healthy_one():
    """Stiction 1.5 and h 8 %: the rests lie between the sliding and the break-away friction, so
    the band lies between 2 F_c / (F_s + F_c) h = 0.8 h and 2 F_s / (F_s + F_c) h = 1.2 h; the
    healthy valve's is h = 3 %."""
    healthy = load_preset('R1-400 Polna')
    sticky = with_overrides(healthy, hysteresis=0.08, stiction_ratio=1.5)
    good = signature(ActuatorSim(healthy, seed=2), area_cm2=healthy.area_cm2)
    bad = signature(ActuatorSim(sticky, seed=2), area_cm2=healthy.area_cm2)
    assert good.hysteresis_pct == pytest.approx(3.0, rel=0.10)
    assert 0.8 * 8.0 <= bad.hysteresis_pct <= 1.2 * 8.0
    assert bad.friction_n > 2 * good.friction_n
    # The spring is the same valve's: the friction-free mid-line does not move with the friction.
    assert bad.bench_kpa == pytest.approx(good.bench_kpa, abs=0.01 * 160)


def test_a_stuck_stem_is_reported_as_no_motion():
    sim = ActuatorSim(load_preset('3271 Samson'))
    sim.set_faults(Faults(stuck=True))
    with pytest.raises(SignatureError, match='no motion'):
        signature(sim)


def test_without_a_pressure_sensor_the_travel_is_swept_and_pressure_figures_are_absent_with_why():
    params = load_preset('3271 Samson')
    sim, sweep = ActuatorSim(params, seed=1), SignatureSweep(SignatureConfig(creep_drive=0.1))
    reading = sim.read()
    while not sweep.done:
        sim.set_drive(sweep.update(sim.time_s, reading.travel_mm, math.nan, math.nan))
        reading = sim.advance(CONTROL_PERIOD_S)
    assert sweep.error is None
    report = sweep.report
    assert report.absent_reason == PRESSURE_NOT_MEASURED
    assert (
        report.hysteresis_pct is None and report.bench_kpa is None and report.friction_kpa is None
    )
    assert sorted((report.x1_mm, report.x2_mm)) == pytest.approx(
        [params.stroke_mm - params.stop_charged_mm, params.stroke_mm - params.stop_discharged_mm],
        abs=0.05,
    )
    assert report.rising.travel_pct.max() > 99 and report.falling.travel_pct.min() < 1


@pytest.mark.parametrize(
    'config, message',
    [
        (SignatureConfig(ramp_kpa_s=-1.0), 'ramp_kpa_s'),
        (SignatureConfig(ramp_kpa_s=math.nan), 'ramp_kpa_s'),
        (SignatureConfig(creep_drive=0.01), 'creep_drive'),
        (SignatureConfig(pressure_gain_per_kpa=0.0), 'pressure_gain_per_kpa'),
    ],
)
def test_bad_settings_are_refused_with_the_value_named(config, message):
    with pytest.raises(SignatureError, match=message):
        SignatureSweep(config)


def test_a_negative_area_is_refused():
    with pytest.raises(SignatureError, match='area_cm2'):
        SignatureSweep(area_cm2=-1.0)


def test_the_plot_is_drawn(tmp_path):
    params = load_preset('37-9 Masoneilan')
    report = signature(ActuatorSim(params, seed=1), area_cm2=params.area_cm2)
    png = plot_signature(report, tmp_path / 'signature.png', title=params.name)
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20_000
