"""The positioner's inner loop (C2): a discrete PID with a setpoint ramp on normalised stem travel.

Everything inside runs on the travel fraction ``y = (travel_mm - x1_mm) / (x2_mm - x1_mm)``, 0 at the
position after full discharge, 1 after full charge. Drive +1 charges the chamber and moves the stem
from x1 toward x2, so a positive error on this scale asks for positive drive whatever the sign of
``x2_mm - x1_mm``. The CV scale of the external controller is ``y`` (action ``direct``) or ``1 - y``
(``reverse``); percent appears only in the arguments and results of :meth:`PositionerController.update`.

Control law (ideal form, derivative on measurement, sample time ``dt``)::

    e   = r - y                                  r: ramped setpoint on the y scale
    P   = kp * e
    I  += kp * dt / ti * e                       unless frozen (anti-windup, dead band)
    D   = -kp * td * v,  tf * dv/dt + v = dy/dt  tf = td / derivative_filter_n (backward Euler)
    u   = P + I + D,     drive = clip(u, -1, 1)

Anti-windup is conditional integration (clamping): the integral does not grow while the output is
saturated and the error pushes further into the same limit, and it is kept within the drive range.
It was chosen over back-calculation because it needs no tracking time constant to tune across the
wide Ti range (0.01..10000 s), and it leaves the integral exactly where saturation found it.

Inputs that are not finite (and a CV outside 0..100 %) raise :class:`ControllerInputError` before any
state changes, so a bad sample can never poison the controller.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import IntEnum
from types import MappingProxyType
from typing import Mapping, NamedTuple

#: Ranges of the tuned settings; the autotune clamps its results to these.
SETTING_RANGES: Mapping[str, tuple[float, float]] = MappingProxyType({
    'kp': (0.01, 100.0),
    'ti_s': (0.01, 10000.0),
    'td_s': (0.0, 10.0),
    'tr_s': (0.0, 600.0),
})
#: Range of each travel limit, x1_mm and x2_mm.
TRAVEL_LIMITS_MM: tuple[float, float] = (-1000.0, 1000.0)
#: Smallest usable travel range |x2_mm - x1_mm|.
MIN_SPAN_MM = 0.1
#: Every numeric PidSettings field with its range: the tuned ones, the travel limits, the shaping.
FIELD_RANGES: Mapping[str, tuple[float, float]] = MappingProxyType({
    **SETTING_RANGES, 'x1_mm': TRAVEL_LIMITS_MM, 'x2_mm': TRAVEL_LIMITS_MM,
    'derivative_filter_n': (1.0, 100.0), 'integral_deadband': (0.0, 0.05),
})
ACTIONS: tuple[str, ...] = ('direct', 'reverse')
DRIVE_LIMIT = 1.0


class ControllerError(ValueError):
    """Base of the positioner_controller errors."""


class ControllerSettingsError(ControllerError):
    """Settings outside their ranges; the message names every offending value."""


class ControllerInputError(ControllerError):
    """A sample the controller refuses (not finite, CV out of range, non-positive dt)."""


class Mode(IntEnum):
    """Operating mode, numbered as positioner_msgs/PositionerStatus."""

    AUTO = 0
    MANUAL = 1
    OUT_OF_SERVICE = 2


@dataclass(frozen=True)
class PidSettings:
    """Controller settings: the four tuned by the autotune, the travel range, and the shaping.

    ``integral_deadband`` is a fraction of the travel range: while ``|e|`` is within it the integral
    holds, so stiction cannot make the stem hunt around the setpoint. ``derivative_filter_n`` sets
    the derivative filter ``tf = td_s / N``.
    """

    kp: float
    ti_s: float
    td_s: float
    tr_s: float
    x1_mm: float
    x2_mm: float
    action: str = 'direct'
    derivative_filter_n: float = 10.0
    integral_deadband: float = 0.0005

    def validate(self) -> PidSettings:
        """Return self, or raise ControllerSettingsError naming every value out of its range."""
        problems, bad = [], set()
        for name, (low, high) in FIELD_RANGES.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and low <= value <= high):  # NaN fails too
                problems.append(f'{name}={value!r} outside [{low}, {high}]')
                bad.add(name)
        if not bad & {'x1_mm', 'x2_mm'} and abs(self.span_mm) < MIN_SPAN_MM:
            problems.append(f'x1_mm={self.x1_mm!r} and x2_mm={self.x2_mm!r} span less than {MIN_SPAN_MM} mm')
        if self.action not in ACTIONS:
            problems.append(f'action={self.action!r} not one of {ACTIONS}')
        if problems:
            raise ControllerSettingsError('invalid controller settings: ' + '; '.join(problems))
        return self

    def replace(self, **changes: float | str) -> PidSettings:
        """Return a copy with ``changes`` applied (not validated: call validate())."""
        return dataclasses.replace(self, **changes)

    @property
    def span_mm(self) -> float:
        """Signed travel range x2 - x1."""
        return self.x2_mm - self.x1_mm

    def travel_fraction(self, travel_mm: float) -> float:
        """Travel on the x1 -> x2 scale (0 at x1, 1 at x2)."""
        return (travel_mm - self.x1_mm) / self.span_mm

    def cv_fraction(self, y: float) -> float:
        """Map the x1 -> x2 fraction to the CV scale and back (the map is its own inverse)."""
        return y if self.action == 'direct' else 1.0 - y


class ControlOutput(NamedTuple):
    """One control cycle's result, on the CV scale in percent (``error_pct = setpoint - travel``).

    ``drive`` is None in MANUAL and OUT_OF_SERVICE: the controller must not drive the actuator then.
    """

    drive: float | None
    setpoint_pct: float
    travel_pct: float
    error_pct: float
    saturated: bool


class PositionerController:
    """PID + ramp generator + mode handling for one positioner; time comes in as ``dt_s``."""

    def __init__(self, settings: PidSettings, mode: Mode = Mode.AUTO) -> None:
        self._settings = settings.validate()
        self._mode = Mode(mode)
        self._setpoint = 0.0        # ramp output, CV fraction
        self._integral = 0.0        # drive units
        self._velocity_mm_s = 0.0   # filtered d(travel)/dt
        self._travel_mm: float | None = None  # last measurement; None until the first one

    @property
    def settings(self) -> PidSettings:
        return self._settings

    @property
    def mode(self) -> Mode:
        return self._mode

    def set_settings(self, settings: PidSettings) -> None:
        """Validate and apply new settings without a bump in the drive.

        The setpoint keeps its physical position in mm (so a new travel range or action moves
        nothing by itself), and the integral absorbs the jump of P + D so that ``u`` is unchanged.
        """
        settings.validate()
        if self._travel_mm is None:
            self._settings = settings
            return
        old = self._settings
        setpoint_mm = old.x1_mm + old.span_mm * old.cv_fraction(self._setpoint)
        before = self._proportional_and_derivative(old, self._setpoint)
        self._settings = settings
        self._setpoint = settings.cv_fraction(settings.travel_fraction(setpoint_mm))
        after = self._proportional_and_derivative(settings, self._setpoint)
        self._integral = _clip(self._integral + before - after)

    def set_mode(self, mode: Mode, travel_mm: float | None = None) -> None:
        """Change mode; with ``travel_mm``, also restart from that measurement (see :meth:`reset`)."""
        if travel_mm is not None:
            self.reset(travel_mm)
        self._mode = Mode(mode)

    def reset(self, travel_mm: float) -> None:
        """Forget the history: setpoint at the measured travel, drive 0 (hold), no derivative."""
        _require_finite(travel_mm=travel_mm)
        self._travel_mm = float(travel_mm)
        self._setpoint = self._settings.cv_fraction(self._settings.travel_fraction(travel_mm))
        self._integral = 0.0
        self._velocity_mm_s = 0.0

    def update(self, dt_s: float, command_pct: float | None, travel_mm: float) -> ControlOutput:
        """Run one cycle of ``dt_s`` seconds with the CV ``command_pct`` and the measured travel.

        ``command_pct`` None (no command received yet) holds the setpoint. The first measurement
        initialises the setpoint to the measured travel, so a start in AUTO is bumpless. In MANUAL and
        OUT_OF_SERVICE the setpoint and integral track the measurement (output 0, hold), so the
        return to AUTO starts where the stem is and ramps from there.
        """
        _require_finite(dt_s=dt_s, travel_mm=travel_mm)
        if dt_s <= 0.0:
            raise ControllerInputError(f'dt_s={dt_s!r} must be positive')
        if command_pct is not None:
            check_command(command_pct)
        if self._travel_mm is None:
            self.reset(travel_mm)
        s = self._settings
        tf_s = s.td_s / s.derivative_filter_n
        self._velocity_mm_s = (tf_s * self._velocity_mm_s + (travel_mm - self._travel_mm)) / (tf_s + dt_s)
        self._travel_mm = float(travel_mm)
        y_cv = s.cv_fraction(s.travel_fraction(travel_mm))
        if self._mode is not Mode.AUTO:
            self._setpoint = y_cv
            self._integral = _clip(-self._proportional_and_derivative(s, self._setpoint))
            return ControlOutput(None, 100.0 * y_cv, 100.0 * y_cv, 0.0, False)
        if command_pct is not None:
            self._setpoint = _ramp(self._setpoint, command_pct / 100.0, dt_s, s.tr_s)
        error = s.cv_fraction(self._setpoint) - s.travel_fraction(travel_mm)
        u_held = self._proportional_and_derivative(s, self._setpoint) + self._integral
        winding_up = (u_held >= DRIVE_LIMIT and error > 0.0) or (u_held <= -DRIVE_LIMIT and error < 0.0)
        if abs(error) > s.integral_deadband and not winding_up:
            self._integral = _clip(self._integral + s.kp * dt_s / s.ti_s * error)
        u = self._proportional_and_derivative(s, self._setpoint) + self._integral
        return ControlOutput(_clip(u), 100.0 * self._setpoint, 100.0 * y_cv,
                             100.0 * (self._setpoint - y_cv), abs(u) > DRIVE_LIMIT)

    def _proportional_and_derivative(self, s: PidSettings, setpoint: float) -> float:
        """P + D at the last measurement: ``kp * (e - td * v)`` with e, v on the y scale."""
        assert self._travel_mm is not None
        error = s.cv_fraction(setpoint) - s.travel_fraction(self._travel_mm)
        return s.kp * (error - s.td_s * self._velocity_mm_s / s.span_mm)


def check_command(command_pct: float) -> float:
    """Return the CV if it is finite and within 0..100 %, else raise ControllerInputError."""
    _require_finite(command_pct=command_pct)
    if not 0.0 <= command_pct <= 100.0:
        raise ControllerInputError(f'command_pct={command_pct!r} outside [0, 100]')
    return command_pct


def _ramp(setpoint: float, target: float, dt_s: float, tr_s: float) -> float:
    """Move ``setpoint`` toward ``target`` by at most ``dt_s / tr_s`` (100 % per tr_s; 0 = step)."""
    if tr_s == 0.0:
        return target
    step = dt_s / tr_s
    return setpoint + min(max(target - setpoint, -step), step)


def _clip(u: float) -> float:
    return min(max(u, -DRIVE_LIMIT), DRIVE_LIMIT)


def _require_finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise ControllerInputError(f'{name}={value!r} is not finite')
