"""Algorithm 1 of the heterogenic autotuner: identify T_up and T_down from the stem travel alone.

An event-driven state machine: the caller feeds ``(t_s, travel_mm[, chamber_pressure_kpa])`` samples
and applies the :class:`DriveRequest` each update returns. The same object runs live (the autotune
node), in virtual time (the lab) and offline over a recording (:func:`identify_samples`).

Steps: 1 discharge; 2 wait until the stem stops -> x1; 3 charge, wait until it stops -> x2 and
normalise travel f = (x - x1) / (x2 - x1) (x1 > x2 is legal); 4 discharge to f = 0.95; 5 T_down =
time from 0.95 to 0.35; 6 on to 0.05; 7 charge at once, T_up = time from the charge to f = 0.65.
By eq. (12) of the paper, 0.05 -> 0.65 of a first-order response toward x2 takes
T ln(0.95 / 0.35) = 0.9985 T, so T_up is the effective time constant itself.

Robustness (the paper's Rule 2): the stem "moved" when it left its reference by ten noise std
(noise estimated from first differences, floored by the sensor resolution); it "stopped" when a
line fitted over a sliding window moves less than two across it and the smoothed travel stays
near that line, the window a fraction of the time since the motion began, so it scales with the
actuator. Threshold crossings are detected on a short
trailing mean and timed by a local line fit (sub-sample resolution). Every step has a deadline
scaled from what was measured before it. A step-7 charge that took effect late (a loaded host
running a remote actuator) started below 5 % and would time T_up long: steps 6-7 then run again
(``late_charge_*``) and the most timely charge is kept.

The stem may start anywhere. A stem resting charged does not move on discharge until the chamber
has vented down to the spring bench: with the pressure given, step 2 also waits for the pressure
to settle; without it, a step 3 that sees no motion after a step 2 that saw none repeats step 2
once, waiting for the motion this time.

Method ``quick`` (the paper's outlook: a shorter experiment) stops step 5 at 65 % and runs no steps
6-7. T_down is read off the discharge it has seen: the travel from 95 % to 65 % fitted as a
first-order response x = c + (x0 - c) exp(lam t) with its final value c and rate lam free (solved
linearly: x - x0 = lam * integral(x dt) - lam * c * t), T_down the fit's 95 % -> 35 % time. That is
eq. (12)'s own model, exact for a first-order actuator, and with c free (far beyond x1, lam of
either sign) it also follows a choked vent's nearly straight fall; on the ten presets and the test
geometries it gives full's T_down within 0.8 %. T_up is read back from step 3's charge once x2 is
known, its 5 % -> 65 % crossings timed as step 7's are. That charge passes 5 % already moving on the
charging branch, whereas step 7 starts at 5 % on the discharging branch: with the supply path open
the chamber pressure obeys an autonomous equation, so from equal (pressure, travel) on the two runs
take equal times, and step 7 takes longer by (i) the time the charge needs to lift the pressure
across the friction band dp_band = p_charging(35 %) - p_discharging(35 %) with the stem stuck (the
discharging branch's p(35 %) from the straight bench line p(travel) of 95 % -> 65 %),
dp_band / (dp/dt), dp/dt the constant-volume charging rate step 3 showed just before the stem
left x1, plus the same climb
over the pressure the discharge lost while step 6's detector lagged the stem (half its trailing
window); and (ii) the I/P transducer's reversal from full discharge to full charge, which a
first-order spool of lag tau and overlap d delays by tau (1 + ln(2 / (1 - d))) (the flow still
leaving during the reversal, < 0.3 tau, is neglected). Both need the chamber pressure: without it
``quick`` runs steps 6-7 as ``full`` does. With the chamber pressure at exhaust (<= empty_chamber_kpa)
and the stem at rest, ``quick`` also ends step 2 after quick_quiet_s instead of quiet_s (an empty
chamber cannot move it), and at most quick_settle_max_s to settle at x1. At x2 it waits
settle_min_s once the pressure shows the stem at its end stop (still, while the pressure rose
enough to carry it visibly further along its bench line), else the settle window of ``full``.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from enum import Enum, IntEnum

import numpy as np

from positioner_autotune.errors import AutotuneError, FailureReason, IdentificationError
from positioner_runtime.travel_sensor import SUSPECT_RUN_READINGS, IdenticalRun, shows_noise

__all__ = ['DriveRequest', 'FailureReason', 'IdentificationConfig', 'IdentificationError', 'IdentificationResult',
           'Identifier', 'METHODS', 'STEP_NAMES', 'Step', 'identify_samples', 'method_of']


class DriveRequest(Enum):
    """What the identifier wants done to the actuator's I/P transducer."""

    CHARGE = 'charge'        # full supply into the chamber
    DISCHARGE = 'discharge'  # chamber to exhaust
    HOLD = 'hold'            # both paths closed (for callers that freeze the actuator; Algorithm 1 never asks)
    RELEASE = 'release'      # hand the actuator back to its controller: the experiment is over


METHODS = ('full', 'quick')
"""Identification methods: Algorithm 1 as the paper gives it (the default), or the quick read-back."""


def method_of(name: str) -> str:
    """The method ``name`` selects ('' is the default, 'full'); AutotuneError for an unknown one."""
    method = name or METHODS[0]
    if method not in METHODS:
        raise AutotuneError(f"method must be one of {', '.join(METHODS)} or empty, got {name!r}")
    return method


class Step(IntEnum):
    """The steps of Algorithm 1, valued as the paper numbers them; messages and feedback show the number."""

    NOT_STARTED = 0
    DISCHARGE = 1         # initialise: discharge the chamber
    FIND_X1 = 2           # wait for the discharged stem to stop: x1
    FIND_X2 = 3           # charge, wait for the stem to stop: x2
    DISCHARGE_TO_95 = 4   # discharge until f = 0.95
    TIME_T_DOWN = 5       # T_down: 0.95 -> 0.35
    DISCHARGE_TO_5 = 6    # on to f = 0.05
    TIME_T_UP = 7         # charge at once, T_up: 0.05 -> 0.65


#: What each step does, as users read it (feedback, messages), indexed by ``step - 1``.
STEP_NAMES = (
    'initialise: discharge',
    'find x1: wait for the discharged stem to stop',
    'find x2: charge, wait for the stem to stop',
    'discharge to 95 %',
    'time T_down: 95 % -> 35 %',
    'discharge to 5 %',
    'time T_up: charge, 5 % -> 65 %',
)


