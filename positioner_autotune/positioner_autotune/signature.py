"""The valve signature test: a slow open-loop sweep of the stem up and down, and its hysteresis
loop.

Travel against chamber pressure gives the assembly's static characteristic (the paper's Fig. 18):
the hysteresis band, the friction and the spring's bench range. With the pressure measured the
sweep closes a slow P loop on it around a ramp; without it, it creeps and reports x1, x2 only. Why,
and what each figure means: docs/diagnostics.md, "The valve signature".

An event-driven state machine like :class:`~positioner_autotune.identification.Identifier`: the
caller feeds ``(t_s, travel_mm, chamber_pressure_kpa, supply_pressure_kpa)`` samples, applies the
drive each update returns, and reads :attr:`SignatureSweep.report` (or ``error``) once ``done``.
Phases: discharge fully until the stem rests (x1); rise until the stem has stopped at the charged
end (x2); fall until it rests again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from positioner_autotune.errors import SignatureError


class Phase(Enum):
    """Where the sweep is."""

    DISCHARGE = 'discharge to x1'
    RISING = 'rising'
    FALLING = 'falling'
    DONE = 'done'


PRESSURE_NOT_MEASURED = 'the chamber pressure is not measured'


@dataclass(frozen=True)
class SignatureConfig:
    """Tunables of the sweep; each default's reason beside it."""

    ramp_kpa_s: float = 0.0
    """Pressure ramp rate; 0 = the measured supply pressure over ``sweep_time_s``."""
    sweep_time_s: float = 60.0
    """At the default rate a ramp from 0 to the supply would take this long: the bench ranges (a
    third to a half of the supply on the presets) then take 20-30 s each way, far slower than any
    preset's T_up (< 6 s)."""
    pressure_gain_per_kpa: float = 0.02
    """Drive per kPa of pressure error: the closed band's 0.02 costs a 1 kPa lag, and the loop's
    bandwidth (gain times the chamber's pressure rate per unit opening, ~2000 kPa/s on the AT63SR5)
    stays at ~40 /s, well inside what the I/P's 10 ms lag and the 2.5 ms sample allow (0.05 made
    the AT63 ring)."""
    creep_drive: float = 0.05
    """Without a pressure sensor: a constant drive just past the spool's 0.02 overlap (3 % open; at
    1 % the R1-400's sweep took 12 min)."""
    travel_tolerance_mm: float = 0.05
    """A new extreme of the smoothed travel: beyond a few noise std of the smoothed 12-bit
    reading."""
    smoothing_s: float = 0.05
    """Time constant of the travel and pressure smoothing the decisions (not the analysis) use."""
    margin_min_kpa: float = 10.0
    """The stem has stopped when the pressure moved on by this much without new motion (at least;
    more than any stick-slip rest between two slips of a high-friction valve)."""
    margin_fraction: float = 0.25
    """... or by this fraction of the pressure span the motion took, if larger."""
    quiet_min_s: float = 2.0
    """Without pressure, and in the discharge: the stem rests when no new extreme came for this
    long ..."""
    quiet_fraction: float = 0.25
    """... or for this fraction of the time the motion took, if longer."""
    empty_kpa: float = 2.0
    """The discharge has vented the chamber below this (gauge; ten times the pressure noise)."""
    supply_margin: float = 0.05
    """The rising ramp stops this fraction of the supply below it: no force is left beyond."""
    max_duration_s: float = 900.0
    """The whole sweep; beyond this something is wrong (a leak the loop cannot beat, a stuck
    stem)."""

    def validate(self) -> None:
        """Raise SignatureError naming every out-of-range value."""
        problems = []
        for name in (
            'sweep_time_s',
            'pressure_gain_per_kpa',
            'travel_tolerance_mm',
            'smoothing_s',
            'margin_min_kpa',
            'quiet_min_s',
            'empty_kpa',
            'max_duration_s',
        ):
            if not getattr(self, name) > 0:
                problems.append(f'{name}={getattr(self, name)!r} must be > 0')
        if not (math.isfinite(self.ramp_kpa_s) and self.ramp_kpa_s >= 0):
            problems.append(f'ramp_kpa_s={self.ramp_kpa_s!r} must be >= 0 (0 = the default rate)')
        if not 0.02 < self.creep_drive <= 1:
            problems.append(f'creep_drive={self.creep_drive!r} must lie in (0.02, 1]')
        for name in ('margin_fraction', 'quiet_fraction', 'supply_margin'):
            if not 0 <= getattr(self, name) < 1:
                problems.append(f'{name}={getattr(self, name)!r} must lie in [0, 1)')
        if problems:
            raise SignatureError('signature config: ' + '; '.join(problems))


