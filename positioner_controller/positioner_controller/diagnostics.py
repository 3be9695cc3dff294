"""Valve diagnostics from the positioner's operating data: a core without ROS, fed one sample a
cycle.

The same :class:`Diagnostics` serves the live cell (each 400 Hz cycle of the controller) and a
recording (the states and status of a bag, in time order); it reads only what a positioner has:
travel, set point, drive, the controller's saturation flag, and the pressures when measured.
Detectors ``travel_deviation``, ``drive_saturation``, ``supply_pressure``, ``travel_sensor``,
``leak`` and ``stiction`` (each a :class:`DetectorStatus`), counters of travel and reversals,
windows scaled by :meth:`DiagnosticThresholds.for_time_constants`, and a sample time that went back
restarts the windows (:meth:`Diagnostics.update`). What each detects and when: docs/diagnostics.md.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields, replace
from enum import IntEnum

import numpy as np

from positioner_controller.errors import DiagnosticsError
from positioner_runtime.travel_sensor import IdenticalRun, shows_noise


__all__ = [
    'ALARM_BITS',
    'CellSample',
    'DetectorStatus',
    'Diagnostics',
    'DiagnosticThresholds',
    'Level',
    'noise_std',
]


class Level(IntEnum):
    """Same numbers as diagnostic_msgs/DiagnosticStatus OK, WARN, ERROR."""

    OK = 0
    WARN = 1
    ERROR = 2


DETECTORS = (
    'travel_deviation',
    'drive_saturation',
    'supply_pressure',
    'travel_sensor',
    'leak',
    'stiction',
)
ALARM_BITS = {name: 1 << bit for bit, name in enumerate(DETECTORS)}
"""One bit per detector in WARN or ERROR: the compact alarm field of a status message."""


REORDER_WINDOW_S = 0.05
"""A sample this little older than the last is a repeated or reordered one (ignored): the
controller's stale window at 400 Hz, within which it too takes a sample for a repeat. Further back,
the sensor's clock went back."""

NO_MOTION_TIME_CONSTANTS = 2.0
"""A healthy stem under a near-full drive covers 60 % of its travel in one time constant of that
direction (T_up charging 5 -> 65 %, T_down discharging 95 -> 35 %), so two of them without the
band's worth of motion is a stem that does not move, with room for the break-away from rest."""


