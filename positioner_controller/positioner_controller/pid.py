"""The positioner's inner loop (C2): a discrete PID with a setpoint ramp on normalised stem travel.

Everything inside runs on the travel fraction ``y = (travel_mm - x1_mm) / (x2_mm - x1_mm)``, 0 at
the position after full discharge, 1 after full charge. Drive +1 charges the chamber and moves the
stem from x1 toward x2, so a positive error on this scale asks for positive drive whatever the sign
of ``x2_mm - x1_mm``. The CV scale of the external controller is ``y`` (action ``direct``) or ``1 -
y`` (``reverse``); percent appears only in the arguments and results of
:meth:`PositionerController.update`.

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

Inputs that are not finite (and a CV outside 0..100 %) raise :class:`ControllerInputError` before
any state changes, so a bad sample can never poison the controller.

One set of equations (``_filter_velocity``, ``_ramp``, ``_control``) runs on Python floats in
:class:`PositionerController` (the node's 400 Hz loop) and on numpy arrays of shape (N,) in
:class:`PidBatch` (N candidate settings closed around a simulated batch in virtual time), as the
plant model does with its float and array operations.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from types import MappingProxyType
from typing import Any, Mapping, NamedTuple

import numpy as np

from positioner_controller.errors import ControllerInputError, ControllerSettingsError

#: Ranges of the tuned settings; the autotune clamps its results to these.
SETTING_RANGES: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        'kp': (0.01, 100.0),
        'ti_s': (0.01, 10000.0),
        'td_s': (0.0, 10.0),
        'tr_s': (0.0, 600.0),
    }
)
#: Range of each travel limit, x1_mm and x2_mm.
TRAVEL_LIMITS_MM: tuple[float, float] = (-1000.0, 1000.0)
#: Smallest usable travel range |x2_mm - x1_mm|.
MIN_SPAN_MM = 0.1
#: Every numeric PidSettings field with its range: the tuned ones, the travel limits, the shaping.
FIELD_RANGES: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        **SETTING_RANGES,
        'x1_mm': TRAVEL_LIMITS_MM,
        'x2_mm': TRAVEL_LIMITS_MM,
        'derivative_filter_n': (1.0, 100.0),
        'integral_deadband': (0.0, 0.05),
    }
)
#: The actions, numbered as positioner_msgs/PositionerStatus (DIRECT 0, REVERSE 1).
ACTIONS: tuple[str, ...] = ('direct', 'reverse')
DRIVE_LIMIT = 1.0
#: The drive that holds the stem where it is: both paths of the 3/3 I/P closed, no flow in or out.
HOLD_DRIVE = 0.0


class Mode(IntEnum):
    """Operating mode, numbered as positioner_msgs/PositionerStatus.

    Every mode has a drive, so that no flow demand of an earlier mode stays in force (the drive is
    a flow: the actuator keeps the last one it got): AUTO the PID's; MANUAL the hold drive, or the
    manual drive of the owner of the actuator (the signature test); OUT_OF_SERVICE the hold drive
    whatever is asked.
    """

    AUTO = 0
    MANUAL = 1
    OUT_OF_SERVICE = 2


@dataclass(frozen=True)
class PidSettings:
    """Controller settings: the four tuned by the autotune, the travel range, and the shaping.

    ``integral_deadband`` is a fraction of the travel range: while ``|e|`` is within it the
    integral holds, so stiction cannot make the stem hunt around the setpoint.
    ``derivative_filter_n`` sets the derivative filter ``tf = td_s / N``.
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
            problems.append(
                f'x1_mm={self.x1_mm!r} and x2_mm={self.x2_mm!r} span less than {MIN_SPAN_MM} mm'
            )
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

    def travel_cv(self, travel_mm: Any) -> Any:
        """Measured travel (a float or an array) on the CV scale, as a fraction: what the loop
        compares with the setpoint, and what an offline analysis of the stem travel must use."""
        return _travel_cv(_law_of(self), travel_mm)


class ControlOutput(NamedTuple):
    """One control cycle's result, on the CV scale in percent (``error_pct = setpoint - travel``).

    ``drive`` is the drive of the mode (see :class:`Mode`), to publish every cycle.
    """

    drive: float
    setpoint_pct: float
    travel_pct: float
    error_pct: float
    saturated: bool


