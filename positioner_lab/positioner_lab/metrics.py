"""Step-response figures of a positioner, the same for a recorded bag and a virtual-time step test.

All in percent of the travel range (the CV scale 0..100 %), as the paper's criteria are: overshoot
below 0.5 %, steady-state error within +-0.1 %, aperiodic. The travel is smoothed over
``smoothing_s`` first, so that sensor noise alone does not count as overshoot or as leaving the band.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OVERSHOOT_LIMIT_PCT = 0.5  # criterion (c)
SS_ERROR_LIMIT_PCT = 0.1   # criterion (d)


class MetricsError(ValueError):
    """The samples cannot give the figure asked for (too few, not increasing in time, ...)."""


@dataclass(frozen=True)
class StepMetrics:
    """One step of the command from ``from_pct`` to ``to_pct`` at ``t0_s``."""

    t0_s: float
    from_pct: float
    to_pct: float
    overshoot_pct: float    # largest excursion beyond to_pct, away from from_pct, % of range (>= 0)
    ss_error_pct: float     # mean travel - to_pct over the last ``ss_window_s``, % of range
    t63_s: float            # time to 63.2 % of the step; nan if never reached
    settle_s: float         # time to enter and stay in +-band_pct of to_pct; nan if it never settles
    aperiodic: bool         # no crossing of to_pct beyond the band (no oscillation), overshoot within limit

    def passes(self, overshoot_limit_pct: float = OVERSHOOT_LIMIT_PCT,
               ss_error_limit_pct: float = SS_ERROR_LIMIT_PCT) -> bool:
        """Criteria (c) and (d) of the paper for this step, and settled at all."""
        return (self.aperiodic and self.overshoot_pct < overshoot_limit_pct
                and abs(self.ss_error_pct) <= ss_error_limit_pct and np.isfinite(self.settle_s))


def smooth(t_s: np.ndarray, values: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving average over ``window_s`` (the samples are taken as evenly spaced)."""
    if window_s <= 0 or len(values) < 3:
        return np.asarray(values, dtype=float)
    period_s = float(np.median(np.diff(t_s)))
    n = max(1, int(round(window_s / period_s)))
    if n <= 1:
        return np.asarray(values, dtype=float)
    kernel = np.ones(n) / n
    padded = np.pad(np.asarray(values, dtype=float), (n // 2, n - 1 - n // 2), mode='edge')
    return np.convolve(padded, kernel, mode='valid')


def step_metrics(t_s: np.ndarray, travel_pct: np.ndarray, *, t0_s: float, from_pct: float, to_pct: float,
                 band_pct: float = SS_ERROR_LIMIT_PCT, ss_window_s: float = 0.5, smoothing_s: float = 0.02,
                 overshoot_limit_pct: float = OVERSHOOT_LIMIT_PCT) -> StepMetrics:
    """Figures of the response ``travel_pct(t_s)`` to a command step at ``t0_s``, up to the last sample."""
    t_s = np.asarray(t_s, dtype=float)
    travel_pct = np.asarray(travel_pct, dtype=float)
    if t_s.shape != travel_pct.shape or t_s.ndim != 1:
        raise MetricsError(f'times and travels must be 1-D of one length, got {t_s.shape} and {travel_pct.shape}')
    after = t_s >= t0_s
    if np.count_nonzero(after) < 3:
        raise MetricsError(f'fewer than 3 samples after the step at {t0_s:.3f} s')
    if np.any(np.diff(t_s) <= 0):
        raise MetricsError('sample times must increase')
    if to_pct == from_pct:
        raise MetricsError(f'a step needs two different commands, got {from_pct:g} -> {to_pct:g}')
    t, x = t_s[after] - t0_s, smooth(t_s, travel_pct, smoothing_s)[after]
    direction = np.sign(to_pct - from_pct)
    error = (x - to_pct) * direction  # > 0 means beyond the target, away from where it came from
    overshoot = max(0.0, float(error.max()))
    last = t >= t[-1] - ss_window_s
    ss_error = float(np.mean(x[last] - to_pct))
    reached = np.flatnonzero((x - from_pct) * direction >= 0.632 * abs(to_pct - from_pct))
    t63 = float(t[reached[0]]) if reached.size else float('nan')
    outside = np.flatnonzero(np.abs(x - to_pct) > band_pct)
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] == len(t) - 1:
        settle = float('nan')
    else:
        settle = float(t[outside[-1] + 1])
    # Oscillation: beyond the band on the far side, then back beyond it on the near side.
    far = error > band_pct
    crossed_back = bool(far.any() and (error[np.argmax(far):] < -band_pct).any())
    aperiodic = not crossed_back and overshoot < overshoot_limit_pct
    return StepMetrics(t0_s=float(t0_s), from_pct=float(from_pct), to_pct=float(to_pct), overshoot_pct=overshoot,
                       ss_error_pct=ss_error, t63_s=t63, settle_s=settle, aperiodic=aperiodic)