@dataclass(frozen=True)
class DiagnosticThresholds:
    """When each detector raises its alarm. Times in seconds, travel in % of x1..x2."""

    deviation_band_pct: float = 2.0  # travel deviation: |set point - travel| beyond this ...
    deviation_time_s: float = 10.0  # ... this long (in AUTO)
    no_motion_drive: float = 0.8  # stuck stem: |drive| at least this, towards the set point, ...
    no_motion_charge_s: float = 3.0  # ... this long charging (or ...
    no_motion_discharge_s: float = (
        3.0  # ... this long discharging) and the travel moved less than the band
    )
    saturation_time_s: float = (
        10.0  # drive pinned at +-saturation_drive (or integrator clamped) this long
    )
    saturation_drive: float = 0.995
    supply_low_fraction: float = 0.85  # supply below this fraction of nominal: WARN ...
    supply_lost_fraction: float = 0.3  # ... below this: ERROR ...
    supply_time_s: float = 0.2  # ... once it lasted this long
    frozen_time_s: float = 0.5  # travel reading bit-identical this long after it showed noise
    range_margin_pct: float = 5.0  # travel outside -margin .. 100 + margin % of x1..x2 ...
    implausible_time_s: float = 0.05  # ... (or not finite) this long: implausible
    noise_limit_pct: float = 0.2  # travel noise std beyond this: a noisy sensor (WARN)
    noise_window_s: float = 0.25  # ... estimated over this window
    hold_settle_s: float = (
        3.0  # stiction: a set point unchanged this long is held (its step is over)
    )
    leak_settle_s: float = (
        1.0  # leak: the travel within the deviation band this long, set point unchanged
    )
    leak_drive: float = (
        0.025  # ... and holding takes a mean drive beyond this: the I/P's closed band
    )
    # (+-0.02) plus a margin for a short window's mean over the noise
    leak_time_s: float = 10.0  # ... over this long
    stiction_swing_pct: float = 0.25  # stiction: while holding, error swings wider than this ...
    stiction_reversals: int = 4  # ... reversing at least this many times ...
    stiction_window_s: float = 20.0  # ... within this long
    counter_dead_band_pct: float = 0.5  # total travel and reversals count past this

    def validate(self) -> DiagnosticThresholds:
        """Return self, or raise DiagnosticsError naming the first value out of range."""
        for field in fields(self):
            value = getattr(self, field.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise DiagnosticsError(
                    f'DiagnosticThresholds.{field.name} must be a finite number > 0, got {value!r}'
                )
        if not self.supply_lost_fraction < self.supply_low_fraction < 1:
            raise DiagnosticsError(
                'DiagnosticThresholds needs supply_lost_fraction < supply_low_fraction < 1, '
                f'got {self.supply_lost_fraction}, {self.supply_low_fraction}'
            )
        if not (self.saturation_drive <= 1 and self.no_motion_drive <= 1):
            raise DiagnosticsError(
                'DiagnosticThresholds.saturation_drive and no_motion_drive must be <= 1, '
                f'got {self.saturation_drive}, {self.no_motion_drive}'
            )
        return self

    @classmethod
    def for_time_constants(
        cls, t_up_s: float, t_down_s: float, **overrides: float
    ) -> DiagnosticThresholds:
        """Defaults whose times scale with the actuator: a healthy full-range step settles within
        about three times its slower time constant plus the ramp, so the time windows are multiples
        of that (never below the defaults' floors for fast actuators)."""
        if not (t_up_s > 0 and t_down_s > 0):
            raise DiagnosticsError(
                f'time constants must be > 0, got T_up {t_up_s!r}, T_down {t_down_s!r}'
            )
        slow_s = max(t_up_s, t_down_s)
        scaled = {
            'deviation_time_s': max(1.0, 4.0 * slow_s),
            'saturation_time_s': max(1.0, 4.0 * slow_s),
            'hold_settle_s': 1.5 * t_up_s,
            'leak_settle_s': 1.5 * t_up_s,
            'leak_time_s': max(0.5, 4.0 * t_up_s),
            'stiction_window_s': max(5.0, 10.0 * slow_s),
            'no_motion_charge_s': NO_MOTION_TIME_CONSTANTS * t_up_s,
            'no_motion_discharge_s': NO_MOTION_TIME_CONSTANTS * t_down_s,
        }
        return replace(cls(), **{**scaled, **overrides}).validate()


@dataclass(frozen=True, slots=True)
class CellSample:
    """What the positioner knows at one cycle. Travel and set point in % of x1..x2; nan where
    unknown."""

    t_s: float
    travel_mm: float  # the raw reading (for a frozen or implausible sensor)
    travel_pct: float
    setpoint_pct: float  # the ramped set point the PID follows
    drive: float  # -1 .. 1, +1 full charge; nan when the controller does not drive
    saturated: bool = False  # the controller clamped its output or integrator
    auto: bool = True
    supply_kpa: float = math.nan
    chamber_kpa: float = math.nan


@dataclass(frozen=True)
class DetectorStatus:
    """One detector's verdict: its level, why, the values behind it, and since when (t_s) it
    holds."""

    name: str
    level: Level
    message: str
    values: tuple[tuple[str, str], ...] = ()
    since_s: float = math.nan


def noise_std(x: np.ndarray) -> float:
    """White-noise std of ``x`` from its second differences (robust MAD, variance 6 sigma^2): blind
    to a motion whose speed changes smoothly, as a stroke's does at the sample rate."""
    d = np.diff(x, 2)
    return (
        float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(6.0))
        if len(d) >= 2
        else 0.0
    )


class _Timer:
    """How long a condition has held, continuously."""

    def __init__(self) -> None:
        self.since_s = math.nan

    def held_s(self, condition: bool, t_s: float) -> float:
        if not condition:
            self.since_s = math.nan
            return 0.0
        if math.isnan(self.since_s):
            self.since_s = t_s
        return t_s - self.since_s


