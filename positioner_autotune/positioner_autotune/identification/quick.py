"""Method ``quick`` (the paper's outlook: a shorter experiment): no second stroke.

Step 5 stops at quick_down_end_fraction and T_down is read off a first-order fit of that discharge;
T_up is read back from step 3's charge, corrected from the chamber pressure for what step 7's start
from the discharging branch adds. Without the chamber pressure it goes on as ``full``. Steps 2-3
end sooner when the pressure shows the stem at rest. See docs/algorithm.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from positioner_autotune.errors import FailureReason
from positioner_autotune.identification import detectors, fits
from positioner_autotune.identification.config import IdentificationConfig
from positioner_autotune.identification.full import Full
from positioner_autotune.identification.methods import Fail, Method, ReadOff
from positioner_autotune.identification.record import Record
from positioner_autotune.identification.trace import MIN_WINDOW_SAMPLES


@dataclass(frozen=True)
class _ReadBack:
    """Step 3's charge as quick reads T_up back from it."""

    start_s: float  # rough 5 % and 65 % crossings
    end_s: float
    up_s: float  # 5 % -> 65 % time
    p35_kpa: float  # chamber pressure at 35 % on the charging branch
    rate_kpa_s: float  # constant-volume charging rate just before the stem left x1


class Quick(Method):
    """T_up read back from step 3's charge, T_down read off a fit of step 5's discharge."""

    name = 'quick'
    second_stroke = False

    def __init__(self) -> None:
        self._up: _ReadBack | None = None

    def quiet_window_s(self, record: Record, t_s: float, pressure_given: bool) -> float:
        """quick_quiet_s once the chamber is at exhaust (an empty chamber cannot move the stem)."""
        cfg = record.config
        if pressure_given and record.pressure_now(t_s) <= cfg.empty_chamber_kpa:
            return cfg.quick_quiet_s
        return cfg.quiet_s

    def x1_settle_max_s(self, cfg: IdentificationConfig) -> float:
        return cfg.quick_settle_max_s

    def end_stop_window_s(self, record: Record, t_s: float, onset_t: float) -> float | None:
        """settle_min_s once the pressure shows the stem at its end stop
        (:func:`detectors.at_end_stop` over settle_min_s)."""
        cfg, trace = record.config, record.trace
        start, onset = trace.after(t_s - cfg.settle_min_s), trace.after(onset_t)
        if detectors.at_end_stop(
            trace.x, trace.p_kpa, start, onset, detectors.motion_threshold_mm(cfg, record.noise_mm)
        ):
            return cfg.settle_min_s
        return None

    def after_x2(self, record: Record, entry_index: int, onset_t: float) -> Method:
        """Read T_up's ingredients back from step 3's charge; :class:`Full` when the pressure is
        not given (or too sparse to fit)."""
        self._up = self._read_back(record, entry_index, onset_t)
        return self if self._up is not None else Full()

    def _read_back(self, record: Record, first: int, onset_t: float) -> _ReadBack | None:
        cfg, trace = record.config, record.trace
        t, x = trace.t[first:], trace.x[first:]
        mean = fits.trailing_mean(t, x, cfg.crossing_filter_s)
        f = record.fraction(mean)
        moving = t > onset_t
        rough = []
        for fraction in (cfg.up_start_fraction, cfg.up_end_fraction, cfg.down_end_fraction):
            beyond = np.flatnonzero(moving & (f >= fraction))
            if not len(beyond):
                return None
            rough.append(float(t[beyond[0]]))
        start_s, end_s, mid_s = rough
        half_s = self._half_width_s(record, start_s, end_s)
        t05 = record.crossing_time(start_s, cfg.up_start_fraction, half_s)
        t65 = record.crossing_time(end_s, cfg.up_end_fraction, half_s)
        p35_kpa = record.pressure_fit(
            record.crossing_time(mid_s, cfg.down_end_fraction, half_s), half_s
        )[0]
        charge_t = record.crossings['charge']
        stuck_s = onset_t - charge_t
        rate_kpa_s = record.pressure_rate(charge_t + 0.7 * stuck_s, onset_t)
        if not (
            math.isfinite(p35_kpa)
            and math.isfinite(rate_kpa_s)
            and rate_kpa_s > 0.0
            and stuck_s > 0.0
        ):
            return None
        return _ReadBack(start_s, end_s, float(t65 - t05), p35_kpa, rate_kpa_s)

    @staticmethod
    def _half_width_s(record: Record, start_s: float, end_s: float) -> float:
        """Half-width of the line fits that time step 3's crossings."""
        cfg = record.config
        return record.half_width_s(end_s - start_s, cfg.up_end_fraction - cfg.up_start_fraction)

    def down_end(self, cfg: IdentificationConfig) -> tuple[str, float]:
        return 'quick_down_end', cfg.quick_down_end_fraction

    def read_off(
        self, record: Record, t95_s: float, down_to_s: float, down_half_s: float, fail: Fail
    ) -> ReadOff:
        up = self._up
        t35_s = _read_off_t35(record, t95_s, down_to_s, fail)
        t_up_s = _t_up_s(record, up, t95_s, down_to_s, down_half_s, fail)
        return ReadOff(
            t35_s=t35_s,
            t_up_s=t_up_s,
            up_from_s=record.crossings['charge'],
            up_to_s=up.end_s,
            up_margin_s=self._half_width_s(record, up.start_s, up.end_s),
        )


