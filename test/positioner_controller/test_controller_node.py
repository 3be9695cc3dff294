"""The positioner_controller node in-process: parameters, modes, stale input, status, closed
loop."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator

import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64
from polling import wait_for

from positioner_controller.controller_node import COMMAND_QOS, OUTPUT_QOS, PositionerControllerNode
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    MANUAL_DRIVE_TOPIC,
    STATE_TOPIC,
    STATUS_TOPIC,
)
from positioner_runtime.node_main import EXECUTORS, spin_until_stopped
from positioner_runtime.streams import STREAM_QOS

pytestmark = pytest.mark.ros
RATE_HZ = 400.0


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 10**9 + stamp.nanosec


def stamped_state(node: Node, **fields: float) -> ActuatorState:
    """A sample stamped with the node's clock now, as a sensor stamps it."""
    msg = ActuatorState(**fields)
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


class Probe(Node):
    """The rest of the cell as the controller sees it: state and command in, drive and status
    out."""

    def __init__(
        self, namespace: str, context: rclpy.Context, travel_mm: float | None = 5.0
    ) -> None:
        super().__init__('probe', namespace=namespace, context=context)
        self._stream_lock = threading.Lock()
        self._travel_mm = travel_mm
        self.sent_ns: list[int] = []  # the stamps of the states published
        self.drive_source = ActuatorState.CONTROLLER
        self.drives: list[float] = []
        self.statuses: list[PositionerStatus] = []
        self.diagnostics: list[DiagnosticStatus] = []  # the control loop's
        self.valve_diagnostics: list[DiagnosticStatus] = []  # the detectors' and counters'
        self.state_pub = self.create_publisher(ActuatorState, STATE_TOPIC, qos_profile_sensor_data)
        self.command_pub = self.create_publisher(Float64, COMMAND_TOPIC, COMMAND_QOS)
        self.clock_pub = self.create_publisher(Clock, 'clock', OUTPUT_QOS)
        self.create_subscription(
            Float64, DRIVE_TOPIC, lambda m: self.drives.append(m.data), STREAM_QOS
        )
        self.create_subscription(PositionerStatus, STATUS_TOPIC, self.statuses.append, OUTPUT_QOS)
        controller_name = f'{namespace}/{CONTROLLER_NODE}'
        self.controller_name = controller_name
        self.create_subscription(
            DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, OUTPUT_QOS
        )
        self.params = AsyncParameterClient(self, controller_name)
        self.create_timer(1.0 / RATE_HZ, self._publish_state)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        name = self.controller_name
        for status in msg.status:
            if status.hardware_id == name:
                (
                    self.diagnostics
                    if status.name == f'{name}: control loop'
                    else self.valve_diagnostics
                ).append(status)

    @property
    def travel_mm(self) -> float | None:
        """The travel of the states the probe publishes at RATE_HZ; None: it publishes none."""
        return self._travel_mm

    @travel_mm.setter
    def travel_mm(self, travel_mm: float | None) -> None:
        """Holds for every state published once it returns: a publish under way ends first.
        Without the lock, a publish checked before a stop could be stamped and sent after it,
        once the controller had gone stale, and count as a cycle: the likely cause of two cycles
        for one fresh sample, seen once on a loaded machine."""
        with self._stream_lock:
            self._travel_mm = travel_mm

    def _publish_state(self) -> None:
        with self._stream_lock:
            if self._travel_mm is None:
                return
            msg = stamped_state(self, travel_mm=self._travel_mm, drive_source=self.drive_source)
            self.state_pub.publish(msg)
            self.sent_ns.append(stamp_ns(msg.header.stamp))

    def command(self, pct: float) -> None:
        self.command_pub.publish(Float64(data=pct))

    def status(self) -> PositionerStatus | None:
        return self.statuses[-1] if self.statuses else None

    def statuses_of_next_states(
        self, count: int, timeout_s: float = 10.0
    ) -> list[PositionerStatus]:
        """The statuses of the cycles on the next ``count`` states published, told by their stamps
        (a cycle carries its sample's): a count of cycles, whatever a loaded machine makes of the
        wall time they take."""
        first = len(self.sent_ns)
        assert wait_for(lambda: len(self.sent_ns) >= first + count, timeout_s)
        window = set(self.sent_ns[first : first + count])
        last_ns = self.sent_ns[first + count - 1]
        # a status of a later cycle came: those of the window that were coming are in
        assert wait_for(
            lambda: any(stamp_ns(s.header.stamp) > last_ns for s in self.statuses[-20:]), timeout_s
        )
        return [s for s in self.statuses if stamp_ns(s.header.stamp) in window]

    def set_parameters(self, atomically: bool = False, **values: float | str):
        params = [Parameter(name, value=value) for name, value in values.items()]
        assert self.params.wait_for_services(timeout_sec=5.0)
        future = (
            self.params.set_parameters_atomically if atomically else self.params.set_parameters
        )(params)
        assert wait_for(future.done)
        return future.result().results if not atomically else [future.result().result]

    def get_parameter_values(self, *names: str) -> list:
        future = self.params.get_parameters(list(names))
        assert wait_for(future.done)
        return [parameter_value_to_python(value) for value in future.result().values]


