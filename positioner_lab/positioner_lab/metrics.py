"""Step-response figures of a positioner, the same for a recorded bag and a virtual-time step test.

All in percent of the travel range (the CV scale 0..100 %), as the paper's criteria are: overshoot
below 0.5 %, steady-state error within +-0.1 %, aperiodic. The travel is smoothed over
``smoothing_s`` first, so that sensor noise alone does not count as overshoot or as leaving the
band. :func:`step_metrics_array` computes the figures of N responses sampled at common times at
once (the closed-loop batch); :func:`step_metrics` is its one-response case.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from positioner_lab.errors import MetricsError


OVERSHOOT_LIMIT_PCT = 0.5  # criterion (c)
SS_ERROR_LIMIT_PCT = 0.1  # criterion (d)


def _passes(
    aperiodic: Any,
    overshoot_pct: Any,
    ss_error_pct: Any,
    settle_s: Any,
    overshoot_limit_pct: float,
    ss_error_limit_pct: float,
) -> Any:
    return (
        aperiodic
        & (overshoot_pct < overshoot_limit_pct)
        & (np.abs(ss_error_pct) <= ss_error_limit_pct)
        & np.isfinite(settle_s)
    )


@dataclass(frozen=True)
class StepMetrics:
    """One step of the command from ``from_pct`` to ``to_pct`` at ``t0_s``."""

    t0_s: float
    from_pct: float
    to_pct: float
    overshoot_pct: float  # largest excursion beyond to_pct, away from from_pct, % of range (>= 0)
    ss_error_pct: float  # mean travel - to_pct over the last ``ss_window_s``, % of range
    t63_s: float  # time to 63.2 % of the step; nan if never reached
    settle_s: float  # time to enter and stay in +-band_pct of to_pct; nan if it never settles
    aperiodic: (
        bool  # no crossing of to_pct beyond the band (no oscillation), overshoot within limit
    )

    def passes(
        self,
        overshoot_limit_pct: float = OVERSHOOT_LIMIT_PCT,
        ss_error_limit_pct: float = SS_ERROR_LIMIT_PCT,
    ) -> bool:
        """Criteria (c) and (d) of the paper for this step, and settled at all."""
        return bool(
            _passes(
                self.aperiodic,
                self.overshoot_pct,
                self.ss_error_pct,
                self.settle_s,
                overshoot_limit_pct,
                ss_error_limit_pct,
            )
        )


@dataclass(frozen=True)
class StepMetricsArray:
    """:class:`StepMetrics` of N responses to one step: each figure an array of shape (N,)."""

    t0_s: float
    from_pct: float
    to_pct: float
    overshoot_pct: np.ndarray
    ss_error_pct: np.ndarray
    t63_s: np.ndarray
    settle_s: np.ndarray
    aperiodic: np.ndarray

    def passes(
        self,
        overshoot_limit_pct: float = OVERSHOOT_LIMIT_PCT,
        ss_error_limit_pct: float = SS_ERROR_LIMIT_PCT,
    ) -> np.ndarray:
        """:meth:`StepMetrics.passes` of each response."""
        return _passes(
            self.aperiodic,
            self.overshoot_pct,
            self.ss_error_pct,
            self.settle_s,
            overshoot_limit_pct,
            ss_error_limit_pct,
        )

    def row(self, index: int) -> StepMetrics:
        """The figures of response ``index``."""
        return StepMetrics(
            self.t0_s,
            self.from_pct,
            self.to_pct,
            float(self.overshoot_pct[index]),
            float(self.ss_error_pct[index]),
            float(self.t63_s[index]),
            float(self.settle_s[index]),
            bool(self.aperiodic[index]),
        )


def smooth(t_s: np.ndarray, values: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving average over ``window_s`` along the last axis (the samples are taken as
    evenly spaced)."""
    values = np.asarray(values, dtype=float)
    if window_s <= 0 or values.shape[-1] < 3:
        return values
    period_s = float(np.median(np.diff(t_s)))
    n = max(1, int(round(window_s / period_s)))
    if n <= 1:
        return values
    padding = [(0, 0)] * (values.ndim - 1) + [(n // 2, n - 1 - n // 2)]
    running = np.cumsum(np.pad(values, padding, mode='edge'), axis=-1)
    running = np.concatenate((np.zeros(values.shape[:-1] + (1,)), running), axis=-1)
    return (running[..., n:] - running[..., :-n]) / n


def step_metrics_array(
    t_s: np.ndarray,
    travel_pct: np.ndarray,
    *,
    t0_s: float,
    from_pct: float,
    to_pct: float,
    band_pct: float = SS_ERROR_LIMIT_PCT,
    ss_window_s: float = 0.5,
    smoothing_s: float = 0.02,
    overshoot_limit_pct: float = OVERSHOOT_LIMIT_PCT,
) -> StepMetricsArray:
    """Figures of the N responses ``travel_pct[i](t_s)`` (shape (N, T)) to one command step at
    ``t0_s``."""
    t_s = np.asarray(t_s, dtype=float)
    travel_pct = np.asarray(travel_pct, dtype=float)
    if t_s.ndim != 1 or travel_pct.ndim != 2 or travel_pct.shape[1] != t_s.size:
        raise MetricsError(
            f'times must be 1-D and travels (N, {t_s.size}), got {t_s.shape} and '
            f'{travel_pct.shape}'
        )
    after = t_s >= t0_s
    if np.count_nonzero(after) < 3:
        raise MetricsError(f'fewer than 3 samples after the step at {t0_s:.3f} s')
    if np.any(np.diff(t_s) <= 0):
        raise MetricsError('sample times must increase')
    if to_pct == from_pct:
        raise MetricsError(f'a step needs two different commands, got {from_pct:g} -> {to_pct:g}')
    t, x = t_s[after] - t0_s, smooth(t_s, travel_pct, smoothing_s)[:, after]
    direction = np.sign(to_pct - from_pct)
    error = (x - to_pct) * direction  # > 0 means beyond the target, away from where it came from
    overshoot = np.maximum(0.0, error.max(axis=1))
    last = t >= t[-1] - ss_window_s
    ss_error = np.mean(x[:, last] - to_pct, axis=1)
    reached = (x - from_pct) * direction >= 0.632 * abs(to_pct - from_pct)
    t63 = np.where(reached.any(axis=1), t[np.argmax(reached, axis=1)], np.nan)
    outside = np.abs(x - to_pct) > band_pct
    last_outside = t.size - 1 - np.argmax(outside[:, ::-1], axis=1)
    settle = np.where(
        ~outside.any(axis=1),
        0.0,
        np.where(last_outside == t.size - 1, np.nan, t[np.minimum(last_outside + 1, t.size - 1)]),
    )
    # Oscillation: beyond the band on the far side, then back beyond it on the near side.
    far = error > band_pct
    after_far = np.arange(t.size) >= np.argmax(far, axis=1)[:, None]
    crossed_back = far.any(axis=1) & ((error < -band_pct) & after_far).any(axis=1)
    aperiodic = ~crossed_back & (overshoot < overshoot_limit_pct)
    return StepMetricsArray(
        t0_s=float(t0_s),
        from_pct=float(from_pct),
        to_pct=float(to_pct),
        overshoot_pct=overshoot,
        ss_error_pct=ss_error,
        t63_s=t63,
        settle_s=settle,
        aperiodic=aperiodic,
    )


def step_metrics(
    t_s: np.ndarray,
    travel_pct: np.ndarray,
    *,
    t0_s: float,
    from_pct: float,
    to_pct: float,
    band_pct: float = SS_ERROR_LIMIT_PCT,
    ss_window_s: float = 0.5,
    smoothing_s: float = 0.02,
    overshoot_limit_pct: float = OVERSHOOT_LIMIT_PCT,
) -> StepMetrics:
    """Figures of the response ``travel_pct(t_s)`` to a command step at ``t0_s``, up to the last
    sample."""
    t_s = np.asarray(t_s, dtype=float)
    travel_pct = np.asarray(travel_pct, dtype=float)
    if t_s.shape != travel_pct.shape or t_s.ndim != 1:
        raise MetricsError(
            f'times and travels must be 1-D of one length, got {t_s.shape} and {travel_pct.shape}'
        )
    return step_metrics_array(
        t_s,
        travel_pct[None, :],
        t0_s=t0_s,
        from_pct=from_pct,
        to_pct=to_pct,
        band_pct=band_pct,
        ss_window_s=ss_window_s,
        smoothing_s=smoothing_s,
        overshoot_limit_pct=overshoot_limit_pct,
    ).row(0)
