"""The diagnostics core on synthetic sample streams whose faults are known."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from positioner_controller.diagnostics import CellSample, DiagnosticThresholds, Diagnostics, Level
from positioner_controller.errors import DiagnosticsError

PERIOD_S = 0.0025
SPAN_MM = 20.0  # x1 = 0, x2 = 20 mm: travel_pct = 5 * travel_mm


def stream(
    diagnostics: Diagnostics,
    duration_s: float,
    *,
    t0_s: float = 0.0,
    travel_pct=50.0,
    setpoint_pct=50.0,
    drive=0.0,
    saturated=False,
    auto=True,
    supply_kpa=400.0,
    noise_pct=0.03,
    seed=0,
    frozen_at_s=math.inf,
):
    """Feed ``duration_s`` of samples; travel, set point and drive may be functions of t_s. Returns
    the changes (t_s, name, level) and the last t_s."""
    rng = np.random.default_rng(seed)
    changes, frozen = [], None
    t_s = t0_s
    for _ in range(round(duration_s / PERIOD_S)):
        t_s += PERIOD_S
        value = lambda v: v(t_s) if callable(v) else v  # noqa: E731
        pct = value(travel_pct) + value(noise_pct) * rng.standard_normal()
        mm = (
            round(pct / 100 * SPAN_MM / 0.005) * 0.005 if math.isfinite(pct) else pct
        )  # a 5 um ADC step
        if t_s >= frozen_at_s:
            frozen = mm if frozen is None else frozen
            mm = frozen
        pct = 100 * mm / SPAN_MM
        for status in diagnostics.update(
            CellSample(
                t_s, mm, pct, value(setpoint_pct), value(drive), saturated, auto, value(supply_kpa)
            )
        ):
            changes.append((t_s, status.name, status.level))
    return changes, t_s


def test_a_healthy_cell_holding_and_stepping_raises_nothing_and_counts_its_travel():
    d = Diagnostics(nominal_supply_kpa=400.0)
    steps = lambda t: 30.0 if t < 10 else 70.0 if t < 20 else 40.0  # noqa: E731
    changes, _ = stream(d, 30.0, travel_pct=steps, setpoint_pct=steps)
    assert changes == [] and d.level is Level.OK and d.alarm_bits == 0
    assert d.total_travel_pct == pytest.approx(40.0 + 30.0, abs=1.0) and d.reversals == 1


def test_travel_deviation_is_raised_after_its_time_and_names_the_error():
    d = Diagnostics(DiagnosticThresholds(deviation_band_pct=2.0, deviation_time_s=3.0))
    changes, _ = stream(d, 5.0, travel_pct=50.0, setpoint_pct=55.0)
    ((t_s, name, level),) = changes
    assert (
        name == 'travel_deviation' and level is Level.WARN and t_s == pytest.approx(3.0, abs=0.01)
    )
    assert 'is +5.0 % off the set point 55.0 %' in d.status('travel_deviation').message
    assert d.alarm_bits == 0b1  # bit 0 of the alarm field: travel deviation
    stream(d, 0.1, t0_s=5.0, travel_pct=55.0, setpoint_pct=55.0)
    assert d.status('travel_deviation').level is Level.OK


def test_no_deviation_alarm_outside_auto():
    d = Diagnostics(DiagnosticThresholds(deviation_time_s=1.0))
    changes, _ = stream(d, 3.0, travel_pct=20.0, setpoint_pct=80.0, auto=False)
    assert changes == []


def test_a_drive_pinned_at_full_charge_is_a_saturation():
    d = Diagnostics(DiagnosticThresholds(saturation_time_s=2.0, deviation_time_s=100.0))
    changes, _ = stream(d, 3.0, travel_pct=40.0, setpoint_pct=60.0, drive=1.0)
    assert [(name, level) for _, name, level in changes] == [('drive_saturation', Level.WARN)]
    assert 'full charge' in d.status('drive_saturation').message
    assert changes[0][0] == pytest.approx(2.0, abs=0.01)


@pytest.mark.parametrize(
    ('supply_kpa', 'level', 'words'),
    [
        (300.0, Level.WARN, 'supply low'),
        (20.0, Level.ERROR, 'supply lost'),
        (390.0, Level.OK, 'ok'),
    ],
)
def test_supply_pressure_low_and_lost(supply_kpa, level, words):
    d = Diagnostics(nominal_supply_kpa=400.0)
    stream(d, 1.0, supply_kpa=lambda t: 400.0 if t < 0.5 else supply_kpa)
    status = d.status('supply_pressure')
    assert status.level is level and words in status.message
    if level is not Level.OK:
        assert status.since_s == pytest.approx(0.5 + d.thresholds.supply_time_s, abs=0.01)


def test_supply_is_not_judged_without_a_nominal_or_a_reading():
    d = Diagnostics()
    stream(d, 1.0, supply_kpa=0.0)
    assert d.status('supply_pressure').level is Level.OK


def test_a_frozen_reading_after_noise_is_an_error_within_its_time():
    d = Diagnostics()
    changes, _ = stream(d, 2.0, frozen_at_s=1.0)
    ((t_s, name, level),) = changes
    assert (name, level) == ('travel_sensor', Level.ERROR) and 'frozen' in d.status(
        'travel_sensor'
    ).message
    assert 1.0 + d.thresholds.frozen_time_s <= t_s < 1.0 + d.thresholds.frozen_time_s + 0.01


def test_a_noiseless_steady_reading_is_not_called_frozen():
    d = Diagnostics()
    changes, _ = stream(d, 2.0, noise_pct=0.0)
    assert changes == []


@pytest.mark.parametrize('travel_pct', [130.0, -20.0, math.nan])
def test_a_reading_outside_the_range_or_not_finite_is_implausible(travel_pct):
    d = Diagnostics()
    stream(d, 0.5, travel_pct=lambda t: 50.0 if t < 0.2 else travel_pct, noise_pct=0.0)
    status = d.status('travel_sensor')
    assert status.level is Level.ERROR and 'implausible' in status.message


def test_a_noise_burst_is_a_warning():
    d = Diagnostics()
    stream(d, 1.0)  # healthy
    assert d.status('travel_sensor').level is Level.OK
    stream(d, 0.5, t0_s=1.0, noise_pct=1.0)
    status = d.status('travel_sensor')
    assert status.level is Level.WARN and 'noisy' in status.message


def test_holding_with_a_charging_drive_is_a_leak_and_a_closed_drive_is_not():
    th = DiagnosticThresholds(leak_settle_s=1.0, leak_time_s=3.0)
    tight = Diagnostics(th)
    stream(tight, 6.0, drive=0.015)
    assert tight.status('leak').level is Level.OK
    leaking = Diagnostics(th)
    changes, _ = stream(leaking, 6.0, drive=0.08)
    ((t_s, name, level),) = changes
    assert (name, level) == ('leak', Level.WARN) and 'loses air' in leaking.status('leak').message
    assert t_s == pytest.approx(1.0 + 3.0, abs=0.01)


def test_a_charging_drive_while_the_travel_is_off_the_band_is_no_leak():
    """A drive that moves the stem (travel outside the band) is not a holding drive."""
    d = Diagnostics(
        DiagnosticThresholds(
            leak_settle_s=1.0, leak_time_s=3.0, deviation_time_s=100.0, no_motion_charge_s=100.0
        )
    )
    stream(d, 6.0, travel_pct=50.0, setpoint_pct=53.0, drive=0.08)
    assert d.status('leak').level is Level.OK


def test_a_stem_that_does_not_move_under_a_hard_drive_is_an_error_within_its_time_constants():
    th = DiagnosticThresholds(
        no_motion_charge_s=0.4, no_motion_discharge_s=1.2, deviation_time_s=100.0
    )
    stuck = Diagnostics(th)
    changes, _ = stream(stuck, 2.0, travel_pct=40.0, setpoint_pct=60.0, drive=1.0)
    ((t_s, name, level),) = changes
    assert (name, level) == ('travel_deviation', Level.ERROR) and t_s == pytest.approx(
        0.4, abs=0.01
    )
    assert 'stem does not move: charging' in stuck.status('travel_deviation').message
    stuck_down = Diagnostics(th)
    changes, _ = stream(stuck_down, 2.0, travel_pct=60.0, setpoint_pct=40.0, drive=-1.0)
    assert [(name, level) for _, name, level in changes] == [('travel_deviation', Level.ERROR)]
    assert (
        changes[0][0] == pytest.approx(1.2, abs=0.01)
        and 'discharging' in stuck_down.status('travel_deviation').message
    )
    moving = Diagnostics(th)  # the same drive, and the stem travels 10 %/s towards the set point
    changes, _ = stream(
        moving, 1.5, travel_pct=lambda t: 40.0 + 10.0 * t, setpoint_pct=60.0, drive=1.0
    )
    assert changes == []
    weak = Diagnostics(th)  # a drive below no_motion_drive is left to the slower deviation band
    changes, _ = stream(weak, 2.0, travel_pct=40.0, setpoint_pct=60.0, drive=0.5)
    assert changes == []


def test_stick_slip_hunting_around_the_set_point_is_stiction_and_a_noisy_hold_is_not():
    th = DiagnosticThresholds(
        hold_settle_s=1.0, stiction_swing_pct=0.25, stiction_reversals=4, stiction_window_s=10.0
    )
    hunting = Diagnostics(th)
    saw = lambda t: 50.0 + 0.3 * (1 if int(t / 0.7) % 2 else -1)  # noqa: E731  jumps of 0.6 % every 0.7 s
    changes, _ = stream(hunting, 8.0, travel_pct=saw, noise_pct=0.03)
    assert ('stiction', Level.WARN) in [(name, level) for _, name, level in changes]
    assert 'stick-slip' in hunting.status('stiction').message
    steady = Diagnostics(th)
    stream(steady, 8.0, noise_pct=0.05)
    assert steady.status('stiction').level is Level.OK


def hunting_pct(t_s: float, level_pct: float, from_s: float, to_s: float) -> float:
    """``level_pct``, hunting from ``from_s`` to ``to_s``: 0.3 % below, above, below ... for 0.7 s
    each."""
    if not from_s < t_s < to_s:
        return level_pct
    return level_pct + (0.3 if int((t_s - from_s) / 0.7) % 2 else -0.3)


def test_hunting_counts_over_the_window_across_the_holds_of_successive_set_points():
    """Three reversals while one set point holds (below, above, below, back: 1.5-3.5 s at 50 %),
    and more once the next has settled (from 5.5 s at 60 %): one packing hunting, named in the
    second hold although neither alone reached four; the step between them counts for nothing."""
    th = DiagnosticThresholds(
        hold_settle_s=1.0, stiction_swing_pct=0.25, stiction_reversals=4, stiction_window_s=10.0
    )
    first = lambda t_s: hunting_pct(t_s, 50.0, 1.5, 3.5)  # noqa: E731
    alone = Diagnostics(th)
    assert not [c for c in stream(alone, 4.0, travel_pct=first)[0] if c[1] == 'stiction']
    across = Diagnostics(th)
    changes, _ = stream(
        across,
        8.0,
        travel_pct=lambda t_s: first(t_s) if t_s < 4.0 else hunting_pct(t_s, 60.0, 5.5, 8.0),
        setpoint_pct=lambda t_s: 50.0 if t_s < 4.0 else 60.0,
    )
    raised = [t_s for t_s, name, level in changes if name == 'stiction' and level is Level.WARN]
    assert raised and 6.0 < raised[0] < 6.5, (
        changes
    )  # the first reversal at 60 %, 6.2 s, is the fourth


def test_thresholds_scale_with_the_time_constants_and_refuse_bad_values():
    fast = DiagnosticThresholds.for_time_constants(0.11, 0.25)
    slow = DiagnosticThresholds.for_time_constants(7.88, 23.98)
    assert fast.deviation_time_s == 1.0 and slow.deviation_time_s == pytest.approx(4 * 23.98)
    assert slow.leak_time_s > fast.leak_time_s and slow.stiction_window_s > fast.stiction_window_s
    assert (
        slow.no_motion_discharge_s
        > slow.no_motion_charge_s
        > fast.no_motion_discharge_s
        > fast.no_motion_charge_s
    )
    assert (
        DiagnosticThresholds.for_time_constants(1.0, 2.0, deviation_time_s=3.0).deviation_time_s
        == 3.0
    )
    with pytest.raises(DiagnosticsError, match='deviation_band_pct must be a finite number > 0'):
        replace(DiagnosticThresholds(), deviation_band_pct=-1.0).validate()
    with pytest.raises(DiagnosticsError, match='supply_lost_fraction < supply_low_fraction'):
        replace(DiagnosticThresholds(), supply_lost_fraction=0.9).validate()
    with pytest.raises(DiagnosticsError, match='time constants must be > 0'):
        DiagnosticThresholds.for_time_constants(0.0, 1.0)
    with pytest.raises(DiagnosticsError, match='nominal_supply_kpa'):
        Diagnostics(nominal_supply_kpa=0.0)


def test_a_repeated_or_slightly_reordered_sample_is_ignored():
    d = Diagnostics()
    _, last_s = stream(d, 0.1)
    for t_s in (last_s, last_s - 0.01, last_s - d.reorder_window_s):
        assert d.update(CellSample(t_s, 10.0, 50.0, 50.0, 0.0)) == []
    assert d.clock_resets == 0


def supply_lost_at(d: Diagnostics, t0_s: float) -> float:
    """Stream half a second of lost supply from ``t0_s``; when the supply ERROR came (nan:
    never)."""
    changes, _ = stream(d, 0.5, t0_s=t0_s, supply_kpa=0.0)
    return next(
        (t for t, name, level in changes if name == 'supply_pressure' and level is Level.ERROR),
        math.nan,
    )


def test_one_sample_stamped_11_days_ahead_costs_one_reset_and_the_supply_alarm_still_comes():
    d = Diagnostics(nominal_supply_kpa=400.0)
    steps = lambda t: 30.0 if t < 5 else 70.0  # noqa: E731
    _, last_s = stream(d, 10.0, travel_pct=steps, setpoint_pct=steps)
    travel_pct = d.total_travel_pct
    d.update(CellSample(last_s + 11 * 86400.0, 10.0, 50.0, 50.0, 0.0, supply_kpa=400.0))
    alarm_s = supply_lost_at(d, last_s)  # the real samples go on where they were
    assert alarm_s == pytest.approx(last_s + d.thresholds.supply_time_s, abs=0.01), alarm_s
    assert d.clock_resets == 1 and d.last_clock_jump_s == pytest.approx(11 * 86400.0, rel=1e-6)
    assert d.total_travel_pct >= travel_pct  # the valve's counters count on across the reset


def test_a_sensor_clock_that_restarts_at_zero_restarts_the_windows_and_they_judge_again():
    d = Diagnostics(nominal_supply_kpa=400.0)
    stream(d, 1.0, t0_s=1000.0, supply_kpa=lambda t: 400.0 if t < 1000.5 else 0.0)
    assert d.status('supply_pressure').level is Level.ERROR
    # a restarted simulator on sim time: its time starts again from 0, its supply back
    changes, _ = stream(d, 0.5, t0_s=0.0, supply_kpa=400.0)
    alarm_s = supply_lost_at(d, 0.5)
    assert alarm_s == pytest.approx(0.5 + d.thresholds.supply_time_s, abs=0.01), alarm_s
    assert (PERIOD_S, 'supply_pressure', Level.OK) in [
        (round(t, 6), name, level) for t, name, level in changes
    ]  # the alarm of the old time base ends with it, on the first sample of the new one
    assert d.clock_resets == 1 and d.last_clock_jump_s == pytest.approx(1001.0, abs=0.01)
    # every window restarted: the deviation timer too, so the first 3 s of an off set point
    # raise nothing, then its WARN
    d = Diagnostics(DiagnosticThresholds(deviation_time_s=3.0))
    stream(d, 2.0, t0_s=100.0, travel_pct=50.0, setpoint_pct=55.0)
    changes, _ = stream(d, 4.0, travel_pct=50.0, setpoint_pct=55.0)
    ((t_s, name, level),) = changes
    assert name == 'travel_deviation' and level is Level.WARN
    assert t_s == pytest.approx(3.0, abs=0.01)


def test_a_bad_reorder_window_is_refused():
    with pytest.raises(DiagnosticsError, match='reorder_window_s must be >= 0'):
        Diagnostics(reorder_window_s=-1.0)