@dataclass(frozen=True)
class Branch:
    """One direction of the sweep, sample by sample; travel on the x1..x2 scale (0 % at x1)."""

    t_s: np.ndarray
    travel_pct: np.ndarray
    pressure_kpa: np.ndarray


@dataclass(frozen=True)
class SignatureReport:
    """What the sweep measured. Pressure figures are None (``absent_reason`` says why) without a
    pressure."""

    x1_mm: float
    """Travel at rest after the full discharge (0 %)."""
    x2_mm: float
    """Travel at rest at the charged end (100 %)."""
    duration_s: float
    ramp_kpa_s: float
    """The pressure ramp the sweep ran (0 without a pressure sensor)."""
    hysteresis_pct: float | None
    """Loop width in travel at equal pressure, % of x1..x2 (the model's ``hysteresis`` x 100)."""
    friction_kpa: float | None
    """Half the loop width in pressure at equal travel: friction over the diaphragm area."""
    friction_n: float | None
    """friction_kpa x the diaphragm area, when the area is given."""
    bench_kpa: tuple[float, float] | None
    """The spring alone: the loop's friction-free mid-line at 0 % and 100 % of x1..x2."""
    travel_start_kpa: float | None
    """Rising branch: pressure where the stem left x1 (by 0.5 % of x1..x2): spring + break-away."""
    travel_end_kpa: float | None
    """Rising branch: pressure where the stem reached x2 (within 0.5 %)."""
    spring_kpa_per_pct: float | None
    """Slope of the branches: pressure per % of x1..x2."""
    absent_reason: str
    rising: Branch = field(repr=False)
    falling: Branch = field(repr=False)

    def summary(self) -> dict[str, object]:
        """The scalar figures (JSON-ready; absent ones None)."""
        return {
            'x1_mm': self.x1_mm,
            'x2_mm': self.x2_mm,
            'duration_s': self.duration_s,
            'ramp_kpa_s': self.ramp_kpa_s,
            'hysteresis_pct': self.hysteresis_pct,
            'friction_kpa': self.friction_kpa,
            'friction_n': self.friction_n,
            'bench_kpa': list(self.bench_kpa) if self.bench_kpa else None,
            'travel_start_kpa': self.travel_start_kpa,
            'travel_end_kpa': self.travel_end_kpa,
            'spring_kpa_per_pct': self.spring_kpa_per_pct,
            'absent_reason': self.absent_reason,
        }


START_END_PCT = 0.5
"""The rising branch's start and end of travel: the stem off x1, or at x2, by this % of x1..x2."""
FIT_RANGE_PCT = (10.0, 90.0)
"""The branches are fitted over this middle of x1..x2, away from the stops' corners."""