class FirstOrderPlant(Node):
    """y' = (drive - y) / T on a 20 mm stroke, sampled at 400 Hz: the smallest plant that closes
    the loop.

    It integrates over the time that really passed since its last sample (a late timer on a loaded
    machine), as the controller, which takes dt from the stamps, expects of a plant.
    """

    def __init__(
        self, namespace: str, context: rclpy.Context, time_constant_s: float = 0.2
    ) -> None:
        super().__init__('plant', namespace=namespace, context=context)
        self.y, self.drive, self.time_constant_s = 0.1, 0.0, time_constant_s
        self.pub = self.create_publisher(ActuatorState, STATE_TOPIC, qos_profile_sensor_data)
        self.create_subscription(
            Float64, DRIVE_TOPIC, lambda m: setattr(self, 'drive', m.data), STREAM_QOS
        )
        self._last_ns: int | None = None
        self.create_timer(1.0 / RATE_HZ, self._step)

    def _step(self) -> None:
        msg = stamped_state(self)
        now_ns = stamp_ns(msg.header.stamp)
        dt_s = 1.0 / RATE_HZ if self._last_ns is None else (now_ns - self._last_ns) * 1e-9
        self._last_ns = now_ns
        self.y += (self.drive - self.y) * (1.0 - math.exp(-dt_s / self.time_constant_s))
        msg.travel_mm, msg.drive = 20.0 * self.y, self.drive
        self.pub.publish(msg)


@pytest.fixture
def start() -> Iterator[Callable[..., tuple[PositionerControllerNode, Node]]]:
    """Start a controller (own Context, unique namespace) with a Probe or a plant, spinning in a
    thread."""
    context = rclpy.Context()
    rclpy.init(context=context)
    stop, threads, nodes = threading.Event(), [], []

    def _start(
        *,
        plant: bool = False,
        executor: str = 'events',
        cli_args: list[str] | None = None,
        probe_travel_mm: float | None = 5.0,
        **overrides: float | str,
    ):
        namespace = f'/pc_{uuid.uuid4().hex[:8]}'
        controller = PositionerControllerNode(
            context=context,
            namespace=namespace,
            cli_args=cli_args,
            parameter_overrides=[
                Parameter(name, value=value) for name, value in overrides.items()
            ],
        )
        other = (
            FirstOrderPlant(namespace, context)
            if plant
            else Probe(namespace, context, probe_travel_mm)
        )
        nodes.extend((controller, other))
        spinner = EXECUTORS[executor](context)
        for node in (controller, other):
            spinner.add_node(node)
        thread = threading.Thread(
            target=spin_until_stopped, args=(spinner, context, stop), daemon=True
        )
        thread.start()
        threads.append((thread, spinner))
        return controller, other

    yield _start
    stop.set()
    for thread, spinner in threads:
        thread.join(timeout=5.0)
        spinner.shutdown()
    for node in nodes:
        node.destroy_node()
    rclpy.shutdown(context=context)


def test_each_bad_parameter_value_is_rejected_with_a_reason_and_the_old_value_kept(start):
    _, probe = start()
    bad = [
        ('kp', math.nan),
        ('kp', -1.0),
        ('ti_s', -5.0),
        ('td_s', math.inf),
        ('tr_s', -1.0),
        ('x2_mm', 0.0),
        ('action', 'sideways'),
        ('mode', 'automatic'),
        ('rate_hz', 100.0),
    ]
    for name, value in bad:
        (result,) = probe.set_parameters(**{name: value})
        assert not result.successful and result.reason, (name, value)
    assert probe.get_parameter_values(
        'kp', 'ti_s', 'td_s', 'tr_s', 'x2_mm', 'action', 'mode', 'rate_hz'
    ) == [9.6, 61.0, 0.07, 15.2, 20.0, 'direct', 'auto', 400.0]
    (result,) = probe.set_parameters(x1_mm=20.0)
    assert 'x1_mm=20.0 and x2_mm=20.0 span less than 0.1 mm' in result.reason


