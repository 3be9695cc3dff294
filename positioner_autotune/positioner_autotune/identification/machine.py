"""The step machine of Algorithm 1: it sequences the steps and hands the read-off to a method.

The caller feeds ``(t_s, travel_mm[, chamber_pressure_kpa])`` samples and applies the
:class:`DriveRequest` each update returns. The same object runs live (the autotune node), in
virtual time (the lab) and offline over a recording (:func:`identify_samples`). The steps, the
detectors and the two methods are explained in docs/algorithm.md.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

from positioner_autotune.errors import AutotuneError, FailureReason, IdentificationError
from positioner_autotune.identification import detectors
from positioner_autotune.identification.config import IdentificationConfig
from positioner_autotune.identification.full import Full, charge_doubt
from positioner_autotune.identification.methods import Method
from positioner_autotune.identification.quick import Quick
from positioner_autotune.identification.record import Record, UpTry
from positioner_autotune.identification.results import IdentificationResult
from positioner_autotune.identification.steps import STEP_NAMES, DriveRequest, Step
from positioner_autotune.identification.trace import MIN_WINDOW_SAMPLES
from positioner_runtime.travel_sensor import SUSPECT_RUN_READINGS, IdenticalRun, shows_noise

_METHODS: dict[str, type[Method]] = {method.name: method for method in (Full, Quick)}

METHODS = tuple(_METHODS)
"""Identification methods: Algorithm 1 as the paper gives it (the default), or the quick
read-back."""


def method_of(name: str) -> str:
    """The method ``name`` selects ('' is the default, 'full'); AutotuneError for an unknown
    one."""
    method = name or METHODS[0]
    if method not in METHODS:
        raise AutotuneError(f"method must be one of {', '.join(METHODS)} or empty, got {name!r}")
    return method


class Identifier:
    """Algorithm 1 as a state machine: :meth:`start`, then :meth:`update` for every sample until
    :attr:`done`."""

    def __init__(self, config: IdentificationConfig | None = None, method: str = 'full') -> None:
        self.config = config if config is not None else IdentificationConfig()
        self.config.validate()
        self.method = method_of(method)
        self.step = Step.NOT_STARTED
        self.result: IdentificationResult | None = None
        self.error: IdentificationError | None = None
        self._strategy: Method = _METHODS[self.method]()  # quick may go on as full after step 3
        self._rec = Record(self.config)
        self._t0: float | None = None
        self._last_t = -math.inf
        self._entry_t = 0.0  # when the present step began
        self._durations = [0.0] * len(STEP_NAMES)  # time spent in each step so far
        self._rest_x1 = False  # x1 was taken from a stem that never moved in step 2
        self._retried = False  # step 2 was repeated because the stem may have rested charged
        self._noise_seen = False
        self._run = IdenticalRun()  # current run of bit-identical readings
        self._last_p_kpa: float | None = None
        self._charge_seen = False  # the actuator reported this step's charge (3 or 7) in force
        self._reports_source = False  # the actuator says whether the charge is in force
        self._charge_request_t = 0.0  # when this step's charge was requested
        self._charging_t = 0.0  # the first reading under it (its request until one is seen)
        # The present step's state, (re)set by _enter() at each step.
        self._limit_s = self.config.step_timeout_s  # how long it may take
        self._ref_mm = math.nan  # the travel it started from; motion is measured from it
        self._moved = False
        self._onset_t = self._detected_t = 0.0  # when the motion began, and when it was detected
        self._entry_index = 0  # the first sample of the step in the trace
        self._next_check_t = 0.0  # when the stopped-stem test runs next
        self._p_entry_kpa: float | None = None  # chamber pressure at the step's start (None: none)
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
        """Present travel in fractions of x1..x2 (0 = discharged, 1 = charged) once both are
        known."""
        if self._rec.x2_mm is None or not self._rec.trace.n:
            return None
        return self._rec.fraction(self._rec.filtered(self._last_t))

    # --- driving it -----------------------------------------------------------------------------
    def start(self, t_s: float) -> DriveRequest:
        """Step 1: begin at ``t_s``; the caller discharges the chamber."""
        if self._t0 is not None:
            raise AutotuneError(
                'Identifier.start() called twice; use a new Identifier for a new experiment'
            )
        self._t0 = self._last_t = t_s
        self._enter(Step.DISCHARGE, t_s)
        return DriveRequest.DISCHARGE

    def update(
        self,
        t_s: float,
        travel_mm: float,
        chamber_pressure_kpa: float | None = None,
        charging: bool | None = None,
    ) -> DriveRequest | None:
        """Feed one sample; return the new drive request when it changes, else None.

        ``charging``, when the actuator reports it (ActuatorState.drive_source == CHARGE), says
        whether the charge was in force over the period this sample ends: the T_up timer then
        starts at the last sample before the charge of step 7 took effect, not at the request, so
        the latency of a remote actuator (a service call) does not count into T_up. Samples older
        than the last one (or than start) are ignored; a non-finite travel only advances time. On
        failure the error is kept in :attr:`error` and RELEASE is returned.
        """
        if self._t0 is None:
            raise AutotuneError('Identifier.update() before start()')
        if self.done or not t_s > self._last_t:
            return None
        self._reports_source = charging is not None
        if charging and self.step in (Step.FIND_X2, Step.TIME_T_UP) and not self._charge_seen:
            self._charge_seen = True
            self._rec.crossings['charge'], self._charging_t = self._last_t, t_s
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
        """Stop the experiment at ``t_s``; :attr:`error` becomes CANCELLED (the caller releases the
        actuator)."""
        if self._t0 is None or self.done:
            return
        self._last_t = max(self._last_t, t_s)
        self.error = self._error(
            FailureReason.CANCELLED, f'cancelled after {self.elapsed_s:.2f} s'
        )

    # --- the steps ------------------------------------------------------------------------------
    def _advance(self, t_s: float) -> DriveRequest | None:
        if self._noise_seen and self._run.frozen(t_s, self.config.frozen_window_s):
            raise self._error(
                FailureReason.SENSOR_FROZEN,
                f'travel reads exactly {self._run.value!r} mm for '
                f'{self._run.lasted_s(t_s):.2f} s although it was noisy '
                f'(std {self._rec.noise_mm:.4f} mm) before',
            )
        cfg, rec, crossings = self.config, self._rec, self._rec.crossings
        x = rec.filtered(t_s)
        if (
            not self._moved
            and abs(x - self._ref_mm) > self._motion_threshold_mm()
            and self._confirm_motion(t_s, x)
        ):
            self._moved, self._onset_t, self._detected_t = True, self._onset(), t_s
        if self.step == Step.DISCHARGE:
            self._enter(Step.FIND_X1, t_s)
        elif self.step == Step.FIND_X1:
            x1 = self._stopped_at(t_s, quiet=not self._retried)
            if x1 is not None:
                rec.x1_mm, self._rest_x1 = x1, not self._moved
                self._enter(Step.FIND_X2, t_s)
                # until the actuator reports it in force
                crossings['charge'] = self._charge_request_t = self._charging_t = t_s
                return DriveRequest.CHARGE
        elif self.step == Step.FIND_X2:
            self._check_supply(t_s)
            x2 = self._stopped_at(t_s, quiet=False)
            if x2 is not None:
                x1 = rec.x1_mm
                if abs(x2 - x1) < cfg.min_range_mm:
                    if self._may_rest_charged():
                        return self._retry_discharge(t_s)
                    if self._supply_fell(t_s):
                        raise self._supply_fell_error(t_s)
                    raise self._error(
                        FailureReason.RANGE_TOO_SMALL,
                        f'x1 {x1:.3f} mm, x2 {x2:.3f} mm: range '
                        f'{abs(x2 - x1):.3f} mm < min_range_mm {cfg.min_range_mm:g}',
                    )
                rec.x2_mm = x2
                self._strategy = self._strategy.after_x2(rec, self._entry_index, self._onset_t)
                self._enter(Step.DISCHARGE_TO_95, t_s)
                return DriveRequest.DISCHARGE
        else:
            f = rec.fraction(x)
            if self.step == Step.DISCHARGE_TO_95 and f <= cfg.down_start_fraction:
                crossings['down_start'] = t_s
                self._enter(Step.TIME_T_DOWN, t_s)
            elif self.step == Step.TIME_T_DOWN:
                event, fraction = self._strategy.down_end(cfg)
                if event not in crossings and f <= fraction:
                    crossings[event] = t_s
                    if self._strategy.second_stroke:
                        self._enter(Step.DISCHARGE_TO_5, t_s)
                elif event in crossings and t_s >= crossings[event] + self._down_half_width_s():
                    self._finish(t_s)  # no second stroke: its end crossing's fit window has passed
                    return DriveRequest.RELEASE
            elif self.step == Step.DISCHARGE_TO_5 and f <= cfg.up_start_fraction:
                self._enter(Step.TIME_T_UP, t_s)
                # until the actuator reports it in force
                crossings['charge'] = self._charge_request_t = self._charging_t = t_s
                return DriveRequest.CHARGE
            elif self.step == Step.TIME_T_UP:
                self._check_supply(t_s)
                if 'up_end' not in crossings and f >= cfg.up_end_fraction:
                    crossings['up_end'] = t_s
                if 'up_end' in crossings and t_s >= crossings['up_end'] + rec.up_half_width_s():
                    if self._time_t_up():
                        self._finish(t_s)
                        return DriveRequest.RELEASE
                    del crossings['up_end']
                    self._enter(Step.DISCHARGE_TO_5, t_s)
                    return DriveRequest.DISCHARGE
        return None

    def _time_t_up(self) -> bool:
        """Time this step 7's T_up; False when its charge cannot be vouched for and steps 6-7
        should run again (:func:`full.charge_doubt`), CHARGE_LATE when none of late_charge_retries
        + 1 could."""
        cfg, rec = self.config, self._rec
        charge_t = rec.crossings['charge']
        t_up_s = float(
            rec.crossing_time(rec.crossings['up_end'], cfg.up_end_fraction, rec.up_half_width_s())
            - charge_t
        )
        rec.t_up_tries.append(UpTry(self._charge_request_t, charge_t, self._charging_t, t_up_s))
        doubt = charge_doubt(cfg, rec.t_up_tries[-1], rec.period_s())
        if not doubt:
            return True
        if len(rec.t_up_tries) > cfg.late_charge_retries:
            raise self._error(
                FailureReason.CHARGE_LATE,
                f'timed {len(rec.t_up_tries)} times, none vouched for (charge latencies '
                + ', '.join(f'{1e3 * tried.latency_s:.1f}' for tried in rec.t_up_tries)
                + f' ms); the last: {doubt}; an overloaded host: fewer cells at once '
                '(positioner autotune --concurrency) or run it again',
            )
        return False

    def _book(self, t_s: float) -> None:
        """Add the time since the present step began to its duration."""
        if self.step:
            self._durations[self.step - 1] += t_s - self._entry_t
        self._entry_t = t_s

    def _enter(self, step: Step, t_s: float) -> None:
        self._book(t_s)
        self.step = step
        self._ref_mm = self._rec.filtered(t_s) if self._rec.trace.n else math.nan
        self._moved = False
        self._onset_t = self._detected_t = t_s
        self._entry_index = self._rec.trace.n
        self._next_check_t = t_s
        self._p_entry_kpa = self._last_p_kpa
        self._p_max_kpa = -math.inf if self._last_p_kpa is None else self._last_p_kpa
        self._charge_seen = False
        cfg, crossings = self.config, self._rec.crossings
        if step <= Step.FIND_X2:
            self._limit_s = cfg.step_timeout_s
        elif step != Step.DISCHARGE_TO_5:  # scaled from the discharge (step 2) and charge (step 3)
            self._limit_s = self._scaled(
                max(self._durations[Step.FIND_X1 - 1], self._durations[Step.FIND_X2 - 1])
            )
        else:  # 35 % -> 5 % takes about as long as 95 % -> 35 %
            self._limit_s = self._scaled(crossings['down_end'] - crossings['down_start'])

    def _scaled(self, expected_s: float) -> float:
        cfg = self.config
        return min(max(cfg.timeout_factor * expected_s, cfg.min_timeout_s), cfg.step_timeout_s)

    def _step_limit(self) -> float:
        limit = self._entry_t + self._limit_s
        if self.step == Step.FIND_X2 and not self._moved:
            limit = min(limit, self._entry_t + self.config.motion_start_timeout_s)
        return limit

    def _may_rest_charged(self) -> bool:
        """Step 3 found no range (no motion, or back to x1) after a step 2 that saw no motion, and
        no pressure tells why: the stem may have rested at the charged stop all along, its
        discharge dead time longer than quiet_s."""
        return (
            self.step == Step.FIND_X2
            and self._rest_x1
            and self._p_entry_kpa is None
            and not self._retried
        )

    def _retry_discharge(self, t_s: float) -> DriveRequest:
        """Repeat step 2 once, this time waiting (up to step_timeout_s) for a motion."""
        self._retried = True
        self._enter(Step.FIND_X1, t_s)
        return DriveRequest.DISCHARGE

    def _down_half_width_s(self) -> float:
        """Half-width of the fits that time the crossings of steps 4-5."""
        cfg, crossings = self.config, self._rec.crossings
        event, fraction = self._strategy.down_end(cfg)
        return self._rec.half_width_s(
            crossings[event] - crossings['down_start'], cfg.down_start_fraction - fraction
        )

    def _finish(self, t_s: float) -> None:
        cfg, rec = self.config, self._rec
        down_half_s = self._down_half_width_s()
        t95 = rec.crossing_time(rec.crossings['down_start'], cfg.down_start_fraction, down_half_s)
        event, fraction = self._strategy.down_end(cfg)
        # the last crossing seen: 35 %, quick 65 %
        down_to = rec.crossing_time(rec.crossings[event], fraction, down_half_s)
        read_off = self._strategy.read_off(rec, t95, down_to, down_half_s, self._error)
        t_up_s = read_off.t_up_s
        t_down_s = float(read_off.t35_s - t95)
        # readings that jump about can time crossings out of order
        if not (t_up_s > 0.0 and t_down_s > 0.0):
            raise self._error(
                FailureReason.IMPLAUSIBLE,
                f'T_up {t_up_s:.6g} s, T_down '
                f'{t_down_s:.6g} s: a time constant must be positive; spikes or '
                'dropouts in the travel reading?',
            )
        period_s = rec.period_s()  # for both spans
        self._check_readings('T_down', t95, down_to, t_down_s, down_half_s, period_s)
        self._check_readings(
            'T_up', read_off.up_from_s, read_off.up_to_s, t_up_s, read_off.up_margin_s, period_s
        )
        self._book(t_s)
        self.result = IdentificationResult(
            x1_mm=rec.x1_mm,
            x2_mm=rec.x2_mm,
            t_up_s=t_up_s,
            t_down_s=t_down_s,
            duration_s=float(t_s - self._t0),
            step_durations_s=tuple(float(d) for d in self._durations),
            method=self._strategy.name,
            t_up_tries=len(rec.t_up_tries),
        )

    def _check_readings(
        self,
        name: str,
        from_s: float,
        to_s: float,
        timed_s: float,
        margin_s: float,
        period_s: float,
    ) -> None:
        """Fail when the span that timed ``name``, widened by its crossings' fit half-width
        ``margin_s``, misses readings (``period_s``: the median spacing of all readings).

        A crossing in a gap is timed from the readings either side of it, up to the whole gap off:
        a sampler starved for up to 0.8 s in an overloaded process gave T_up 6-17 % long, and a
        simulator that stalls past its catch-up drops steps, its stem standing still while its
        stamps run on. Up to ``max_gap_periods`` missing sample periods, or ``max_gap_fraction`` of
        the time constant if that is longer, pass: a real link may drop a reading now and then.
        """
        cfg, trace = self.config, self._rec.trace
        lo = max(trace.after(from_s - margin_s) - 1, 0)
        hi = min(trace.after(to_s + margin_s) + 1, trace.n)
        if hi - lo < 2:
            return
        t = trace.t
        worst, gap_s = detectors.largest_gap(t[lo:hi])
        allowed_s = max(cfg.max_gap_periods * period_s, cfg.max_gap_fraction * timed_s)
        if gap_s > allowed_s:
            raise self._error(
                FailureReason.READINGS_LOST,
                f'no reading for {1e3 * gap_s:.1f} ms from '
                f'{t[lo + worst] - self._t0:.3f} s, '
                f'within the span that timed {name} ({timed_s:.3f} s; readings '
                f'every {1e3 * period_s:.2f} ms, at most {1e3 * allowed_s:.1f} ms '
                'missing allowed): an overloaded host or a lossy link; run it again',
            )

    # --- detectors ------------------------------------------------------------------------------
    def _record(self, t_s: float, travel_mm: float) -> None:
        p_kpa = self._last_p_kpa if self._last_p_kpa is not None else math.nan
        self._rec.trace.append(t_s, travel_mm, p_kpa)
        self._run.update(travel_mm, t_s)

    def _confirm_motion(self, t_s: float, x: float) -> bool:
        """A candidate motion stands only against the noise of the step's own recent readings.

        The threshold may rest on an older (or no) noise estimate; a noisier sensor than assumed
        must not fake a motion, so re-estimate from up to settle_max_s of this step first.
        """
        trace = self._rec.trace
        start = max(trace.after(t_s - self.config.settle_max_s), self._entry_index)
        if trace.n - start < MIN_WINDOW_SAMPLES:
            return False
        self._rec.noise_mm = detectors.noise_std(trace.x[start:])
        return abs(x - self._ref_mm) > self._motion_threshold_mm()

    def _onset(self) -> float:
        """When the motion just detected began: the last reading of the step still within noise of
        the reference."""
        trace, first = self._rec.trace, self._entry_index
        band_mm = 3.0 * max(self._rec.noise_mm, self.config.resolution_mm)
        return detectors.onset_s(
            trace.t[first:], trace.x[first:], self._ref_mm, band_mm, self._entry_t
        )

    def _motion_threshold_mm(self) -> float:
        return detectors.motion_threshold_mm(self.config, self._rec.noise_mm)

    def _stopped_at(self, t_s: float, quiet: bool) -> float | None:
        """Travel where the stem has come to rest, or None while it moves (checked ten times a
        window).

        After a motion the window is settle_fraction of the time since its onset, and at least the
        time the stem took to cover the motion threshold (>> the settle threshold), so slow motions
        are judged over long enough windows. Without motion (``quiet``, step 2 only) the stem
        counts as resting after the method's quiet window, and, when the pressure is known, once it
        has stopped too. The method may end step 3 sooner at the end stop.
        """
        cfg = self.config
        if self._moved:
            settle_max_s = (
                self._strategy.x1_settle_max_s(cfg)
                if self.step == Step.FIND_X1
                else cfg.settle_max_s
            )
            window_s = min(
                max(
                    cfg.settle_fraction * (t_s - self._onset_t),
                    self._detected_t - self._onset_t,
                    cfg.settle_min_s,
                ),
                settle_max_s,
            )
        elif quiet and t_s - self._entry_t >= self._quiet_window_s(t_s):
            window_s = self._quiet_window_s(t_s)
        else:
            return None
        if t_s < self._next_check_t:
            return None
        self._next_check_t = t_s + 0.1 * window_s
        if self.step == Step.FIND_X2 and self._moved:
            stop_window_s = self._strategy.end_stop_window_s(self._rec, t_s, self._onset_t)
            if stop_window_s is not None:
                at_stop = self._rest_in(t_s, stop_window_s)
                if at_stop is not None:
                    return at_stop
        return self._rest_in(t_s, window_s)

    def _quiet_window_s(self, t_s: float) -> float:
        return self._strategy.quiet_window_s(self._rec, t_s, self._last_p_kpa is not None)

    def _rest_in(self, t_s: float, window_s: float) -> float | None:
        """Travel where the stem rests over the last ``window_s``, or None while it moves."""
        cfg, trace = self.config, self._rec.trace
        start = trace.after(t_s - window_s)
        t, x = trace.t[start:], trace.x[start:]
        if len(t) < MIN_WINDOW_SAMPLES or t[-1] - t[0] < 0.8 * window_s:
            return None
        if self._noise_seen and self._run.readings >= SUSPECT_RUN_READINGS:
            # The sensor showed noise and now repeats one reading: no stem is judged at rest on
            # that (a rest window can be shorter than frozen_window_s); the run breaks, or
            # _advance names it frozen.
            return None
        self._rec.noise_mm = detectors.noise_std(x)
        # samples of the trailing mean
        filter_samples = max(1, trace.n - trace.after(t_s - cfg.crossing_filter_s))
        rest = detectors.rest_mm(
            t,
            x,
            None if self._moved else trace.p_kpa[start:],
            window_s,
            filter_samples,
            self._rec.noise_mm,
            cfg,
        )
        if rest is not None:
            self._noise_seen = self._noise_seen or shows_noise(x)
        return rest

    def _check_supply(self, t_s: float) -> None:
        """Charging that has not moved the stem, and either never raised the chamber pressure or
        raised it and lost it again (the supply went while the chamber was filling): the supply is
        lost."""
        cfg = self.config
        charged_s = self._charged_s(t_s)
        if self._p_entry_kpa is None or charged_s < cfg.supply_check_s or self._moved_toward_x2():
            return
        if self._pressure_never_rose():
            raise self._error(
                FailureReason.SUPPLY_LOST,
                f'chamber pressure rose from {self._p_entry_kpa:.1f} kPa to at most '
                f'{self._p_max_kpa:.1f} kPa in {charged_s:.2f} s of charging '
                f'(< {cfg.supply_rise_kpa:g} kPa)',
            )
        if self._supply_fell(t_s):
            raise self._supply_fell_error(t_s)

    def _charged_s(self, t_s: float) -> float:
        """How long this step's charge has been in force: since the actuator reported it (0 until
        then: a remote actuator on a loaded host applies a request late), or since the request if
        it never says."""
        if self._charge_seen:
            return t_s - self._rec.crossings['charge']
        return 0.0 if self._reports_source else t_s - self._entry_t

    def _pressure_never_rose(self) -> bool:
        return detectors.pressure_never_rose(self._p_entry_kpa, self._p_max_kpa, self.config)

    def _moved_toward_x2(self) -> bool:
        rec = self._rec
        if rec.x2_mm is None:  # step 3: x2 unknown, any motion counts
            return self._moved
        x = rec.filtered(self._last_t)
        return (x - self._ref_mm) * (rec.x2_mm - rec.x1_mm) > self._motion_threshold_mm()

    # --- failures -------------------------------------------------------------------------------
    def _error(self, reason: FailureReason, detail: str) -> IdentificationError:
        return IdentificationError(reason, f'step {self.step} ({self.step_name}): {detail}')

    def _at_rest(self, t_s: float) -> bool:
        """The stem moved less than the motion threshold over the last settle_max_s (a stem stuck
        mid-travel)."""
        trace = self._rec.trace
        start = max(trace.after(t_s - self.config.settle_max_s), self._entry_index)
        if trace.n - start < MIN_WINDOW_SAMPLES:
            return False
        return detectors.still(trace.t[start:], trace.x[start:], self._motion_threshold_mm())

    def _supply_fell(self, t_s: float) -> bool:
        """This charge's pressure rose, then fell back (:func:`detectors.supply_fell`)."""
        if self._p_entry_kpa is None or not self._rec.trace.n:
            return False
        return detectors.supply_fell(
            self._p_entry_kpa, self._p_max_kpa, self._rec.pressure_now(t_s), self.config
        )

    def _supply_fell_error(self, t_s: float) -> IdentificationError:
        return self._error(
            FailureReason.SUPPLY_LOST,
            f'chamber pressure rose from {self._p_entry_kpa:.1f} kPa to '
            f'{self._p_max_kpa:.1f} kPa, then fell to '
            f'{self._rec.pressure_now(t_s):.1f} kPa in '
            f'{self._charged_s(t_s):.2f} s of charging',
        )

    def _deadline_error(self, t_s: float) -> IdentificationError:
        """Classify a missed deadline: a stem that does not move (or no pressure on charge) versus
        one too slow."""
        rec = self._rec
        waited_s = t_s - self._entry_t
        x = rec.filtered(t_s) if rec.trace.n else math.nan
        where = (
            f'travel {100.0 * rec.fraction(x):.1f} %'
            if rec.x2_mm is not None
            else f'travel {x:.3f} mm'
        )
        if (self.step >= Step.FIND_X2 or self._retried) and (
            not self._moved or self._at_rest(t_s)
        ):
            charging = self.step in (Step.FIND_X2, Step.TIME_T_UP)
            if charging and self._pressure_never_rose():
                return self._error(
                    FailureReason.SUPPLY_LOST,
                    f'no pressure rise ({self._p_entry_kpa:.1f} -> '
                    f'{self._p_max_kpa:.1f} kPa) and no motion '
                    f'in {self._charged_s(t_s):.2f} s of charging',
                )
            if charging and self._supply_fell(t_s):
                return self._supply_fell_error(t_s)
            unchanged_s = self._run.lasted_s(t_s)
            hint = (
                f'the reading did not change at all for {unchanged_s:.2f} s: frozen sensor?'
                if unchanged_s >= waited_s
                else 'stuck stem?'
            )
            return self._error(
                FailureReason.NO_MOTION,
                f'the stem did not move on {"charge" if charging else "discharge"} '
                f'in {waited_s:.2f} s: {where}, moved less than '
                f'{self._motion_threshold_mm():.3f} mm ({hint})',
            )
        return self._error(
            FailureReason.TIMEOUT,
            f'not finished after {waited_s:.2f} s '
            f'(limit {self._step_limit() - self._entry_t:.2f} s), {where}',
        )


