"""The ``positioner_controller`` node: feeds the PID core from topics and parameters, on ROS time.

The sample paces the loop (``trigger: sample``, the default), as a positioner's MCU computes in its
sampling interrupt: each fresh ``actuator/state`` is one control cycle, its drive published at
once, with ``dt`` from the sensor's header stamps. The loop delay is then the computation and the
transport (a fraction of a millisecond), not the phase between two free-running 400 Hz clocks, and
the simulator, which applies a drive from its next integration step on, sees the drive of sample k
over step k + 1, exactly as the virtual-time loop of ``positioner_lab`` runs. A watchdog on the
node clock keeps the stale-input behaviour when samples stop (the hold drive, status and
diagnostics ERROR). ``trigger: timer`` runs the cycle on a ``rate_hz`` timer on the latest sample
instead, for a sensor that is not sampled at the control rate.

Every mode publishes its drive every cycle (:class:`~positioner_controller.pid.Mode`): the drive is
a flow the actuator keeps until the next one, and a drive that stops coming is the simulator's fail
action. A mode change publishes the new mode's hold drive at once (no flow demand of the old mode
outlives the control period), and the return to AUTO restarts from the stem, as after stale input.
In MANUAL the drive is the hold drive unless the owner of an experiment publishes a manual drive on
``positioner/manual_drive`` (the signature test): forwarded as it comes, so that it acts from the
actuator's next step as a drive of the controller's own would, and the hold drive again once none
came for STALE_PERIODS cycles. While the actuator's drive source is not the controller's (forced,
or its fail action) the loop is open: the core restarts from the stem each cycle, and once more on
the first sample back under the controller, so nothing winds up and the return is bumpless.

Every ``actuator/state`` is first checked against the node's clock (``stamp_tolerance_s``): a
peer may publish one with any stamp, and one stamped days ahead, taken as the newest sample, made
every real one after it look older. A sample time that goes back further than the stale window
(a simulator restarted on sim time) restarts the loop and the diagnostics' windows, said and
counted. Under ``use_sim_time`` the node follows its cell's clock (``<namespace>/clock``), never
another cell's. The set point (``positioner/command``) is polled once a cycle, the newest valid
one taken: a flood of commands costs the loop a bounded number of takes, never its samples.

Parameters are validated in the on-set callback with the core's own ``PidSettings.validate()`` (and
``DiagnosticThresholds.validate()``) and applied in the post-set callback, so parameter and
controller never disagree. A SetParameters call is handled in one executor callback, so all its
parameters reach the core before the next cycle. Started with ``write_protect: true``
(:mod:`positioner_runtime.write_protect`) the node refuses every write before these checks; the set
point stays operable.

Each cycle also feeds the valve diagnostics core (:mod:`positioner_controller.diagnostics`, the one
the fault campaign and ``positioner analyze`` run): its detectors are statuses on ``/diagnostics``
beside the loop's, published on the diagnostics period and at once when a level changes, and their
alarm bits are ``PositionerStatus.alarms``. A threshold parameter at 0 (the scaled ones' default)
takes the core's value, scaled from ``t_up_s`` and ``t_down_s`` once the autotune identified them;
a positive value is the user's and wins.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import fields, replace
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.time import Time
from std_msgs.msg import Float64

from positioner_controller.diagnostics import CellSample, Diagnostics, DiagnosticThresholds
from positioner_controller.errors import ControllerError, ControllerInputError
from positioner_controller.pid import (
    ACTIONS,
    FIELD_RANGES,
    HOLD_DRIVE,
    TRAVEL_LIMITS_MM,
    ControlOutput,
    Mode,
    PidSettings,
    PositionerController,
    check_command,
    check_manual_drive,
)
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.cdr import StateFields, decode_state, encode_float64
from positioner_runtime.errors import StreamError
from positioner_runtime.handover import CellHandover, handover_kwargs
from positioner_runtime.names import (
    CLOCK_TOPIC,
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    MANUAL_DRIVE_TOPIC,
    STATE_TOPIC,
    STATUS_TOPIC,
)
from positioner_runtime.node_main import follow_cell_clock, run_node
from positioner_runtime.polled import PolledSubscription
from positioner_runtime.rate_limit import RateLimitedLog
from positioner_runtime.streams import STREAM_QOS
from positioner_runtime.timestamps import (
    STAMP_TOLERANCE_RANGE_S,
    STAMP_TOLERANCE_S,
    Stamp,
    plausible_stamp,
    stamp_ns,
    stamp_offset_s,
    stamp_s,
)
from positioner_runtime.write_protect import declare_write_protect

#: Reliable keep-last publishers: compatible with reliable and best-effort subscribers alike.
OUTPUT_QOS = QoSProfile(depth=10)
#: The set point's: reliable, so that a single change is never lost; the reader keeps the newest
#: ten, and each cycle takes at most those (the newest valid one wins), so a flood costs the loop
#: ten takes a cycle, whatever its rate.
COMMAND_QOS = QoSProfile(depth=10)
#: Control periods without actuator/state after which the input is stale.
STALE_PERIODS = 20
#: Watchdog ticks per stale window: the input is stale 1 to 1 + 1/WATCHDOG_TICKS windows after the
#: last sample.
WATCHDOG_TICKS = 2
#: What starts a control cycle: each fresh actuator/state, or a rate_hz timer on the latest one.
TRIGGERS = ('sample', 'timer')
DIAGNOSTICS_PERIOD_S = 1.0
WARN_THROTTLE_S = 5.0
MODES = {mode.name.lower(): mode for mode in Mode}
#: The PidSettings fields that are node parameters, with their descriptions.
SETTING_PARAMETERS = {
    'kp': 'proportional gain on travel fractions (drive per fraction of x1..x2)',
    'ti_s': 'integral time, s',
    'td_s': 'derivative time, s (derivative on the filtered measurement)',
    'tr_s': 'ramp time: a 100 % CV step moves the setpoint 100 % in tr_s; 0 = no ramp',
    'x1_mm': 'travel after full discharge, mm',
    'x2_mm': 'travel after full charge, mm (x2 < x1 is legal)',
    'action': "'direct': CV 0..100 % is x1..x2; 'reverse': x2..x1",
    'derivative_filter_n': 'derivative filter time constant is td_s / N',
    'integral_deadband': 'integral holds while |error| is within this fraction of x1..x2',
}
DEFAULT_SETTINGS = PidSettings(kp=9.6, ti_s=61.0, td_s=0.07, tr_s=15.2, x1_mm=0.0, x2_mm=20.0)
#: The identified time constants the diagnostics' times scale with (the autotune sets them); 0 =
#: not identified.
TIME_CONSTANT_PARAMETERS = ('t_up_s', 't_down_s')
TIME_CONSTANT_RANGE_S = (0.0, 1000.0)
#: Parameter prefix of the diagnostics thresholds (``diagnostics.<DiagnosticThresholds field>``).
DIAGNOSTICS_PREFIX = 'diagnostics.'
SUPPLY_NOMINAL_PARAMETER = DIAGNOSTICS_PREFIX + 'supply_nominal_kpa'
STAMP_TOLERANCE_PARAMETER = 'stamp_tolerance_s'
#: The thresholds ``for_time_constants`` scales, read off the core itself (those a long time
#: constant moves):
#: their parameters default to 0, "scaled"; the others default to the core's value.
SCALED_THRESHOLDS = frozenset(
    f.name
    for f in fields(DiagnosticThresholds)
    if getattr(DiagnosticThresholds.for_time_constants(1e3, 1e3), f.name)
    != getattr(DiagnosticThresholds(), f.name)
)
#: Descriptor ranges of the thresholds by unit suffix (the on-set check is the core's validate()).
THRESHOLD_RANGES = {
    '_s': (0.0, 3600.0),
    '_pct': (0.0, 100.0),
    '_fraction': (0.0, 1.0),
    '_drive': (0.0, 1.0),
}


def _float_descriptor(
    description: str, limits: tuple[float, float], read_only: bool = False
) -> ParameterDescriptor:
    low, high = limits
    return ParameterDescriptor(
        description=description,
        read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=low, to_value=high)],
    )


class PositionerControllerNode(Node):
    """Owns a :class:`PositionerController` and runs it at ``rate_hz`` on the node's clock."""

    def __init__(
        self,
        node_name: str = CONTROLLER_NODE,
        *,
        cell_handover: CellHandover | None = None,
        **node_options: Any,
    ) -> None:
        """``cell_handover``: in a host of whole cells, where this cell's simulator hands over
        its states (:mod:`positioner_runtime.handover`), instead of this node's subscription, and
        where this node hands it each drive it publishes."""
        super().__init__(node_name, **node_options)
        # What a peer can make this node say at will (states, commands, manual drives it sends):
        # a line per WARN_THROTTLE_S and site, the rest counted. Not rclpy's throttle, which
        # looks up the caller's source file before it throttles: about 0.6 ms a refused message.
        warn = self.get_logger().warning
        (
            self._warn_travel,
            self._warn_stamp,
            self._warn_order,
            self._warn_bytes,
            self._warn_clock_reset,
            self._warn_command,
            self._warn_manual,
            self._warn_manual_mode,
        ) = (RateLimitedLog(warn, WARN_THROTTLE_S) for _ in range(8))
        for name, description in SETTING_PARAMETERS.items():
            default = getattr(DEFAULT_SETTINGS, name)
            descriptor = (
                ParameterDescriptor(
                    description=description, additional_constraints=' | '.join(ACTIONS)
                )
                if name == 'action'
                else _float_descriptor(description, FIELD_RANGES[name])
            )
            self.declare_parameter(name, default, descriptor)
        self.declare_parameter(
            'mode',
            'auto',
            ParameterDescriptor(
                description='auto: the PID drives; manual: holds the stem unless an experiment '
                'moves it; out_of_service: holds the stem, refuses experiments',
                additional_constraints=' | '.join(MODES),
            ),
        )
        rate_hz = self.declare_parameter(
            'rate_hz',
            400.0,
            _float_descriptor(
                'control rate: the actuator/state rate (trigger sample) or the timer rate on the '
                'node clock '
                '(trigger timer); sets the stale-input window of 20 periods',
                (1.0, 2000.0),
                read_only=True,
            ),
        ).value
        self._trigger = self.declare_parameter(
            'trigger',
            'sample',
            ParameterDescriptor(
                description='sample: a control cycle on each fresh actuator/state; timer: on a '
                'rate_hz timer',
                additional_constraints=' | '.join(TRIGGERS),
                read_only=True,
            ),
        ).value
        if self._trigger not in TRIGGERS:
            raise ControllerError(f'trigger={self._trigger!r} not one of {TRIGGERS}')
        status_rate_hz = self.declare_parameter(
            'status_rate_hz',
            25.0,
            _float_descriptor(
                'positioner/status rate (every control cycle when 0 or >= rate_hz); the 400 Hz '
                'detail is '
                'actuator/state',
                (0.0, 2000.0),
                read_only=True,
            ),
        ).value

        self._stamp_tolerance_s = self.declare_parameter(
            STAMP_TOLERANCE_PARAMETER,
            STAMP_TOLERANCE_S,
            _float_descriptor(
                'an actuator/state stamped further than this from this node\'s clock (ahead or '
                'behind) is refused and counted: a forged stamp, or clocks not synchronised, s',
                STAMP_TOLERANCE_RANGE_S,
            ),
        ).value
        for name in TIME_CONSTANT_PARAMETERS:
            self.declare_parameter(
                name,
                0.0,
                _float_descriptor(
                    f'identified time constant {name} (Algorithm 1), that the diagnostics '
                    'times scale with (set by the autotune); 0 = not identified: the core\'s '
                    'unscaled defaults',
                    TIME_CONSTANT_RANGE_S,
                ),
            )
        self.declare_parameter(
            SUPPLY_NOMINAL_PARAMETER,
            0.0,
            _float_descriptor(
                'nominal supply, kPa gauge, of the supply_pressure detector; 0 = the first '
                'supply reading '
                '(a positioner checks its supply when it starts)',
                (0.0, 10000.0),
            ),
        )
        for field in fields(DiagnosticThresholds):
            self.declare_parameter(
                DIAGNOSTICS_PREFIX + field.name, *_threshold_default(field.name)
            )

        settings, mode = self._candidate([])
        self._core = PositionerController(settings, mode)
        self._supply_kpa = self._chamber_kpa = math.nan
        self._first_supply_kpa: float | None = (
            None  # the nominal when diagnostics.supply_nominal_kpa is 0
        )
        self._period_s = 1.0 / rate_hz
        self._diagnostics = self._new_diagnostics(self._candidate_thresholds([]))
        self._status_every = (
            1 if status_rate_hz == 0.0 else max(1, round(rate_hz / status_rate_hz))
        )
        self._command_pct: float | None = None
        self._manual_drive: float | None = None  # the owner's, in MANUAL, and the cycle it came at
        self._manual_cycle = 0
        self._forced = False  # the last sample's drive source was not the controller's
        self._travel_mm: float | None = None
        self._stamp_ns: int | None = None  # header stamp of the last sample used
        self._stale = True  # until the first actuator/state
        self._samples = 0  # fresh samples so far; the watchdog compares it between its ticks
        self._watched_samples = 0
        self._quiet_ticks = WATCHDOG_TICKS + 1
        self._restart = True  # the core restarts from the next fresh measurement
        self._last_timer_cycle: Time | None = None
        self._last_cycle_wall_s: float | None = None
        self._output: ControlOutput | None = None
        self._cycle = 0
        self._status_due = True  # a status on the next cycle, whatever the rate: a change to show
        self._window = _Window()
        self._implausible_stamps = self._clock_resets = 0  # since the start

        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.add_post_set_parameters_callback(self._apply_stamp_tolerance)
        follow_cell_clock(self)
        self._clock_handle = self.get_clock().handle
        self._protection = declare_write_protect(self)  # last: its check runs first
        self._drive_pub = self.create_publisher(Float64, DRIVE_TOPIC, STREAM_QOS)
        self._last_drive = HOLD_DRIVE  # the drive last published (on_stop's status)
        self._status_pub = self.create_publisher(PositionerStatus, STATUS_TOPIC, OUTPUT_QOS)
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, DIAGNOSTICS_TOPIC, OUTPUT_QOS
        )
        self._handover = cell_handover
        self._handover_key = self.get_namespace()
        if cell_handover is None:
            self._state_input = None
            self.create_subscription(
                ActuatorState, STATE_TOPIC, self._on_state_serialized, STREAM_QOS, raw=True
            )
        else:  # on the graph as ever, never taken: the states come from the handover
            self._state_input = PolledSubscription(self, ActuatorState, STATE_TOPIC, STREAM_QOS)
            cell_handover.connect(self._handover_key, self._on_state_serialized, self._wake)
        self._command_input = PolledSubscription(self, Float64, COMMAND_TOPIC, COMMAND_QOS)
        self.create_subscription(Float64, MANUAL_DRIVE_TOPIC, self._on_manual_drive, STREAM_QOS)
        if self._trigger == 'timer':
            self.create_timer(self._period_s, self._on_timer)
        self.create_timer(STALE_PERIODS * self._period_s / WATCHDOG_TICKS, self._on_watchdog)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        s = settings
        clock = self.get_clock().ros_time_is_active and self.resolve_topic_name(CLOCK_TOPIC)
        self.get_logger().info(
            f'controlling at {rate_hz:g} Hz on each {self._trigger}, on {clock or "system time"}, '
            f'mode {mode.name.lower()}: kp {s.kp:g}, ti_s {s.ti_s:g}, td_s {s.td_s:g}, tr_s '
            f'{s.tr_s:g}, '
            f'travel {s.x1_mm:g}..{s.x2_mm:g} mm ({s.action}); status at '
            f'{rate_hz / self._status_every:g} Hz'
        )

    def _wake(self, drain: Callable[[], None]) -> bool:
        """Have this node's executor run ``drain`` in its thread (the events executor takes a
        task from any thread; it has no guard conditions); False before the node is spun."""
        executor = self.executor
        if executor is None:
            return False
        executor.create_task(drain)
        return True

    def destroy_node(self) -> None:
        self._command_input.destroy()
        if self._handover is not None:
            self._handover.disconnect(self.get_namespace())
            self._state_input.destroy()
        super().destroy_node()

    @property
    def controller(self) -> PositionerController:
        return self._core

    @property
    def diagnostics(self) -> Diagnostics:
        return self._diagnostics

    def _candidate(self, changed: Sequence[Parameter]) -> tuple[PidSettings, Mode]:
        """Settings and mode from the current parameters with ``changed`` applied; validated."""
        values = {name: self.get_parameter(name).value for name in (*SETTING_PARAMETERS, 'mode')}
        values.update((p.name, p.value) for p in changed if p.name in values)
        mode_name = values.pop('mode')
        if mode_name not in MODES:
            raise ControllerError(f'mode={mode_name!r} not one of {tuple(MODES)}')
        return PidSettings(**values).validate(), MODES[mode_name]

    def _candidate_thresholds(
        self, changed: Sequence[Parameter]
    ) -> tuple[DiagnosticThresholds, float]:
        """Diagnostics thresholds and nominal supply (0: the first reading) from the current
        parameters with ``changed`` applied; validated (DiagnosticsError, a ControllerError, names
        the bad value)."""
        names = [DIAGNOSTICS_PREFIX + f.name for f in fields(DiagnosticThresholds)]
        values = {
            name: self.get_parameter(name).value
            for name in (*names, *TIME_CONSTANT_PARAMETERS, SUPPLY_NOMINAL_PARAMETER)
        }
        values.update((p.name, p.value) for p in changed if p.name in values)
        return thresholds_of(values), values[SUPPLY_NOMINAL_PARAMETER]

    def _new_diagnostics(self, candidate: tuple[DiagnosticThresholds, float]) -> Diagnostics:
        """A fresh core: timers and counters restart, so that no alarm mixes two sets of
        thresholds."""
        thresholds, nominal_kpa = candidate
        self._diagnostics_nominal_kpa = nominal_kpa
        return Diagnostics(
            thresholds,
            nominal_supply_kpa=nominal_kpa or self._first_supply_kpa,
            reorder_window_s=STALE_PERIODS * self._period_s,
        )

    def _check_parameters(self, changed: list[Parameter]) -> SetParametersResult:
        try:
            self._candidate(changed)
            self._candidate_thresholds(changed)
        except ControllerError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, changed: list[Parameter]) -> None:
        settings, mode = self._candidate([])  # the parameters now hold the checked values
        if settings != self._core.settings:
            self._core.set_settings(settings)
            self._status_due = True
        if mode is not self._core.mode:
            self._core.set_mode(mode)
            self._manual_drive, self._status_due = None, True
            if mode is Mode.AUTO:
                self._restart = True  # from the stem, as after stale input
            else:
                self._publish_drive(HOLD_DRIVE)  # the old mode's flow demand ends now
        thresholds, nominal_kpa = self._candidate_thresholds([])
        if (
            thresholds != self._diagnostics.thresholds
            or nominal_kpa != self._diagnostics_nominal_kpa
        ):
            self._diagnostics = self._new_diagnostics((thresholds, nominal_kpa))
            self._status_due = True

    def _apply_stamp_tolerance(self, changed: list[Parameter]) -> None:
        for parameter in changed:
            if parameter.name == STAMP_TOLERANCE_PARAMETER:
                self._stamp_tolerance_s = parameter.value

    def _on_state(self, state: StateFields) -> None:
        """One ``actuator/state``; ``state`` is also the stamp (its ``sec``, ``nanosec``) that
        orders it, times the cycle and stamps the status."""
        # Beyond the range x1_mm, x2_mm may take no valve travels: a sensor fault, which must not
        # reach the derivative (one 1e308 sample would leave it infinite) or the setpoint.
        low_mm, high_mm = TRAVEL_LIMITS_MM
        if not low_mm <= state.travel_mm <= high_mm:  # NaN fails too
            self._window.rejected_states += 1
            self._warn_travel(
                f'actuator/state travel_mm={state.travel_mm} ignored: not within '
                f'[{low_mm:g}, {high_mm:g}] mm'
            )
            return
        # Before the stamp orders anything: one stamped days ahead would otherwise be the newest
        # sample, and every real one after it a clock reset.
        offset_s = stamp_offset_s(state, self._now_ns())
        if not plausible_stamp(offset_s, self._stamp_tolerance_s):
            self._window.implausible_stamps += 1
            self._implausible_stamps += 1
            side = 'ahead of' if offset_s > 0 else 'behind'
            self._warn_stamp(
                f'actuator/state refused: stamped {abs(offset_s):.6g} s {side} this node\'s '
                f'clock (beyond {STAMP_TOLERANCE_PARAMETER} {self._stamp_tolerance_s:g} s): a '
                'forged stamp, or clocks not synchronised'
            )
            return
        sample_ns = stamp_ns(state)
        dt_s = math.nan if self._stamp_ns is None else (sample_ns - self._stamp_ns) * 1e-9
        if (
            -STALE_PERIODS * self._period_s <= dt_s <= 0.0
        ):  # a repeated or reordered sample: not fresh
            self._window.rejected_states += 1
            self._warn_order(
                f'actuator/state stamped {sample_ns} ns ignored: not later than the last '
                f'sample ({self._stamp_ns} ns)'
            )
            return
        self._stamp_ns = (
            sample_ns  # (further back than the stale window: the sensor's clock was reset)
        )
        self._travel_mm = state.travel_mm
        self._supply_kpa, self._chamber_kpa = state.supply_pressure_kpa, state.chamber_pressure_kpa
        if (
            self._first_supply_kpa is None
            and math.isfinite(self._supply_kpa)
            and self._supply_kpa > 0
        ):
            self._first_supply_kpa = self._supply_kpa  # kept for the cores of later thresholds too
            if self._diagnostics.nominal_supply_kpa is None:
                self._diagnostics.nominal_supply_kpa = self._supply_kpa
        self._samples += 1
        if self._stale:
            self._stale, self._restart = False, True
        forced = state.drive_source != ActuatorState.CONTROLLER
        if forced or self._forced:  # open loop (forced, fail action), or the first sample back
            self._restart = True
        self._forced = forced
        if self._trigger == 'sample':
            self._cycle_once(dt_s, state)

    def _take_commands(self) -> None:
        """The newest valid ``positioner/command`` since the last cycle becomes the command.

        Commands are polled, never called back: a flood of them (any peer may publish the set
        point) then costs the loop at most COMMAND_QOS.depth takes a cycle, where a callback each
        took the executor from the samples, 20 kHz of them for most of its time. Each one taken is
        checked; a refused one is counted and keeps the command before it.
        """
        for _ in range(COMMAND_QOS.depth):
            msg = self._command_input.take()
            if msg is None:
                return
            try:
                command_pct = check_command(msg.data)
            except ControllerInputError as err:
                self._window.rejected_commands += 1
                kept = (
                    'no command received yet'
                    if self._command_pct is None
                    else f'keeping {self._command_pct} %'
                )
                self._warn_command(f'positioner/command rejected: {err}; {kept}')
                continue
            if command_pct != self._command_pct:
                self._command_pct, self._status_due = command_pct, True

    def _on_manual_drive(self, msg: Float64) -> None:
        """The owner's manual drive: kept for the cycles, and forwarded at once in MANUAL."""
        try:
            drive = check_manual_drive(msg.data)
        except ControllerInputError as err:
            self._window.rejected_manual_drives += 1
            self._warn_manual(f'{MANUAL_DRIVE_TOPIC} rejected: {err}')
            return
        if self._core.mode is not Mode.MANUAL:
            self._window.rejected_manual_drives += 1
            mode = self._core.mode.name.lower()
            self._warn_manual_mode(f'{MANUAL_DRIVE_TOPIC} ignored: mode {mode}')
            return
        self._manual_drive, self._manual_cycle = drive, self._cycle
        if not self._stale:
            self._publish_drive(drive)

    def _on_timer(self) -> None:
        now = self.get_clock().now()
        dt_s = (
            math.nan
            if self._last_timer_cycle is None
            else (now - self._last_timer_cycle).nanoseconds * 1e-9
        )
        self._last_timer_cycle = now
        if not self._stale:
            self._cycle_once(dt_s, now.to_msg())

    def _on_watchdog(self) -> None:
        """Stale input once a whole stale window passed without a fresh sample: hold, ERROR."""
        fresh, self._watched_samples = self._samples != self._watched_samples, self._samples
        self._quiet_ticks = 0 if fresh else self._quiet_ticks + 1
        if self._quiet_ticks < WATCHDOG_TICKS:
            return
        self._take_commands()  # a stale loop still shows the newest command
        self._stale = self._restart = True
        self._publish_drive(HOLD_DRIVE)
        self._publish_status(self.get_clock().now().to_msg(), HOLD_DRIVE)

    def _cycle_once(self, dt_s: float, stamp: Stamp) -> None:
        """One control cycle on the latest sample: ``dt_s`` since the last one (nan: none
        before)."""
        started = time.perf_counter()
        window = self._window
        if self._last_cycle_wall_s is not None:
            window.periods_s.append(started - self._last_cycle_wall_s)
        self._last_cycle_wall_s = started
        self._take_commands()
        if (
            not 0.0 < dt_s <= STALE_PERIODS * self._period_s
        ):  # first sample, clock reset or long pause
            if not math.isnan(dt_s):
                window.time_jumps += 1
            dt_s, self._restart = self._period_s, True
        else:
            window.missed_cycles += max(0, round(dt_s / self._period_s) - 1)
        travel_mm = self._travel_mm
        if self._restart:
            self._core.reset(travel_mm)
            self._restart = False
        fresh = (
            self._manual_drive is not None and self._cycle - self._manual_cycle <= STALE_PERIODS
        )
        output = self._output = self._core.update(
            dt_s, self._command_pct, travel_mm, self._manual_drive if fresh else None
        )
        drive = output.drive
        self._publish_drive(drive)
        window.add_output(output)
        resets = self._diagnostics.clock_resets
        changed = self._diagnostics.update(
            CellSample(
                stamp_s(stamp),
                travel_mm,
                output.travel_pct,
                output.setpoint_pct,
                drive,
                output.saturated,
                self._core.mode is Mode.AUTO,
                self._supply_kpa,
                self._chamber_kpa,
            )
        )
        if self._diagnostics.clock_resets != resets:
            self._on_clock_reset(self._diagnostics.last_clock_jump_s)
        if changed:
            self._status_due = True
            self._publish_diagnostic_statuses(self._detector_statuses())
        if self._status_due or self._cycle % self._status_every == 0:
            self._status_due = False
            self._publish_status(stamp, drive)
        self._cycle += 1
        window.busy_s.append(time.perf_counter() - started)

    def _on_clock_reset(self, jump_s: float) -> None:
        """The sample time went back (a simulator restarted on sim time): the diagnostics core
        restarted its windows; counted and said, never a reason to drop the samples after it."""
        self._window.clock_resets += 1
        self._clock_resets += 1
        self._warn_clock_reset(
            f'actuator/state went back {jump_s:.6g} s (a restarted simulator?): the loop and the '
            'valve diagnostics restart their windows from it'
        )

    def _now_ns(self) -> int:
        """This node's clock (system or sim time) in ns: what ``get_clock().now().nanoseconds``
        gives, without building the two rclpy ``Time`` objects of that call (a few us each cycle
        it checks a stamp)."""
        clock = self._clock_handle
        with clock:
            return clock.get_now().nanoseconds

    def _publish_drive(self, drive: float) -> None:
        data = encode_float64(drive)  # CDR bytes: rclpy converts no message
        self._drive_pub.publish(data)
        if self._handover is not None:  # the hosted simulator's, in-process
            self._handover.put_drive(self._handover_key, data)
        self._last_drive = drive

    def on_stop(self, timeout_s: float) -> None:
        """On SIGINT/SIGTERM (``run_nodes``), after the hooks of the nodes built after this one:
        in a one-process cell the autotune's restores this controller's mode first. One last
        status, so that what its subscribers last see is the mode the cell is left in: the next
        cycle's status may never come, the process ending first. rmw_fastrtps publishes
        synchronously: the sample has left when ``publish`` returns (a last message published
        just before ``os._exit`` arrived 10 times of 10). Waiting for the subscribers'
        acknowledgements would wait for Fast DDS's next heartbeat instead (none came within 2 s),
        holding every stop of a controller with a subscriber for the whole of that wait."""
        self._publish_status(self.get_clock().now().to_msg(), self._last_drive)

    def _on_state_serialized(self, data: bytes) -> None:
        """An actuator/state as the middleware's bytes, read without rclpy's message conversion
        (:mod:`positioner_runtime.cdr`); bytes that are no ActuatorState are refused and
        counted."""
        try:
            state = decode_state(data)
        except StreamError as err:
            self._window.rejected_states += 1
            self._warn_bytes(f'actuator/state refused: {err}')
            return
        self._on_state(state)

    def _publish_status(self, stamp: Stamp, drive: float) -> None:
        """The controller's view at ``stamp`` (the sample's, or the watchdog's now when stale)."""
        s, out = self._core.settings, self._output
        msg = PositionerStatus(
            mode=int(self._core.mode),
            command_pct=math.nan if self._command_pct is None else self._command_pct,
            setpoint_pct=math.nan if out is None else out.setpoint_pct,
            travel_pct=math.nan if out is None else out.travel_pct,
            error_pct=math.nan if out is None else out.error_pct,
            drive=drive,
            kp=s.kp,
            ti_s=s.ti_s,
            td_s=s.td_s,
            tr_s=s.tr_s,
            stale_input=self._stale,
            x1_mm=s.x1_mm,
            x2_mm=s.x2_mm,
            action=ACTIONS.index(s.action),
            alarms=self._diagnostics.alarm_bits,
        )
        msg.header.stamp = TimeMsg(sec=stamp.sec, nanosec=stamp.nanosec)
        msg.header.frame_id = ActuatorState.FRAME_ID
        self._status_pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        stale = self._stale
        window, self._window = self._window, _Window()
        if stale:
            level = DiagnosticStatus.ERROR
            message = f'stale input: no actuator/state for over {STALE_PERIODS} periods'
        elif (
            window.missed_cycles
            or window.time_jumps
            or window.implausible_stamps
            or window.clock_resets
        ):
            level = DiagnosticStatus.WARN
            message = f'{window.missed_cycles} missed cycles, {window.time_jumps} time jumps'
            if window.implausible_stamps:
                message += (
                    f', {window.implausible_stamps} actuator/state refused for their stamps '
                    f'(beyond {STAMP_TOLERANCE_PARAMETER} of this node\'s clock)'
                )
            if window.clock_resets:
                message += f', {window.clock_resets} sensor clock resets (sample time went back)'
        else:
            level, message = DiagnosticStatus.OK, 'running'
        name = self.get_fully_qualified_name()
        values = {
            'mode': self._core.mode.name.lower(),
            'stale_input': str(stale),
            'trigger': self._trigger,
            'rate_hz': f'{1.0 / self._period_s:g}',
            **window.figures(),
            'implausible_stamps_total': str(self._implausible_stamps),
            'clock_resets_total': str(self._clock_resets),
        }
        loop = DiagnosticStatus(
            level=level,
            name=f'{name}: control loop',
            message=message,
            hardware_id=name,
            values=[KeyValue(key=key, value=value) for key, value in values.items()],
        )
        self._publish_diagnostic_statuses([loop, *self._detector_statuses()])

    def _detector_statuses(self) -> list[DiagnosticStatus]:
        """One status per valve detector (named ``<node>: <detector>``), then the valve
        counters."""
        name, diagnostics = self.get_fully_qualified_name(), self._diagnostics
        statuses = [
            DiagnosticStatus(
                level=bytes([s.level]),
                name=f'{name}: {s.name}',
                message=s.message,
                hardware_id=name,
                values=[KeyValue(key=k, value=v) for k, v in s.values],
            )
            for s in diagnostics.statuses()
        ]
        strokes = diagnostics.total_travel_pct / 100.0
        counters = {
            'total_travel_strokes': f'{strokes:.3f}',
            'total_travel_pct': f'{diagnostics.total_travel_pct:.1f}',
            'reversals': str(diagnostics.reversals),
            'alarms': str(diagnostics.alarm_bits),
        }
        statuses.append(
            DiagnosticStatus(
                level=DiagnosticStatus.OK,
                name=f'{name}: valve counters',
                hardware_id=name,
                message=f'{strokes:.2f} strokes of total travel, '
                f'{diagnostics.reversals} reversals',
                values=[KeyValue(key=key, value=value) for key, value in counters.items()],
            )
        )
        return statuses

    def _publish_diagnostic_statuses(self, statuses: list[DiagnosticStatus]) -> None:
        msg = DiagnosticArray(status=statuses)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(msg)