def test_parameters_set_in_one_call_reach_the_controller_at_the_same_cycle(start):
    controller, probe = start()
    assert wait_for(lambda: probe.status() is not None)
    results = probe.set_parameters(kp=2.0, ti_s=3.0, td_s=0.5, tr_s=4.0, x1_mm=18.0, x2_mm=1.0)
    assert all(r.successful for r in results)
    assert wait_for(lambda: probe.status().kp == 2.0)
    changed = len(probe.statuses)
    assert wait_for(lambda: len(probe.statuses) >= changed + 2)  # and two more after it
    seen = {(s.kp, s.ti_s, s.td_s, s.tr_s) for s in probe.statuses}
    assert seen == {(9.6, 61.0, 0.07, 15.2), (2.0, 3.0, 0.5, 4.0)}
    assert (controller.controller.settings.x1_mm, controller.controller.settings.x2_mm) == (
        18.0,
        1.0,
    )


def test_an_atomic_set_with_one_bad_value_changes_nothing(start):
    _, probe = start()
    (result,) = probe.set_parameters(atomically=True, kp=2.0, ti_s=3.0, x1_mm=5.0, x2_mm=5.0)
    assert not result.successful and 'span less than' in result.reason
    assert probe.get_parameter_values('kp', 'ti_s', 'x1_mm') == [9.6, 61.0, 0.0]


def test_swapping_x1_and_x2_takes_an_atomic_set(start):
    controller, probe = start()
    # SetParameters checks one parameter at a time: x1_mm=20 against x2_mm=20 is refused, then
    # x2_mm=0
    # against x1_mm=0. SetParametersAtomically checks the pair together.
    assert [r.successful for r in probe.set_parameters(x1_mm=20.0, x2_mm=0.0)] == [False, False]
    assert probe.set_parameters(atomically=True, x1_mm=20.0, x2_mm=0.0)[0].successful
    assert (controller.controller.settings.x1_mm, controller.controller.settings.x2_mm) == (
        20.0,
        0.0,
    )


def test_manual_mode_publishes_the_hold_drive_and_the_return_to_auto_is_bumpless(start):
    _, probe = start()
    probe.command(
        80.0
    )  # from 25 %: the setpoint ramps up at 100 % per 15.2 s, the drive saturates
    assert wait_for(lambda: len(probe.drives) > 10 and probe.drives[-1] == 1.0)
    assert probe.set_parameters(mode='manual')[0].successful
    # The mode's hold drive at once (the set's own), not one cycle of the old demand later.
    assert wait_for(lambda: probe.drives[-1] == 0.0)
    assert wait_for(lambda: probe.status().mode == PositionerStatus.MANUAL)
    probe.drives.clear()
    probe.travel_mm = 10.0  # someone else moves the stem to 50 %
    # The controller saw the stem rest at the new travel (in MANUAL the setpoint tracks it) for
    # four
    # statuses, 120 ms at 25 Hz, long after its derivative filter (Td/N = 7 ms) forgot the move,
    # and
    # held it every cycle: the actuator keeps the last drive it got, so a silent mode would leave
    # AUTO's last flow demand in force.
    assert wait_for(
        lambda: sum(s.setpoint_pct == pytest.approx(50.0) for s in probe.statuses) >= 4
    )
    assert len(probe.drives) >= 40 and set(probe.drives) == {0.0}
    assert probe.status().drive == 0.0
    assert probe.set_parameters(mode='auto')[0].successful
    probe.drives.clear()
    assert wait_for(lambda: probe.status().mode == PositionerStatus.AUTO and len(probe.drives) > 5)
    # The setpoint restarts at 50 % and ramps 0.016 % a cycle: P = 9.6 * 0.00016 per cycle, no
    # jump.
    assert max(abs(d) for d in probe.drives[:5]) < 0.02
    assert probe.status().setpoint_pct == pytest.approx(50.0, abs=1.0)


