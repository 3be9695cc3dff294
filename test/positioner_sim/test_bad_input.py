"""actuator_sim under bad input: it refuses or clips it with a reason, keeps its state and keeps
simulating.

What test_actuator_sim_node.py already shows (a NaN drive ignored, fault_supply_factor 2.0 refused,
the read-only actuator) is not repeated here.
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from polling import wait_for
from std_msgs.msg import Float64

from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import DIAGNOSTICS_TOPIC, DRIVE_TOPIC, SIM_NODE, STATE_TOPIC
from positioner_runtime.timestamps import stamp_s
from positioner_msgs.msg import ActuatorState
from positioner_sim.actuator_sim_node import MAX_CATCH_UP_STEPS
from positioner_sim.fail_safe import DEFAULT_DRIVE_TIMEOUT_S, DEFAULT_FORCING_LEASE_S

pytestmark = pytest.mark.ros

ACTUATOR = 'AT63SR5 Air Torque'  # the smallest chamber: the stiffest equations of Table 1
RATE_HZ = 400.0
# Deep enough for a catch-up burst (up to 400 states at once); best effort like the publisher.
BURST_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


class Sim:
    """A running actuator_sim and what it publishes."""

    def __init__(self, process, probe, namespace: str, services) -> None:
        self.process, self.namespace, self.services = (
            process,
            namespace,
            services(probe, namespace),
        )
        self.probe, self.held, self.driving = probe, Float64(data=math.nan), None
        self.states: list[tuple[float, ActuatorState]] = []
        # (arrival, the status's values, when it was sent: the array's stamp, the simulator's
        # wall clock)
        self.diagnostics: list[tuple[float, dict[str, str], float]] = []
        self.levels: list[tuple[bytes, str]] = []  # each status's level and message
        probe.create_subscription(
            ActuatorState,
            f'{namespace}/{STATE_TOPIC}',
            lambda msg: self.states.append((time.monotonic(), msg)),
            BURST_QOS,
        )
        probe.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 10)
        self.drive = probe.create_publisher(Float64, f'{namespace}/{DRIVE_TOPIC}', 10)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        sent_s = stamp_s(msg.header.stamp)
        for status in msg.status:
            if status.name.startswith(f'{self.namespace}/{SIM_NODE}'):
                self.diagnostics.append((time.monotonic(), values_of(status), sent_s))
                self.levels.append((status.level, status.message))

    def keep_driving(self, drive: float, period_s: float = 0.02) -> None:
        """Publish ``drive`` every ``period_s`` from now on, as a live controller does (a drive
        older than the simulator's drive_timeout_s de-energises its I/P)."""
        if self.held.data == drive:
            return
        self.held = Float64(data=drive)
        if self.driving is None:
            self.driving = self.probe.create_timer(period_s, lambda: self.drive.publish(self.held))

    def set(self, name: str, value):
        return self.services.set_parameters(SIM_NODE, Parameter(name, value=value))[0]

    def get(self, *names: str) -> list:
        return self.services.get_parameters(SIM_NODE, *names)

    def rate_hz(self, over_s: float = 1.0) -> float:
        """States per second of the simulator's own clock, over the next over_s of its stamps.

        Measured from the header stamps, not from the arrival times: a probe that falls behind on a
        busy machine takes a backlog in at once, which would read as a rate above 400 Hz. That the
        stamps keep pace with wall time is the diagnostics' sim_time_s check."""
        start = len(self.states)
        assert wait_for(lambda: len(self.states) > start)
        first_s = stamp_s(self.states[start][1].header.stamp)
        assert wait_for(
            lambda: stamp_s(self.states[-1][1].header.stamp) >= first_s + over_s, 10.0 * over_s
        )
        stamps_s = [stamp_s(msg.header.stamp) for _, msg in self.states[start:]]
        return (len(stamps_s) - 1) / (stamps_s[-1] - stamps_s[0])

    def diagnostics_after(self, t_s: float) -> list[tuple[float, dict[str, str], float]]:
        """The diagnostics that arrived after monotonic time ``t_s``."""
        return [d for d in self.diagnostics if d[0] > t_s]


@pytest.fixture
def sim(launch, fast_probe, namespace, wait, services) -> Sim:
    process = launch(
        'positioner_sim', 'actuator_sim', '-p', f'actuator:={ACTUATOR}', namespace=namespace
    )
    running = Sim(process, fast_probe, namespace, services)
    assert wait(lambda: len(running.states) > 10, 20.0), 'actuator_sim published nothing'
    return running


def test_non_finite_drives_are_ignored_and_counted_and_out_of_range_ones_clipped(sim, wait):
    sim.keep_driving(0.25)
    assert wait(lambda: sim.states[-1][1].drive == 0.25)
    for bad in (math.inf, -math.inf, math.nan):
        sim.drive.publish(Float64(data=bad))
    # All three arrived and were counted; a state published after that still carries the last good
    # drive.
    assert wait(
        lambda: sim.diagnostics and sim.diagnostics[-1][1]['bad_drive_messages'] == '3', 3.0
    )
    counted = len(sim.states)
    assert wait(lambda: len(sim.states) > counted)
    assert sim.states[-1][1].drive == 0.25
    sim.keep_driving(7.0)
    assert wait(lambda: sim.states[-1][1].drive == 1.0)
    sim.keep_driving(-1e300)
    assert wait(lambda: sim.states[-1][1].drive == -1.0)
    assert sim.process.poll() is None


def test_a_second_writer_of_either_stream_is_a_warning_until_it_goes(sim, fast_probe, wait):
    """A cell is one writer of actuator/state (its simulator) and one of actuator/drive (here the
    probe, as the controller): a second of either (a cell started twice in one namespace, a peer)
    is counted and warned about, and the warning ends with it."""

    def writers() -> tuple[str, str] | None:
        values = sim.diagnostics[-1][1] if sim.diagnostics else {}
        return values.get('state_publishers'), values.get('drive_publishers')

    assert wait(lambda: writers() == ('1', '1') and sim.levels[-1][0] == DiagnosticStatus.OK, 10.0)
    second_sim = fast_probe.create_publisher(
        ActuatorState, f'{sim.namespace}/{STATE_TOPIC}', BURST_QOS
    )
    second_controller = fast_probe.create_publisher(Float64, f'{sim.namespace}/{DRIVE_TOPIC}', 10)
    assert wait(lambda: writers() == ('2', '2'), 10.0), sim.diagnostics[-1:]
    level, message = sim.levels[-1]
    assert level == DiagnosticStatus.WARN, message
    assert '2 publishers of actuator/state, not one' in message, message
    assert '2 publishers of actuator/drive, not one' in message, message
    fast_probe.destroy_publisher(second_sim)
    fast_probe.destroy_publisher(second_controller)
    assert wait(lambda: writers() == ('1', '1') and sim.levels[-1][0] == DiagnosticStatus.OK, 10.0)


DOUBLE_PARAMETERS = {  # name: (default, values its descriptor or the model refuses)
    'publish_rate_hz': (400.0, [0.0, 2001.0]),
    'real_time_factor': (1.0, [0.0, 21.0]),
    'fault_supply_factor': (1.0, [-0.1, 1.1]),
    'fault_noise_factor': (1.0, [-1.0, 1001.0]),
    # 2 dm3/(s bar) is inside the descriptor's range but too fast to integrate for this chamber.
    'fault_leak_dm3_s_bar': (0.0, [-0.5, 11.0, 2.0]),
    'fault_breakaway_factor': (
        1.0,
        [0.5, 11.0],
    ),  # less than the sliding friction, or past any packing
    'drive_timeout_s': (DEFAULT_DRIVE_TIMEOUT_S, [0.0, 11.0]),
    'forcing_lease_s': (DEFAULT_FORCING_LEASE_S, [0.05, 61.0]),
}
BOOL_PARAMETERS = ('fault_stuck', 'fault_frozen_sensor')
READ_ONLY = {
    'actuator': 'R250 Polna',
    'stroke_mm': 20.0,
    'area_cm2': 31.2,
    'volume_dm3': 0.1,
    'supply_kpa': 600.0,
    'bench_kpa': [20.0, 100.0],
    'action': 'reverse',
    'seed': 3,
    'noise': False,
    'publish_clock': True,
}


def test_every_parameter_refuses_bad_values_with_a_reason_and_keeps_its_own(sim):
    refused = []
    for name, (_, values) in DOUBLE_PARAMETERS.items():
        for value in [*values, math.nan, math.inf, -math.inf, 'fast', 2, True]:
            refused.append((name, value, sim.set(name, value)))
    for name in BOOL_PARAMETERS:
        for value in ('yes', 1, 1.0):
            refused.append((name, value, sim.set(name, value)))
    for name, value in READ_ONLY.items():
        refused.append((name, value, sim.set(name, value)))
    for name, value, result in refused:
        assert not result.successful and result.reason, (name, value)
    reasons = {(name, repr(value)): result.reason for name, value, result in refused}
    assert 'not stable' in reasons['fault_leak_dm3_s_bar', '2.0'], reasons[
        'fault_leak_dm3_s_bar', '2.0'
    ]
    assert all('read-only' in reasons[name, repr(value)] for name, value in READ_ONLY.items())

    assert sim.get(*DOUBLE_PARAMETERS, *BOOL_PARAMETERS) == [
        d for d, _ in DOUBLE_PARAMETERS.values()
    ] + [False, False]
    assert sim.process.poll() is None
    assert sim.rate_hz() == pytest.approx(RATE_HZ, rel=0.1)
    assert sim.set(
        'fault_leak_dm3_s_bar', 0.5
    ).successful  # a leak the sub-step can integrate is taken


@pytest.mark.parametrize(
    ('argument', 'named'),
    [
        ('publish_rate_hz:=0.0', 'publish_rate_hz'),
        ('publish_rate_hz:=400', 'publish_rate_hz'),  # an integer for a double
        ('fault_supply_factor:=.nan', 'fault_supply_factor'),
        ('fault_stuck:=sometimes', 'fault_stuck'),
        ('seed:=-3', 'seed'),
        ('actuator:=Nope', "'Nope'"),
    ],
)
def test_a_bad_start_up_parameter_exits_1_with_one_line_naming_it(
    launch, namespace, one_line_exit, argument, named
):
    assert named in one_line_exit(
        launch('positioner_sim', 'actuator_sim', '-p', argument, namespace=namespace)
    )


@pytest.mark.parametrize('stall_s', [0.5, 1.5])
def test_a_stalled_simulator_catches_up_to_1_s_in_full_drops_the_rest_and_carries_on_in_real_time(
    sim, wait, stall_s
):
    """A process stopped for a while (an overloaded host, a debugger) owes 400 states a second of
    it. Up to the catch-up cap of 400 (1 s) it publishes them all at once, each stamped with the
    instant it stands for, the valve moving on meanwhile; it drops the lag beyond the cap, and goes
    on at 400 Hz with simulated time = wall time."""
    assert wait(lambda: sim.diagnostics, 5.0)
    before = sim.diagnostics[-1][1]
    first_state = len(sim.states)
    stopped_stamp_s = stamp_s(sim.states[-1][1].header.stamp)
    sim.process.send_signal(signal.SIGSTOP)
    time.sleep(stall_s)  # the stall itself
    sim.process.send_signal(signal.SIGCONT)
    resumed_s = time.monotonic()
    # Four diagnostics (1 Hz) published since: the first may have gone out amid the catch-up, the
    # three after it time the simulator's clock over 2 s of the resumed run.
    assert wait(
        lambda: len(sim.diagnostics_after(resumed_s)) >= 4 or sim.process.poll() is not None, 20.0
    )
    assert sim.process.poll() is None, sim.process.communicate()[0][-2000:]
    # Timed by when the simulator sent them, not by their arrival: the probe, busy with the
    # catch-up's burst of states, may take one late (seen: a rate of 1.2 read off arrivals).
    (_, first, t0), _, (_, last, t1) = sim.diagnostics_after(resumed_s)[1:4]
    sim_rate = (float(last['sim_time_s']) - float(first['sim_time_s'])) / (t1 - t0)
    assert sim_rate == pytest.approx(1.0, abs=0.05)
    dropped = int(last['steps_dropped']) - int(before['steps_dropped'])
    owed = stall_s * RATE_HZ
    if (
        owed < MAX_CATCH_UP_STEPS - 40
    ):  # a margin for a stop that lasted longer than asked on a loaded machine
        assert dropped == 0, dropped
    else:
        assert owed - MAX_CATCH_UP_STEPS - 20 <= dropped <= owed - MAX_CATCH_UP_STEPS + 80, dropped
    assert sim.rate_hz() == pytest.approx(RATE_HZ, rel=0.1)
    states = sim.states[first_state:]
    stamps_ns = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in states])
    arrivals_s = np.array([t for t, _ in states])
    burst = (
        np.diff(arrivals_s) < 1e-3
    )  # states that came far faster than the sensor clock's 2.5 ms
    assert np.count_nonzero(burst) >= 0.5 * min(owed, MAX_CATCH_UP_STEPS), 'no catch-up burst seen'
    # Never two states of one instant, in the burst or elsewhere: they stay 2.5 ms of stamps apart.
    assert np.diff(stamps_ns).min() >= 2.4e6, np.diff(stamps_ns)[burst][:10]
    # What was caught up went out: the states of the stall's instants arrived (less a few a loaded
    # probe lost).
    caught_up = np.count_nonzero(
        (stamps_ns > stopped_stamp_s * 1e9) & (stamps_ns <= (stopped_stamp_s + stall_s) * 1e9)
    )
    assert caught_up >= 0.9 * (min(owed, MAX_CATCH_UP_STEPS) - 40), caught_up