class _Ops(NamedTuple):
    """The non-arithmetic operations of the control law, for floats or for arrays."""

    minimum: Callable[..., Any]
    maximum: Callable[..., Any]
    absolute: Callable[..., Any]
    where: Callable[..., Any]


def _where_float(condition: bool, if_true: Any, if_false: Any) -> Any:
    return if_true if condition else if_false


_FLOAT_OPS = _Ops(min, max, abs, _where_float)
_ARRAY_OPS = _Ops(np.minimum, np.maximum, np.abs, np.where)


class _Law(NamedTuple):
    """The settings as the equations use them, floats or arrays of shape (N,).

    The CV map is ``cv = cv_offset + cv_sign * y``: (0, 1) direct, (1, -1) reverse, its own
    inverse.
    """

    kp: Any
    ti_s: Any
    td_s: Any
    tr_s: Any
    tf_s: Any
    x1_mm: Any
    span_mm: Any
    cv_offset: Any
    cv_sign: Any
    integral_deadband: Any


def _law_of(settings: PidSettings) -> _Law:
    reverse = settings.action == 'reverse'
    return _Law(
        settings.kp,
        settings.ti_s,
        settings.td_s,
        settings.tr_s,
        settings.td_s / settings.derivative_filter_n,
        settings.x1_mm,
        settings.span_mm,
        1.0 if reverse else 0.0,
        -1.0 if reverse else 1.0,
        settings.integral_deadband,
    )


class _LoopState:
    """Ramp output (CV fraction), integral (drive units), filtered velocity, last travel."""

    __slots__ = ('setpoint', 'integral', 'velocity_mm_s', 'travel_mm')

    def __init__(self, setpoint: Any, integral: Any, velocity_mm_s: Any, travel_mm: Any) -> None:
        self.setpoint, self.integral = setpoint, integral
        self.velocity_mm_s, self.travel_mm = velocity_mm_s, travel_mm


def _cv_map(k: _Law, fraction: Any) -> Any:
    """The x1 -> x2 fraction on the CV scale, and back (the map is its own inverse)."""
    return k.cv_offset + k.cv_sign * fraction


def _travel_cv(k: _Law, travel_mm: Any) -> Any:
    """Measured travel on the CV scale (fraction)."""
    return _cv_map(k, (travel_mm - k.x1_mm) / k.span_mm)


def _filter_velocity(k: _Law, st: _LoopState, dt_s: float, travel_mm: Any) -> None:
    """Backward Euler of ``tf dv/dt + v = dx/dt``; then remember the measurement."""
    st.velocity_mm_s = (k.tf_s * st.velocity_mm_s + (travel_mm - st.travel_mm)) / (k.tf_s + dt_s)
    st.travel_mm = travel_mm


def _ramp(ops: _Ops, k: _Law, setpoint: Any, target: Any, dt_s: float) -> Any:
    """Move ``setpoint`` toward ``target`` by at most ``dt_s / tr_s`` (100 % per tr_s; 0 =
    step)."""
    step = dt_s / ops.maximum(k.tr_s, 1e-300)
    ramped = setpoint + ops.minimum(ops.maximum(target - setpoint, -step), step)
    return ops.where(k.tr_s == 0.0, target, ramped)


def _error(k: _Law, st: _LoopState, setpoint: Any) -> Any:
    """``e = r - y`` on the y scale (x1 -> x2), from the CV setpoint and the last measurement."""
    return _cv_map(k, setpoint) - (st.travel_mm - k.x1_mm) / k.span_mm


def _proportional_and_derivative(k: _Law, st: _LoopState, setpoint: Any) -> Any:
    """P + D at the last measurement: ``kp * (e - td * v)`` with e, v on the y scale."""
    return k.kp * (_error(k, st, setpoint) - k.td_s * st.velocity_mm_s / k.span_mm)


def _control(ops: _Ops, k: _Law, st: _LoopState, dt_s: float) -> Any:
    """One AUTO cycle after the ramp: update the integral, return the unclipped output ``u``.

    The integral holds inside the dead band and while the held output is saturated with the error
    pushing further into the limit (conditional integration); it stays within the drive range.
    """
    error = _error(k, st, st.setpoint)
    proportional_derivative = _proportional_and_derivative(k, st, st.setpoint)
    u_held = proportional_derivative + st.integral
    holding = (
        ((u_held >= DRIVE_LIMIT) & (error > 0.0))
        | ((u_held <= -DRIVE_LIMIT) & (error < 0.0))
        | (ops.absolute(error) <= k.integral_deadband)
    )
    integrated = _clip(ops, st.integral + k.kp * dt_s / k.ti_s * error)
    st.integral = ops.where(holding, st.integral, integrated)
    return proportional_derivative + st.integral