class _Reversals:
    """Runs of a signal that each go on past ``band`` from the last extreme: their total and
    reversals."""

    def __init__(self, band: float) -> None:
        self.band = band
        self.total = 0.0
        self.count = 0
        self._extreme = math.nan
        self._direction = 0

    def update(self, x: float) -> tuple[float, bool]:
        """Take ``x``; return how far it moved the count on and whether it reversed the
        direction."""
        if math.isnan(self._extreme):
            self._extreme = x
            return 0.0, False
        moved = x - self._extreme
        if self._direction and moved * self._direction > 0:  # further the same way
            self._extreme = x
            self.total += abs(moved)
            return abs(moved), False
        if abs(moved) <= self.band:
            return 0.0, False
        reversed_ = self._direction != 0  # the first run is no reversal
        self.count += reversed_
        self._direction = 1 if moved > 0 else -1
        self._extreme = x
        self.total += abs(moved)
        return abs(moved), reversed_


class Diagnostics:
    """All detectors and counters; :meth:`update` with each sample, read :meth:`statuses`."""

    def __init__(
        self,
        thresholds: DiagnosticThresholds | None = None,
        *,
        nominal_supply_kpa: float | None = None,
        reorder_window_s: float = REORDER_WINDOW_S,
    ) -> None:
        self.thresholds = (thresholds or DiagnosticThresholds()).validate()
        if nominal_supply_kpa is not None and not nominal_supply_kpa > 0:
            raise DiagnosticsError(f'nominal_supply_kpa must be > 0, got {nominal_supply_kpa!r}')
        self.nominal_supply_kpa = nominal_supply_kpa
        if not reorder_window_s >= 0:
            raise DiagnosticsError(f'reorder_window_s must be >= 0, got {reorder_window_s!r}')
        self.reorder_window_s = reorder_window_s
        self._last_t = -math.inf
        self._clock_resets = 0
        self._last_clock_jump_s = 0.0
        # counters: they count the valve's life, across clock resets
        self._travel = _Reversals(self.thresholds.counter_dead_band_pct)
        # the level before this sample of each detector whose level it changed
        self._changed: dict[str, Level] = {}
        self._start_windows()

    def _start_windows(self) -> None:
        """Every detector OK, every window and timer empty: as at the start, counters aside."""
        self._status = {name: DetectorStatus(name, Level.OK, 'ok') for name in DETECTORS}
        self._timers = {
            name: _Timer()
            for name in (
                'deviation',
                'saturation',
                'supply_low',
                'supply_lost',
                'implausible',
                'leak',
                'settled',
            )
        }
        # a push: the drive held hard one way towards the set point, and the travel's range
        # meanwhile
        self._push_sign = 0
        self._push_since_s = 0.0
        self._push_lo_pct = self._push_hi_pct = math.nan
        # sensor
        self._run = IdenticalRun()
        self._recent: deque[tuple[float, float, float]] = deque()  # (t_s, travel_mm, travel_pct)
        self._noise_seen = False
        self._next_noise_s = -math.inf
        self._noise_pct = 0.0
        # holding
        self._setpoint = math.nan
        self._setpoint_since_s = 0.0
        self._leak_drives: deque[tuple[float, float]] = (
            deque()
        )  # (held s, drive * held s) of holding samples
        self._leak_held_s = 0.0
        self._leak_sum = 0.0
        self._dt_s = 0.0
        self._reversal_times: deque[float] = deque()
        self._swings = _Reversals(self.thresholds.stiction_swing_pct)

    # --- reading it
    # -------------------------------------------------------------------------------
    def statuses(self) -> tuple[DetectorStatus, ...]:
        return tuple(self._status[name] for name in DETECTORS)

    def status(self, name: str) -> DetectorStatus:
        return self._status[name]

    @property
    def alarm_bits(self) -> int:
        """ALARM_BITS of every detector not OK."""
        return sum(ALARM_BITS[name] for name, s in self._status.items() if s.level > Level.OK)

    @property
    def level(self) -> Level:
        return max(s.level for s in self._status.values())

    # --- feeding it
    # -------------------------------------------------------------------------------
    def update(self, sample: CellSample) -> list[DetectorStatus]:
        """Take one sample; return the statuses whose level changed.

        A sample at most ``reorder_window_s`` older than the last (or as old) is a repeated or
        reordered one: ignored. One further back is a sensor clock that went back (a simulator
        restarted on sim time, a forged stamp ahead before it): the windows restart from it, as at
        the start (:attr:`clock_resets` counts it), since a sample older than the last can never
        be ignored for good, or one stamp far ahead would silence every detector for as long.
        """
        if not sample.t_s > self._last_t:
            jump_s = self._last_t - sample.t_s
            if not jump_s > self.reorder_window_s:  # NaN too
                return []
            # every detector restarts OK: those that were not have changed so far
            self._changed = {n: s.level for n, s in self._status.items() if s.level != Level.OK}
            self._clock_resets += 1
            self._last_clock_jump_s = jump_s
            self._start_windows()
            self._last_t = -math.inf
        else:
            self._changed = {}
        return self._take(sample)

    def _take(self, sample: CellSample) -> list[DetectorStatus]:
        """Judge ``sample``, newer than the last; the statuses whose level differs from their
        level before it (``_changed``, kept by :meth:`_set`: a sample that changes no level
        looks at no detector it did not judge)."""
        self._dt_s = min(sample.t_s - self._last_t, 0.1)
        self._last_t = sample.t_s
        self._sensor(sample)
        finite = math.isfinite(sample.travel_pct)
        if finite:
            self._travel.update(sample.travel_pct)
        self._supply(sample)
        if finite and sample.auto and math.isfinite(sample.setpoint_pct):
            self._deviation(sample)
            self._hold(sample)
        else:
            for name in ('travel_deviation', 'leak', 'stiction'):
                self._set(
                    name, Level.OK, 'ok' if sample.auto else 'not in AUTO', since_s=sample.t_s
                )
            self._setpoint = math.nan
        self._saturation(sample)
        changed = self._changed
        if not changed:
            return []
        return [s for name, s in self._status.items() if s.level != changed.get(name, s.level)]

    def _set(
        self,
        name: str,
        level: Level,
        message: str,
        values: dict[str, float] | None = None,
        since_s: float = math.nan,
    ) -> None:
        old = self._status[name]
        if level == old.level and level == Level.OK:
            return
        if level != old.level:
            self._changed.setdefault(name, old.level)
        since = old.since_s if level == old.level else since_s
        self._status[name] = DetectorStatus(
            name, level, message, tuple((k, f'{v:.4g}') for k, v in (values or {}).items()), since
        )

    # --- detectors
    # --------------------------------------------------------------------------------
    def _pushed_s(self, s: CellSample, error: float) -> tuple[float, int]:
        """How long the drive has pushed hard one way while the travel stayed off the set point,
        and which way (+1 charge, -1 discharge, 0 not pushing); the travel's range over the push is
        kept."""
        th = self.thresholds
        sign = 0
        if (
            abs(error) > th.deviation_band_pct
            and math.isfinite(s.drive)
            and abs(s.drive) >= th.no_motion_drive
        ):
            sign = 1 if s.drive > 0 else -1
        if sign != self._push_sign:
            self._push_sign, self._push_since_s = sign, s.t_s
            self._push_lo_pct = self._push_hi_pct = s.travel_pct
        elif sign:
            self._push_lo_pct = min(self._push_lo_pct, s.travel_pct)
            self._push_hi_pct = max(self._push_hi_pct, s.travel_pct)
        return (s.t_s - self._push_since_s if sign else 0.0), sign

    def _deviation(self, s: CellSample) -> None:
        th = self.thresholds
        error = s.setpoint_pct - s.travel_pct
        held = self._timers['deviation'].held_s(abs(error) > th.deviation_band_pct, s.t_s)
        pushed_s, sign = self._pushed_s(s, error)
        moved_pct = self._push_hi_pct - self._push_lo_pct
        if (
            sign
            and moved_pct < th.deviation_band_pct
            and (pushed_s >= (th.no_motion_charge_s if sign > 0 else th.no_motion_discharge_s))
        ):
            side = 'charging' if sign > 0 else 'discharging'
            self._set(
                'travel_deviation',
                Level.ERROR,
                f'stem does not move: {side} at drive {s.drive:+.2f} for {pushed_s:.2f} s moved '
                'the travel '
                f'{moved_pct:.2f} % (< {th.deviation_band_pct:g} %), {error:+.1f} % off the set '
                f'point {s.setpoint_pct:.1f} % '
                '(stuck stem?)',
                {'error_pct': error, 'drive': s.drive, 'for_s': pushed_s},
                s.t_s,
            )
        elif held >= th.deviation_time_s:
            self._set(
                'travel_deviation',
                Level.WARN,
                f'travel {s.travel_pct:.1f} % is {error:+.1f} % off the set point '
                f'{s.setpoint_pct:.1f} % '
                f'for {held:.1f} s (band {th.deviation_band_pct:g} %, {th.deviation_time_s:g} s)',
                {'error_pct': error, 'for_s': held},
                s.t_s,
            )
        else:
            self._set('travel_deviation', Level.OK, 'ok')

    def _saturation(self, s: CellSample) -> None:
        th = self.thresholds
        pinned = math.isfinite(s.drive) and abs(s.drive) >= th.saturation_drive
        held = self._timers['saturation'].held_s(s.auto and (pinned or s.saturated), s.t_s)
        if held >= th.saturation_time_s:
            side = 'charge' if s.drive > 0 else 'discharge'
            self._set(
                'drive_saturation',
                Level.WARN,
                f'drive saturated at full {side} for {held:.1f} s: the actuator cannot follow '
                '(supply, stuck stem, leak?)',
                {'drive': s.drive, 'for_s': held},
                s.t_s,
            )
        else:
            self._set('drive_saturation', Level.OK, 'ok')

    def _supply(self, s: CellSample) -> None:
        th, nominal = self.thresholds, self.nominal_supply_kpa
        if nominal is None or not math.isfinite(s.supply_kpa):
            return
        fraction = s.supply_kpa / nominal
        lost = self._timers['supply_lost'].held_s(fraction < th.supply_lost_fraction, s.t_s)
        low = self._timers['supply_low'].held_s(fraction < th.supply_low_fraction, s.t_s)
        values = {'supply_kpa': s.supply_kpa, 'nominal_kpa': nominal}
        if lost >= th.supply_time_s:
            self._set(
                'supply_pressure',
                Level.ERROR,
                f'supply lost: {s.supply_kpa:.0f} kPa of nominal {nominal:.0f} kPa',
                values,
                s.t_s,
            )
        elif low >= th.supply_time_s:
            self._set(
                'supply_pressure',
                Level.WARN,
                f'supply low: {s.supply_kpa:.0f} kPa, {100 * fraction:.0f} % of '
                f'nominal {nominal:.0f} kPa (< {100 * th.supply_low_fraction:.0f} %)',
                values,
                s.t_s,
            )
        else:
            self._set('supply_pressure', Level.OK, 'ok')

    def _sensor(self, s: CellSample) -> None:
        th = self.thresholds
        x = s.travel_mm
        self._run.update(x, s.t_s)
        recent = self._recent
        recent.append((s.t_s, x, s.travel_pct))
        while recent and recent[0][0] < s.t_s - th.noise_window_s:
            recent.popleft()
        if s.t_s >= self._next_noise_s and len(recent) >= 16:
            self._next_noise_s = s.t_s + 0.25 * th.noise_window_s
            values = np.array([(mm, pct) for _, mm, pct in recent])
            if np.all(np.isfinite(values)):
                self._noise_seen = self._noise_seen or shows_noise(values[:, 0])
                self._noise_pct = noise_std(values[:, 1])
        implausible = not (
            math.isfinite(x)
            and math.isfinite(s.travel_pct)
            and -th.range_margin_pct <= s.travel_pct <= 100.0 + th.range_margin_pct
        )
        bad_s = self._timers['implausible'].held_s(implausible, s.t_s)
        frozen_s = self._run.lasted_s(s.t_s)
        if bad_s >= th.implausible_time_s:
            self._set(
                'travel_sensor',
                Level.ERROR,
                f'travel reading implausible: {x!r} mm, {s.travel_pct:.1f} % of x1..x2 '
                f'(allowed -{th.range_margin_pct:g} .. {100 + th.range_margin_pct:g} %)',
                {'travel_mm': x, 'travel_pct': s.travel_pct},
                s.t_s,
            )
        elif self._noise_seen and self._run.frozen(s.t_s, th.frozen_time_s):
            self._set(
                'travel_sensor',
                Level.ERROR,
                f'travel reading frozen at {x!r} mm for {frozen_s:.2f} s '
                'although it showed noise before',
                {'travel_mm': x, 'for_s': frozen_s},
                s.t_s,
            )
        elif self._noise_pct > th.noise_limit_pct:
            self._set(
                'travel_sensor',
                Level.WARN,
                f'travel reading noisy: std {self._noise_pct:.3f} % (> {th.noise_limit_pct:g} %)',
                {'noise_pct': self._noise_pct},
                s.t_s,
            )
        else:
            self._set('travel_sensor', Level.OK, 'ok')

    def _hold(self, s: CellSample) -> None:
        """Leak and stiction, judged while the set point holds still: the leak as soon as the
        travel has settled in the band (its drive is then the holding drive), stiction once the
        step is over (a new set point starts a new run of swings; the reversals of the holds before
        stay in the window)."""
        th = self.thresholds
        if s.setpoint_pct != self._setpoint:
            self._setpoint, self._setpoint_since_s = s.setpoint_pct, s.t_s
            self._swings = _Reversals(th.stiction_swing_pct)
        error = s.setpoint_pct - s.travel_pct
        settled_s = self._timers['settled'].held_s(
            abs(error) <= th.deviation_band_pct and s.t_s > self._setpoint_since_s, s.t_s
        )
        # leak: the mean drive needed to hold, over the last leak_time_s spent settled (any set
        # points)
        drives = self._leak_drives
        if math.isfinite(s.drive) and settled_s >= th.leak_settle_s and self._dt_s > 0:
            drives.append((self._dt_s, s.drive * self._dt_s))
            self._leak_held_s += self._dt_s
            self._leak_sum += s.drive * self._dt_s
        while drives and self._leak_held_s - drives[0][0] >= th.leak_time_s:
            held_s, weighted = drives.popleft()
            self._leak_held_s -= held_s
            self._leak_sum -= weighted
        covered = self._leak_held_s >= th.leak_time_s - 1e-9
        mean_drive = self._leak_sum / self._leak_held_s if covered else 0.0
        if covered and mean_drive > th.leak_drive:
            self._set(
                'leak',
                Level.WARN,
                f'holding {s.setpoint_pct:.1f} % takes a mean drive {mean_drive:.3f} '
                f'(> {th.leak_drive:g}) over {th.leak_time_s:g} s of holding: the chamber loses '
                'air',
                {'mean_drive': mean_drive},
                s.t_s,
            )
        elif covered:
            self._set('leak', Level.OK, 'ok')
        if s.t_s - self._setpoint_since_s < th.hold_settle_s:
            return
        # stiction: reversals of the error with swings wider than stiction_swing_pct
        if self._swings.update(error)[1]:
            self._reversal_times.append(s.t_s)
        times = self._reversal_times
        while times and times[0] < s.t_s - th.stiction_window_s:
            times.popleft()
        if len(times) >= th.stiction_reversals:
            self._set(
                'stiction',
                Level.WARN,
                f'stick-slip: the travel hunts around {s.setpoint_pct:.1f} % with '
                f'{len(times)} reversals wider than {th.stiction_swing_pct:g} % in '
                f'{th.stiction_window_s:g} s',
                {'reversals': len(times)},
                s.t_s,
            )
        elif not times:
            self._set('stiction', Level.OK, 'ok')

    # --- counters
    # ---------------------------------------------------------------------------------
    @property
    def total_travel_pct(self) -> float:
        """Travel covered so far, in % of x1..x2 (100 = one stroke), runs shorter than the dead
        band left out."""
        return self._travel.total

    @property
    def reversals(self) -> int:
        """Direction changes of the travel, each past counter_dead_band_pct."""
        return self._travel.count

    @property
    def clock_resets(self) -> int:
        """Samples so far that went back further than the reorder window: each restarted the
        windows."""
        return self._clock_resets

    @property
    def last_clock_jump_s(self) -> float:
        """How far back the sample of the last clock reset went, s (0 before any)."""
        return self._last_clock_jump_s