def test_the_manual_drive_is_forwarded_in_manual_only_and_stops_with_its_owner(start):
    _, probe = start()
    manual = probe.create_publisher(Float64, MANUAL_DRIVE_TOPIC, STREAM_QOS)
    assert wait_for(lambda: probe.status() is not None)
    assert probe.set_parameters(mode='manual')[0].successful
    assert wait_for(lambda: probe.status().mode == PositionerStatus.MANUAL)

    def owner_drives(value: float) -> bool:
        manual.publish(Float64(data=value))
        return bool(probe.drives) and probe.drives[-1] == value

    assert wait_for(lambda: owner_drives(-0.3))  # forwarded (and repeated each cycle while fresh)
    probe.drives.clear()
    assert wait_for(lambda: probe.drives and probe.drives[-1] == 0.0)  # owner gone: the hold drive
    manual.publish(Float64(data=2.0))  # outside the drive range: refused
    assert probe.set_parameters(mode='out_of_service')[0].successful
    assert wait_for(lambda: probe.status().mode == PositionerStatus.OUT_OF_SERVICE)
    probe.drives.clear()
    for _ in range(20):
        manual.publish(Float64(data=-0.3))  # ignored out of service
    assert wait_for(lambda: len(probe.drives) >= 40)
    assert set(probe.drives) == {0.0}
    # Each diagnostics window counts its own; best effort may drop some of the burst.
    assert wait_for(
        lambda: (
            sum(int(values_of(d).get('rejected_manual_drives', 0)) for d in probe.diagnostics) >= 2
        ),
        3.0,
    )


@pytest.mark.parametrize('source', [ActuatorState.FAIL_SAFE, ActuatorState.CHARGE])
def test_under_another_drive_source_nothing_winds_up_and_the_return_is_bumpless(start, source):
    """The fail action (or a forcing) opens the loop: the controller's drive does not act, so an
    integral fed meanwhile would overshoot the return. The core restarts from the stem each cycle,
    and once more on the first sample back."""
    _, probe = start(kp=1.0, ti_s=1.0, tr_s=0.0)  # unsaturated: on main I grew 0.14 per 100 cycles
    probe.drive_source = source
    probe.command(80.0)  # from 25 %: a 55 % error at once
    assert wait_for(lambda: probe.status() is not None and probe.status().command_pct == 80.0)
    probe.drives.clear()
    assert wait_for(lambda: len(probe.drives) > 100)
    # Restarted at the stem each cycle: P of the step alone (no ramp) and one cycle's integral
    # (0.0014 at 2.5 ms, more for a late sample), where a loop left closed grows it by that every
    # cycle, 0.14 by now.
    assert max(probe.drives) - min(probe.drives) < 0.02
    assert probe.drives[-1] == pytest.approx(0.55, abs=0.02)
    probe.command(25.0)  # the stem: back under the controller, nothing to do
    assert wait_for(lambda: probe.status().command_pct == 25.0)
    probe.drive_source = ActuatorState.CONTROLLER
    probe.drives.clear()
    assert wait_for(lambda: len(probe.drives) > 20)
    assert max(abs(d) for d in probe.drives) < 0.01


def test_stale_input_publishes_drive_zero_and_error_then_recovers(start):
    _, probe = start()
    probe.command(80.0)
    assert wait_for(lambda: probe.drives and probe.drives[-1] == 1.0)  # far below 80 %: saturated
    probe.travel_mm = None
    assert wait_for(lambda: probe.status().stale_input)
    probe.drives.clear()
    assert wait_for(lambda: len(probe.drives) > 20)
    assert set(probe.drives) == {0.0}
    assert wait_for(
        lambda: probe.diagnostics and probe.diagnostics[-1].level == DiagnosticStatus.ERROR, 3.0
    )
    assert 'stale input' in probe.diagnostics[-1].message
    probe.travel_mm = 5.0
    assert wait_for(lambda: not probe.status().stale_input)
    assert wait_for(lambda: probe.diagnostics[-1].level != DiagnosticStatus.ERROR, 3.0)
    assert abs(probe.drives[-1]) > 0.0


