"""Properties of the autotune cores for any input (hypothesis): Algorithm 1 fed arbitrary finite
samples, or a plant with random time constants, noise and glitches, never raises and never reports
a time constant that is not finite and positive; the rules give finite settings within their limits
for any positive time constants, and for any valid coefficients."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from positioner_autotune.identification import (
    DriveRequest,
    FailureReason,
    IdentificationConfig,
    IdentificationError,
    Identifier,
)
from positioner_autotune.identification.trace import Trace
from positioner_autotune.rules import BASES, MODELS, SETTINGS, Law, Rules, default_rules

CONFIG = IdentificationConfig()
finite = st.floats(allow_nan=False, allow_infinity=False)
# Travels of every magnitude a float has, and of the millimetres a stem has.
travel_mm = st.one_of(finite, st.floats(-100.0, 100.0))
sample = st.tuples(
    st.floats(-0.01, 0.5),  # time step; <= 0: out of order or repeated
    travel_mm,
    st.one_of(st.none(), st.floats(-1e6, 1e6)),  # chamber pressure, kPa
    st.one_of(st.none(), st.booleans()),
)  # the actuator reports the charge in force


def check_outcome(identifier: Identifier) -> None:
    """What a finished (or running) identifier may hold."""
    if identifier.result is not None:
        r = identifier.result
        assert identifier.error is None
        assert (
            math.isfinite(r.t_up_s)
            and r.t_up_s > 0
            and math.isfinite(r.t_down_s)
            and r.t_down_s > 0
        ), r
        assert (
            math.isfinite(r.x1_mm)
            and math.isfinite(r.x2_mm)
            and abs(r.x2_mm - r.x1_mm) >= CONFIG.min_range_mm
        )
        assert len(r.step_durations_s) == 7 and all(d >= 0 for d in r.step_durations_s)
    if identifier.error is not None:
        assert isinstance(identifier.error, IdentificationError) and isinstance(
            identifier.error.reason, FailureReason
        )


@settings(max_examples=150, deadline=None)
@given(start_s=st.floats(-1e6, 1e6), samples=st.lists(sample, max_size=400))
def test_any_finite_samples_never_raise_and_requests_are_drive_requests(start_s, samples):
    identifier = Identifier()
    assert identifier.start(start_s) is DriveRequest.DISCHARGE
    t_s = start_s
    for dt_s, x_mm, p_kpa, charging in samples:
        t_s += dt_s
        was_done = identifier.done
        request = identifier.update(t_s, x_mm, p_kpa, charging)
        assert request is None or isinstance(request, DriveRequest)
        if was_done:
            assert request is None
        if identifier.done and not was_done and identifier.error is not None:
            assert request is DriveRequest.RELEASE
    check_outcome(identifier)


class Plant:
    """A first-order stem between two stops that follows the identifier's requests, with random
    glitches."""

    def __init__(self, data) -> None:
        draw = data.draw
        self.x1_mm = draw(st.floats(-50.0, 50.0), label='x1_mm')
        self.x2_mm = self.x1_mm + draw(st.sampled_from([-1.0, 1.0])) * draw(
            st.floats(0.5, 60.0), label='range'
        )
        self.tau_s = {
            DriveRequest.CHARGE: draw(st.floats(0.02, 3.0), label='tau_up_s'),
            DriveRequest.DISCHARGE: draw(st.floats(0.02, 3.0), label='tau_down_s'),
        }
        self.noise_mm = draw(st.floats(0.0, 0.05), label='noise_mm')
        self.glitch = draw(st.floats(0.0, 0.02), label='glitch_probability')
        self.stuck_after_s = draw(
            st.one_of(st.just(math.inf), st.floats(0.0, 10.0)), label='stuck_after_s'
        )
        self.rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1), label='seed'))
        self.x_mm = (
            draw(st.floats(0.0, 1.0), label='start') * (self.x2_mm - self.x1_mm) + self.x1_mm
        )
        self.request = DriveRequest.DISCHARGE

    def reading(self, t_s: float, dt_s: float) -> float:
        if self.request in self.tau_s and t_s < self.stuck_after_s:
            target = self.x2_mm if self.request is DriveRequest.CHARGE else self.x1_mm
            self.x_mm += (target - self.x_mm) * (1.0 - math.exp(-dt_s / self.tau_s[self.request]))
        reading = self.x_mm + self.noise_mm * self.rng.standard_normal()
        if self.rng.random() < self.glitch:  # a spike, a dropout or a stuck reading
            reading = self.rng.choice(
                [reading + 1e3 * self.rng.standard_normal(), math.nan, self.x1_mm]
            )
        return float(reading)


# The plant's time constants are at most 3 s, so each step takes well under 30 s; with this cap on
# every step the whole experiment (steps 2 and 3 repeated once at most, then 4 to 7) ends within
# eight of them, whatever the plant does.
GLITCHY_CONFIG = IdentificationConfig(step_timeout_s=30.0)
GLITCHY_RUN_CAP_S = 8 * GLITCHY_CONFIG.step_timeout_s + 1.0


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_a_glitchy_plant_ends_in_a_positive_time_constant_or_a_named_failure_never_an_exception(
    data,
):
    plant = Plant(data)
    identifier = Identifier(GLITCHY_CONFIG)
    plant.request = identifier.start(0.0)
    period_s = data.draw(st.sampled_from([0.0025, 0.01]), label='period_s')
    t_s = 0.0
    while not identifier.done and t_s < GLITCHY_RUN_CAP_S:
        t_s += period_s
        request = identifier.update(t_s, plant.reading(t_s, period_s))
        if request is not None:
            plant.request = request
    assert identifier.done, (
        f'still in step {identifier.step} ({identifier.step_name}) after {t_s:.1f} s'
    )
    check_outcome(identifier)


# --- rules --------------------------------------------------------------------------------------
positive_time_s = st.floats(min_value=5e-324, allow_infinity=False)


def assert_within_limits(rules: Rules, tuned) -> None:
    for setting in SETTINGS:
        value = getattr(tuned, setting)
        low, high = rules.limits[setting]
        assert math.isfinite(value) and low <= value <= high, (setting, value)


@settings(max_examples=200, deadline=None)
@given(t_up_s=positive_time_s, t_down_s=positive_time_s, basis=st.sampled_from(BASES))
def test_the_default_rules_give_settings_within_their_limits_for_any_positive_time_constants(
    t_up_s, t_down_s, basis
):
    rules = default_rules()
    assert_within_limits(rules, rules.settings(t_up_s, t_down_s, basis))


@st.composite
def any_rules(draw) -> Rules:
    model = draw(st.sampled_from(sorted(MODELS)))
    coefficient = st.floats(0.0, 1e6)
    exponent = st.floats(-20.0, 20.0)
    corner_s = st.floats(5e-324, 1e6)
    laws = {
        basis: {
            setting: (
                Law('proportional', draw(coefficient))
                if kind == 'proportional'
                else Law(
                    kind, draw(coefficient), draw(corner_s if kind == 'saturating' else exponent)
                )
            )
            for setting, kind in MODELS[model][basis].items()
        }
        for basis in ('up', 'down')
    }
    limits = {}
    for setting in SETTINGS:
        low, high = sorted((draw(st.floats(0.0, 1e4)), draw(st.floats(0.0, 1e4))))
        limits[setting] = (low, high)
    return Rules(model, laws['up'], laws['down'], limits, 'hypothesis')


@settings(max_examples=200, deadline=None)
@given(
    rules=any_rules(),
    t_up_s=positive_time_s,
    t_down_s=positive_time_s,
    basis=st.sampled_from(BASES),
)
def test_any_valid_rules_give_settings_within_their_limits_for_any_positive_time_constants(
    rules, t_up_s, t_down_s, basis
):
    assert_within_limits(rules, rules.settings(t_up_s, t_down_s, basis))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(0.0, 0.1), min_size=1, max_size=300),
    st.lists(st.floats(-1e6, 1e6), min_size=300, max_size=300),
    st.floats(-1.0, 40.0),
    st.floats(0.0, 0.5),
)
def test_the_traces_look_up_and_trailing_mean_are_numpys(steps_s, values, t_s, window_s):
    """Trace.after and Trace.trailing_mean, plain Python for speed, give what numpy's
    searchsorted and mean give: the same index, and the same mean (exactly below eight samples,
    where numpy sums in order; to a few ulps beyond, where it sums in pairs)."""
    trace = Trace()
    for t, value in zip(np.cumsum(steps_s), values):
        trace.append(float(t), value, math.nan)
    assert trace.after(t_s) == int(np.searchsorted(trace.t, t_s, side='right'))
    start = min(int(np.searchsorted(trace.t, t_s - window_s, side='right')), trace.n - 1)
    expected = float(trace.x[start:].mean())
    mean = trace.trailing_mean(trace.x, t_s, window_s)
    if trace.n - start < 8:
        assert mean == expected
    else:
        assert math.isclose(mean, expected, rel_tol=1e-12, abs_tol=1e-9 * max(map(abs, values)))
    assert math.isnan(trace.trailing_mean(trace.p_kpa, t_s, window_s))
    assert math.isnan(Trace().trailing_mean(Trace().x, t_s, window_s))