def _threshold_default(name: str) -> tuple[float | int, ParameterDescriptor]:
    """The parameter default and descriptor of threshold ``name``: 0 (scaled) or the core's
    default."""
    default = getattr(DiagnosticThresholds(), name)
    if isinstance(default, int):
        return default, ParameterDescriptor(
            description=f'diagnostics threshold {name}',
            integer_range=[IntegerRange(from_value=1, to_value=1000)],
        )
    limits = next(limits for suffix, limits in THRESHOLD_RANGES.items() if name.endswith(suffix))
    if name in SCALED_THRESHOLDS:
        return 0.0, _float_descriptor(
            f'diagnostics threshold {name}; 0 = the core\'s default, scaled from '
            't_up_s and t_down_s when they are identified',
            limits,
        )
    return default, _float_descriptor(f'diagnostics threshold {name}', limits)


def thresholds_of(values: dict[str, Any]) -> DiagnosticThresholds:
    """The thresholds the parameter ``values`` (``diagnostics.<field>``, ``t_up_s``, ``t_down_s``)
    make: a scaled threshold at 0 takes the core's value (scaled when both time constants are
    identified), every other value is explicit and wins. Raises DiagnosticsError naming a bad
    value."""
    explicit = {}
    for field in fields(DiagnosticThresholds):
        value = values[DIAGNOSTICS_PREFIX + field.name]
        if not (field.name in SCALED_THRESHOLDS and value == 0.0):
            explicit[field.name] = value
    t_up_s, t_down_s = (values[name] for name in TIME_CONSTANT_PARAMETERS)
    if t_up_s > 0.0 and t_down_s > 0.0:
        return DiagnosticThresholds.for_time_constants(t_up_s, t_down_s, **explicit)
    return replace(DiagnosticThresholds(), **explicit).validate()


