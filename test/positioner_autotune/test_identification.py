"""Algorithm 1 against synthetic plants whose T_up and T_down are known in closed form."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
import re
from dataclasses import dataclass, field, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from positioner_autotune.errors import AutotuneError
from positioner_autotune.identification import (
    STEP_NAMES,
    DriveRequest,
    FailureReason,
    IdentificationConfig,
    IdentificationError,
    Identifier,
    Step,
    identify_samples,
)

PERIOD_S = 0.0025  # the positioner's sample time
QUIET_S = IdentificationConfig().quiet_s  # step 2 without motion ends after this
LN_95_35 = math.log(0.95 / 0.35)


@dataclass
class Plant:
    """Chamber pressure as a first-order lag toward supply (charge) or exhaust (discharge); the
    stem follows the pressure through the spring bench, stops at both ends, optionally rate-limited
    and with a friction band (the stem sees the pressure through a backlash of band_kpa); the
    sensor adds gaussian noise and 12-bit quantisation over its span. Exact between samples.
    """

    tau_up_s: float
    tau_down_s: float
    supply_kpa: float = 400.0
    bench_kpa: tuple[float, float] = (80.0, 240.0)
    x_discharged_mm: float = 3.0
    stroke_mm: float = 20.0  # signed: < 0 when the travel reading decreases on charge
    pressure_kpa: float = 0.0
    rate_limit_per_s: float = math.inf  # stem speed limit in fractions of the stroke per second
    noise_mm: float = 0.02
    span_mm: float = 30.0  # sensor span, 4096 levels
    stuck: bool = False
    frozen_after_s: float = math.inf
    band_kpa: float = (
        0.0  # friction: charging moves the stem at p - band/2, discharging at p + band/2
    )
    seed: int = 0
    t_s: float = 0.0
    drive: DriveRequest = DriveRequest.RELEASE
    requests: list[tuple[float, DriveRequest, float]] = field(
        default_factory=list
    )  # (t_s, request, pressure)
    history: list[tuple[float, float]] = field(default_factory=list)  # (t_s, true stem fraction)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.stem_kpa = (
            self.pressure_kpa
        )  # the pressure the stem follows, behind the friction band
        self.fraction = self._target_fraction()
        self.frozen_reading: float | None = None

    def _target_fraction(self) -> float:
        lo, hi = self.bench_kpa
        return min(max((self.stem_kpa - lo) / (hi - lo), 0.0), 1.0)

    def apply(self, request: DriveRequest | None) -> None:
        if request is not None:
            self.drive = request
            self.requests.append((self.t_s, request, self.pressure_kpa))

    def advance(self, dt_s: float) -> tuple[float, float, float]:
        """Move time by dt_s; return (t_s, travel reading mm, chamber pressure kPa)."""
        self.t_s += dt_s
        if self.drive is DriveRequest.CHARGE:
            target, tau = self.supply_kpa, self.tau_up_s
        elif self.drive is DriveRequest.DISCHARGE:
            target, tau = 0.0, self.tau_down_s
        else:
            target, tau = self.pressure_kpa, 1.0
        self.pressure_kpa = target + (self.pressure_kpa - target) * math.exp(-dt_s / tau)
        half_kpa = 0.5 * self.band_kpa
        self.stem_kpa = min(
            max(self.stem_kpa, self.pressure_kpa - half_kpa), self.pressure_kpa + half_kpa
        )
        if not self.stuck:
            step = self._target_fraction() - self.fraction
            limit = self.rate_limit_per_s * dt_s
            self.fraction += min(max(step, -limit), limit)
        self.history.append((self.t_s, self.fraction))
        return self.t_s, self.reading(), self.pressure_kpa

    def travel_mm(self, fraction: float) -> float:
        return self.x_discharged_mm + self.stroke_mm * fraction

    def reading(self) -> float:
        if self.t_s >= self.frozen_after_s:
            if self.frozen_reading is None:
                self.frozen_reading = self.reading_of(self.travel_mm(self.fraction))
            return self.frozen_reading
        return self.reading_of(self.travel_mm(self.fraction))

    def reading_of(self, travel_mm: float) -> float:
        lsb = self.span_mm / 4096
        return round((travel_mm + self.noise_mm * self.rng.standard_normal()) / lsb) * lsb

    def pressure_at(self, fraction: float) -> float:
        lo, hi = self.bench_kpa
        return lo + fraction * (hi - lo)

    def true_t_down_s(self) -> float:
        """Exponential decay toward 0 kPa from the 95 % pressure to the 35 % pressure."""
        return self.tau_down_s * math.log(self.pressure_at(0.95) / self.pressure_at(0.35))

    def true_t_up_s(self) -> float:
        """From the last charge command (at whatever pressure the stem had) to the 65 %
        pressure."""
        _, _, p_charge = self.requests[-2]
        return self.tau_up_s * math.log(
            (self.supply_kpa - p_charge) / (self.supply_kpa - self.pressure_at(0.65))
        )


def plant_for(t_up_s: float, t_down_s: float, **kwargs) -> Plant:
    """A plant whose Algorithm-1 time constants are about t_up_s and t_down_s."""
    plant = Plant(tau_up_s=1.0, tau_down_s=1.0, **kwargs)
    p5, p35, p65, p95 = (plant.pressure_at(f) for f in (0.05, 0.35, 0.65, 0.95))
    plant.tau_down_s = t_down_s / math.log(p95 / p35)
    plant.tau_up_s = t_up_s / math.log((plant.supply_kpa - p5) / (plant.supply_kpa - p65))
    return plant


def run(
    plant: Plant,
    config: IdentificationConfig | None = None,
    *,
    with_pressure: bool = True,
    cancel_at_s: float | None = None,
    period_s: float = PERIOD_S,
    max_s: float = 1000.0,
    method: str = 'full',
    meanwhile: Callable[[Identifier, Plant, float], None] | None = None,
):
    """Drive an Identifier with the plant in virtual time; return (identifier, recorded samples).
    ``meanwhile(identifier, plant, t_s)``, after each sample and before the identifier sees it, is
    where a test changes the plant (a fault in a given step)."""
    identifier = Identifier(config, method)
    plant.apply(identifier.start(plant.t_s))
    samples = []
    while not identifier.done and plant.t_s < max_s:
        t_s, travel_mm, pressure_kpa = plant.advance(period_s)
        pressure = pressure_kpa if with_pressure else None
        samples.append((t_s, travel_mm, pressure))
        if cancel_at_s is not None and t_s >= cancel_at_s:
            identifier.cancel(t_s)
            break
        if meanwhile is not None:
            meanwhile(identifier, plant, t_s)
        plant.apply(identifier.update(t_s, travel_mm, pressure))
    return identifier, samples


def crossing_s(plant: Plant, after_s: float, fraction: float, rising: bool) -> float:
    """When the plant's true (noise-free) stem fraction first crossed ``fraction`` after
    ``after_s``."""
    t, f = np.array([row for row in plant.history if row[0] > after_s]).T
    beyond = (f >= fraction) if rising else (f <= fraction)
    i = int(np.argmax(beyond))
    return float(
        np.interp(
            fraction,
            *(
                (f[i - 1 : i + 1], t[i - 1 : i + 1])
                if rising
                else (f[i : i - 2 : -1], t[i : i - 2 : -1])
            ),
        )
    )


TABLE_2 = [  # actuator, T_up s, T_down s (paper, Table 2)
    ('AT63SR5', 0.11, 0.25),
    ('F79E003M', 0.24, 0.28),
    ('3271', 0.14, 0.69),
    ('37-9', 0.93, 2.07),
    ('R250', 0.68, 2.40),
    ('271', 0.93, 2.23),
    ('R1-400', 2.40, 5.13),
    ('38-13', 5.79, 9.95),
    ('37-13', 5.70, 16.51),
    ('R1000', 7.88, 23.98),
]


# --- accuracy
# -------------------------------------------------------------------------------------
@pytest.mark.parametrize(('name', 't_up_s', 't_down_s'), TABLE_2[:7] + [TABLE_2[9]])
def test_identify_recovers_table_2_time_constants_within_half_a_percent(name, t_up_s, t_down_s):
    plant = plant_for(t_up_s, t_down_s, seed=len(name))
    identifier, _ = run(plant)
    result = identifier.result
    assert identifier.error is None
    np.testing.assert_allclose(result.t_up_s, plant.true_t_up_s(), rtol=5e-3)
    np.testing.assert_allclose(result.t_down_s, plant.true_t_down_s(), rtol=5e-3)
    np.testing.assert_allclose((result.x1_mm, result.x2_mm), (3.0, 23.0), atol=0.03)


@pytest.mark.parametrize('stroke_mm', [20.0, -20.0])
@pytest.mark.parametrize('start_kpa', [0.0, 160.0, 400.0])
def test_identify_works_in_both_directions_from_any_start(stroke_mm, start_kpa):
    plant = plant_for(0.93, 2.07, stroke_mm=stroke_mm, pressure_kpa=start_kpa, seed=7)
    identifier, _ = run(plant)
    result = identifier.result
    assert identifier.error is None
    np.testing.assert_allclose((result.x1_mm, result.x2_mm), (3.0, 3.0 + stroke_mm), atol=0.03)
    np.testing.assert_allclose(result.t_up_s, plant.true_t_up_s(), rtol=5e-3)
    np.testing.assert_allclose(result.t_down_s, plant.true_t_down_s(), rtol=5e-3)


@settings(max_examples=25, deadline=None)
@given(
    t_up_s=st.floats(0.11, 1.0),
    gamma=st.floats(1.17, 4.93),
    start_kpa=st.floats(0.0, 400.0),
    stroke_mm=st.sampled_from([12.7, -12.7, 38.1, -38.1]),
    x_discharged_mm=st.floats(-5.0, 5.0),
    seed=st.integers(0, 2**16),
)
def test_identify_is_accurate_for_any_actuator_start_and_orientation(
    t_up_s, gamma, start_kpa, stroke_mm, x_discharged_mm, seed
):
    plant = plant_for(
        t_up_s,
        gamma * t_up_s,
        pressure_kpa=start_kpa,
        stroke_mm=stroke_mm,
        x_discharged_mm=x_discharged_mm,
        span_mm=60.0,
        seed=seed,
    )
    identifier, _ = run(plant)
    assert identifier.error is None
    np.testing.assert_allclose(identifier.result.t_up_s, plant.true_t_up_s(), rtol=1e-2)
    np.testing.assert_allclose(identifier.result.t_down_s, plant.true_t_down_s(), rtol=1e-2)


def test_identify_times_crossings_to_a_fraction_of_the_sample_period():
    # T_up 0.11 s is 44 samples of 2.5 ms: sample-quantised timing would err by up to 2.3 %.
    errors_s = []
    for phase in range(5):
        plant = plant_for(0.11, 0.25, noise_mm=0.0, t_s=phase * PERIOD_S / 5)
        identifier, _ = run(plant)
        errors_s += [
            identifier.result.t_up_s - plant.true_t_up_s(),
            identifier.result.t_down_s - plant.true_t_down_s(),
        ]
    assert max(abs(e) for e in errors_s) < PERIOD_S / 20


def test_identify_follows_a_rate_limited_stem():
    # The stem speed limit (2 strokes/s) binds while charging: T_up is then longer than the
    # pressure lag's.
    plant = plant_for(0.11, 0.25, rate_limit_per_s=2.0, seed=3)
    identifier, _ = run(plant)
    t_charge, _, _ = plant.requests[-2]
    t_discharge, _, _ = plant.requests[-3]
    true_up_s = crossing_s(plant, t_charge, 0.65, rising=True) - t_charge
    true_down_s = crossing_s(plant, t_discharge, 0.35, False) - crossing_s(
        plant, t_discharge, 0.95, False
    )
    assert true_up_s > 1.2 * plant.true_t_up_s()
    np.testing.assert_allclose(identifier.result.t_up_s, true_up_s, rtol=1e-2)
    np.testing.assert_allclose(identifier.result.t_down_s, true_down_s, rtol=1e-2)


def test_identify_drives_discharge_charge_discharge_charge_release():
    plant = plant_for(0.24, 0.28)
    run(plant)
    assert [request for _, request, _ in plant.requests] == [
        DriveRequest.DISCHARGE,
        DriveRequest.CHARGE,
        DriveRequest.DISCHARGE,
        DriveRequest.CHARGE,
        DriveRequest.RELEASE,
    ]
    t_charge, _, p_charge = plant.requests[-2]
    assert abs(p_charge - plant.pressure_at(0.05)) < 0.01 * (
        plant.bench_kpa[1] - plant.bench_kpa[0]
    )


def test_identify_reports_seven_step_durations_that_add_up_to_the_duration():
    identifier, _ = run(plant_for(0.68, 2.40))
    result = identifier.result
    assert len(result.step_durations_s) == len(STEP_NAMES) == 7
    assert all(
        type(value) is float for value in dataclasses.astuple(result)[:5] + result.step_durations_s
    )
    np.testing.assert_allclose(sum(result.step_durations_s), result.duration_s, rtol=1e-12)
    np.testing.assert_allclose(
        result.step_durations_s[4], result.t_down_s, rtol=2e-2
    )  # step 5 is the T_down timer


@pytest.mark.parametrize(
    ('t_up_s', 't_down_s', 'max_duration_s'), [(0.11, 0.25, 20.0), (7.88, 23.98, 100.0)]
)
def test_identify_from_rest_takes_about_as_long_as_the_paper_reports(
    t_up_s, t_down_s, max_duration_s
):
    identifier, _ = run(plant_for(t_up_s, t_down_s))
    assert identifier.result.duration_s < max_duration_s


def test_identify_without_pressure_repeats_step_2_when_the_stem_rested_charged():
    # Discharge dead time from 400 kPa to the 240 kPa bench top is about 3.5 s > quiet_s (3 s).
    plant = plant_for(2.40, 5.13, pressure_kpa=400.0)
    identifier, _ = run(plant, with_pressure=False)
    assert identifier.error is None
    assert [request for _, request, _ in plant.requests][:4] == [
        DriveRequest.DISCHARGE,
        DriveRequest.CHARGE,
        DriveRequest.DISCHARGE,
        DriveRequest.CHARGE,
    ]
    np.testing.assert_allclose(
        (identifier.result.x1_mm, identifier.result.x2_mm), (3.0, 23.0), atol=0.03
    )
    np.testing.assert_allclose(identifier.result.t_down_s, plant.true_t_down_s(), rtol=5e-3)


def test_identify_keeps_progress_visible():
    plant = plant_for(0.24, 0.28)
    identifier = Identifier()
    assert (identifier.step, identifier.step_name, identifier.travel_fraction) == (
        0,
        'not started',
        None,
    )
    plant.apply(identifier.start(0.0))
    seen = {}
    while not identifier.done:
        t_s, travel_mm, pressure_kpa = plant.advance(PERIOD_S)
        plant.apply(identifier.update(t_s, travel_mm, pressure_kpa))
        seen.setdefault(identifier.step, (identifier.travel_fraction, identifier.elapsed_s))
    assert sorted(seen) == [2, 3, 4, 5, 6, 7]
    assert seen[2][0] is None and seen[3][0] is None
    np.testing.assert_allclose([seen[k][0] for k in (5, 6, 7)], [0.95, 0.35, 0.05], atol=0.03)
    np.testing.assert_allclose(identifier.elapsed_s, identifier.result.duration_s, atol=PERIOD_S)
    assert 0.65 <= identifier.travel_fraction < 0.75


# --- replay
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize('with_pressure', [True, False])
def test_offline_replay_equals_the_live_result(with_pressure):
    identifier, samples = run(
        plant_for(0.93, 2.23, pressure_kpa=150.0, seed=5), with_pressure=with_pressure
    )
    rows = samples if with_pressure else [(t, x) for t, x, _ in samples]
    assert identify_samples(rows, start_s=0.0) == identifier.result
    assert (
        identify_samples(
            np.array(samples, dtype=float) if with_pressure else np.array(rows), start_s=0.0
        )
        == identifier.result
    )


def test_offline_replay_of_a_truncated_recording_fails_as_incomplete():
    _, samples = run(plant_for(0.24, 0.28))
    cut_s = (
        QUIET_S + 0.25
    )  # step 2 rests quiet_s, then the charge of step 3 takes longer than 0.25 s
    with pytest.raises(
        IdentificationError,
        match=rf'incomplete: the recording ends in step 3 .* after {cut_s:.2f} s',
    ) as err:
        identify_samples(samples[: int(cut_s / PERIOD_S)], start_s=0.0)
    assert err.value.reason is FailureReason.INCOMPLETE


def test_offline_replay_raises_the_failure_of_the_recorded_run():
    identifier, samples = run(plant_for(0.24, 0.28, stuck=True))
    with pytest.raises(IdentificationError) as err:
        identify_samples(samples, start_s=0.0)
    assert err.value.reason is identifier.error.reason is FailureReason.NO_MOTION


# --- failures
# -------------------------------------------------------------------------------------
def fail(
    plant: Plant, config: IdentificationConfig | None = None, **kwargs
) -> tuple[IdentificationError, Plant]:
    identifier, _ = run(plant, config, **kwargs)
    assert identifier.result is None and identifier.done
    if identifier.error.reason is not FailureReason.CANCELLED:
        assert plant.requests[-1][1] is DriveRequest.RELEASE
    return identifier.error, plant


def test_identify_fails_when_stem_does_not_move():
    error, plant = fail(plant_for(0.24, 0.28, stuck=True))
    assert error.reason is FailureReason.NO_MOTION
    assert (
        'step 3' in str(error)
        and 'did not move on charge' in str(error)
        and 'stuck stem?' in str(error)
    )
    np.testing.assert_allclose(
        plant.t_s, QUIET_S + 20.0, atol=0.1
    )  # quiet_s, then motion_start_timeout_s


def test_identify_fails_as_no_motion_with_a_hint_when_the_sensor_is_frozen_from_the_start():
    error, _ = fail(plant_for(0.24, 0.28, frozen_after_s=0.0))
    assert error.reason is FailureReason.NO_MOTION
    assert re.search(r'did not change at all for 2\d\.\d\d s: frozen sensor\?', str(error))


def test_identify_without_pressure_fails_on_a_stuck_stem_after_retrying_the_discharge():
    config = IdentificationConfig(motion_start_timeout_s=2.0, step_timeout_s=10.0)
    error, plant = fail(plant_for(0.24, 0.28, stuck=True), config, with_pressure=False)
    assert error.reason is FailureReason.NO_MOTION
    assert 'step 2' in str(error) and 'did not move on discharge' in str(error)
    np.testing.assert_allclose(plant.t_s, QUIET_S + 2.0 + 10.0, atol=0.1)


def test_identify_fails_when_stem_sticks_mid_travel():
    def stick_in_step_5(identifier: Identifier, plant: Plant, _t_s: float) -> None:
        plant.stuck = identifier.step == 5

    identifier, _ = run(plant_for(0.24, 0.28), with_pressure=False, meanwhile=stick_in_step_5)
    assert identifier.error.reason is FailureReason.NO_MOTION
    assert 'step 5' in str(identifier.error) and 'did not move on discharge' in str(
        identifier.error
    )


def test_identify_fails_when_range_is_too_small():
    error, _ = fail(plant_for(0.24, 0.28, stroke_mm=1.5))
    assert error.reason is FailureReason.RANGE_TOO_SMALL
    assert 'range 1.5' in str(error) and 'min_range_mm 2' in str(error)


def test_identify_fails_when_supply_is_lost_before_the_charge():
    error, plant = fail(plant_for(0.24, 0.28, supply_kpa=0.0))
    assert error.reason is FailureReason.SUPPLY_LOST and 'step 3' in str(error)
    np.testing.assert_allclose(plant.t_s, QUIET_S + 3.0, atol=0.1)  # quiet_s, then supply_check_s


def run_linked(
    plant: Plant,
    *,
    late_s: Callable[[Identifier, int], float] = lambda _identifier, _charges: 0.0,
    bunch: Callable[[Identifier, int], int] = lambda _identifier, _tries: 1,
    lose: Callable[[Identifier, Plant, int], bool] = lambda _identifier, _plant, _tries: False,
) -> Identifier:
    """Drive an Identifier through a link to ``plant``, which reports its drive source.

    A request goes out when the reading that asks for it is delivered and is applied from the
    next sample on, as the simulator's services apply it, or a charge ``late_s(identifier,
    charges)`` late (charges: the charge requests so far).
    ``bunch(identifier, tries)`` (tries: the step-7 charges asked for so far) is how many readings
    the link holds back and then delivers at once.
    ``lose(identifier, plant, tries)`` drops the reading just taken.
    """
    identifier = Identifier()
    pending = [(0, identifier.start(0.0))]
    held: list[tuple[float, float, float, bool]] = []
    charges = tries = k = 0
    while not identifier.done and plant.t_s < 100.0:
        k += 1
        t_s, travel_mm, pressure_kpa = plant.advance(PERIOD_S)
        charging = plant.drive is DriveRequest.CHARGE  # in force over the period just simulated
        while pending and pending[0][0] <= k:
            plant.apply(pending.pop(0)[1])
        if lose(identifier, plant, tries):
            continue
        held.append((t_s, travel_mm, pressure_kpa, charging))
        if len(held) < bunch(identifier, tries):
            continue
        for sample in held:
            step = identifier.step
            request = identifier.update(*sample)
            if request is not None:
                charge = request is DriveRequest.CHARGE
                charges += charge
                tries += charge and step == Step.DISCHARGE_TO_5
                late = charge and late_s(identifier, charges) or 0.0
                pending.append((k + max(1, round(late / PERIOD_S)), request))
            if identifier.done:
                break
        held.clear()
    for _, request in pending:  # the release
        plant.apply(request)
    return identifier


def test_the_supply_is_judged_from_when_the_actuator_reports_the_charge_in_force():
    """A remote actuator on a loaded host applies step 3's charge seconds late (a 4x simulator
    falls behind): no pressure rise before the charge took effect is a lost supply."""

    def step_3_late(identifier: Identifier, _charges: int) -> float:
        return (
            2.0 * IdentificationConfig().supply_check_s if identifier.step == Step.FIND_X2 else 0.0
        )

    assert run_linked(plant_for(0.24, 0.28), late_s=step_3_late).result is not None
    lost = run_linked(plant_for(0.24, 0.28, supply_kpa=0.0), late_s=step_3_late)
    assert lost.error.reason is FailureReason.SUPPLY_LOST and 'in 3.0' in str(lost.error), (
        lost.error
    )


def test_identify_fails_when_supply_is_lost_during_the_last_charge():
    def lose_supply_in_step_6(identifier: Identifier, plant: Plant, _t_s: float) -> None:
        if identifier.step == 6:
            plant.supply_kpa = 0.0

    identifier, _ = run(plant_for(0.24, 0.28), meanwhile=lose_supply_in_step_6)
    assert identifier.error.reason is FailureReason.SUPPLY_LOST
    assert 'step 7' in str(identifier.error)


def test_identify_fails_when_the_sensor_freezes_after_showing_noise():
    def freeze_in_step_5(identifier: Identifier, plant: Plant, t_s: float) -> None:
        if identifier.step == 5 and math.isinf(plant.frozen_after_s):
            plant.frozen_after_s = t_s + 0.5

    plant = plant_for(0.68, 2.40)
    identifier, _ = run(plant, meanwhile=freeze_in_step_5)
    error = identifier.error
    assert error.reason is FailureReason.SENSOR_FROZEN and 'step 5' in str(error)
    np.testing.assert_allclose(
        plant.t_s, plant.frozen_after_s + IdentificationConfig().frozen_window_s, atol=0.01
    )


@pytest.mark.parametrize('at_fraction', [0.02, 0.07, 0.3, 0.7])
def test_a_sensor_that_freezes_while_the_stem_charges_is_frozen_not_a_stem_at_rest(at_fraction):
    """Early in a slow charge the rest window is its shortest (settle_min_s, 0.1 s), shorter than
    frozen_window_s: readings bit-identical over it are a frozen sensor, never x2 (a busy-core cell
    run reported range_too_small for a sensor frozen at 7 % of an R1-400's stroke)."""

    def freeze_in_step_3(identifier: Identifier, plant: Plant, t_s: float) -> None:
        if (
            identifier.step == 3
            and plant.fraction >= at_fraction
            and math.isinf(plant.frozen_after_s)
        ):
            plant.frozen_after_s = t_s

    plant = plant_for(2.40, 2.40)
    identifier, _ = run(plant, meanwhile=freeze_in_step_3)
    error = identifier.error
    assert (
        error is not None
        and error.reason is FailureReason.SENSOR_FROZEN
        and 'step 3' in str(error)
    ), error
    np.testing.assert_allclose(
        plant.t_s, plant.frozen_after_s + IdentificationConfig().frozen_window_s, atol=0.01
    )


def test_identify_does_not_call_a_noiseless_sensor_frozen():
    identifier, _ = run(plant_for(0.68, 2.40, noise_mm=0.0))
    assert identifier.error is None


def test_identify_times_out_when_the_discharge_is_far_too_slow():
    def slow_down_in_step_5(identifier: Identifier, plant: Plant, _t_s: float) -> None:
        if identifier.step == 5:
            plant.tau_down_s = 80.0  # 95 % -> 35 % now takes far longer than the limit

    identifier, _ = run(plant_for(0.24, 0.28), meanwhile=slow_down_in_step_5)
    assert identifier.error.reason is FailureReason.TIMEOUT
    # limit: timeout_factor x the longer of step 2 (quiet_s) and step 3
    limit_s = IdentificationConfig().timeout_factor * QUIET_S
    assert re.search(
        rf'step 5 .* not finished after {limit_s:.1f}\d s \(limit {limit_s:.1f}\d s\), travel '
        r'\d+\.\d %',
        str(identifier.error),
    )


def test_cancel_ends_the_experiment_as_cancelled():
    cancel_s = QUIET_S + 0.5  # during the charge of step 3
    error, plant = fail(plant_for(0.68, 2.40), cancel_at_s=cancel_s)
    assert error.reason is FailureReason.CANCELLED
    assert 'step 3' in str(error) and f'after {cancel_s:.2f} s' in str(error)


def test_update_after_the_end_is_ignored():
    identifier, samples = run(plant_for(0.24, 0.28))
    result = identifier.result
    assert identifier.update(samples[-1][0] + 1.0, 0.0) is None
    identifier.cancel(samples[-1][0] + 2.0)
    assert identifier.result is result and identifier.error is None


def test_update_ignores_stale_and_non_finite_samples():
    identifier = Identifier()
    identifier.start(1.0)
    assert identifier.update(0.5, 3.0) is None  # before start
    assert identifier.update(1.1, math.nan) is None
    assert identifier.step == 1
    identifier.update(1.2, 3.0)
    assert (
        identifier.update(1.2, 9.0) is None and identifier.step == 2
    )  # not later than the last sample
    np.testing.assert_allclose(identifier.elapsed_s, 0.2)


def test_update_before_start_is_refused():
    with pytest.raises(AutotuneError, match=r'update\(\) before start\(\)'):
        Identifier().update(0.0, 1.0)


def test_start_twice_is_refused():
    identifier = Identifier()
    identifier.start(0.0)
    with pytest.raises(AutotuneError, match='called twice'):
        identifier.start(1.0)


@pytest.mark.parametrize(
    ('changes', 'message'),
    [
        (
            {'down_end_fraction': 0.99},
            'up_start_fraction < down_end_fraction < down_start_fraction',
        ),
        ({'up_end_fraction': 0.01}, 'up_start_fraction < up_end_fraction'),
        ({'quiet_s': math.inf}, r'quiet_s must be a finite number >= 0, got inf'),
        ({'timeout_factor': 0.0}, r'timeout_factor must be > 0'),
        ({'settle_min_s': 6.0}, r'settle_min_s <= settle_max_s'),
    ],
)
def test_invalid_config_is_refused_naming_the_value(changes, message):
    with pytest.raises(AutotuneError, match=message):
        Identifier(replace(IdentificationConfig(), **changes))


@pytest.mark.parametrize('reported', [True, False])
def test_t_up_starts_when_the_actuator_reports_the_charge_in_force_not_at_the_request(reported):
    """A remote actuator (ROS service) applies a request some periods late; with its drive source
    reported, that latency does not count into T_up. (Within what the identifier vouches for:
    late_charge_fraction of 0.24 s is 9.6 ms; a charge later than that is test_vouched's.)"""
    latency = 3  # periods, 7.5 ms
    plant = plant_for(0.24, 0.28)
    identifier = Identifier()
    pending = [(0, identifier.start(0.0))]
    applied_at: dict[DriveRequest, float] = {}
    k = 0
    while not identifier.done:
        k += 1
        t_s, travel_mm, pressure_kpa = plant.advance(PERIOD_S)
        charging = plant.drive is DriveRequest.CHARGE  # in force over the period just simulated
        while pending and pending[0][0] + latency <= k:
            request = pending.pop(0)[1]
            plant.apply(request)
            applied_at[request] = t_s
        request = identifier.update(t_s, travel_mm, pressure_kpa, charging if reported else None)
        if request is not None:
            pending.append((k, request))
    t65 = next(t for t, f in plant.history if t > applied_at[DriveRequest.CHARGE] and f >= 0.65)
    from_applied_s = t65 - applied_at[DriveRequest.CHARGE]
    late_s = latency * PERIOD_S
    expected = from_applied_s if reported else from_applied_s + late_s
    np.testing.assert_allclose(identifier.result.t_up_s, expected, atol=1.5 * PERIOD_S)
    requests = [request for _, request, _ in plant.requests] + [request for _, request in pending]
    assert requests == FULL_REQUESTS  # a constant latency: nothing repeated


FULL_REQUESTS = [
    DriveRequest.DISCHARGE,
    DriveRequest.CHARGE,
    DriveRequest.DISCHARGE,
    DriveRequest.CHARGE,
    DriveRequest.RELEASE,
]


def repeated(n: int) -> list[DriveRequest]:
    """The requests of a run whose steps 6-7 were run ``n`` times more."""
    return (
        FULL_REQUESTS[:-1]
        + [DriveRequest.DISCHARGE, DriveRequest.CHARGE] * n
        + [DriveRequest.RELEASE]
    )


def requests(plant: Plant) -> list[DriveRequest]:
    return [request for _, request, _ in plant.requests]


@pytest.mark.parametrize('late_charges', [1, 2, 3])
def test_a_step_7_charge_that_came_late_is_timed_again_and_the_most_timely_one_kept(late_charges):
    """A loaded host now and then applies a request tens of ms late: the stem discharges below 5 %
    meanwhile and the charge from there takes longer. Such a charge is repeated (steps 6-7), at
    most late_charge_retries times, and T_up comes from the first one in time; when none is, the
    identification fails as charge_late instead of giving a long T_up."""
    config = IdentificationConfig()
    plant = plant_for(
        0.11, 0.25
    )  # AT63SR5's time constants: 40 ms late add about 10 % to its T_up
    identifier = run_linked(
        plant, late_s=lambda _, charges: 0.04 if 2 <= charges <= 1 + late_charges else 0.0
    )
    retries = min(late_charges, config.late_charge_retries)
    assert requests(plant) == repeated(retries)
    if late_charges <= config.late_charge_retries:  # the last charge was timely: its T_up is kept
        np.testing.assert_allclose(
            identifier.result.t_up_s, plant.true_t_up_s(), atol=1.5 * PERIOD_S
        )
        assert identifier.result.t_up_s == pytest.approx(0.11, rel=0.02)
    else:  # every charge late: no T_up is vouched for
        assert identifier.result is None
        assert identifier.error.reason is FailureReason.CHARGE_LATE
        assert 'timed 3 times, none vouched for (charge latencies 40.0, 40.0, 40.0 ms)' in str(
            identifier.error
        ), identifier.error


# --- readings lost
# ---------------------------------------------------------------------------------
def run_losing(
    plant: Plant, step: Step, from_s: float, lost_s: float, method: str = 'full'
) -> Identifier:
    """Like :func:`run`, but the readings of ``lost_s`` from ``from_s`` into the first ``step``
    never reach the identifier (a starved subscriber, a lossy link); the plant runs on
    meanwhile."""
    identifier = Identifier(None, method)
    plant.apply(identifier.start(plant.t_s))
    entered_s = None
    while not identifier.done and plant.t_s < 1000.0:
        t_s, travel_mm, pressure_kpa = plant.advance(PERIOD_S)
        if identifier.step == step and entered_s is None:
            entered_s = t_s
        if entered_s is not None and entered_s + from_s <= t_s < entered_s + from_s + lost_s:
            continue
        plant.apply(identifier.update(t_s, travel_mm, pressure_kpa))
    return identifier


@pytest.mark.parametrize(
    ('step', 'method', 'timed'),
    [
        (Step.TIME_T_UP, 'full', 'T_up'),
        (Step.TIME_T_DOWN, 'full', 'T_down'),
        (Step.FIND_X2, 'quick', 'T_up'),
    ],
)
def test_readings_lost_within_a_timed_span_fail_the_run_instead_of_timing_the_gap(
    step, method, timed
):
    whole = run_losing(plant_for(2.40, 5.13), step, 0.0, 0.0, method)
    assert whole.error is None and whole.result.method == method
    identifier = run_losing(
        plant_for(2.40, 5.13), step, 0.2, 0.3, method
    )  # 2.4 s: up to 24 ms may be missing
    assert identifier.result is None and identifier.error.reason is FailureReason.READINGS_LOST, (
        identifier.error
    )
    gap = re.search(
        r'no reading for ([\d.]+) ms from [\d.]+ s, within the span that timed (\w+) ',
        str(identifier.error),
    )
    assert gap and gap[2] == timed and 300.0 < float(gap[1]) <= 300.0 + 2e3 * PERIOD_S, (
        identifier.error
    )


def test_a_few_readings_lost_or_a_gap_outside_the_timed_spans_still_give_an_accurate_result():
    truth = run_losing(plant_for(0.24, 0.28), Step.TIME_T_UP, 0.0, 0.0).result
    for step, from_s, lost_s in ((Step.TIME_T_UP, 0.1, 3 * PERIOD_S), (Step.FIND_X1, 0.5, 0.5)):
        identifier = run_losing(plant_for(0.24, 0.28), step, from_s, lost_s)
        assert identifier.error is None, (step, identifier.error)
        np.testing.assert_allclose(
            (identifier.result.t_up_s, identifier.result.t_down_s),
            (truth.t_up_s, truth.t_down_s),
            rtol=5e-3,
        )


# --- method quick
# ---------------------------------------------------------------------------------
NO_IP_LAG = IdentificationConfig(
    ip_lag_s=0.0
)  # the synthetic plant switches its pressure lag at once


@pytest.mark.parametrize(('name', 't_up_s', 't_down_s'), TABLE_2)
def test_quick_reads_t_up_back_from_the_first_charge_and_t_down_off_the_discharge_to_65_pct(
    name, t_up_s, t_down_s
):
    full, _ = run(plant_for(t_up_s, t_down_s, seed=len(name)), NO_IP_LAG)
    plant = plant_for(t_up_s, t_down_s, seed=len(name))
    quick, _ = run(plant, NO_IP_LAG, method='quick')
    assert quick.error is None and quick.result.method == 'quick' and full.result.method == 'full'
    assert [request for _, request, _ in plant.requests] == [
        DriveRequest.DISCHARGE,
        DriveRequest.CHARGE,
        DriveRequest.DISCHARGE,
        DriveRequest.RELEASE,
    ]
    released_s = plant.requests[-1][0]
    assert (
        0.55 < dict(plant.history)[released_s] < NO_IP_LAG.quick_down_end_fraction
    )  # released soon after 65 %
    np.testing.assert_allclose(quick.result.t_up_s, full.result.t_up_s, rtol=5e-3)
    np.testing.assert_allclose(quick.result.t_down_s, plant.true_t_down_s(), rtol=5e-3)
    np.testing.assert_allclose((quick.result.x1_mm, quick.result.x2_mm), (3.0, 23.0), atol=0.03)
    assert quick.result.step_durations_s[5:] == (0.0, 0.0)
    np.testing.assert_allclose(
        sum(quick.result.step_durations_s), quick.result.duration_s, rtol=1e-12
    )
    assert quick.result.duration_s < full.result.duration_s - full.result.step_durations_s[5]


def test_quick_reads_t_down_off_a_straight_discharge_as_well_as_off_a_first_order_one():
    # a stem speed limit that binds the whole stroke: the travel falls at a constant 0.2 of it a
    # second
    plant = plant_for(0.93, 2.07, rate_limit_per_s=0.2, seed=4)
    quick, _ = run(plant, NO_IP_LAG, method='quick')
    full, _ = run(plant_for(0.93, 2.07, rate_limit_per_s=0.2, seed=4), NO_IP_LAG)
    assert quick.error is None and quick.result.method == 'quick'
    np.testing.assert_allclose(full.result.t_down_s, 0.6 / 0.2, rtol=5e-3)
    np.testing.assert_allclose(quick.result.t_down_s, full.result.t_down_s, rtol=5e-3)


def test_quick_fails_as_implausible_when_the_discharge_it_saw_would_stop_short_of_35_pct():
    # the exhaust vents toward 160 kPa, the bench's 50 %: the stem passes 65 % and slows toward 50
    # %
    floor_kpa = Plant(1.0, 1.0).pressure_at(0.5)

    def vent_to_floor(identifier: Identifier, plant: Plant, _t_s: float) -> None:
        if identifier.step >= Step.DISCHARGE_TO_95 and plant.drive is DriveRequest.DISCHARGE:
            plant.pressure_kpa += floor_kpa * (1.0 - math.exp(-PERIOD_S / plant.tau_down_s))

    plant = plant_for(0.93, 2.07, seed=6)
    quick, _ = run(plant, NO_IP_LAG, method='quick', meanwhile=vent_to_floor)
    assert quick.result is None and quick.error.reason is FailureReason.IMPLAUSIBLE
    assert 'never reaches 35 %' in str(quick.error)
    assert plant.requests[-1][1] is DriveRequest.RELEASE


def test_quick_ends_step_3_soon_after_the_stem_reaches_its_end_stop():
    """The stem keeps still at its stop while the chamber pressure goes on rising: settle_min_s
    tells."""
    plant = plant_for(
        2.4, 5.13, seed=1
    )  # R1-400's time constants; the stem stops at 240 kPa, supply 400
    quick, _ = run(plant, NO_IP_LAG, method='quick')
    (charged_s, _, _), (discharged_s, _, _) = plant.requests[1:3]
    at_stop_s = next(t for t, f in plant.history if t > charged_s and f >= 1.0)
    assert discharged_s - at_stop_s < NO_IP_LAG.settle_min_s + 0.05 < NO_IP_LAG.quick_settle_max_s
    assert quick.result.x2_mm == pytest.approx(23.0, abs=0.03)


def test_quick_waits_out_a_stem_that_creeps_toward_a_balance_below_its_stop():
    """Supply below the top of the bench: the stem approaches its balance as the pressure
    approaches the supply, moving with it; no end stop is seen and the settle window decides, as in
    full."""
    kwargs = dict(bench_kpa=(80.0, 420.0), seed=2)
    full, _ = run(plant_for(2.4, 5.13, **kwargs), NO_IP_LAG)
    quick, _ = run(plant_for(2.4, 5.13, **kwargs), NO_IP_LAG, method='quick')
    assert quick.result.method == 'quick'
    np.testing.assert_allclose(quick.result.x2_mm, full.result.x2_mm, atol=0.1)
    np.testing.assert_allclose(quick.result.t_up_s, full.result.t_up_s, rtol=0.01)


@pytest.mark.parametrize('band_kpa', [8.0, 16.0])
def test_quick_adds_the_time_to_charge_across_the_friction_band(band_kpa):
    # Step 7 charges from the discharging branch at 5 %: band_kpa below where step 3's charge
    # passed 5 %.
    full, _ = run(plant_for(0.93, 2.07, band_kpa=band_kpa, seed=3), NO_IP_LAG)
    quick, _ = run(plant_for(0.93, 2.07, band_kpa=band_kpa, seed=3), NO_IP_LAG, method='quick')
    without_band, _ = run(plant_for(0.93, 2.07, seed=3), NO_IP_LAG)
    assert full.result.t_up_s > 1.05 * without_band.result.t_up_s  # the band matters here ...
    np.testing.assert_allclose(
        quick.result.t_up_s, full.result.t_up_s, rtol=5e-3
    )  # ... and quick accounts for it
    np.testing.assert_allclose(quick.result.t_down_s, full.result.t_down_s, rtol=5e-3)


def test_quick_adds_the_ip_transducers_reversal_delay():
    config = IdentificationConfig(ip_lag_s=0.01, ip_dead_band=0.02)
    plain, _ = run(plant_for(0.93, 2.07, seed=3), NO_IP_LAG, method='quick')
    lagged, _ = run(plant_for(0.93, 2.07, seed=3), config, method='quick')
    np.testing.assert_allclose(
        lagged.result.t_up_s - plain.result.t_up_s, 0.01 * (1.0 + math.log(2.0 / 0.98)), rtol=1e-9
    )


def test_quick_without_the_chamber_pressure_runs_full():
    plant = plant_for(0.93, 2.07, band_kpa=8.0, seed=4)
    quick, _ = run(plant, NO_IP_LAG, with_pressure=False, method='quick')
    full, _ = run(plant_for(0.93, 2.07, band_kpa=8.0, seed=4), NO_IP_LAG, with_pressure=False)
    assert quick.result.method == 'full' and len(plant.requests) == 5
    assert quick.result == full.result


def test_quick_ends_step_2_early_only_when_the_chamber_is_at_exhaust():
    config = replace(NO_IP_LAG, quick_quiet_s=0.25)
    empty, _ = run(plant_for(0.24, 0.28, seed=2), config, method='quick')
    assert 0.25 <= empty.result.step_durations_s[1] < 0.3 < QUIET_S
    # Resting charged: the chamber vents for seconds before the stem moves; step 2 must wait for
    # it.
    plant = plant_for(2.40, 5.13, pressure_kpa=400.0, seed=2)
    charged, _ = run(plant, config, method='quick')
    np.testing.assert_allclose(
        (charged.result.x1_mm, charged.result.x2_mm), (3.0, 23.0), atol=0.03
    )
    assert [request for _, request, _ in plant.requests] == [
        DriveRequest.DISCHARGE,
        DriveRequest.CHARGE,
        DriveRequest.DISCHARGE,
        DriveRequest.RELEASE,
    ]
    # Resting below the bench but not empty: the stem cannot move, yet step 2 waits until the
    # chamber has vented.
    venting, _ = run(plant_for(0.93, 2.07, pressure_kpa=60.0, seed=2), config, method='quick')
    full, _ = run(plant_for(0.93, 2.07, pressure_kpa=60.0, seed=2), config)
    assert (
        venting.result.step_durations_s[1] > 10.0
    )  # 60 kPa -> 4 kPa, where full deems the pressure settled
    np.testing.assert_allclose(
        venting.result.step_durations_s[1], full.result.step_durations_s[1], atol=0.1
    )


def test_offline_replay_of_a_quick_run_equals_the_live_result():
    identifier, samples = run(
        plant_for(0.93, 2.23, band_kpa=6.0, pressure_kpa=150.0, seed=5), method='quick'
    )
    assert identifier.result.method == 'quick'
    assert identify_samples(samples, start_s=0.0, method='quick') == identifier.result


@pytest.mark.parametrize('method', ['', 'full', 'quick'])
def test_methods_by_name(method):
    assert Identifier(method=method).method == (method or 'full')


def test_an_unknown_method_is_refused_naming_the_valid_ones():
    with pytest.raises(
        AutotuneError, match=r"method must be one of full, quick or empty, got 'fast'"
    ):
        Identifier(method='fast')


# --- vouched for: step 7's T_up only from a charge in time and at a known instant
# ----------------------------------------------------------------------------------
# A loaded host shows as readings that reach the identifier late or in bunches (a starved sampler,
# a simulator catching up after a stall: its states go out together, stamped with their instants),
# so the charge it asks for at the 5 % crossing lands late; and as readings missing at the charge
# (a simulator that dropped steps, a queue that overflowed). The plant runs on regardless, as the
# actuator does (full.charge_doubt).
def bunched_near_5_percent(size: int, late_tries: int) -> Callable[[Identifier, int], int]:
    """Readings in bunches of ``size`` while step 6 runs toward 5 %, for the first ``late_tries``
    step-7 charges: the 5 % crossing reaches the identifier up to ``size`` periods late."""
    return lambda identifier, tries: (
        size if identifier.step == Step.DISCHARGE_TO_5 and tries < late_tries else 1
    )


@pytest.mark.parametrize(('t_up_s', 't_down_s'), [(0.11, 0.25), (0.68, 2.4)])
def test_a_clean_link_is_vouched_for_at_the_first_step_7_and_times_t_up_unchanged(
    t_up_s, t_down_s
):
    plant = plant_for(t_up_s, t_down_s)
    identifier = run_linked(plant)
    assert requests(plant) == FULL_REQUESTS and identifier.result.t_up_tries == 1
    np.testing.assert_allclose(identifier.result.t_up_s, plant.true_t_up_s(), atol=1.5 * PERIOD_S)


def test_late_bunched_readings_make_the_charge_late_and_step_7_is_run_again_until_in_time():
    """AT63SR5's time constants: a 5 % crossing delivered 12 periods late (30 ms) adds about 8 % to
    its T_up; such a step 7 is repeated and the next, delivered in time, gives the clean T_up."""
    clean = run_linked(plant_for(0.11, 0.25)).result
    plant = plant_for(0.11, 0.25)
    identifier = run_linked(plant, bunch=bunched_near_5_percent(12, late_tries=1))
    assert requests(plant) == repeated(1) and identifier.result.t_up_tries == 2
    np.testing.assert_allclose(identifier.result.t_up_s, plant.true_t_up_s(), atol=1.5 * PERIOD_S)
    assert identifier.result.t_up_s == pytest.approx(clean.t_up_s, abs=1.5 * PERIOD_S)


def test_a_charge_late_on_every_try_fails_as_charge_late_and_gives_no_t_up():
    """A host loaded for good (a simulator behind, a sampler starved): every 5 % crossing arrives
    in a bunch of 12 readings; after late_charge_retries repeats the identification fails and
    says by how much and against what."""
    plant = plant_for(0.11, 0.25)
    identifier = run_linked(plant, bunch=bunched_near_5_percent(12, late_tries=99))
    assert requests(plant) == repeated(IdentificationConfig().late_charge_retries)
    assert identifier.result is None
    assert identifier.error.reason is FailureReason.CHARGE_LATE
    message = str(identifier.error)
    assert message.startswith(
        'charge_late: step 7 (time T_up: charge, 5 % -> 65 %): timed 3 times'
    )
    assert 'at most 5.0 ms allowed against T_up' in message, message  # 2 periods > 4 % of 0.11 s


def test_a_delay_small_against_a_slow_t_up_is_harmless_and_passes():
    """The same 30 ms on R250's T_up of 0.68 s add about 0.7 %: within late_charge_fraction of it
    (27 ms) plus the link's own period, vouched for at once."""
    plant = plant_for(0.68, 2.4)
    identifier = run_linked(plant, bunch=bunched_near_5_percent(10, late_tries=99))
    assert requests(plant) == FULL_REQUESTS
    assert identifier.result.t_up_s == pytest.approx(plant.true_t_up_s(), rel=0.01)


def lost_at_the_charge(periods: int, lost_tries: int) -> Callable[[Identifier, Plant, int], bool]:
    """Drop the first ``periods`` readings under step 7's charge, for the first ``lost_tries``
    step-7 charges (a simulator that dropped steps, a sampler's queue overflowing)."""
    lost: dict[int, int] = {}

    def lose(identifier: Identifier, plant: Plant, tries: int) -> bool:
        if identifier.step != Step.TIME_T_UP or plant.drive is not DriveRequest.CHARGE:
            return False
        if tries > lost_tries:
            return False
        lost[tries] = lost.get(tries, 0) + 1
        return lost[tries] <= periods

    return lose


def test_readings_missing_where_the_charge_took_effect_repeat_step_7():
    """Three readings missing at the charge leave the instant T_up starts at unknown by 7.5 ms
    (7 % of AT63SR5's T_up), more than charge_gap_periods: step 7 runs again."""
    plant = plant_for(0.11, 0.25)
    identifier = run_linked(plant, lose=lost_at_the_charge(3, lost_tries=1))
    assert requests(plant) == repeated(1)
    np.testing.assert_allclose(identifier.result.t_up_s, plant.true_t_up_s(), atol=1.5 * PERIOD_S)


def test_readings_missing_at_every_charge_fail_as_charge_late_naming_the_gap():
    plant = plant_for(0.11, 0.25)
    identifier = run_linked(plant, lose=lost_at_the_charge(3, lost_tries=99))
    assert identifier.error.reason is FailureReason.CHARGE_LATE
    assert '7.5 ms of readings missing where its charge took effect (at most 2.5 ms' in str(
        identifier.error
    ), identifier.error


def test_one_reading_missing_at_the_charge_passes():
    """One missing reading leaves 2.5 ms unknown: within charge_gap_periods, vouched for."""
    plant = plant_for(0.11, 0.25)
    identifier = run_linked(plant, lose=lost_at_the_charge(1, lost_tries=99))
    assert requests(plant) == FULL_REQUESTS
    np.testing.assert_allclose(identifier.result.t_up_s, plant.true_t_up_s(), atol=2.0 * PERIOD_S)
