"""What an experiment has measured so far, shared by the step machine and the read-offs: the
samples, the range x1..x2, the rough crossing times and the noise estimate, with the fits that time
crossings and read the chamber pressure off them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from positioner_autotune.identification import fits
from positioner_autotune.identification.config import IdentificationConfig
from positioner_autotune.identification.trace import MIN_WINDOW_SAMPLES, Trace


@dataclass(frozen=True)
class UpTry:
    """One step 7 as timed, on the readings' stamps: its charge's request, the last reading before
    the charge was in force (where T_up starts) and the first under it."""

    request_s: float  # the reading that asked for the charge (the 5 % crossing's detection)
    charge_s: float  # the last reading before the actuator reported the charge in force
    charging_s: float  # the first reading that reported it
    t_up_s: float

    @property
    def latency_s(self) -> float:
        """How long the stem went on discharging below 5 % after the request."""
        return self.charge_s - self.request_s

    def unknown_s(self, period_s: float) -> float:
        """How much of the charge's instant the readings leave unknown: the readings missing
        between the last reading before it and the first under it (0 when none is missing)."""
        return max(self.charging_s - self.charge_s - period_s, 0.0)


class Record:
    """The measurements of one experiment; the step machine fills them in."""

    def __init__(self, config: IdentificationConfig) -> None:
        self.config = config
        self.trace = Trace()
        self.x1_mm: float | None = None
        self.x2_mm: float | None = None
        self.crossings: dict[str, float] = {}  # rough (detection) times of the threshold events
        self.noise_mm = 0.0  # the latest noise std estimate of the travel
        self.t_up_tries: list[UpTry] = []  # full: each step 7, the last the one T_up comes from

    def period_s(self) -> float:
        """The sampler's own period: the median spacing of all readings so far."""
        return float(np.median(np.diff(self.trace.t)))

    def fraction(self, x_mm: float | np.ndarray) -> float | np.ndarray:
        """Travel ``x_mm`` (a float or an array) in fractions of x1..x2: step 3's normalisation."""
        return (x_mm - self.x1_mm) / (self.x2_mm - self.x1_mm)

    def filtered(self, t_s: float) -> float:
        """Trailing mean of the travel over crossing_filter_s (at least the last sample)."""
        return self.trace.trailing_mean(self.trace.x, t_s, self.config.crossing_filter_s)

    def pressure_now(self, t_s: float) -> float:
        """Trailing mean of the chamber pressure over crossing_filter_s (nan where not given)."""
        return self.trace.trailing_mean(self.trace.p_kpa, t_s, self.config.crossing_filter_s)

    def half_width_s(self, span_s: float, travel: float) -> float:
        """Half-width of the line fit that times a crossing of a motion covering ``travel`` (a
        fraction) in ``span_s``: :func:`fits.half_width_s` against the present noise."""
        cfg = self.config
        band_mm = 2.0 * cfg.settle_noise_factor * max(self.noise_mm, cfg.resolution_mm)
        return fits.half_width_s(
            span_s, travel, abs(self.x2_mm - self.x1_mm), band_mm, cfg.crossing_fit_s
        )

    def up_half_width_s(self) -> float:
        """Half-width of the fits that time step 7's crossings."""
        cfg = self.config
        return self.half_width_s(
            self.crossings['up_end'] - self.crossings['charge'],
            cfg.up_end_fraction - cfg.up_start_fraction,
        )

    def crossing_time(self, rough_s: float, fraction: float, half_s: float) -> float:
        """Time the travel crossed ``fraction``, detected at ``rough_s``: a line fitted over
        +-``half_s`` around the trailing mean's lag, solved for the level."""
        centre = rough_s - 0.5 * self.config.crossing_filter_s
        trace = self.trace
        lo, hi = trace.after(centre - half_s), trace.after(centre + half_s)
        if hi - lo < 2:
            return rough_s
        level_mm = self.x1_mm + fraction * (self.x2_mm - self.x1_mm)
        return fits.crossing_time(trace.t[lo:hi], trace.x[lo:hi], level_mm, centre, half_s)

    def pressure_fit(self, t_s: float, half_s: float) -> tuple[float, float]:
        """Chamber pressure at ``t_s`` and its slope, from a line fitted over +-half_s (nan without
        readings)."""
        trace = self.trace
        lo, hi = trace.after(t_s - half_s), trace.after(t_s + half_s)
        fitted = fits.known_line(trace.t[lo:hi], trace.p_kpa[lo:hi], 2)
        if fitted is None:
            return math.nan, math.nan
        slope_kpa_s, t_mean, p_mean_kpa = fitted
        return p_mean_kpa + slope_kpa_s * (t_s - t_mean), slope_kpa_s

    def pressure_rate(self, start_s: float, end_s: float) -> float:
        """Slope of the chamber pressure over [start_s, end_s] (at least three readings), nan
        without them."""
        trace = self.trace
        lo, hi = trace.after(start_s), trace.after(end_s)
        lo = min(lo, max(hi - 3, 0))
        fitted = fits.known_line(trace.t[lo:hi], trace.p_kpa[lo:hi], 3)
        return fitted[0] if fitted is not None else math.nan

    def bench_line_kpa(self, from_s: float, to_s: float, fraction: float) -> float:
        """Chamber pressure at travel ``fraction`` on the straight line p(travel) fitted to the
        readings from ``from_s`` to ``to_s`` (nan without enough of them)."""
        trace = self.trace
        lo, hi = trace.after(from_s), trace.after(to_s)
        fitted = fits.known_line(
            self.fraction(trace.x[lo:hi]), trace.p_kpa[lo:hi], MIN_WINDOW_SAMPLES
        )
        if fitted is None:
            return math.nan
        slope_kpa, f_mean, p_mean_kpa = fitted
        return p_mean_kpa + slope_kpa * (fraction - f_mean)