def test_status_comes_every_cycle_at_rate_0_and_bad_commands_keep_the_last_good_one(start):
    _, probe = start(status_rate_hz=0.0)
    probe.command(30.0)
    assert wait_for(lambda: probe.status() is not None and probe.status().command_pct == 30.0)
    for bad in (math.nan, math.inf, 100.5, -1.0):
        probe.command(bad)
    # All four arrived and were counted as refused; only then does the last status say what was
    # kept.
    assert wait_for(
        lambda: sum(int(values_of(d)['rejected_commands']) for d in probe.diagnostics) == 4, 3.0
    )
    # a status every cycle: of a second's states, allowing for some lost on a loaded machine
    assert len(probe.statuses_of_next_states(int(RATE_HZ))) > 0.5 * RATE_HZ
    last = probe.status()
    assert (
        last.command_pct,
        last.kp,
        last.ti_s,
        last.td_s,
        last.tr_s,
        last.mode,
        last.stale_input,
    ) == (30.0, 9.6, 61.0, 0.07, 15.2, PositionerStatus.AUTO, False)
    assert (last.x1_mm, last.x2_mm, last.action) == (0.0, 20.0, PositionerStatus.DIRECT)
    assert last.travel_pct == pytest.approx(25.0) and last.error_pct == pytest.approx(
        last.setpoint_pct - 25.0
    )


def test_the_default_status_rate_is_25_hz_with_one_more_at_each_command_change(start):
    _, probe = start()
    assert wait_for(lambda: probe.status() is not None)
    assert 10 <= len(probe.statuses_of_next_states(int(RATE_HZ))) <= 30  # of a second's states
    # The first status showing a new command is stamped with the first sample after it arrived, not
    # up to a status period later: the offline step analysis starts each step there.
    before = len(probe.statuses)
    sent_ns = probe.get_clock().now().nanoseconds
    probe.command(55.0)
    assert wait_for(lambda: any(s.command_pct == 55.0 for s in probe.statuses[before:]))
    first = next(s for s in probe.statuses[before:] if s.command_pct == 55.0)
    # within a few samples (counted, not timed: a loaded machine spaces them), far fewer than the
    # 16 of a status period
    shown_ns = stamp_ns(first.header.stamp)
    # Either side of the command: the probe's timer thread stamps samples while this thread sends,
    # so the first sample the controller takes after the command may be stamped before it (seen
    # with the other core busy: 0.1 ms before).
    early_ns, late_ns = sorted((sent_ns, shown_ns))
    assert sum(early_ns < ns <= late_ns for ns in probe.sent_ns) <= 8


def test_a_repeated_or_reordered_sample_is_no_control_cycle(start):
    controller, probe = start(status_rate_hz=0.0)
    assert wait_for(lambda: probe.status() is not None)
    probe.travel_mm = None  # the probe's stream stops; this test sends its own samples
    assert wait_for(lambda: probe.status().stale_input)
    sample = stamped_state(probe, travel_mm=6.0)
    before = len(probe.statuses)
    for _ in range(5):
        probe.state_pub.publish(sample)
    assert wait_for(lambda: len(probe.statuses) > before and not probe.status().stale_input)
    # All five arrived: the four copies were counted as refused ...
    assert wait_for(
        lambda: sum(int(values_of(d)['rejected_states']) for d in probe.diagnostics) == 4, 3.0
    )
    cycles = [s for s in probe.statuses[before:] if not s.stale_input]
    assert len(cycles) == 1  # ... and ran no cycle: one fresh sample, one cycle


def test_status_rate_hz_thins_the_status_stream(start):
    _, probe = start(status_rate_hz=50.0)
    assert wait_for(lambda: probe.status() is not None)
    assert 25 <= len(probe.statuses_of_next_states(int(RATE_HZ))) <= 55  # of a second's states


@pytest.mark.parametrize('executor', ['events', 'single'])
def test_closed_loop_on_a_first_order_plant_settles_at_the_command(start, executor):
    _, plant = start(plant=True, executor=executor, kp=5.0, ti_s=0.2, td_s=0.0, tr_s=0.0)
    command = plant.create_publisher(Float64, COMMAND_TOPIC, COMMAND_QOS)
    settled_since: list[float] = []  # when the travel last came within 0.05 mm of 10 mm and stayed

    def settled_for_half_a_second() -> bool:
        command.publish(Float64(data=50.0))
        if abs(20.0 * plant.y - 10.0) > 0.05:
            settled_since.clear()
        elif not settled_since:
            settled_since.append(time.monotonic())
        return bool(settled_since) and time.monotonic() - settled_since[0] >= 0.5

    # (on a loaded machine one executor for both may starve the samples past the stale window: the
    # controller then restarts, and the loop must settle again)
    assert wait_for(settled_for_half_a_second, 10.0), 20.0 * plant.y


