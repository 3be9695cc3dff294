"""The least-squares fits that time crossings and read the chamber pressure off the trace.

Pure functions of arrays: a line, a trailing mean, a crossing timed by a local line, the bench line
p(travel) and the first-order response of the quick T_down (see docs/algorithm.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def line(t: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares line through (t, y) as (slope, mean t, mean y)."""
    t_mean, y_mean = float(t.mean()), float(y.mean())
    dt = t - t_mean
    denominator = float(dt @ dt)
    slope = float(dt @ (y - y_mean)) / denominator if denominator > 0 else 0.0
    return slope, t_mean, y_mean


def trailing_mean(t: np.ndarray, x: np.ndarray, window_s: float) -> np.ndarray:
    """For each sample, the mean of the samples later than ``window_s`` before it (at least
    itself): :meth:`Trace.trailing_mean` over a whole array."""
    start = np.minimum(np.searchsorted(t, t - window_s, side='right'), np.arange(len(t)))
    cumulative = np.concatenate(([0.0], np.cumsum(x)))
    stop = np.arange(1, len(t) + 1)
    return (cumulative[stop] - cumulative[start]) / (stop - start)


def crossing_time(
    t: np.ndarray, x: np.ndarray, level_mm: float, centre_s: float, half_s: float
) -> float:
    """When the travel (``t``, ``x``: the readings within ``half_s`` of ``centre_s``, at least two)
    crossed ``level_mm``: a line fitted to them, solved for the level, clamped to the window."""
    slope, t_mean, x_mean = line(t, x)
    if slope == 0.0:
        return centre_s
    return min(max(t_mean + (level_mm - x_mean) / slope, centre_s - half_s), centre_s + half_s)


def half_width_s(
    span_s: float, travel: float, range_mm: float, band_mm: float, least_s: float
) -> float:
    """Half-width of the line fit that times a crossing: enough travel to beat ``band_mm`` at the
    speed of ``travel`` (a fraction of ``range_mm``) in ``span_s`` between two rough crossings of
    the same motion; capped at a tenth of that time, at least ``least_s``."""
    speed_mm_s = travel * range_mm / max(span_s, 1e-9)
    return max(least_s, min(band_mm / speed_mm_s, 0.1 * span_s))


def known_line(t: np.ndarray, y: np.ndarray, least: int) -> tuple[float, float, float] | None:
    """:func:`line` through the finite readings of ``y``; None with fewer than ``least``."""
    known = np.isfinite(y)
    if np.count_nonzero(known) < least:
        return None
    return line(t[known], y[known])


@dataclass(frozen=True)
class FirstOrder:
    """A first-order response f = c + (f0 - c) exp(lam t), as f - f0 = lam * F + mu * t with F the
    running integral of f and mu = -lam * c (t from the fit's start)."""

    f0: float
    lam: float
    mu: float

    @property
    def slope0(self) -> float:
        """The slope at the fit's start."""
        return self.lam * self.f0 + self.mu

    def reaches(self, fraction: float) -> bool:
        """Whether the falling response ever reaches ``fraction``."""
        slope0 = self.slope0
        return slope0 < 0.0 and self.lam * (fraction - self.f0) / slope0 > -1.0

    def time_to_s(self, fraction: float) -> float:
        """When it reaches ``fraction`` (it must: :meth:`reaches`); a straight fall as lam -> 0."""
        to_go = fraction - self.f0
        lam = self.lam
        return math.log1p(lam * to_go / self.slope0) / lam if abs(lam) > 1e-12 else to_go / self.mu


def first_order(t: np.ndarray, f: np.ndarray) -> FirstOrder:
    """Fit :class:`FirstOrder` to ``f`` over ``t`` (from 0) by linear least squares in (f0, lam,
    mu), the integral smoothing the readings' noise."""
    integral = np.concatenate(([0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))))
    f0, lam, mu = np.linalg.lstsq(np.column_stack((np.ones_like(t), integral, t)), f, rcond=None)[
        0
    ]
    return FirstOrder(f0, lam, mu)