@dataclass(frozen=True)
class IdentificationConfig:
    """Thresholds, detector settings and time limits of Algorithm 1 (fractions of x1..x2 are 0..1)."""

    down_start_fraction: float = 0.95   # T_down timer starts here ...
    down_end_fraction: float = 0.35     # ... and stops here, while discharging
    up_start_fraction: float = 0.05     # charge starts here (step 6 -> 7) ...
    up_end_fraction: float = 0.65       # ... and the T_up timer stops here
    quick_down_end_fraction: float = 0.65  # quick: step 5 ends here, its 35 % crossing read off the fit
    resolution_mm: float = 0.02         # floor under every noise estimate: the sensor's quantisation
    min_motion_mm: float = 0.1          # the stem "moved" when it left its reference by more than this ...
    motion_noise_factor: float = 10.0   # ... or by this many noise standard deviations, if larger
    settle_noise_factor: float = 2.0    # "stopped": the window's line fit moves less than this many noise std
    settle_fraction: float = 0.1        # settle window = this fraction of the time since the motion started ...
    settle_min_s: float = 0.1           # ... but at least this
    settle_max_s: float = 1.5           # ... and at most this
    quiet_s: float = 2.0                # step 2 without motion: the stem is already discharged after this long
    pressure_settled_kpa: float = 2.0   # ... and (pressure given) once the pressure moves less than this in quiet_s
    crossing_filter_s: float = 0.01     # trailing mean that detects a threshold crossing
    crossing_fit_s: float = 0.01        # least half-width of the line fit that times a crossing
    min_range_mm: float = 2.0           # smallest acceptable |x2 - x1|
    motion_start_timeout_s: float = 20.0  # step 3: the charged stem must start moving within this
    timeout_factor: float = 8.0         # steps 4-7: deadline = this times the duration they are scaled from ...
    min_timeout_s: float = 5.0          # ... but at least this
    step_timeout_s: float = 180.0       # absolute cap of every step
    frozen_window_s: float = 0.25       # bit-identical readings this long after noise was seen: sensor frozen
    supply_rise_kpa: float = 5.0        # on charge the chamber pressure must rise this much ...
    supply_check_s: float = 3.0         # ... within this (only checked when the pressure is given)
    empty_chamber_kpa: float = 2.0      # quick: a chamber at or below this gauge pressure is discharged ...
    quick_quiet_s: float = 0.25         # ... and a stem that stays at rest this long with it is at x1
    quick_settle_max_s: float = 0.25    # quick: longest settle window at x1 (at x2: settle_min_s at the
                                        # end stop, which the chamber pressure shows, else settle_max_s)
    ip_lag_s: float = 0.01              # quick: the positioner's I/P transducer, spool lag ...
    ip_dead_band: float = 0.02          # ... and overlap (fraction of the drive range): its reversal delay
    late_charge_s: float = 0.005        # full: step 7's charge came late when it took effect this much ...
    late_charge_fraction: float = 0.04  # ... or this fraction of T_up, if more, after the quickest charge seen ...
    late_charge_retries: int = 2        # ... and steps 6-7 are run again up to this many times
    max_gap_periods: float = 4.0        # a timed span may miss readings for this many sample periods ...
    max_gap_fraction: float = 0.01      # ... or this fraction of the time constant it times, if longer

    def validate(self) -> None:
        """Raise :class:`AutotuneError` naming the first inconsistent value."""
        for field in fields(self):
            value = getattr(self, field.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise AutotuneError(f'IdentificationConfig.{field.name} must be a finite number >= 0, got {value!r}')
        if not 0 < self.up_start_fraction < self.down_end_fraction < self.down_start_fraction < 1:
            raise AutotuneError(
                'IdentificationConfig needs 0 < up_start_fraction < down_end_fraction < down_start_fraction < 1, '
                f'got {self.up_start_fraction}, {self.down_end_fraction}, {self.down_start_fraction}')
        if not self.down_end_fraction < self.quick_down_end_fraction < self.down_start_fraction:
            raise AutotuneError('IdentificationConfig needs down_end_fraction < quick_down_end_fraction < '
                                f'down_start_fraction, got {self.down_end_fraction}, {self.quick_down_end_fraction}, '
                                f'{self.down_start_fraction}')
        if not self.up_start_fraction < self.up_end_fraction < 1:
            raise AutotuneError('IdentificationConfig needs up_start_fraction < up_end_fraction < 1, '
                                f'got {self.up_start_fraction}, {self.up_end_fraction}')
        if not self.ip_dead_band < 1:
            raise AutotuneError(f'IdentificationConfig.ip_dead_band must be < 1, got {self.ip_dead_band!r}')
        if not 0 < self.settle_min_s <= self.settle_max_s:
            raise AutotuneError('IdentificationConfig needs 0 < settle_min_s <= settle_max_s, '
                                f'got {self.settle_min_s}, {self.settle_max_s}')
        for name in ('resolution_mm', 'settle_fraction', 'quiet_s', 'timeout_factor', 'step_timeout_s',
                     'motion_start_timeout_s', 'frozen_window_s', 'quick_quiet_s'):
            if getattr(self, name) <= 0:
                raise AutotuneError(f'IdentificationConfig.{name} must be > 0, got {getattr(self, name)!r}')


@dataclass(frozen=True)
class IdentificationResult:
    """What Algorithm 1 measured: the travel range and the two effective time constants."""

    x1_mm: float       # stem position after full discharge (0 %)
    x2_mm: float       # stem position after full charge (100 %)
    t_up_s: float      # charge command at 5 % -> 65 % crossing (quick: read back from step 3, corrected)
    t_down_s: float    # 95 % -> 35 % crossing while discharging (quick: 35 % read off the fit of 95 % -> 65 %)
    duration_s: float  # whole experiment, start() to RELEASE
    step_durations_s: tuple[float, ...]  # steps 1..7 (quick: step 5 to 65 %, 0 for steps 6 and 7)
    method: str = 'full'  # what was run: 'quick' without the chamber pressure runs 'full'


_MIN_WINDOW_SAMPLES = 8


class _Trace:
    """The experiment's samples in growing arrays (amortised O(1) append, O(log n) time look-up)."""

    def __init__(self) -> None:
        self._data = np.empty((3, 4096))
        self.n = 0

    def append(self, t_s: float, travel_mm: float, pressure_kpa: float) -> None:
        if self.n == self._data.shape[1]:
            self._data = np.concatenate((self._data, np.empty_like(self._data)), axis=1)
        self._data[:, self.n] = (t_s, travel_mm, pressure_kpa)
        self.n += 1

    @property
    def t(self) -> np.ndarray:
        return self._data[0, :self.n]

    @property
    def x(self) -> np.ndarray:
        return self._data[1, :self.n]

    @property
    def p_kpa(self) -> np.ndarray:
        return self._data[2, :self.n]

    def after(self, t_s: float) -> int:
        """Index of the first sample later than ``t_s``."""
        return int(np.searchsorted(self.t, t_s, side='right'))


def _line(t: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares line through (t, y) as (slope, mean t, mean y)."""
    t_mean, y_mean = float(t.mean()), float(y.mean())
    dt = t - t_mean
    denominator = float(dt @ dt)
    slope = float(dt @ (y - y_mean)) / denominator if denominator > 0 else 0.0
    return slope, t_mean, y_mean


def _noise_std(x: np.ndarray) -> float:
    """Noise std from first differences (robust MAD): blind to a smooth trend across the window."""
    d = np.diff(x)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def _trailing_mean(t: np.ndarray, x: np.ndarray, window_s: float) -> np.ndarray:
    """For each sample, the mean of the samples later than ``window_s`` before it (at least itself):
    :meth:`Identifier._filtered` over a whole array."""
    start = np.minimum(np.searchsorted(t, t - window_s, side='right'), np.arange(len(t)))
    cumulative = np.concatenate(([0.0], np.cumsum(x)))
    stop = np.arange(1, len(t) + 1)
    return (cumulative[stop] - cumulative[start]) / (stop - start)


class Identifier:
    """Algorithm 1 as a state machine: :meth:`start`, then :meth:`update` for every sample until :attr:`done`."""

    def __init__(self, config: IdentificationConfig | None = None, method: str = 'full') -> None:
        self.config = config if config is not None else IdentificationConfig()
        self.config.validate()
        self.method = method_of(method)
        self.step = Step.NOT_STARTED
        self.result: IdentificationResult | None = None
        self.error: IdentificationError | None = None
        self._trace = _Trace()
        self._t0: float | None = None
        self._last_t = -math.inf
        self._entry_t = 0.0  # when the present step began
        self._durations = [0.0] * len(STEP_NAMES)  # time spent in each step so far
        self._rest_x1 = False  # x1 was taken from a stem that never moved in step 2
        self._retried = False  # step 2 was repeated because the stem may have rested charged
        self._noise_mm = 0.0
        self._noise_seen = False
        self._run = IdenticalRun()  # current run of bit-identical readings
        self._last_p_kpa: float | None = None
        self._x1: float | None = None
        self._x2: float | None = None
        self._crossings: dict[str, float] = {}  # rough (detection) times of the threshold events
        self._charge_seen = False  # the actuator reported the charge of this step (3 or 7) in force
        self._reports_source = False  # the actuator says whether the charge is in force (``charging`` given)
        self._charge_request_t = 0.0  # when this step's charge was requested
        self._charge_latencies_s: list[float] = []  # request -> in force, of each charge reported so far
        self._t_up_tries: list[tuple[float, float, float]] = []  # full: (charge latency s, T_up s, charge t) of each step 7
        self._quick_up: tuple[float, float, float] | None = None  # quick: step 3's 5->65 % s, p(35 %), dp/dt
        # The present step's state, (re)set by _enter() at each step.
        self._limit_s = self.config.step_timeout_s  # how long it may take
        self._ref_mm = math.nan  # the travel it started from; motion is measured from it
        self._moved = False
        self._onset_t = self._detected_t = 0.0  # when the motion began, and when it was detected
        self._entry_index = 0  # the first sample of the step in the trace
        self._next_check_t = 0.0  # when the stopped-stem test runs next
        self._p_entry_kpa: float | None = None  # chamber pressure at the step's start (None: not given)
        self._p_max_kpa = -math.inf  # highest chamber pressure in the step

    # --- public state ---------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.result is not None or self.error is not None

    @property
    def step_name(self) -> str:
        return STEP_NAMES[self.step - 1] if self.step else 'not started'

    @property
    def elapsed_s(self) -> float:
        return max(0.0, self._last_t - self._t0) if self._t0 is not None else 0.0

    @property
    def travel_fraction(self) -> float | None:
        """Present travel in fractions of x1..x2 (0 = discharged, 1 = charged) once both are known."""
        if self._x2 is None or not self._trace.n:
            return None
        return self._fraction(self._filtered(self._last_t))

    def _fraction(self, x_mm: float | np.ndarray) -> float | np.ndarray:
        """Travel ``x_mm`` (a float or an array) in fractions of x1..x2: the normalisation of step 3."""
        return (x_mm - self._x1) / (self._x2 - self._x1)

    # --- driving it -----------------------------------------------------------------------------
    def start(self, t_s: float) -> DriveRequest:
        """Step 1: begin at ``t_s``; the caller discharges the chamber."""
        if self._t0 is not None:
            raise AutotuneError('Identifier.start() called twice; use a new Identifier for a new experiment')
        self._t0 = self._last_t = t_s
        self._enter(Step.DISCHARGE, t_s)
        return DriveRequest.DISCHARGE

    def update(self, t_s: float, travel_mm: float, chamber_pressure_kpa: float | None = None,
               charging: bool | None = None) -> DriveRequest | None:
        """Feed one sample; return the new drive request when it changes, else None.

        ``charging``, when the actuator reports it (ActuatorState.drive_source == CHARGE), says whether
        the charge was in force over the period this sample ends: the T_up timer then starts at the
        last sample before the charge of step 7 took effect, not at the request, so the latency of a
        remote actuator (a service call) does not count into T_up. Samples older than the last one
        (or than start) are ignored; a non-finite travel only advances time. On failure the error
        is kept in :attr:`error` and RELEASE is returned.
        """
        if self._t0 is None:
            raise AutotuneError('Identifier.update() before start()')
        if self.done or not t_s > self._last_t:
            return None
        self._reports_source = charging is not None
        if charging and self.step in (Step.FIND_X2, Step.TIME_T_UP) and not self._charge_seen:
            self._charge_seen = True
            self._crossings['charge'] = self._last_t
            self._charge_latencies_s.append(self._last_t - self._charge_request_t)
        self._last_t = t_s
        if chamber_pressure_kpa is not None and math.isfinite(chamber_pressure_kpa):
            self._last_p_kpa = chamber_pressure_kpa
            self._p_max_kpa = max(self._p_max_kpa, chamber_pressure_kpa)
        try:
            request = None
            if math.isfinite(travel_mm):
                self._record(t_s, travel_mm)
                request = self._advance(t_s)
            if not self.done and t_s > self._step_limit():
                if self._moved or not self._may_rest_charged():
                    raise self._deadline_error(t_s)
                request = self._retry_discharge(t_s)
        except IdentificationError as err:
            self.error = err
            return DriveRequest.RELEASE
        return request

    def cancel(self, t_s: float) -> None:
        """Stop the experiment at ``t_s``; :attr:`error` becomes CANCELLED (the caller releases the actuator)."""
        if self._t0 is None or self.done:
            return
        self._last_t = max(self._last_t, t_s)
        self.error = self._error(FailureReason.CANCELLED, f'cancelled after {self.elapsed_s:.2f} s')

    # --- the steps ------------------------------------------------------------------------------
    def _advance(self, t_s: float) -> DriveRequest | None:
        if self._noise_seen and self._run.frozen(t_s, self.config.frozen_window_s):
            raise self._error(FailureReason.SENSOR_FROZEN,
                              f'travel reads exactly {self._run.value!r} mm for {self._run.lasted_s(t_s):.2f} s '
                              f'although it was noisy (std {self._noise_mm:.4f} mm) before')
        cfg = self.config
        x = self._filtered(t_s)
        if not self._moved and abs(x - self._ref_mm) > self._motion_threshold_mm() and self._confirm_motion(t_s, x):
            self._moved, self._onset_t, self._detected_t = True, self._onset(), t_s
        if self.step == Step.DISCHARGE:
            self._enter(Step.FIND_X1, t_s)
        elif self.step == Step.FIND_X1:
            x1 = self._stopped_at(t_s, quiet=not self._retried)
            if x1 is not None:
                self._x1, self._rest_x1 = x1, not self._moved
                self._enter(Step.FIND_X2, t_s)
                self._crossings['charge'] = self._charge_request_t = t_s  # until the actuator reports it in force
                return DriveRequest.CHARGE
        elif self.step == Step.FIND_X2:
            self._check_supply(t_s)
            x2 = self._stopped_at(t_s, quiet=False)
            if x2 is not None:
                if abs(x2 - self._x1) < cfg.min_range_mm:
                    if self._may_rest_charged():
                        return self._retry_discharge(t_s)
                    if self._supply_fell(t_s):
                        raise self._supply_fell_error(t_s)
                    raise self._error(FailureReason.RANGE_TOO_SMALL,
                                      f'x1 {self._x1:.3f} mm, x2 {x2:.3f} mm: range {abs(x2 - self._x1):.3f} mm '
                                      f'< min_range_mm {cfg.min_range_mm:g}')
                self._x2 = x2
                if self.method == 'quick':
                    self._quick_up = self._read_back_charge()
                self._enter(Step.DISCHARGE_TO_95, t_s)
                return DriveRequest.DISCHARGE
        else:
            f = self._fraction(x)
            if self.step == Step.DISCHARGE_TO_95 and f <= cfg.down_start_fraction:
                self._crossings['down_start'] = t_s
                self._enter(Step.TIME_T_DOWN, t_s)
            elif self.step == Step.TIME_T_DOWN:
                event, fraction = self._down_end()
                if event not in self._crossings and f <= fraction:
                    self._crossings[event] = t_s
                    if self._quick_up is None:
                        self._enter(Step.DISCHARGE_TO_5, t_s)
                elif event in self._crossings and t_s >= self._crossings[event] + self._fit_half_width_s('down'):
                    self._finish(t_s)  # quick: its end crossing's fit window has passed
                    return DriveRequest.RELEASE
            elif self.step == Step.DISCHARGE_TO_5 and f <= cfg.up_start_fraction:
                self._enter(Step.TIME_T_UP, t_s)
                self._crossings['charge'] = self._charge_request_t = t_s  # until the actuator reports it in force
                return DriveRequest.CHARGE
            elif self.step == Step.TIME_T_UP:
                self._check_supply(t_s)
                if 'up_end' not in self._crossings and f >= cfg.up_end_fraction:
                    self._crossings['up_end'] = t_s
                if 'up_end' in self._crossings and t_s >= self._crossings['up_end'] + self._fit_half_width_s('up'):
                    if self._time_t_up():
                        self._finish(t_s)
                        return DriveRequest.RELEASE
                    del self._crossings['up_end']
                    self._enter(Step.DISCHARGE_TO_5, t_s)
                    return DriveRequest.DISCHARGE
        return None

    def _time_t_up(self) -> bool:
        """Keep this step 7's T_up; False when its charge came late and steps 6-7 should run again.

        The stem keeps discharging below 5 % until the charge takes effect, and the charge from the
        lower pressure takes longer: on AT63SR5, 20 ms of latency add 4 % to T_up. A remote actuator
        applies requests late now and then (a loaded host), so a charge that took effect
        ``late_charge_s`` (or ``late_charge_fraction`` of T_up) later than the quickest charge of this
        experiment is timed again. A constant latency is no reason to repeat and is not corrected.
        """
        cfg = self.config
        t_up_s = float(self._crossing_time('up_end', cfg.up_end_fraction, 'up') - self._crossings['charge'])
        latency_s = self._crossings['charge'] - self._charge_request_t
        self._t_up_tries.append((latency_s, t_up_s, self._crossings['charge']))
        late_s = latency_s - min(self._charge_latencies_s, default=latency_s)
        return (late_s <= max(cfg.late_charge_s, cfg.late_charge_fraction * t_up_s)
                or len(self._t_up_tries) > cfg.late_charge_retries)

    def _book(self, t_s: float) -> None:
        """Add the time since the present step began to its duration."""
        if self.step:
            self._durations[self.step - 1] += t_s - self._entry_t
        self._entry_t = t_s

    def _enter(self, step: Step, t_s: float) -> None:
        self._book(t_s)
        self.step = step
        self._ref_mm = self._filtered(t_s) if self._trace.n else math.nan
        self._moved = False
        self._onset_t = self._detected_t = t_s
        self._entry_index = self._trace.n
        self._next_check_t = t_s
        self._p_entry_kpa = self._last_p_kpa
        self._p_max_kpa = -math.inf if self._last_p_kpa is None else self._last_p_kpa
        self._charge_seen = False
        cfg = self.config
        if step <= Step.FIND_X2:
            self._limit_s = cfg.step_timeout_s
        elif step != Step.DISCHARGE_TO_5:  # scaled from the discharge (step 2) and the charge (step 3)
            self._limit_s = self._scaled(max(self._durations[Step.FIND_X1 - 1], self._durations[Step.FIND_X2 - 1]))
        else:  # 35 % -> 5 % takes about as long as 95 % -> 35 %
            self._limit_s = self._scaled(self._crossings['down_end'] - self._crossings['down_start'])

    def _scaled(self, expected_s: float) -> float:
        cfg = self.config
        return min(max(cfg.timeout_factor * expected_s, cfg.min_timeout_s), cfg.step_timeout_s)

    def _step_limit(self) -> float:
        limit = self._entry_t + self._limit_s
        if self.step == Step.FIND_X2 and not self._moved:
            limit = min(limit, self._entry_t + self.config.motion_start_timeout_s)
        return limit

    def _may_rest_charged(self) -> bool:
        """Step 3 found no range (no motion, or back to x1) after a step 2 that saw no motion, and no
        pressure tells why: the stem may have rested at the charged stop all along, its discharge
        dead time longer than quiet_s."""
        return self.step == Step.FIND_X2 and self._rest_x1 and self._p_entry_kpa is None and not self._retried

    def _retry_discharge(self, t_s: float) -> DriveRequest:
        """Repeat step 2 once, this time waiting (up to step_timeout_s) for a motion."""
        self._retried = True
        self._enter(Step.FIND_X1, t_s)
        return DriveRequest.DISCHARGE

    def _finish(self, t_s: float) -> None:
        cfg = self.config
        t95 = self._crossing_time('down_start', cfg.down_start_fraction, 'down')
        event, fraction = self._down_end()
        down_to = self._crossing_time(event, fraction, 'down')  # the last crossing seen: 35 %, quick 65 %
        if self._quick_up is None:
            t35 = down_to
            _, t_up_s, up_from = min(self._t_up_tries)  # the most timely charge
            up_to, up_margin_s = up_from + t_up_s, self._fit_half_width_s('up')
        else:
            t35 = self._read_off_t35(t95, down_to)
            t_up_s = self._quick_t_up_s(t95, down_to)
            up_from, up_to = self._crossings['charge'], self._crossings['quick_end']  # step 3's charge
            up_margin_s = self._quick_half_width_s()
        t_down_s = float(t35 - t95)
        if not (t_up_s > 0.0 and t_down_s > 0.0):  # readings that jump about can time crossings out of order
            raise self._error(FailureReason.IMPLAUSIBLE, f'T_up {t_up_s:.6g} s, T_down {t_down_s:.6g} s: a time '
                              'constant must be positive; spikes or dropouts in the travel reading?')
        period_s = float(np.median(np.diff(self._trace.t)))  # the sampler's own period, for both spans
        self._check_readings('T_down', t95, down_to, t_down_s, self._fit_half_width_s('down'), period_s)
        self._check_readings('T_up', up_from, up_to, t_up_s, up_margin_s, period_s)
        self._book(t_s)
        self.result = IdentificationResult(
            x1_mm=self._x1, x2_mm=self._x2, t_up_s=t_up_s, t_down_s=t_down_s,
            duration_s=float(t_s - self._t0), step_durations_s=tuple(float(d) for d in self._durations),
            method='quick' if self._quick_up is not None else 'full')

    def _check_readings(self, name: str, from_s: float, to_s: float, timed_s: float, margin_s: float,
                        period_s: float) -> None:
        """Fail when the span that timed ``name``, widened by its crossings' fit half-width ``margin_s``,
        misses readings (``period_s``: the median spacing of all readings).

        A crossing in a gap is timed from the readings either side of it, up to the whole gap off: a
        sampler starved for up to 0.8 s in an overloaded process gave T_up 6-17 % long, and a simulator that
        stalls past its catch-up drops steps, its stem standing still while its stamps run on. Up to
        ``max_gap_periods`` missing sample periods, or ``max_gap_fraction`` of the time constant if
        that is longer, pass: a real link may drop a reading now and then.
        """
        cfg, trace = self.config, self._trace
        lo, hi = max(trace.after(from_s - margin_s) - 1, 0), min(trace.after(to_s + margin_s) + 1, trace.n)
        if hi - lo < 2:
            return
        t = trace.t
        gaps = np.diff(t[lo:hi])
        worst = int(np.argmax(gaps))
        allowed_s = max(cfg.max_gap_periods * period_s, cfg.max_gap_fraction * timed_s)
        if gaps[worst] > allowed_s:
            raise self._error(FailureReason.READINGS_LOST,
                              f'no reading for {1e3 * gaps[worst]:.1f} ms from {t[lo + worst] - self._t0:.3f} s, '
                              f'within the span that timed {name} ({timed_s:.3f} s; readings every '
                              f'{1e3 * period_s:.2f} ms, at most {1e3 * allowed_s:.1f} ms missing allowed): '
                              'an overloaded host or a lossy link; run it again')

    # --- quick: T_up read back from step 3 --------------------------------------------------------
    def _read_back_charge(self) -> tuple[float, float, float] | None:
        """At the end of step 3: its 5 % -> 65 % time, the pressure at 35 % and the stuck charging rate.

        None when the pressure is not given (or too sparse to fit): the experiment then goes on as full.
        """
        cfg, trace = self.config, self._trace
        first = self._entry_index
        t, x = trace.t[first:], trace.x[first:]
        mean = _trailing_mean(t, x, cfg.crossing_filter_s)
        f = self._fraction(mean)
        moving = t > self._onset_t
        rough = {}
        for event, fraction in (('quick_start', cfg.up_start_fraction), ('quick_end', cfg.up_end_fraction),
                                ('quick_mid', cfg.down_end_fraction)):
            beyond = np.flatnonzero(moving & (f >= fraction))
            if not len(beyond):
                return None
            rough[event] = float(t[beyond[0]])
        self._crossings.update(rough)
        half_s = self._quick_half_width_s()
        t05 = self._crossing_time('quick_start', cfg.up_start_fraction, half_s=half_s)
        t65 = self._crossing_time('quick_end', cfg.up_end_fraction, half_s=half_s)
        p35_kpa = self._pressure_fit(self._crossing_time('quick_mid', cfg.down_end_fraction, half_s=half_s), half_s)[0]
        charge_t = self._crossings['charge']
        stuck_s = self._onset_t - charge_t
        rate_kpa_s = self._pressure_rate(charge_t + 0.7 * stuck_s, self._onset_t)
        if not (math.isfinite(p35_kpa) and math.isfinite(rate_kpa_s) and rate_kpa_s > 0.0 and stuck_s > 0.0):
            return None
        return float(t65 - t05), p35_kpa, rate_kpa_s

    def _quick_half_width_s(self) -> float:
        """Half-width of the line fits that time step 3's crossings (quick)."""
        cfg = self.config
        return self._half_width_s(self._crossings['quick_end'] - self._crossings['quick_start'],
                                  cfg.up_end_fraction - cfg.up_start_fraction)

    def _quick_t_up_s(self, t95_s: float, t_end_s: float) -> float:
        """Step 3's 5 % -> 65 % time plus what step 7's start from the discharging branch adds (module doc).

        The discharging branch's pressure at 35 % comes from its bench line: the pressure against the
        travel from 95 % to step 5's end is a straight line (spring and friction are constant along a
        one-way stroke). Step 7's charge starts where its detector saw 5 %: the trailing mean lags
        the stem by half its window, so the pressure is below the discharging branch's 5 % by that lag
        times the discharge rate there (extrapolated in travel from the rates at 95 % and at step 5's
        end), one more climb at the stuck charging rate.
        """
        cfg = self.config
        up_s, p_charging_kpa, rate_kpa_s = self._quick_up
        half_s = self._fit_half_width_s('down')
        fall_end_kpa_s = self._pressure_fit(t_end_s, half_s)[1]
        fall95_kpa_s = self._pressure_fit(t95_s, half_s)[1]
        p_discharging_kpa = self._bench_line_kpa(t95_s, t_end_s, cfg.down_end_fraction)
        if not (math.isfinite(p_discharging_kpa) and math.isfinite(fall95_kpa_s) and math.isfinite(fall_end_kpa_s)):
            raise self._error(FailureReason.IMPLAUSIBLE, 'no chamber pressure readings from the 95 % to the '
                              f'{100 * cfg.quick_down_end_fraction:g} % crossing, which the quick T_up needs')
        band_kpa = max(p_charging_kpa - p_discharging_kpa, 0.0)
        end = cfg.quick_down_end_fraction
        to_5 = (end - cfg.up_start_fraction) / (cfg.down_start_fraction - end)
        fall5_kpa_s = min(fall_end_kpa_s + to_5 * (fall_end_kpa_s - fall95_kpa_s), 0.0)
        detector_kpa = 0.5 * cfg.crossing_filter_s * -fall5_kpa_s
        reversal_s = cfg.ip_lag_s * (1.0 + math.log(2.0 / (1.0 - cfg.ip_dead_band)))
        return float(up_s + (band_kpa + detector_kpa) / rate_kpa_s + reversal_s)

    def _down_end(self) -> tuple[str, float]:
        """The crossing that ends step 5 and its fraction: 35 % (full), quick_down_end_fraction (quick)."""
        if self._quick_up is None:
            return 'down_end', self.config.down_end_fraction
        return 'quick_down_end', self.config.quick_down_end_fraction

    def _read_off_t35(self, t95_s: float, t_end_s: float) -> float:
        """Quick: the 35 % time that makes ``t35 - t95_s`` the 95 % -> 35 % time of the first-order
        response fitted to the discharge from ``t95_s`` to ``t_end_s`` (module doc).

        The response f = c + (f0 - c) exp(lam t) obeys f - f0 = lam * F + mu * t with F the running
        integral of f and mu = -lam * c: linear least squares in (f0, lam, mu) over the readings, the
        integral smoothing their noise. It reaches a fraction g after log1p(lam (g - f0) / s0) / lam,
        s0 = lam f0 + mu its slope at t95_s, (g - f0) / mu as lam -> 0 (a straight fall); both ends of
        T_down come from the fit, so that the noise of the single reading at 95 % does not enter.
        """
        cfg, trace = self.config, self._trace
        lo, hi = trace.after(t95_s), trace.after(t_end_s)
        t = trace.t[lo:hi] - t95_s
        f = self._fraction(trace.x[lo:hi])
        if len(t) < _MIN_WINDOW_SAMPLES:
            raise self._error(FailureReason.IMPLAUSIBLE, f'{len(t)} readings from the 95 % to the '
                              f'{100 * cfg.quick_down_end_fraction:g} % crossing: too few to read 35 % off')
        integral = np.concatenate(([0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))))
        f0, lam, mu = np.linalg.lstsq(np.column_stack((np.ones_like(t), integral, t)), f, rcond=None)[0]
        slope0 = lam * f0 + mu

        def when_s(fraction: float) -> float:
            to_go = fraction - f0
            if not slope0 < 0.0 or not lam * to_go / slope0 > -1.0:
                raise self._error(FailureReason.IMPLAUSIBLE, f'the discharge from 95 % to '
                                  f'{100 * cfg.quick_down_end_fraction:g} % (rate {lam:.4g}/s, slope {slope0:.4g}/s) '
                                  f'never reaches {100 * fraction:g} %: not a one-way stroke?')
            return math.log1p(lam * to_go / slope0) / lam if abs(lam) > 1e-12 else to_go / mu
        return float(t95_s + when_s(cfg.down_end_fraction) - when_s(cfg.down_start_fraction))

    def _bench_line_kpa(self, t95_s: float, t_end_s: float, fraction: float) -> float:
        """Chamber pressure at travel ``fraction`` on the straight line p(travel) fitted from 95 % to
        ``t_end_s`` (nan without readings)."""
        trace = self._trace
        lo, hi = trace.after(t95_s), trace.after(t_end_s)
        f = self._fraction(trace.x[lo:hi])
        p_kpa = trace.p_kpa[lo:hi]
        known = np.isfinite(p_kpa)
        if np.count_nonzero(known) < _MIN_WINDOW_SAMPLES:
            return math.nan
        slope_kpa, f_mean, p_mean_kpa = _line(f[known], p_kpa[known])
        return p_mean_kpa + slope_kpa * (fraction - f_mean)

    def _pressure_fit(self, t_s: float, half_s: float) -> tuple[float, float]:
        """Chamber pressure at ``t_s`` and its slope, from a line fitted over +-half_s (nan without readings)."""
        trace = self._trace
        lo, hi = trace.after(t_s - half_s), trace.after(t_s + half_s)
        t, p_kpa = trace.t[lo:hi], trace.p_kpa[lo:hi]
        known = np.isfinite(p_kpa)
        if np.count_nonzero(known) < 2:
            return math.nan, math.nan
        slope_kpa_s, t_mean, p_mean_kpa = _line(t[known], p_kpa[known])
        return p_mean_kpa + slope_kpa_s * (t_s - t_mean), slope_kpa_s

    def _pressure_rate(self, start_s: float, end_s: float) -> float:
        """Slope of the chamber pressure over [start_s, end_s] (at least three readings), nan without them."""
        trace = self._trace
        lo, hi = trace.after(start_s), trace.after(end_s)
        lo = min(lo, max(hi - 3, 0))
        t, p_kpa = trace.t[lo:hi], trace.p_kpa[lo:hi]
        known = np.isfinite(p_kpa)
        return _line(t[known], p_kpa[known])[0] if np.count_nonzero(known) >= 3 else math.nan

    # --- detectors ------------------------------------------------------------------------------
    def _record(self, t_s: float, travel_mm: float) -> None:
        self._trace.append(t_s, travel_mm, self._last_p_kpa if self._last_p_kpa is not None else math.nan)
        self._run.update(travel_mm, t_s)

    def _filtered(self, t_s: float) -> float:
        """Trailing mean over crossing_filter_s (at least the last sample)."""
        trace = self._trace
        start = min(trace.after(t_s - self.config.crossing_filter_s), trace.n - 1)
        return float(trace.x[start:].mean())

    def _confirm_motion(self, t_s: float, x: float) -> bool:
        """A candidate motion stands only against the noise of the step's own recent readings.

        The threshold may rest on an older (or no) noise estimate; a noisier sensor than assumed
        must not fake a motion, so re-estimate from up to settle_max_s of this step first.
        """
        trace = self._trace
        start = max(trace.after(t_s - self.config.settle_max_s), self._entry_index)
        if trace.n - start < _MIN_WINDOW_SAMPLES:
            return False
        self._noise_mm = _noise_std(trace.x[start:])
        return abs(x - self._ref_mm) > self._motion_threshold_mm()

    def _onset(self) -> float:
        """When the motion just detected began: the last reading of the step still within noise of the reference."""
        trace = self._trace
        band_mm = 3.0 * max(self._noise_mm, self.config.resolution_mm)
        near = np.flatnonzero(np.abs(trace.x[self._entry_index:] - self._ref_mm) <= band_mm)
        return float(trace.t[self._entry_index + near[-1]]) if len(near) else self._entry_t

    def _motion_threshold_mm(self) -> float:
        cfg = self.config
        return max(cfg.min_motion_mm, cfg.motion_noise_factor * max(self._noise_mm, cfg.resolution_mm))

    def _stopped_at(self, t_s: float, quiet: bool) -> float | None:
        """Travel where the stem has come to rest, or None while it moves (checked ten times a window).

        After a motion the window is settle_fraction of the time since its onset, and at least the
        time the stem took to cover the motion threshold (>> the settle threshold), so slow motions
        are judged over long enough windows. Without motion (``quiet``, step 2 only) the stem
        counts as resting after quiet_s, and, when the pressure is known, once it has stopped too.
        """
        cfg = self.config
        if self._moved:
            quick_x1 = self.method == 'quick' and self.step == Step.FIND_X1
            settle_max_s = cfg.quick_settle_max_s if quick_x1 else cfg.settle_max_s
            window_s = min(max(cfg.settle_fraction * (t_s - self._onset_t), self._detected_t - self._onset_t,
                               cfg.settle_min_s), settle_max_s)
        elif quiet and t_s - self._entry_t >= self._quiet_window_s(t_s):
            window_s = self._quiet_window_s(t_s)
        else:
            return None
        if t_s < self._next_check_t:
            return None
        self._next_check_t = t_s + 0.1 * window_s
        if self.method == 'quick' and self.step == Step.FIND_X2 and self._moved:
            at_stop = self._at_end_stop(t_s)
            if at_stop is not None:
                return at_stop
        return self._rest_in(t_s, window_s)

    def _at_end_stop(self, t_s: float) -> float | None:
        """Quick, step 3: the travel where the stem stands at its end stop, judged over settle_min_s.

        A stem still on its spring follows the chamber pressure by the bench line it showed since it
        began to move; one that keeps still while the pressure rose enough to carry it the motion
        threshold further has reached its stop. A stem creeping toward a balance near the supply moves
        with the pressure and is left to the settle window.
        """
        cfg = self.config
        trace = self._trace
        start, onset = trace.after(t_s - cfg.settle_min_s), trace.after(self._onset_t)
        p_kpa = trace.p_kpa
        if not (start > onset and math.isfinite(p_kpa[start]) and math.isfinite(p_kpa[onset])
                and math.isfinite(p_kpa[-1])):
            return None
        bench_mm_per_kpa = (trace.x[start] - trace.x[onset]) / (p_kpa[start] - p_kpa[onset]) \
            if p_kpa[start] > p_kpa[onset] else 0.0
        if abs(bench_mm_per_kpa) * (p_kpa[-1] - p_kpa[start]) <= self._motion_threshold_mm():
            return None
        return self._rest_in(t_s, cfg.settle_min_s)

    def _rest_in(self, t_s: float, window_s: float) -> float | None:
        """Travel where the stem rests over the last ``window_s``, or None while it moves."""
        cfg = self.config
        trace = self._trace
        start = trace.after(t_s - window_s)
        t, x = trace.t[start:], trace.x[start:]
        if len(t) < _MIN_WINDOW_SAMPLES or t[-1] - t[0] < 0.8 * window_s:
            return None
        if self._noise_seen and self._run.readings >= SUSPECT_RUN_READINGS:
            # The sensor showed noise and now repeats one reading: no stem is judged at rest on that (a rest
            # window can be shorter than frozen_window_s); the run breaks, or _advance names it frozen.
            return None
        slope, t_mean, x_mean = _line(t, x)
        self._noise_mm = _noise_std(x)
        if abs(slope) * (t[-1] - t[0]) > max(cfg.settle_noise_factor * self._noise_mm, cfg.resolution_mm):
            return None
        # A line also fits a dip-and-return or a motion just starting at the window's end: the
        # smoothed travel must stay near it everywhere.
        k = max(1, trace.n - trace.after(t_s - cfg.crossing_filter_s))  # samples of the trailing mean
        smoothed = np.convolve(x, np.full(k, 1.0 / k), mode='valid')
        line = x_mean + slope * (t[k - 1:] - t_mean)
        if np.max(np.abs(smoothed - line)) > 0.5 * self._motion_threshold_mm():
            return None
        if not self._moved:
            p_kpa = trace.p_kpa[start:]
            known = np.isfinite(p_kpa)
            if np.count_nonzero(known) >= 2 and abs(_line(t[known], p_kpa[known])[0]) * window_s > cfg.pressure_settled_kpa:
                return None
        self._noise_seen = self._noise_seen or shows_noise(x)
        return float(x_mean + slope * (t[-1] - t_mean))

    def _quiet_window_s(self, t_s: float) -> float:
        """How long step 2 waits without motion: quick_quiet_s in quick once the chamber is at exhaust, else quiet_s."""
        cfg = self.config
        if self.method == 'quick' and self._last_p_kpa is not None and self._pressure_now(t_s) <= cfg.empty_chamber_kpa:
            return cfg.quick_quiet_s
        return cfg.quiet_s

    def _check_supply(self, t_s: float) -> None:
        """Charging that has not moved the stem, and either never raised the chamber pressure or
        raised it and lost it again (the supply went while the chamber was filling): the supply is lost."""
        cfg = self.config
        charged_s = self._charged_s(t_s)
        if self._p_entry_kpa is None or charged_s < cfg.supply_check_s or self._moved_toward_x2():
            return
        if self._pressure_never_rose():
            raise self._error(FailureReason.SUPPLY_LOST,
                              f'chamber pressure rose from {self._p_entry_kpa:.1f} kPa to at most {self._p_max_kpa:.1f} kPa '
                              f'in {charged_s:.2f} s of charging (< {cfg.supply_rise_kpa:g} kPa)')
        if self._supply_fell(t_s):
            raise self._supply_fell_error(t_s)

    def _charged_s(self, t_s: float) -> float:
        """How long this step's charge has been in force: since the actuator reported it (0 until then: a
        remote actuator on a loaded host applies a request late), or since the request if it never says."""
        if self._charge_seen:
            return t_s - self._crossings['charge']
        return 0.0 if self._reports_source else t_s - self._entry_t

    def _pressure_never_rose(self) -> bool:
        """This charge has not raised the chamber pressure by supply_rise_kpa (False before a charge)."""
        return self._p_entry_kpa is not None and self._p_max_kpa < self._p_entry_kpa + self.config.supply_rise_kpa

    def _moved_toward_x2(self) -> bool:
        if self._x2 is None:  # step 3: x2 unknown, any motion counts
            return self._moved
        x = self._filtered(self._last_t)
        return (x - self._ref_mm) * (self._x2 - self._x1) > self._motion_threshold_mm()

    def _fit_half_width_s(self, direction: str) -> float:
        """Half-width of the line fit that times a crossing of the 'down' (steps 4-5) or 'up' (step 7) motion."""
        cfg = self.config
        if direction == 'down':
            event, fraction = self._down_end()
            return self._half_width_s(self._crossings[event] - self._crossings['down_start'],
                                      cfg.down_start_fraction - fraction)
        return self._half_width_s(self._crossings['up_end'] - self._crossings['charge'],
                                  cfg.up_end_fraction - cfg.up_start_fraction)

    def _half_width_s(self, span_s: float, travel: float) -> float:
        """Enough travel to beat noise and quantisation, at the speed of ``travel`` (a fraction) in ``span_s``
        between two rough crossings of the same motion; capped at a tenth of that time."""
        cfg = self.config
        speed_mm_s = travel * abs(self._x2 - self._x1) / max(span_s, 1e-9)
        band_mm = 2.0 * cfg.settle_noise_factor * max(self._noise_mm, cfg.resolution_mm)
        return max(cfg.crossing_fit_s, min(band_mm / speed_mm_s, 0.1 * span_s))

    def _crossing_time(self, event: str, fraction: float, direction: str = '', *, half_s: float | None = None) -> float:
        """Time the travel crossed ``fraction``: a line fitted around the rough detection, solved for the level."""
        if half_s is None:
            half_s = self._fit_half_width_s(direction)
        centre = self._crossings[event] - 0.5 * self.config.crossing_filter_s
        trace = self._trace
        lo, hi = trace.after(centre - half_s), trace.after(centre + half_s)
        if hi - lo < 2:
            return self._crossings[event]
        slope, t_mean, x_mean = _line(trace.t[lo:hi], trace.x[lo:hi])
        if slope == 0.0:
            return centre
        level_mm = self._x1 + fraction * (self._x2 - self._x1)
        return min(max(t_mean + (level_mm - x_mean) / slope, centre - half_s), centre + half_s)

    # --- failures -------------------------------------------------------------------------------
    def _error(self, reason: FailureReason, detail: str) -> IdentificationError:
        return IdentificationError(reason, f'step {self.step} ({self.step_name}): {detail}')

    def _at_rest(self, t_s: float) -> bool:
        """The stem moved less than the motion threshold over the last settle_max_s (a stem stuck mid-travel)."""
        trace = self._trace
        start = max(trace.after(t_s - self.config.settle_max_s), self._entry_index)
        if trace.n - start < _MIN_WINDOW_SAMPLES:
            return False
        t = trace.t[start:]
        return abs(_line(t, trace.x[start:])[0]) * (t[-1] - t[0]) <= self._motion_threshold_mm()

    def _pressure_now(self, t_s: float) -> float:
        """Trailing mean of the chamber pressure over crossing_filter_s (nan where it is not given)."""
        trace = self._trace
        return float(trace.p_kpa[min(trace.after(t_s - self.config.crossing_filter_s), trace.n - 1):].mean())

    def _supply_fell(self, t_s: float) -> bool:
        """This charge's pressure rose, then fell back by over half its rise (and supply_rise_kpa).

        Asked only once a charge has failed, to name its cause: a supply lost after the charge began
        stops the stem as a stuck stem or a small range would, but only then does the pressure fall
        while charging (a healthy charge dips below its peak by noise and stick-slip only, < 3 kPa).
        """
        if self._p_entry_kpa is None or not self._trace.n:
            return False
        fall_kpa = self._p_max_kpa - self._pressure_now(t_s)
        return fall_kpa > max(self.config.supply_rise_kpa, 0.5 * (self._p_max_kpa - self._p_entry_kpa))

    def _supply_fell_error(self, t_s: float) -> IdentificationError:
        return self._error(FailureReason.SUPPLY_LOST,
                           f'chamber pressure rose from {self._p_entry_kpa:.1f} kPa to {self._p_max_kpa:.1f} kPa, then fell '
                           f'to {self._pressure_now(t_s):.1f} kPa in {self._charged_s(t_s):.2f} s of charging')

    def _deadline_error(self, t_s: float) -> IdentificationError:
        """Classify a missed deadline: a stem that does not move (or no pressure on charge) versus one too slow."""
        waited_s = t_s - self._entry_t
        x = self._filtered(t_s) if self._trace.n else math.nan
        where = (f'travel {100.0 * self._fraction(x):.1f} %' if self._x2 is not None
                 else f'travel {x:.3f} mm')
        if (self.step >= Step.FIND_X2 or self._retried) and (not self._moved or self._at_rest(t_s)):
            charging = self.step in (Step.FIND_X2, Step.TIME_T_UP)
            if charging and self._pressure_never_rose():
                return self._error(FailureReason.SUPPLY_LOST,
                                   f'no pressure rise ({self._p_entry_kpa:.1f} -> {self._p_max_kpa:.1f} kPa) and no motion '
                                   f'in {self._charged_s(t_s):.2f} s of charging')
            if charging and self._supply_fell(t_s):
                return self._supply_fell_error(t_s)
            unchanged_s = self._run.lasted_s(t_s)
            hint = (f'the reading did not change at all for {unchanged_s:.2f} s: frozen sensor?'
                    if unchanged_s >= waited_s else 'stuck stem?')
            return self._error(FailureReason.NO_MOTION,
                               f'the stem did not move on {"charge" if charging else "discharge"} in {waited_s:.2f} s: '
                               f'{where}, moved less than {self._motion_threshold_mm():.3f} mm ({hint})')
        return self._error(FailureReason.TIMEOUT, f'not finished after {waited_s:.2f} s '
                           f'(limit {self._step_limit() - self._entry_t:.2f} s), {where}')


def identify_samples(samples: Iterable[Sequence[float]], config: IdentificationConfig | None = None, *,
                     start_s: float | None = None, method: str = 'full') -> IdentificationResult:
    """Replay a recorded experiment through the same :class:`Identifier` and return its result.

    ``samples`` are rows ``(t_s, travel_mm)``, ``(t_s, travel_mm, chamber_pressure_kpa)`` or
    ``(t_s, travel_mm, chamber_pressure_kpa, charging)`` (tuples or a 2-D array; nan for no pressure), in
    time order, recorded while the identifier's own requests drove the actuator; pass the pressure if
    the live run had it, ``start_s`` if it started before the first sample and the live run's
    ``method``, so that every decision repeats. Raises the identifier's :class:`IdentificationError`, or
    INCOMPLETE when the recording ends first.
    """
    identifier = Identifier(config, method)
    for row in samples:
        t_s, travel_mm, *rest = row
        if identifier.step == Step.NOT_STARTED:
            identifier.start(float(t_s) if start_s is None else start_s)
        pressure_kpa = float(rest[0]) if rest and rest[0] is not None and math.isfinite(rest[0]) else None
        charging = bool(rest[1]) if len(rest) > 1 else None
        identifier.update(float(t_s), float(travel_mm), pressure_kpa, charging)
        if identifier.done:
            break
    if identifier.error is not None:
        raise identifier.error
    if identifier.result is None:
        raise IdentificationError(FailureReason.INCOMPLETE,
                                  f'the recording ends in step {identifier.step} ({identifier.step_name}) '
                                  f'after {identifier.elapsed_s:.2f} s')
    return identifier.result