def _read_off_t35(record: Record, t95_s: float, t_end_s: float, fail: Fail) -> float:
    """The 35 % time that makes ``t35 - t95_s`` the 95 % -> 35 % time of the first-order response
    (:func:`fits.first_order`) fitted to the discharge from ``t95_s`` to ``t_end_s``; both ends of
    T_down come from the fit, so that the noise of the reading at 95 % does not enter."""
    cfg, trace = record.config, record.trace
    lo, hi = trace.after(t95_s), trace.after(t_end_s)
    t = trace.t[lo:hi] - t95_s
    f = record.fraction(trace.x[lo:hi])
    if len(t) < MIN_WINDOW_SAMPLES:
        raise fail(
            FailureReason.IMPLAUSIBLE,
            f'{len(t)} readings from the 95 % to the '
            f'{100 * cfg.quick_down_end_fraction:g} % crossing: too few to read 35 % off',
        )
    fit = fits.first_order(t, f)

    def when_s(fraction: float) -> float:
        if not fit.reaches(fraction):
            raise fail(
                FailureReason.IMPLAUSIBLE,
                f'the discharge from 95 % to '
                f'{100 * cfg.quick_down_end_fraction:g} % (rate {fit.lam:.4g}/s, '
                f'slope {fit.slope0:.4g}/s) never reaches {100 * fraction:g} %: '
                'not a one-way stroke?',
            )
        return fit.time_to_s(fraction)

    return float(t95_s + when_s(cfg.down_end_fraction) - when_s(cfg.down_start_fraction))


def _t_up_s(
    record: Record, up: _ReadBack, t95_s: float, t_end_s: float, half_s: float, fail: Fail
) -> float:
    """Step 3's 5 % -> 65 % time plus what step 7's start from the discharging branch adds: the
    climb across the friction band at the stuck charging rate, the climb over what the discharge
    lost while step 6's detector lagged, and the I/P transducer's reversal (docs/algorithm.md).

    The discharging branch's pressure at 35 % comes from its bench line (the pressure against the
    travel from 95 % to step 5's end is straight: spring and friction are constant along a one-way
    stroke); the discharge rate at 5 % is extrapolated in travel from the rates at 95 % and at step
    5's end.
    """
    cfg = record.config
    fall_end_kpa_s = record.pressure_fit(t_end_s, half_s)[1]
    fall95_kpa_s = record.pressure_fit(t95_s, half_s)[1]
    p_discharging_kpa = record.bench_line_kpa(t95_s, t_end_s, cfg.down_end_fraction)
    if not (
        math.isfinite(p_discharging_kpa)
        and math.isfinite(fall95_kpa_s)
        and math.isfinite(fall_end_kpa_s)
    ):
        raise fail(
            FailureReason.IMPLAUSIBLE,
            'no chamber pressure readings from the 95 % to the '
            f'{100 * cfg.quick_down_end_fraction:g} % crossing, which the quick T_up needs',
        )
    band_kpa = max(up.p35_kpa - p_discharging_kpa, 0.0)
    end = cfg.quick_down_end_fraction
    to_5 = (end - cfg.up_start_fraction) / (cfg.down_start_fraction - end)
    fall5_kpa_s = min(fall_end_kpa_s + to_5 * (fall_end_kpa_s - fall95_kpa_s), 0.0)
    detector_kpa = 0.5 * cfg.crossing_filter_s * -fall5_kpa_s
    reversal_s = cfg.ip_lag_s * (1.0 + math.log(2.0 / (1.0 - cfg.ip_dead_band)))
    return float(up.up_s + (band_kpa + detector_kpa) / up.rate_kpa_s + reversal_s)
