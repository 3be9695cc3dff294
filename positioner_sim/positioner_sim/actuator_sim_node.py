"""actuator_sim: the simulated actuator behind ROS topics and services.

It owns an :class:`~positioner_sim.model.ActuatorSim` and only feeds it: drive from
``actuator/drive`` or from the charge/discharge/hold/release services, time from the steady wall
clock scaled by ``real_time_factor``; it publishes the sensor reading on ``actuator/state`` and,
with ``publish_clock``, the simulated time as the cell's clock (``<namespace>/clock``,
:data:`~positioner_runtime.names.CLOCK_TOPIC`) so the cell's other nodes can run on
``use_sim_time``.

The sensor clock is a thread of its own that sleeps to absolute deadlines, as a positioner's
sampling interrupt fires: each period it takes the newest ``actuator/drive`` (polled, so a drive
wakes no executor; in a host of whole cells, the one its own controller handed over in-process,
:mod:`positioner_runtime.handover`), integrates one period under it and publishes the reading. A
drive the controller computed from state k is therefore applied over step k + 1 when it arrives
within the period, as the virtual loop of ``positioner_lab`` applies it; steps that ran on an older
drive are counted (``late_drive_steps`` in the diagnostics). An rclpy timer on the events executor
costs about 5 % of a core at 400 Hz doing nothing, the thread a fraction of that, and it keeps the
stream even while the executor serves services and parameters. Everything that touches the model
holds one lock, so a service or a parameter change takes effect between two steps, never inside
one.

Who drives the I/P is :class:`~positioner_sim.fail_safe.FailSafe`'s: the controller's drive while
it is fresh (else the fail action, FAIL_SAFE: the I/P de-energised, the stem vented to x1), a
forced source while its lease runs (``actuator/renew``). It is judged on a
:class:`~positioner_sim.fail_safe.ScheduleClock` taken once per wake-up of the sensor clock, at the
real time the simulator polls, so that a stall of the simulator's own process and the catch-up
after it never count as a lost drive. The controller's mode comes from ``positioner/status``, taken
(polled, no callback) only when a forcing is asked for: out of service, forcing is refused.

Started with ``write_protect: true`` (:mod:`positioner_runtime.write_protect`) the simulator
refuses every parameter write and all five drive services, ``release`` and ``renew`` too: the
protection is fixed before the services exist, so nothing can have been forced through them and a
release or renewal would have nothing to act on (the fail action is the drive's age, never a
forcing); one rule for all five tells a peer that the actuator is protected.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.cdr import StateEncoder, decode_float64
from positioner_runtime.drive_services import DRIVE_SERVICES, RENEW_SERVICE
from positioner_runtime.errors import StreamError
from positioner_runtime.handover import CellHandover, handover_kwargs
from positioner_runtime.names import (
    CLOCK_TOPIC,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    SIM_NODE,
    SIM_STATUS,
    STATE_TOPIC,
    STATUS_TOPIC,
    drive_service,
)
from positioner_runtime.node_main import run_node
from positioner_runtime.polled import PolledSubscription
from positioner_runtime.rate_limit import RateLimitedLog
from positioner_runtime.streams import STREAM_QOS
from positioner_runtime.write_protect import declare_write_protect
from positioner_sim.fail_safe import (
    DEFAULT_DRIVE_TIMEOUT_S,
    DEFAULT_FORCING_LEASE_S,
    DRIVE_TIMEOUT_RANGE_S,
    FORCING_LEASE_RANGE_S,
    FailSafe,
    FailSafeSettings,
    ScheduleClock,
)
from positioner_sim.model import (
    MAX_BREAKAWAY_FACTOR,
    ActuatorParams,
    ActuatorSim,
    DriveSource,
    Faults,
    SimError,
)
from positioner_sim.presets import DEFAULT_PRESET
from positioner_sim.selection import select_actuator

# A stall of the simulator's process (an overloaded host) is caught up in full up to this many
# steps
# (1 s at 400 Hz): the valve moves on with the drive it had, as a real one does while its
# controller hears
# nothing, and every state of the lag goes out stamped with its instant, so that what is timed on
# the
# stamps (the autotune's crossings) is the actuator's motion, not the stall. A longer stall (a
# debugger,
# a suspended laptop) drops the lag beyond this, counted: simulated time stops for it instead of
# bursting
# thousands of states at once.
MAX_CATCH_UP_STEPS = 400
_DIAGNOSTICS_PERIOD_S = 1.0
#: A step of the system clock beyond this re-anchors the stamps (between steps, the stamps' own
#: reading of the present and the system clock's differ by microseconds).
CLOCK_STEP_S = 0.5
#: Steps after the last drive during which a controller counts as driving (its drive a step late if
#: older).
_DRIVING_STEPS = 20
#: Reliable keep-last 1, as the controller's reliable publisher allows: only the newest mode
#: matters.
_STATUS_QOS = QoSProfile(depth=1)


def _float_range(lo: float, hi: float) -> FloatingPointRange:
    return FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)


def _descriptor(
    text: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    integer: bool = False,
    read_only: bool = False,
) -> ParameterDescriptor:
    descriptor = ParameterDescriptor(description=text, read_only=read_only)
    if lo is not None and hi is not None:
        if integer:
            descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            descriptor.floating_point_range = [_float_range(lo, hi)]
    return descriptor


def stamp_parts(t_s: float) -> tuple[int, int]:
    """(sec, nanosec) of builtin_interfaces/Time for a simulated time in seconds."""
    sec = math.floor(t_s)
    return int(sec), min(int(round((t_s - sec) * 1e9)), 999_999_999)


class SensorClock:
    """The thread that sleeps to each simulator's next absolute deadline and steps it.

    One per simulator when it runs alone; one for all the simulators of a plant host, where a
    thread per simulator would cost a wake-up each per period (a Python ``Event.wait`` costs about
    90 us of CPU here, a third of a whole simulator step): one wake then serves every simulator
    due. The simulators added are put in phase with the first, so each period's states of the whole
    host go out together and their readers (a controller host) are woken once for all of them, not
    once each. A clock of more than one simulator (a plant host's) runs their physics compiled
    (:meth:`ActuatorSim.compile`, the same bits): it saves about 10 us of CPU a step each, and the
    1.7 s numba costs once in the process is paid back within minutes, where a cell of its own, as
    tests start and stop them, would pay it each time.
    """

    def __init__(self, after_round: Callable[[], None] | None = None) -> None:
        """``after_round``: called in this thread after each round of steps (a host's
        :class:`CellHandover`'s ``round_done``)."""
        self._members: list[ActuatorSimNode] = []
        self._after_round = after_round
        self._round = threading.Lock()  # the members, and one round of steps
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._run, name='sensor_clock', daemon=True)

    def add(self, node: ActuatorSimNode) -> None:
        with self._round:
            if self._members:
                node.align_with(self._members[0])
            self._members.append(node)
            members = list(self._members)
        if not self._thread.is_alive() and not self._stopping.is_set():
            self._thread.start()
        if len(members) > 1:
            for member in members:
                member.compile_physics()

    def remove(self, node: ActuatorSimNode) -> None:
        """Stop stepping ``node`` (at once: never again after this returns); the thread ends with
        the last one."""
        with self._round:
            self._members.remove(node)
            last = not self._members
        if last:
            self._stopping.set()
            if self._thread.is_alive() and self._thread is not threading.current_thread():
                self._thread.join(timeout=5.0)

    def _run(self) -> None:
        while not self._stopping.is_set():
            with self._round:
                wakes = [(member.next_state_wall_s(), member) for member in self._members]
            if not wakes:
                return
            delay_s = min(wake for wake, _ in wakes) - time.monotonic()
            if delay_s > 0.0:
                # not self._stopping.wait: an Event's wake costs a third more CPU here (43 against
                # 33 us), and a stop waits at most a period
                time.sleep(delay_s)
                if self._stopping.is_set():
                    return
            with self._round:
                now = time.monotonic()
                for member in self._members:
                    if member.next_state_wall_s() <= now:
                        member.step()
            if self._after_round is not None:
                self._after_round()


class ActuatorSimNode(Node):
    """Publishes ``actuator/state`` at ``publish_rate_hz`` of simulated time; see the module
    docstring."""

    def __init__(
        self,
        *,
        sensor_clock: SensorClock | None = None,
        cell_handover: CellHandover | None = None,
        **node_kwargs,
    ) -> None:
        """``sensor_clock``: the thread that steps this simulator, shared with others (a plant
        host); own if None. ``cell_handover``: where a host of whole cells hands each state
        published to the controller of this cell, and takes the drive that controller published
        instead of this node's subscription (:mod:`positioner_runtime.handover`)."""
        super().__init__(SIM_NODE, **node_kwargs)
        self._declare_parameters()
        self._sim = ActuatorSim(
            self._actuator_params(),
            seed=self.get_parameter('seed').value,
            noise=self.get_parameter('noise').value,
        )
        self._physics_compiled = False  # compile_physics: a sensor clock of many simulators'
        self._faults = self._faults_from(self._parameter_values())
        self._sim.set_faults(self._faults)
        self._rate_hz = float(self.get_parameter('publish_rate_hz').value)
        self._real_time_factor = float(self.get_parameter('real_time_factor').value)
        self._publish_clock = bool(self.get_parameter('publish_clock').value)
        self._fail_safe = FailSafe(self._fail_safe_settings(self._parameter_values()))
        self._schedule = ScheduleClock()
        self._controller_mode: int | None = None  # the newest positioner/status's; None: none seen
        self._source = DriveSource.CONTROLLER  # on the model
        self._lapses_logged = 0
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._protection = declare_write_protect(self)  # last: its check runs first

        self._state_pub = self.create_publisher(ActuatorState, STATE_TOPIC, STREAM_QOS)
        self._clock_pub = (
            self.create_publisher(ClockMsg, CLOCK_TOPIC, 10) if self._publish_clock else None
        )
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._drive_input = PolledSubscription(self, Float64, DRIVE_TOPIC, STREAM_QOS)
        self._status_input = PolledSubscription(self, PositionerStatus, STATUS_TOPIC, _STATUS_QOS)
        for name, source in DRIVE_SERVICES.items():
            self.create_service(
                Trigger, drive_service(name), self._drive_source_service(name, DriveSource(source))
            )
        self.create_service(Trigger, drive_service(RENEW_SERVICE), self._renew)

        self._lock = threading.Lock()  # the model, its time anchors and the figures below
        self._state_encoder = StateEncoder(ActuatorState.FRAME_ID)  # published as CDR bytes
        self._handover = cell_handover
        self._handover_key = self.get_namespace()
        self._anchor_time()
        self._steps_dropped = 0
        self._bad_drive_count = 0
        # any peer may publish actuator/drive: a line a second, the rest counted (not rclpy's
        # throttle, which costs about 0.6 ms a call, throttled or not)
        self._warn_drive = RateLimitedLog(self.get_logger().warning)
        self._steps_since_drive = _DRIVING_STEPS + 1
        self._late_drive_steps = 0
        self._steps = 0
        self._diagnostics_timer = self.create_timer(
            _DIAGNOSTICS_PERIOD_S,
            self._publish_diagnostics,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        self.create_timer(
            _DIAGNOSTICS_PERIOD_S,
            self._follow_system_clock,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )
        self._sensor_clock = sensor_clock or SensorClock()
        self._sensor_clock.add(self)
        self.get_logger().info(
            f'simulating {self._sim.params.name!r} ({self._sim.params.action} action) at '
            f'{self._rate_hz:g} Hz, real-time factor {self._real_time_factor:g}'
            + (f', publishing {self._clock_pub.topic_name}' if self._clock_pub else '')
        )

    def destroy_node(self) -> None:
        self._sensor_clock.remove(self)  # no step of this node after this
        self._drive_input.destroy()
        self._status_input.destroy()
        super().destroy_node()

    # --- parameters -------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        self.declare_parameter(
            'actuator',
            DEFAULT_PRESET,
            _descriptor(
                "Table 1 preset name (case-insensitive); '' to build the actuator from the "
                "geometry parameters",
                read_only=True,
            ),
        )
        # Upper limits far beyond any valve actuator, so that a typo (mm for m, Pa for kPa) is
        # refused at once.
        for name, text, high in (
            ('stroke_mm', 'rated stroke, mm', 1000.0),
            ('area_cm2', 'effective diaphragm area, cm2', 1e4),
            ('volume_dm3', 'chamber volume, dm3', 1000.0),
            ('supply_kpa', 'supply pressure, kPa gauge', 1000.0),
        ):
            self.declare_parameter(
                name,
                0.0,
                _descriptor(
                    f"{text}; with actuator '' (0 = not given)", lo=0.0, hi=high, read_only=True
                ),
            )
        self.declare_parameter(
            'bench_kpa',
            [20.0, 100.0],
            _descriptor(
                'spring bench range [lo, hi], kPa gauge (geometry actuators only)',
                lo=0.0,
                hi=1000.0,
                read_only=True,
            ),
        )
        self.declare_parameter(
            'action',
            'normal',
            _descriptor(
                "'normal' (air-to-close) or 'reverse' (air-to-open) (geometry actuators only)",
                read_only=True,
            ),
        )
        self.declare_parameter(
            'seed', 0, _descriptor('noise seed', lo=0, hi=2**31 - 1, integer=True, read_only=True)
        )
        self.declare_parameter(
            'noise',
            True,
            _descriptor('sensor noise on (false: noise-free sensors)', read_only=True),
        )
        self.declare_parameter(
            'publish_rate_hz',
            400.0,
            _descriptor('state rate, Hz of simulated time', lo=1.0, hi=2000.0),
        )
        self.declare_parameter(
            'real_time_factor',
            1.0,
            _descriptor('simulated seconds per wall second', lo=0.01, hi=20.0),
        )
        self.declare_parameter(
            'publish_clock',
            False,
            _descriptor(
                "publish the simulated time as the cell's clock (<namespace>/clock, which the "
                "cell's nodes follow under use_sim_time)",
                read_only=True,
            ),
        )
        self.declare_parameter(
            'drive_timeout_s',
            DEFAULT_DRIVE_TIMEOUT_S,
            _descriptor(
                'under the controller, no fresh actuator/drive for this long de-energises the '
                'I/P (FAIL_SAFE: '
                'the stem vents to its fail position x1), s',
                lo=DRIVE_TIMEOUT_RANGE_S[0],
                hi=DRIVE_TIMEOUT_RANGE_S[1],
            ),
        )
        self.declare_parameter(
            'forcing_lease_s',
            DEFAULT_FORCING_LEASE_S,
            _descriptor(
                'a forced charge/discharge/hold not renewed (actuator/renew) for this long '
                'lapses back to the '
                'controller, s',
                lo=FORCING_LEASE_RANGE_S[0],
                hi=FORCING_LEASE_RANGE_S[1],
            ),
        )
        self.declare_parameter(
            'fault_supply_factor',
            1.0,
            _descriptor('supply pressure as a fraction of nominal (0 = lost)', lo=0.0, hi=1.0),
        )
        self.declare_parameter('fault_stuck', False, _descriptor('stem stuck (friction jump)'))
        self.declare_parameter(
            'fault_frozen_sensor', False, _descriptor('travel sensor holds its last value')
        )
        self.declare_parameter(
            'fault_noise_factor',
            1.0,
            _descriptor('sensor noise multiplier (noise burst)', lo=0.0, hi=1000.0),
        )
        self.declare_parameter(
            'fault_leak_dm3_s_bar',
            0.0,
            _descriptor(
                'chamber leak to atmosphere, ISO 6358 conductance dm3/(s bar)', lo=0.0, hi=10.0
            ),
        )
        self.declare_parameter(
            'fault_breakaway_factor',
            1.0,
            _descriptor(
                'break-away friction multiplier, sliding friction unchanged (stick-slip)',
                lo=1.0,
                hi=MAX_BREAKAWAY_FACTOR,
            ),
        )

    def _parameter_values(self) -> dict[str, object]:
        return {
            name: parameter.value for name, parameter in self.get_parameters_by_prefix('').items()
        }

    def _actuator_params(self) -> ActuatorParams:
        """The preset named by ``actuator``, or with ``actuator: ''`` the geometry parameters."""
        values = self._parameter_values()
        preset = str(values['actuator']).strip()
        if preset:
            return select_actuator(preset)
        geometry = {
            key: float(values[key]) or None
            for key in ('stroke_mm', 'area_cm2', 'volume_dm3', 'supply_kpa')
        }
        return select_actuator(
            None,
            **geometry,
            bench_kpa=tuple(float(v) for v in values['bench_kpa']),
            action=str(values['action']),
        )

    @staticmethod
    def _fail_safe_settings(values: dict[str, object]) -> FailSafeSettings:
        return FailSafeSettings(
            drive_timeout_s=float(values['drive_timeout_s']),
            forcing_lease_s=float(values['forcing_lease_s']),
        ).validate()

    @staticmethod
    def _faults_from(values: dict[str, object]) -> Faults:
        return Faults(
            supply_factor=float(values['fault_supply_factor']),
            stuck=bool(values['fault_stuck']),
            frozen_sensor=bool(values['fault_frozen_sensor']),
            noise_factor=float(values['fault_noise_factor']),
            leak_conductance_dm3_s_bar=float(values['fault_leak_dm3_s_bar']),
            breakaway_factor=float(values['fault_breakaway_factor']),
        )

    def _validate_parameters(self, parameters: Sequence[Parameter]) -> SetParametersResult:
        """Reject non-finite values, and faults the model refuses (a leak too fast for its
        sub-step) before they are set, not in the post-set callback; types, ranges and read-only
        are the descriptors'."""
        for parameter in parameters:
            if isinstance(parameter.value, float) and not math.isfinite(parameter.value):
                return SetParametersResult(
                    successful=False,
                    reason=f'{parameter.name} must be finite, got {parameter.value}',
                )
        candidate = {
            **self._parameter_values(),
            **{parameter.name: parameter.value for parameter in parameters},
        }
        try:
            self._fail_safe_settings(candidate)
        except SimError as err:
            return SetParametersResult(successful=False, reason=str(err))
        if any(parameter.name.startswith('fault_') for parameter in parameters):
            try:
                self._sim.check_faults(
                    self._faults_from(
                        {
                            **self._parameter_values(),
                            **{parameter.name: parameter.value for parameter in parameters},
                        }
                    )
                )
            except SimError as err:
                return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: Sequence[Parameter]) -> None:
        names = {p.name for p in parameters}
        if any(name.startswith('fault_') for name in names):
            self._faults = self._faults_from(self._parameter_values())
            with self._lock:
                self._sim.set_faults(self._faults)
            self.get_logger().warning(f'faults now {self._faults}')
        if names & {'drive_timeout_s', 'forcing_lease_s'}:
            settings = self._fail_safe_settings(self._parameter_values())
            with self._lock:
                self._fail_safe.settings = settings
        if names & {'publish_rate_hz', 'real_time_factor'}:
            with self._lock:
                self._rate_hz = float(self.get_parameter('publish_rate_hz').value)
                self._real_time_factor = float(self.get_parameter('real_time_factor').value)
                self._anchor_time()

    # --- drive ------------------------------------------------------------------------------
    def _take_drive(self, now_s: float) -> None:
        """Apply the newest finite actuator/drive that arrived since the last step, if any, and the
        drive source in force at ``now_s`` (of the schedule clock)."""
        drive = None
        if self._handover is None:  # the bytes, decoded here: cheaper
            arrived = iter(self._drive_input.take_serialized, None)
        else:  # the hosted controller's, handed over; a peer's on the topic is never taken
            data = self._handover.take_drive(self._handover_key)
            arrived = () if data is None else (data,)
        for data in arrived:
            try:
                value = decode_float64(data)
            except StreamError as err:
                self._bad_drive_count += 1
                self._warn_drive(f'ignoring an actuator/drive: {err}')
                continue
            if math.isfinite(value):
                drive = value
            else:
                self._bad_drive_count += 1
                self._warn_drive(f'ignoring non-finite drive {value}')
        if drive is not None:
            self._sim.set_drive(min(1.0, max(-1.0, drive)))
            self._steps_since_drive = 0
            self._fail_safe.drive_received(now_s)
        elif (
            self._steps_since_drive < _DRIVING_STEPS
        ):  # a controller drives, but its drive is not in yet
            self._late_drive_steps += 1
        self._apply_source(now_s)

    def _apply_source(self, now_s: float) -> None:
        """Put the source the fail-safe rule says is in force on the model, logging a trip or
        lapse."""
        rule = self._fail_safe
        source, before = rule.source(now_s), self._source
        if source == before:
            return
        self._sim.set_drive_source(source)
        self._source = source
        if rule.lapses != self._lapses_logged:
            self._lapses_logged = rule.lapses
            self.get_logger().error(
                f'forcing owner lost: {rule.last_lapse.source.name} not renewed within '
                f'{rule.settings.forcing_lease_s:g} s; the controller drives'
            )
        if source == DriveSource.FAIL_SAFE:
            self.get_logger().error(
                f'fail-safe: no actuator/drive for {rule.drive_age_s(now_s):.3f} s; '
                'I/P de-energised, the stem vents to its fail position'
            )
        elif before == DriveSource.FAIL_SAFE and source == DriveSource.CONTROLLER:
            self.get_logger().warning('actuator/drive fresh again: the controller drives')

    def _take_mode(self) -> int | None:
        """The controller's mode in its newest positioner/status (kept from earlier ones if none
        came)."""
        for status in self._status_input.take_all():
            self._controller_mode = status.mode
        return self._controller_mode

    def _drive_source_service(self, name: str, source: DriveSource):
        def serve(_request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
            refusal = self._protection.refusal(drive_service(name))
            if refusal:
                response.success, response.message = False, refusal
                return response
            mode = self._take_mode()
            with self._lock:  # from the next step on
                now_s = self._schedule.now_s
                if source == DriveSource.CONTROLLER:
                    self._fail_safe.release(now_s)
                elif mode == PositionerStatus.OUT_OF_SERVICE:
                    response.success = False
                    response.message = (
                        f'{name} refused: the controller is out_of_service (positioner/status '
                        'mode OUT_OF_SERVICE); put it in auto or manual first'
                    )
                    return response
                else:
                    self._fail_safe.force(source, now_s)
                self._apply_source(now_s)
            response.success = True
            response.message = f'{name}: drive source {source.name}' + (
                f', leased for {self._fail_safe.settings.forcing_lease_s:g} s (renew with '
                f'actuator/{RENEW_SERVICE})'
                if source != DriveSource.CONTROLLER
                else ''
            )
            return response

        return serve

    def _renew(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        refusal = self._protection.refusal(drive_service(RENEW_SERVICE))
        if refusal:
            response.success, response.message = False, refusal
            return response
        with self._lock:
            now_s = self._schedule.now_s
            try:
                source = self._fail_safe.renew(now_s)
            except SimError as err:
                self._apply_source(now_s)
                response.success, response.message = False, str(err)
                return response
        response.success = True
        lease_s = self._fail_safe.settings.forcing_lease_s
        response.message = f'{RENEW_SERVICE}: {source.name} leased for {lease_s:g} s'
        return response

    # --- time -------------------------------------------------------------------------------
    def _anchor_time(self) -> None:
        """From here on, simulated time runs with wall time, scaled by real_time_factor."""
        self._wall_origin_s, self._sim_origin_s = time.monotonic(), self._sim.time_s
        self._ros_origin_ns = self.get_clock().now().nanoseconds

    def _follow_system_clock(self) -> None:
        """Re-anchor the stamps on the node's clock if it stepped (an NTP correction, a clock set
        by hand) by more than CLOCK_STEP_S since they were anchored.

        The states are stamped on the monotonic clock from one anchor, so that they stay evenly
        spaced; a receiver checks each stamp against its own clock (``stamp_tolerance_s``), so
        stamps left on a clock that stepped away would all be refused. Sim time has no such step:
        its stamps are the simulated time.
        """
        if self._publish_clock:
            return
        with self._lock:
            stamps_now_ns = self._ros_origin_ns + round(
                (time.monotonic() - self._wall_origin_s) * 1e9
            )
            step_s = (self.get_clock().now().nanoseconds - stamps_now_ns) * 1e-9
            if abs(step_s) <= CLOCK_STEP_S:
                return
            self._ros_origin_ns += round(step_s * 1e9)
        self.get_logger().warning(
            f'the system clock stepped {step_s:+.3f} s: the states\' stamps follow it from now on'
        )

    def compile_physics(self) -> None:
        """Step the model compiled from now on (the same bits: a step in flight finishes on the
        integrator it began with), if numba is there; once."""
        if not self._physics_compiled:
            self._physics_compiled = self._sim.compile()

    def align_with(self, other: ActuatorSimNode) -> None:
        """Delay this simulator's sensor clock by less than a period so that its states fall due
        with ``other``'s."""
        wall_period_s = 1.0 / (self._rate_hz * self._real_time_factor)
        if other._rate_hz * other._real_time_factor != self._rate_hz * self._real_time_factor:
            return  # another rate: no common phase
        shift_s = (other.next_state_wall_s() - self.next_state_wall_s()) % wall_period_s
        with (
            self._lock
        ):  # the stamps move with the publication, so they still say when each state went out
            self._wall_origin_s += shift_s
            self._ros_origin_ns += round(shift_s * 1e9)

    def next_state_wall_s(self) -> float:
        """The monotonic wall time at which the next state is due."""
        with self._lock:
            next_s = self._sim.time_s + 1.0 / self._rate_hz - self._sim_origin_s
            return self._wall_origin_s + next_s / self._real_time_factor

    def step(self) -> None:
        """Publish the states due by now (called by the sensor clock)."""
        with self._lock:
            self._on_step()

    def _on_step(self) -> None:
        """Advance the model by as many output periods as wall time (scaled) asks for, publishing
        each.

        Each state is stamped with the time its simulated instant stands for (the simulated time
        with ``publish_clock``), not with the moment it goes out: the states of a catch-up after a
        stall keep their 2.5 ms spacing, and the autotune, which times the stem by the stamps,
        measures the actuator rather than the load of the machine.
        """
        period_s = 1.0 / self._rate_hz
        now_wall_s = time.monotonic()
        first_due_wall_s = (
            self._wall_origin_s
            + (self._sim.time_s + period_s - self._sim_origin_s) / self._real_time_factor
        )
        judged_s = self._schedule.wake(
            now_wall_s,
            now_wall_s - first_due_wall_s,
            period_s / self._real_time_factor,
            self._real_time_factor,
        )
        target_s = self._sim_origin_s + (now_wall_s - self._wall_origin_s) * self._real_time_factor
        due = int((target_s - self._sim.time_s) / period_s + 1e-9)
        if due > MAX_CATCH_UP_STEPS:
            self._steps_dropped += due - MAX_CATCH_UP_STEPS
            self._sim_origin_s -= (due - MAX_CATCH_UP_STEPS) * period_s
            due = MAX_CATCH_UP_STEPS
        encode = self._state_encoder.encode
        for _ in range(due):
            self._take_drive(judged_s)
            reading = self._sim.advance(period_s)
            self._steps += 1
            self._steps_since_drive += 1
            if self._publish_clock:
                sec, nanosec = stamp_parts(self._sim.time_s)
            else:
                stamp_ns = self._ros_origin_ns + round(
                    (self._sim.time_s - self._sim_origin_s) / self._real_time_factor * 1e9
                )
                sec, nanosec = divmod(stamp_ns, 10**9)
            if self._clock_pub is not None:
                self._clock_pub.publish(ClockMsg(clock=Time(sec=sec, nanosec=nanosec)))
            data = encode(
                sec,
                nanosec,
                reading.travel_mm,
                reading.chamber_pressure_kpa,
                reading.supply_pressure_kpa,
                reading.drive,
                reading.drive_source,
            )
            self._state_pub.publish(data)
            if self._handover is not None:
                self._handover.put(self._handover_key, data)

    def _publish_diagnostics(self) -> None:
        with self._lock:
            # The array's stamp is the instant of sim_time_s, taken with it: a reader times the
            # simulator's clock by them; the work below (graph queries) may wait on a busy host.
            stamp = self.get_clock().now().to_msg()
            reading, sim_time_s, steps, late = (
                self._sim.read(),
                self._sim.time_s,
                self._steps,
                self._late_drive_steps,
            )
            self._steps = self._late_drive_steps = 0
            rule, now_s = self._fail_safe, self._schedule.now_s
            lost_s, max_age_s, lease_left_s = (
                rule.drive_lost_s(now_s),
                rule.take_max_age_s(now_s),
                rule.lease_left_s(now_s),
            )
            trips, lapses, lapse, owner_lost = (
                rule.trips,
                rule.lapses,
                rule.last_lapse,
                rule.owner_lost,
            )
            settings = rule.settings
        status = DiagnosticStatus(
            name=f'{self.get_fully_qualified_name()}: {SIM_STATUS}',
            hardware_id=self._sim.params.name,
        )
        faults = self._faults
        active = [
            name
            for name, on in (
                ('supply', faults.supply_factor < 1.0),
                ('stuck', faults.stuck),
                ('frozen_sensor', faults.frozen_sensor),
                ('noise', faults.noise_factor > 1.0),
                ('leak', faults.leak_conductance_dm3_s_bar > 0.0),
                ('breakaway', faults.breakaway_factor > 1.0),
            )
            if on
        ]
        lapsed = 'none' if lapse is None else f'{lapse.source.name} {now_s - lapse.at_s:.1f} s ago'
        # A cell is one writer of each stream. More: a second simulator or controller in this
        # namespace (a cell started twice, on this host or another), or a peer writing into it;
        # the stem then follows whichever drive came last, and readers get two valves' states.
        state_writers, drive_writers = (
            self.count_publishers(STATE_TOPIC),
            self.count_publishers(DRIVE_TOPIC),
        )
        problems = []  # the worst first
        if reading.drive_source == DriveSource.FAIL_SAFE:
            problems.append(
                f'fail-safe: no actuator/drive for {lost_s:.3f} s (timeout '
                f'{settings.drive_timeout_s:g} s); '
                'I/P de-energised, stem at its fail position'
            )
        if owner_lost:
            problems.append(f'forcing owner lost: the lease of {lapsed} lapsed to CONTROLLER')
        for topic, writers in ((STATE_TOPIC, state_writers), (DRIVE_TOPIC, drive_writers)):
            if writers > 1:
                problems.append(
                    f'{writers} publishers of {topic}, not one: a second simulator or controller '
                    "in this cell's namespace (started twice?) or a peer"
                )
        if active:
            problems.append(f"faults injected: {', '.join(active)}")
        status.level = (
            DiagnosticStatus.ERROR
            if reading.drive_source == DriveSource.FAIL_SAFE
            else DiagnosticStatus.WARN
            if problems
            else DiagnosticStatus.OK
        )
        status.message = '; '.join(problems) or 'simulating'
        status.values = [
            KeyValue(key=k, value=v)
            for k, v in (
                ('sim_time_s', f'{sim_time_s:.3f}'),
                ('travel_mm', f'{reading.travel_mm:.3f}'),
                ('chamber_pressure_kpa', f'{reading.chamber_pressure_kpa:.1f}'),
                ('drive_source', reading.drive_source.name),
                ('steps', str(steps)),
                ('late_drive_steps', str(late)),
                ('steps_dropped', str(self._steps_dropped)),
                ('bad_drive_messages', str(self._bad_drive_count)),
                ('fail_safe_trips', str(trips)),
                ('drive_lost_s', f'{lost_s:.3f}'),
                ('drive_age_max_s', f'{max_age_s:.4f}'),
                ('drive_timeout_s', f'{settings.drive_timeout_s:g}'),
                ('forcing_lease_s', f'{settings.forcing_lease_s:g}'),
                ('lease_lapses', str(lapses)),
                ('lease_left_s', f'{lease_left_s:.3f}'),
                ('last_lease_lapse', lapsed),
                ('state_publishers', str(state_writers)),
                ('drive_publishers', str(drive_writers)),
                ('physics', 'compiled' if self._physics_compiled else 'python'),
            )
        ]
        array = DiagnosticArray(status=[status])
        array.header.stamp = stamp
        self._diagnostics_pub.publish(array)


# How a process runs this node, alone (main) or with others (positioner_bringup's plant_host).
NODE = ActuatorSimNode


def host_shared(cell_handover: CellHandover | None = None) -> dict[str, object]:
    """What the simulators of one host share, as keyword arguments of NODE: one sensor clock
    thread, and in a host of whole cells the handover of their states and drives."""
    after_round = None if cell_handover is None else cell_handover.round_done
    return {'sensor_clock': SensorClock(after_round), **handover_kwargs(cell_handover)}


HOST_SHARED = host_shared
EXECUTOR = 'events'
START_ERRORS: tuple[type[Exception], ...] = (
    ValueError,
    ParameterException,
)  # a bad parameter: one line, status 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run actuator_sim alone (``ros2 run positioner_sim actuator_sim``); no callback blocks, so
    the events executor (services, parameters, diagnostics; the sensor clock is the node's own
    thread)."""
    return run_node(NODE, argv, executor=EXECUTOR, errors=START_ERRORS)


if __name__ == '__main__':
    sys.exit(main())