def _clip(ops: _Ops, u: Any) -> Any:
    return ops.minimum(ops.maximum(u, -DRIVE_LIMIT), DRIVE_LIMIT)


class PositionerController:
    """PID + ramp generator + mode handling for one positioner; time comes in as ``dt_s``."""

    def __init__(self, settings: PidSettings, mode: Mode = Mode.AUTO) -> None:
        self._settings = settings.validate()
        self._law = _law_of(settings)
        self._mode = Mode(mode)
        # travel_mm None until the first measurement
        self._state = _LoopState(setpoint=0.0, integral=0.0, velocity_mm_s=0.0, travel_mm=None)

    @property
    def settings(self) -> PidSettings:
        return self._settings

    @property
    def mode(self) -> Mode:
        return self._mode

    def set_settings(self, settings: PidSettings) -> None:
        """Validate and apply new settings without a bump in the drive.

        In AUTO the setpoint keeps its physical position in mm (so a new travel range or action
        moves nothing by itself), and the integral absorbs the jump of P + D so that ``u`` is
        unchanged. Out of AUTO the PID drives nothing: the setpoint stays at the stem and the
        integral at 0, as each cycle there keeps them, so that the return to AUTO starts from rest
        whenever it comes. (Absorbing the jump there would load the integral with the change of D
        on a moving stem, the end of an autotune, and with Ti of minutes the first AUTO cycles
        would inherit it.)
        """
        settings.validate()
        st, old, new = self._state, self._law, _law_of(settings)
        self._settings, self._law = settings, new
        if st.travel_mm is None:
            return
        if self._mode is not Mode.AUTO:
            st.setpoint, st.integral = _travel_cv(new, st.travel_mm), 0.0
            return
        setpoint_mm = old.x1_mm + old.span_mm * _cv_map(old, st.setpoint)
        before = _proportional_and_derivative(old, st, st.setpoint)
        st.setpoint = _travel_cv(new, setpoint_mm)
        after = _proportional_and_derivative(new, st, st.setpoint)
        st.integral = _clip(_FLOAT_OPS, st.integral + before - after)

    def set_mode(self, mode: Mode, travel_mm: float | None = None) -> None:
        """Change mode; with ``travel_mm``, also restart from that measurement (see
        :meth:`reset`)."""
        if travel_mm is not None:
            self.reset(travel_mm)
        self._mode = Mode(mode)

    def reset(self, travel_mm: float) -> None:
        """Forget the history: setpoint at the measured travel, drive 0 (hold), no derivative."""
        _require_finite(travel_mm=travel_mm)
        travel_mm = float(travel_mm)
        self._state = _LoopState(_travel_cv(self._law, travel_mm), 0.0, 0.0, travel_mm)

    def update(
        self,
        dt_s: float,
        command_pct: float | None,
        travel_mm: float,
        manual_drive: float | None = None,
    ) -> ControlOutput:
        """Run one cycle of ``dt_s`` seconds with the CV ``command_pct`` and the measured travel.

        ``command_pct`` None (no command received yet) holds the setpoint. The first measurement
        initialises the setpoint to the measured travel, so a start in AUTO is bumpless. In MANUAL
        and OUT_OF_SERVICE the setpoint tracks the measurement and the integral the held output
        (0), so the return to AUTO starts where the stem is and ramps from there; the drive is
        HOLD_DRIVE, or in MANUAL ``manual_drive`` when its owner gives one (None: hold).
        """
        _require_finite(dt_s=dt_s, travel_mm=travel_mm)
        if dt_s <= 0.0:
            raise ControllerInputError(f'dt_s={dt_s!r} must be positive')
        if command_pct is not None:
            check_command(command_pct)
        if manual_drive is not None:
            check_manual_drive(manual_drive)
        if self._state.travel_mm is None:
            self.reset(travel_mm)
        k, st = self._law, self._state
        _filter_velocity(k, st, dt_s, float(travel_mm))
        y_cv = _travel_cv(k, st.travel_mm)
        if self._mode is not Mode.AUTO:
            # Setpoint at the stem, so P is 0, and the integral at the held output, 0. Not at -D,
            # which
            # would make a return while the stem moves (the end of an autotune) drive-free for one
            # cycle only to leave -D in the integral for good: with Ti of minutes, a lasting
            # offset.
            st.setpoint, st.integral = y_cv, 0.0
            manual = self._mode is Mode.MANUAL and manual_drive is not None
            drive = manual_drive if manual else HOLD_DRIVE
            return ControlOutput(drive, 100.0 * y_cv, 100.0 * y_cv, 0.0, False)
        if command_pct is not None:
            st.setpoint = _ramp(_FLOAT_OPS, k, st.setpoint, command_pct / 100.0, dt_s)
        u = _control(_FLOAT_OPS, k, st, dt_s)
        return ControlOutput(
            _clip(_FLOAT_OPS, u),
            100.0 * st.setpoint,
            100.0 * y_cv,
            100.0 * (st.setpoint - y_cv),
            abs(u) > DRIVE_LIMIT,
        )