def identify_samples(
    samples: Iterable[Sequence[float]],
    config: IdentificationConfig | None = None,
    *,
    start_s: float | None = None,
    method: str = 'full',
) -> IdentificationResult:
    """Replay a recorded experiment through the same :class:`Identifier` and return its result.

    ``samples`` are rows ``(t_s, travel_mm)``, ``(t_s, travel_mm, chamber_pressure_kpa)`` or
    ``(t_s, travel_mm, chamber_pressure_kpa, charging)`` (tuples or a 2-D array; nan for no
    pressure), in time order, recorded while the identifier's own requests drove the actuator; pass
    the pressure if the live run had it, ``start_s`` if it started before the first sample and the
    live run's ``method``, so that every decision repeats. Raises the identifier's
    :class:`IdentificationError`, or INCOMPLETE when the recording ends first.
    """
    identifier = Identifier(config, method)
    for row in samples:
        t_s, travel_mm, *rest = row
        if identifier.step == Step.NOT_STARTED:
            identifier.start(float(t_s) if start_s is None else start_s)
        pressure_kpa = (
            float(rest[0]) if rest and rest[0] is not None and math.isfinite(rest[0]) else None
        )
        charging = bool(rest[1]) if len(rest) > 1 else None
        identifier.update(float(t_s), float(travel_mm), pressure_kpa, charging)
        if identifier.done:
            break
    if identifier.error is not None:
        raise identifier.error
    if identifier.result is None:
        raise IdentificationError(
            FailureReason.INCOMPLETE,
            f'the recording ends in step {identifier.step} '
            f'({identifier.step_name}) after {identifier.elapsed_s:.2f} s',
        )
    return identifier.result