class _Window:
    """Loop figures gathered between two diagnostics messages: wall-clock periods between cycles,
    cycles missed (gaps in the sensor stamps, or timer overruns), time spent in each cycle."""

    def __init__(self) -> None:
        self.periods_s: list[float] = []
        self.busy_s: list[float] = []
        self.missed_cycles = self.time_jumps = self.rejected_states = self.rejected_commands = 0
        self.rejected_manual_drives = self.implausible_stamps = self.clock_resets = 0
        self.saturated = self.outputs = 0
        self.max_abs_error_pct = 0.0
        self.last_error_pct = math.nan

    def add_output(self, out: ControlOutput) -> None:
        self.outputs += 1
        self.saturated += out.saturated
        self.last_error_pct = out.error_pct
        self.max_abs_error_pct = max(self.max_abs_error_pct, abs(out.error_pct))

    def figures(self) -> dict[str, str]:
        periods_ms = 1e3 * np.array(self.periods_s or [math.nan])
        busy_us = 1e6 * np.array(self.busy_s or [math.nan])
        return {
            'cycles': str(len(self.periods_s)),
            'missed_cycles': str(self.missed_cycles),
            'time_jumps': str(self.time_jumps),
            'period_mean_ms': f'{periods_ms.mean():.4f}',
            'period_min_ms': f'{periods_ms.min():.4f}',
            'period_max_ms': f'{periods_ms.max():.4f}',
            'period_std_ms': f'{periods_ms.std():.4f}',
            'cycle_time_mean_us': f'{busy_us.mean():.1f}',
            'cycle_time_max_us': f'{busy_us.max():.1f}',
            'saturated_fraction': f'{self.saturated / self.outputs if self.outputs else 0.0:.3f}',
            'error_pct': f'{self.last_error_pct:.4f}',
            'max_abs_error_pct': f'{self.max_abs_error_pct:.4f}',
            'rejected_commands': str(self.rejected_commands),
            'rejected_states': str(self.rejected_states),
            'rejected_manual_drives': str(self.rejected_manual_drives),
            'implausible_stamps': str(self.implausible_stamps),
            'clock_resets': str(self.clock_resets),
        }


# How a process runs this node, alone (main) or with others (positioner_bringup's plant_host).
NODE = PositionerControllerNode
EXECUTOR = 'events'


HOST_SHARED = handover_kwargs  # in a host of whole cells, the handover of the states
START_ERRORS: tuple[type[Exception], ...] = (
    ControllerError,
    ParameterException,
)  # one line, status 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run one controller node (``--executor events|single``); ROS arguments pass through to
    rclpy."""
    return run_node(NODE, argv, executor=EXECUTOR, errors=START_ERRORS)


if __name__ == '__main__':
    sys.exit(main())