@pytest.mark.parametrize('trigger', ['sample', 'timer'])
def test_the_loop_runs_on_sim_time(start, trigger):
    # the probe's own stream off: samples stamped in sim time below, none with its wall clock
    controller, probe = start(
        use_sim_time=True,
        trigger=trigger,
        status_rate_hz=0.0,
        probe_travel_mm=None,
    )
    assert wait_for(
        lambda: (
            probe.state_pub.get_subscription_count() == 1
            and probe.clock_pub.get_subscription_count() == 1
        )
    )
    start_ns = 1_000 * 10**9
    sent = []
    for k in range(200):
        stamp = Time(
            sec=(start_ns + k * 2_500_000) // 10**9, nanosec=(start_ns + k * 2_500_000) % 10**9
        )
        probe.clock_pub.publish(Clock(clock=stamp))
        state = ActuatorState(travel_mm=5.0)
        state.header.stamp = stamp
        probe.state_pub.publish(state)
        sent.append(start_ns + k * 2_500_000)
        time.sleep(0.004)

    def cycle_stamps() -> list[int]:
        return [stamp_ns(s.header.stamp) for s in probe.statuses if not s.stale_input]

    # one cycle per 2.5 ms of sim time, less what discovery swallowed
    assert wait_for(lambda: len(cycle_stamps()) >= 100, 5.0), len(cycle_stamps())
    stamps = cycle_stamps()
    assert min(stamps) >= start_ns and max(stamps) <= sent[-1]
    if trigger == 'sample':
        assert set(stamps) <= set(sent)  # each cycle carries the stamp of its sample


