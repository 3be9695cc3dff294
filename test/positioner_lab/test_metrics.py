"""Step figures against responses whose figures are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from positioner_lab.errors import MetricsError
from positioner_lab.metrics import step_metrics

T = np.arange(0.0, 10.0, 0.0025)


def first_order(tau_s: float, t0_s: float = 1.0, lo: float = 20.0, hi: float = 30.0) -> np.ndarray:
    return np.where(T < t0_s, lo, lo + (hi - lo) * (1 - np.exp(-(T - t0_s) / tau_s)))


def test_first_order_step_has_t63_equal_tau_and_settles_at_tau_ln_of_step_over_band():
    m = step_metrics(T, first_order(0.5), t0_s=1.0, from_pct=20.0, to_pct=30.0, smoothing_s=0.0)
    assert m.t63_s == pytest.approx(0.5, abs=0.003)
    assert m.settle_s == pytest.approx(0.5 * math.log(10.0 / 0.1), abs=0.003)
    assert m.overshoot_pct == 0.0 and m.aperiodic
    assert m.ss_error_pct == pytest.approx(0.0, abs=1e-6)
    assert m.passes()


def test_downward_step_is_measured_like_the_upward_one():
    m = step_metrics(
        T,
        first_order(0.5, lo=30.0, hi=20.0),
        t0_s=1.0,
        from_pct=30.0,
        to_pct=20.0,
        smoothing_s=0.0,
    )
    assert m.t63_s == pytest.approx(0.5, abs=0.003) and m.aperiodic and m.overshoot_pct == 0.0


def test_underdamped_step_reports_the_textbook_overshoot_and_is_not_aperiodic():
    zeta, wn = 0.3, 10.0
    wd = wn * math.sqrt(1 - zeta**2)
    tt = np.clip(T - 1.0, 0.0, None)
    y = 1 - np.exp(-zeta * wn * tt) * (
        np.cos(wd * tt) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * tt)
    )
    m = step_metrics(T, 20.0 + 10.0 * y, t0_s=1.0, from_pct=20.0, to_pct=30.0, smoothing_s=0.0)
    assert m.overshoot_pct == pytest.approx(
        10.0 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)), rel=1e-3
    )
    assert not m.aperiodic and not m.passes()


def test_a_response_that_stops_short_has_its_steady_state_error_and_never_settles():
    m = step_metrics(
        T, first_order(0.2, hi=29.7), t0_s=1.0, from_pct=20.0, to_pct=30.0, smoothing_s=0.0
    )
    assert m.ss_error_pct == pytest.approx(-0.3, abs=1e-6)
    assert math.isnan(m.settle_s) and not m.passes()


def test_noise_within_the_band_is_smoothed_away():
    noisy = first_order(0.5) + np.random.default_rng(1).normal(0.0, 0.05, T.size)
    m = step_metrics(T, noisy, t0_s=1.0, from_pct=20.0, to_pct=30.0, smoothing_s=0.05)
    assert m.aperiodic and m.overshoot_pct < 0.1 and abs(m.ss_error_pct) < 0.02


@pytest.mark.parametrize(
    ('kwargs', 'match'),
    [
        ({'from_pct': 20.0, 'to_pct': 20.0}, 'two different commands'),
        ({'from_pct': 20.0, 'to_pct': 30.0, 't0_s': 100.0}, 'fewer than 3 samples'),
    ],
)
def test_impossible_requests_raise_a_clear_error(kwargs, match):
    with pytest.raises(MetricsError, match=match):
        step_metrics(T, first_order(0.5), **{'t0_s': 1.0, **kwargs})