class SignatureSweep:
    """The sweep programme over samples; see the module docstring."""

    def __init__(self, config: SignatureConfig | None = None, area_cm2: float = 0.0) -> None:
        self.config = config or SignatureConfig()
        self.config.validate()
        if not (math.isfinite(area_cm2) and area_cm2 >= 0):
            raise SignatureError(f'area_cm2={area_cm2!r} must be >= 0 (0 = unknown)')
        self.area_cm2 = area_cm2
        self.phase = Phase.DISCHARGE
        self.report: SignatureReport | None = None
        self.error: SignatureError | None = None
        self._t0: float | None = None
        self._samples: list[tuple[float, float, float, int]] = []
        self._travel_f = self._pressure_f = self._pressure_raw = math.nan
        self._last_t = math.nan
        self._pressure = True  # until a sample says otherwise
        self._ramp = 0.0
        self._p_ref = 0.0
        self._begin_phase_state(math.nan, math.nan, math.nan)

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    def cancel(self) -> None:
        """End the sweep now with an error (the caller restores the actuator)."""
        self.abort('cancelled')

    def abort(self, reason: str) -> None:
        """End the sweep now with ``reason`` as its error, a caller's (the drive source lost)."""
        if not self.done:
            self._fail(reason)

    def _begin_phase_state(self, t_s: float, travel_mm: float, pressure_kpa: float) -> None:
        self._ref_mm = travel_mm  # the phase's start: extremes are distances from it
        self._extreme_mm = 0.0
        self._first_motion: tuple[float, float] | None = None  # (t, p) of the first new extreme
        self._last_motion = (t_s, pressure_kpa)  # (t, p) of the latest one

    def update(
        self, t_s: float, travel_mm: float, chamber_pressure_kpa: float, supply_pressure_kpa: float
    ) -> float:
        """Take one sample; return the drive to apply until the next (0 once done)."""
        if self.done:
            return 0.0
        if not math.isfinite(travel_mm):
            return (
                self._drive()
            )  # a lost reading: keep driving as before; staleness is the caller's
        cfg = self.config
        if self._t0 is None:
            self._t0, self._last_t = t_s, t_s
            self._travel_f, self._pressure_f = travel_mm, chamber_pressure_kpa
            self._pressure = math.isfinite(chamber_pressure_kpa)
            self._begin_phase_state(t_s, travel_mm, chamber_pressure_kpa)
        dt_s = t_s - self._last_t
        if dt_s < 0:
            return self._drive()
        self._last_t = t_s
        alpha = 1.0 - math.exp(-dt_s / cfg.smoothing_s)
        self._travel_f += alpha * (travel_mm - self._travel_f)
        if self._pressure:
            if not math.isfinite(chamber_pressure_kpa):
                self._fail('the chamber pressure reading was lost during the sweep')
                return 0.0
            self._pressure_f += alpha * (chamber_pressure_kpa - self._pressure_f)
            self._pressure_raw = chamber_pressure_kpa
        if t_s - self._t0 > cfg.max_duration_s:
            self._fail(
                f'not finished within max_duration_s={cfg.max_duration_s:g} s ({self.phase.value})'
            )
            return 0.0
        if self.phase is not Phase.DISCHARGE:
            self._samples.append(
                (
                    t_s,
                    travel_mm,
                    chamber_pressure_kpa if self._pressure else math.nan,
                    1 if self.phase is Phase.RISING else -1,
                )
            )
        self._track_motion(t_s)
        if self.phase is Phase.DISCHARGE:
            self._step_discharge(t_s)
        elif self.phase is Phase.RISING:
            self._step_rising(t_s, dt_s, supply_pressure_kpa)
        else:
            self._step_falling(t_s, dt_s)
        return self._drive()

    def _drive(self) -> float:
        if self.phase is Phase.DISCHARGE:
            return -1.0
        if self.phase is Phase.DONE:
            return 0.0
        if not self._pressure:
            return self.config.creep_drive * (1.0 if self.phase is Phase.RISING else -1.0)
        # The raw pressure: a smoothing lag inside the loop would make it ring on small chambers.
        return max(
            -1.0, min(1.0, self.config.pressure_gain_per_kpa * (self._p_ref - self._pressure_raw))
        )

    def _track_motion(self, t_s: float) -> None:
        distance = abs(self._travel_f - self._ref_mm)
        if distance > self._extreme_mm + self.config.travel_tolerance_mm:
            self._extreme_mm = distance
            self._last_motion = (t_s, self._pressure_f)
            if self._first_motion is None:
                self._first_motion = self._last_motion

    def _quiet_by_time(self, t_s: float) -> bool:
        """No new extreme for quiet_min_s, or for quiet_fraction of the motion's duration."""
        cfg = self.config
        moving_s = (
            0.0 if self._first_motion is None else self._last_motion[0] - self._first_motion[0]
        )
        return t_s - self._last_motion[0] >= max(cfg.quiet_min_s, cfg.quiet_fraction * moving_s)

    def _quiet_by_pressure(self) -> bool:
        """Since the last new extreme the pressure moved on by the margin (never before any
        motion)."""
        if self._first_motion is None:
            return False
        cfg = self.config
        span_kpa = abs(self._last_motion[1] - self._first_motion[1])
        return abs(self._pressure_f - self._last_motion[1]) >= max(
            cfg.margin_min_kpa, cfg.margin_fraction * span_kpa
        )

    def _step_discharge(self, t_s: float) -> None:
        # Full discharge until the stem rests and, when measured, the chamber has vented (a stem
        # resting charged does not move until the pressure has fallen to the spring's bench).
        if not self._quiet_by_time(t_s) or (
            self._pressure and self._pressure_f > self.config.empty_kpa
        ):
            return
        self._x1 = self._travel_f
        self.phase = Phase.RISING
        self._begin_phase_state(t_s, self._travel_f, self._pressure_f)
        self._p_ref = self._pressure_f if self._pressure else 0.0

    def _step_rising(self, t_s: float, dt_s: float, supply_kpa: float) -> None:
        cfg = self.config
        if self._pressure:
            if not self._ramp:
                supply = supply_kpa if math.isfinite(supply_kpa) and supply_kpa > 0 else math.nan
                self._ramp = cfg.ramp_kpa_s or supply / cfg.sweep_time_s
                if not math.isfinite(self._ramp):
                    self._fail('no supply pressure reading to scale the ramp: give ramp_kpa_s')
                    return
                self._ceiling_kpa = (
                    (1 - cfg.supply_margin) * supply if math.isfinite(supply) else math.inf
                )
            self._p_ref += self._ramp * dt_s
            at_ceiling = self._p_ref >= self._ceiling_kpa
            if not (self._quiet_by_pressure() or at_ceiling):
                return
        elif not (self._first_motion is not None and self._quiet_by_time(t_s)):
            return
        if self._first_motion is None:
            self._fail(
                'no motion: the stem did not leave x1 on the rising ramp (stuck, or no supply)'
            )
            return
        self._x2 = self._travel_f
        self.phase = Phase.FALLING
        self._begin_phase_state(t_s, self._travel_f, self._pressure_f)
        if self._pressure:
            self._p_ref = min(self._p_ref, self._pressure_f)  # no wind-up from the ceiling's lag

    def _step_falling(self, t_s: float, dt_s: float) -> None:
        if self._pressure:
            self._p_ref -= self._ramp * dt_s
            floor = (
                self._p_ref <= -self.config.margin_min_kpa
            )  # well below atmosphere: fully vented
            if not (self._quiet_by_pressure() or floor):
                return
        elif not (self._first_motion is not None and self._quiet_by_time(t_s)):
            return
        self.phase = Phase.DONE
        try:
            self.report = analyse(
                np.array(self._samples, dtype=float),
                self._x1,
                self._x2,
                t_s - self._t0,
                self._ramp,
                self.area_cm2,
            )
        except SignatureError as err:
            self.error = err

    def _fail(self, message: str) -> None:
        self.phase = Phase.DONE
        self.error = SignatureError(message)