class PidBatch:
    """N positioner controllers in AUTO on arrays of shape (N,): candidate settings, side by side.

    The same control law as :class:`PositionerController`, for a closed loop around
    ``positioner_sim.model.ActuatorBatch`` in virtual time. Commands are CV fractions (0..1).
    """

    def __init__(self, settings: Sequence[PidSettings], travel_mm: np.ndarray) -> None:
        if not settings:
            raise ControllerSettingsError('PidBatch needs at least one PidSettings')
        laws = [_law_of(s.validate()) for s in settings]
        self.settings = tuple(settings)
        self._law = _Law._make(np.array(column, dtype=float) for column in zip(*laws))
        self.reset(travel_mm)

    def __len__(self) -> int:
        return len(self.settings)

    @property
    def setpoint(self) -> np.ndarray:
        """The ramp outputs, CV fractions."""
        return self._state.setpoint.copy()

    def travel_cv(self, travel_mm: np.ndarray) -> np.ndarray:
        """Travels on each controller's CV scale (fractions)."""
        return _travel_cv(self._law, travel_mm)

    def reset(self, travel_mm: np.ndarray) -> None:
        """Setpoints at the measured travels, drives 0 (hold), no derivative."""
        travel_mm = self._measurement(travel_mm)
        zero = np.zeros(len(self))
        self._state = _LoopState(_travel_cv(self._law, travel_mm), zero, zero.copy(), travel_mm)

    def update(
        self, dt_s: float, command: np.ndarray | float, travel_mm: np.ndarray
    ) -> np.ndarray:
        """One cycle toward the CV ``command`` (fractions) with the measured travels; the
        drives."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ControllerInputError(f'dt_s={dt_s!r} must be finite and positive')
        k, st = self._law, self._state
        _filter_velocity(k, st, dt_s, self._measurement(travel_mm))
        st.setpoint = _ramp(_ARRAY_OPS, k, st.setpoint, command, dt_s)
        return _clip(_ARRAY_OPS, _control(_ARRAY_OPS, k, st, dt_s))

    def _measurement(self, travel_mm: np.ndarray) -> np.ndarray:
        travel_mm = np.broadcast_to(np.asarray(travel_mm, dtype=float), (len(self),))
        if not np.isfinite(travel_mm).all():  # the cheap test each cycle, the names on a failure
            bad = np.flatnonzero(~np.isfinite(travel_mm))
            raise ControllerInputError(
                f'travel_mm of controllers {bad.tolist()} not finite: {travel_mm[bad].tolist()}'
            )
        return travel_mm


def check_command(command_pct: float) -> float:
    """Return the CV if it is finite and within 0..100 %, else raise ControllerInputError."""
    _require_finite(command_pct=command_pct)
    if not 0.0 <= command_pct <= 100.0:
        raise ControllerInputError(f'command_pct={command_pct!r} outside [0, 100]')
    return command_pct


def check_manual_drive(drive: float) -> float:
    """The manual drive if finite and within the drive range, else ControllerInputError."""
    _require_finite(manual_drive=drive)
    if not -DRIVE_LIMIT <= drive <= DRIVE_LIMIT:
        raise ControllerInputError(
            f'manual_drive={drive!r} outside [{-DRIVE_LIMIT:g}, {DRIVE_LIMIT:g}]'
        )
    return drive


def _require_finite(**values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise ControllerInputError(f'{name}={value!r} is not finite')