def test_the_watchdog_runs_on_sim_time_too(start):
    _, probe = start(
        use_sim_time=True, probe_travel_mm=None
    )  # no samples: only the watchdog speaks, stale
    start_ns, end_ns = 2_000 * 10**9, 2_000 * 10**9 + 99 * 2_500_000
    assert wait_for(lambda: probe.clock_pub.get_subscription_count() == 1)
    for k in range(100):
        ns = start_ns + k * 2_500_000
        probe.clock_pub.publish(Clock(clock=Time(sec=ns // 10**9, nanosec=ns % 10**9)))
        time.sleep(0.004)

    def on_sim_time() -> list[PositionerStatus]:
        return [s for s in probe.statuses if start_ns <= stamp_ns(s.header.stamp) <= end_ns]

    # 250 ms of sim time, a watchdog tick every 25 ms, less discovery
    assert wait_for(lambda: len(on_sim_time()) >= 3, 5.0), len(on_sim_time())
    assert all(s.stale_input for s in on_sim_time())
    assert probe.drives and set(probe.drives) == {0.0}


def loop_total(probe: Probe, key: str) -> int:
    """The newest control loop status's value of ``key`` (-1 before one has it)."""
    return next(
        (int(values_of(d)[key]) for d in reversed(probe.diagnostics) if key in values_of(d)), -1
    )


def test_a_state_stamped_days_ahead_or_behind_is_refused_counted_and_runs_no_cycle(start):
    controller, probe = start(status_rate_hz=0.0)
    assert wait_for(lambda: probe.status() is not None and not probe.status().stale_input)
    forged_ns = []
    for days in (11, -11):
        forged = stamped_state(probe, travel_mm=19.0)
        forged.header.stamp.sec += days * 86400
        forged_ns.append(stamp_ns(forged.header.stamp))
        probe.state_pub.publish(forged)
    assert wait_for(lambda: loop_total(probe, 'implausible_stamps_total') == 2, 5.0), [
        values_of(d) for d in probe.diagnostics[-2:]
    ]
    counted = next(d for d in probe.diagnostics if int(values_of(d)['implausible_stamps']))
    assert counted.level == DiagnosticStatus.WARN, counted
    assert 'actuator/state refused for their stamps' in counted.message, counted.message
    # no cycle ran on them, and the real stream went on as if they never came
    assert not any(stamp_ns(s.header.stamp) in forged_ns for s in probe.statuses)
    assert not any(s.travel_pct == pytest.approx(95.0) for s in probe.statuses)
    last = len(probe.statuses)
    assert wait_for(lambda: len(probe.statuses) > last + 40)
    assert not any(s.stale_input for s in probe.statuses[last:])
    # a wider tolerance takes them: it is the parameter that refuses
    assert probe.set_parameters(stamp_tolerance_s=3600.0)[0].successful
    assert not probe.set_parameters(stamp_tolerance_s=0.0)[0].successful  # out of its range


def test_a_sensor_clock_that_goes_back_on_sim_time_restarts_the_windows_and_the_alarms_still_come(
    start,
):
    """A simulator restarted on sim time counts from 0 again, its clock with it: the windows
    restart, counted and said, and the detectors judge the new samples (here: a lost supply)."""
    controller, probe = start(use_sim_time=True, status_rate_hz=0.0, probe_travel_mm=None)
    assert wait_for(
        lambda: (
            probe.state_pub.get_subscription_count() == 1
            and probe.clock_pub.get_subscription_count() == 1
        )
    )

    def run(start_s: float, seconds: float, supply_kpa: Callable[[float], float]) -> None:
        """States at 400 Hz of sim time from ``start_s``, each with its clock tick."""
        for k in range(round(seconds * RATE_HZ)):
            t_s = start_s + k / RATE_HZ
            stamp = Time(sec=int(t_s), nanosec=round((t_s % 1) * 1e9) % 10**9)
            probe.clock_pub.publish(Clock(clock=stamp))
            state = ActuatorState(travel_mm=5.0, supply_pressure_kpa=supply_kpa(t_s))
            state.header.stamp = stamp
            probe.state_pub.publish(state)
            time.sleep(0.002)

    def supply_level() -> int:
        name = f'{probe.controller_name}: supply_pressure'
        levels = [s.level for s in probe.valve_diagnostics if s.name == name]
        return ord(levels[-1]) if levels else -1

    run(1000.0, 0.5, lambda t: 400.0)  # the first supply reading is the nominal
    assert wait_for(lambda: probe.status() is not None and probe.status().stale_input is False)
    run(0.0, 1.5, lambda t: 400.0 if t < 0.5 else 0.0)  # restarted at 0, its supply lost at 0.5 s
    assert wait_for(lambda: supply_level() == DiagnosticStatus.ERROR[0], 5.0), supply_level()
    assert wait_for(lambda: loop_total(probe, 'clock_resets_total') == 1, 5.0)
    reported = next(d for d in probe.diagnostics if int(values_of(d)['clock_resets']))
    assert reported.level == DiagnosticStatus.WARN and 'clock resets' in reported.message
    # and the watchdog, on the clock that went back, still finds samples missing
    for k in range(100):
        t_s = 1.5 + k / RATE_HZ
        probe.clock_pub.publish(Clock(clock=Time(sec=int(t_s), nanosec=round((t_s % 1) * 1e9))))
        time.sleep(0.002)
    assert wait_for(lambda: probe.status().stale_input, 5.0)


def run_main(*ros_args: str, namespace: str | None = None) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            '-m',
            'positioner_controller.controller_node',
            '--ros-args',
            '-r',
            f'__ns:={namespace or "/pc_" + uuid.uuid4().hex[:8]}',
            *ros_args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_main_exits_cleanly_on_sigint(probe, wait, namespace):
    process = run_main('-p', 'kp:=4.0', namespace=namespace)
    assert wait(lambda: probe.count_publishers(f'{namespace}/{STATUS_TOPIC}') > 0, 30.0), (
        'the node never came up'
    )
    assert process.poll() is None
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=5.0)
    assert process.returncode == 0
    assert 'Traceback' not in stderr and 'FATAL' not in stderr


def test_main_refuses_invalid_parameters_with_the_reason():
    process = run_main('-p', 'x2_mm:=0.0')
    _, stderr = process.communicate(timeout=10.0)
    assert process.returncode == 1
    assert 'x1_mm=0.0 and x2_mm=0.0 span less than 0.1 mm' in stderr


# --- valve diagnostics wiring
# -----------------------------------------------------------------------
def test_the_alarm_bits_of_positioner_status_are_the_cores_one_per_detector():
    """The core's ALARM_BITS own the bits (the core stays free of ROS); the message constants must
    match."""
    from positioner_controller.diagnostics import ALARM_BITS

    constants = {
        name: getattr(PositionerStatus, name)
        for name in dir(PositionerStatus)
        if name.startswith('ALARM_')
    }
    assert constants == {f'ALARM_{detector.upper()}': bit for detector, bit in ALARM_BITS.items()}


def test_a_bad_diagnostics_threshold_is_refused_with_the_reason_and_the_old_value_kept(start):
    controller, probe = start()
    before = controller.diagnostics
    (result,) = probe.set_parameters(
        **{'diagnostics.supply_low_fraction': 0.2}
    )  # below supply_lost_fraction 0.3
    assert (
        not result.successful and 'supply_lost_fraction < supply_low_fraction' in result.reason
    ), result.reason
    (result,) = probe.set_parameters(**{'diagnostics.deviation_band_pct': 0.0})
    assert (
        not result.successful and 'deviation_band_pct must be a finite number > 0' in result.reason
    ), result.reason
    (result,) = probe.set_parameters(
        **{'diagnostics.frozen_time_s': -1.0}
    )  # outside the descriptor's range
    assert not result.successful and result.reason
    assert probe.get_parameter_values(
        'diagnostics.supply_low_fraction',
        'diagnostics.deviation_band_pct',
        'diagnostics.frozen_time_s',
    ) == [0.85, 2.0, 0.5]
    assert controller.diagnostics is before  # the core untouched


def test_scaled_thresholds_follow_the_time_constants_and_an_explicit_value_wins(start):
    from positioner_controller.diagnostics import DiagnosticThresholds

    controller, probe = start()
    assert (
        controller.diagnostics.thresholds == DiagnosticThresholds()
    )  # not identified: the core's defaults
    assert all(
        r.successful for r in probe.set_parameters(atomically=True, t_up_s=2.0, t_down_s=3.0)
    )
    assert controller.diagnostics.thresholds == DiagnosticThresholds.for_time_constants(2.0, 3.0)
    assert controller.diagnostics.thresholds != DiagnosticThresholds()
    assert probe.set_parameters(**{'diagnostics.deviation_time_s': 5.0})[0].successful
    assert controller.diagnostics.thresholds.deviation_time_s == 5.0
    assert probe.set_parameters(t_up_s=4.0)[
        0
    ].successful  # a new identification does not override the user's
    # ... and the others follow it
    assert controller.diagnostics.thresholds == DiagnosticThresholds.for_time_constants(
        4.0, 3.0, deviation_time_s=5.0
    )
    assert (
        controller.diagnostics.thresholds.leak_time_s
        != DiagnosticThresholds.for_time_constants(2.0, 3.0).leak_time_s
    )


def test_each_detector_and_the_counters_are_statuses_beside_the_control_loop(start):
    from positioner_controller.diagnostics import ALARM_BITS

    _, probe = start()
    name = probe.controller_name
    wanted = {
        f'{name}: {detector}' for detector in (*ALARM_BITS, 'control loop', 'valve counters')
    }
    assert wait_for(
        lambda: wanted <= {s.name for s in probe.diagnostics + probe.valve_diagnostics}, 5.0
    )
    latest = {s.name: s for s in probe.valve_diagnostics}
    assert all(
        latest[f'{name}: {detector}'].level == DiagnosticStatus.OK for detector in ALARM_BITS
    )
    counters = values_of(latest[f'{name}: valve counters'])
    assert set(counters) == {'total_travel_strokes', 'total_travel_pct', 'reversals', 'alarms'}
    assert wait_for(lambda: probe.status() is not None) and probe.status().alarms == 0


def test_the_nominal_supply_is_the_first_reading_kept_across_thresholds_unless_a_parameter_says(
    start,
):
    controller, probe = start()  # the probe's own samples carry supply 0: no reading
    assert (
        wait_for(lambda: probe.status() is not None)
        and controller.diagnostics.nominal_supply_kpa is None
    )
    probe.state_pub.publish(stamped_state(probe, travel_mm=5.0, supply_pressure_kpa=400.0))
    assert wait_for(lambda: controller.diagnostics.nominal_supply_kpa == 400.0, 3.0)
    assert probe.set_parameters(**{'diagnostics.frozen_time_s': 1.0})[
        0
    ].successful  # a fresh core ...
    assert controller.diagnostics.thresholds.frozen_time_s == 1.0
    assert controller.diagnostics.nominal_supply_kpa == 400.0  # ... keeps the first reading
    assert probe.set_parameters(**{'diagnostics.supply_nominal_kpa': 600.0})[0].successful
    assert controller.diagnostics.nominal_supply_kpa == 600.0