def analyse(
    samples: np.ndarray,
    x1_mm: float,
    x2_mm: float,
    duration_s: float,
    ramp_kpa_s: float,
    area_cm2: float = 0.0,
    min_range_mm: float = 0.2,
) -> SignatureReport:
    """The signature of a recorded sweep: rows (t_s, travel_mm, pressure_kpa or NaN, +1 rising / -1
    falling).

    The two branches are fitted over the middle of x1..x2 by lines of one common slope,
    ``p = a_rising|a_falling + b x``: then the width in pressure is ``a_rising - a_falling`` (twice
    the friction), in travel that over b (the hysteresis band), and the mid-line at 0 % and 100 %
    the spring's bench range. A stick-slip staircase is averaged by the fit: its rests lie between
    the break-away and the sliding friction, and the figure is their mean, as the model's
    ``hysteresis``.
    """
    if not abs(x2_mm - x1_mm) >= min_range_mm:
        raise SignatureError(
            f'no motion: x1 {x1_mm:.3f} mm and x2 {x2_mm:.3f} mm are closer than '
            f'{min_range_mm:g} mm'
        )
    t_s, travel_mm, pressure_kpa, direction = samples.T
    travel_pct = 100.0 * (travel_mm - x1_mm) / (x2_mm - x1_mm)
    rising, falling = direction > 0, direction < 0
    branches = [Branch(t_s[m], travel_pct[m], pressure_kpa[m]) for m in (rising, falling)]
    empty = dict(
        hysteresis_pct=None,
        friction_kpa=None,
        friction_n=None,
        bench_kpa=None,
        travel_start_kpa=None,
        travel_end_kpa=None,
        spring_kpa_per_pct=None,
    )
    common = dict(
        x1_mm=x1_mm,
        x2_mm=x2_mm,
        duration_s=duration_s,
        ramp_kpa_s=ramp_kpa_s,
        rising=branches[0],
        falling=branches[1],
    )
    if not np.isfinite(pressure_kpa).all():
        return SignatureReport(**common, **empty, absent_reason=PRESSURE_NOT_MEASURED)
    lo, hi = FIT_RANGE_PCT
    fit = (travel_pct >= lo) & (travel_pct <= hi)
    if (fit & rising).sum() < 3 or (fit & falling).sum() < 3:
        return SignatureReport(
            **common,
            **empty,
            absent_reason=(
                f'too few samples between {lo:g} and {hi:g} % of x1..x2 on a branch (a stem that '
                'jumps the range)'
            ),
        )
    design = np.column_stack([rising[fit], falling[fit], travel_pct[fit]]).astype(float)
    (a_rising, a_falling, slope), *_ = np.linalg.lstsq(design, pressure_kpa[fit], rcond=None)
    if not slope > 0:
        return SignatureReport(
            **common,
            **empty,
            absent_reason=(
                f'the pressure does not rise with the travel (slope {slope:.3g} kPa/%): not a '
                'spring actuator'
            ),
        )
    width_kpa = a_rising - a_falling
    mid = (a_rising + a_falling) / 2
    up = branches[0]
    off_x1 = np.flatnonzero(up.travel_pct > START_END_PCT)
    at_x2 = np.flatnonzero(up.travel_pct >= 100.0 - START_END_PCT)
    return SignatureReport(
        **common,
        hysteresis_pct=float(width_kpa / slope),
        friction_kpa=float(width_kpa / 2),
        friction_n=float(width_kpa / 2 * 1e3 * area_cm2 * 1e-4) if area_cm2 > 0 else None,
        bench_kpa=(float(mid), float(mid + 100.0 * slope)),
        travel_start_kpa=float(up.pressure_kpa[off_x1[0]]) if off_x1.size else None,
        travel_end_kpa=float(up.pressure_kpa[at_x2[0]]) if at_x2.size else None,
        spring_kpa_per_pct=float(slope),
        absent_reason='' if area_cm2 > 0 else 'friction_n: the diaphragm area is not given',
    )
