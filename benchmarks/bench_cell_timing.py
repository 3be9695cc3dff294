"""Timing and cost of one cell's 400 Hz loop, seen from outside: actuator_sim,
positioner_controller and positioner_autotune as processes, as ``positioner cell`` runs them.

A probe takes every ``actuator/state`` and ``actuator/drive`` with its message info: the
publisher's source stamp (when the message went out) and the probe's receive stamp (when the
transport had it). It polls them every 10 ms from a thread of its own rather than being woken 800
times a second by an executor, so that it loads the two cores it measures as little as it can.
Figures:

* state period p99 and |state period - 2.5 ms| p99, received and at the publisher: how even the
  sensor clock is;
* state-to-drive latency p50/p99: from a state's arrival to the next drive's arrival at the probe
  (both cross the same transport, so this is the controller's reaction, not the probe's), and p99
  between the two publishers' stamps;
* drive period |dev| p99, received and at the publisher, and missed cycles (drives fewer than 2.5
  ms
  periods of the window);
* the machine's floor: a process of its own that only sleeps to 400 Hz absolute deadlines, as the
  sensor clock does, during the same window: its period |dev| p99 is what one wake-up costs here,
  and the drive crosses at least two (the sensor clock's, then the controller's on the state's
  arrival);
* late drive steps, from the simulator's own diagnostics: the share of its steps that ran on an
  older drive than the one computed from the state before (the loop the virtual-time lab models
  exactly);
* CPU, % of one core: the idle cell (AUTO, no command) per process and in all, and the cell during
  a staircase of 10 % command steps every 2 s; first unobserved (the probe reads neither stream:
  the cell's own cost), then ``observed_*`` with the probe taking both 400 Hz streams, which the
  publishers then hand across a process boundary (what any recorder or viewer costs the cell).

Measured: the cell as ``positioner cell`` runs it (``cell``: the three nodes in one process, the
controller's default loop, ``trigger: sample`` and status at 25 Hz), and the same nodes a process
each (``per_node``, as ``ros2 launch positioner_bringup cell.launch.py`` runs them). ``--baseline``
also measures, in the same run, the loop of a free-running 400 Hz controller timer with a status
every cycle, a process per node (``trigger: timer``, ``status_rate_hz: 0``), and prints the ratios
to it. Goals (issue 13): latency p99 <= 0.5 ms, drive |dev| p99 <= 0.3 ms, missed < 0.1 %, idle
cell <= 15 % of a core, stepping <= 20 %, idle autotune <= 1 %.

    python benchmarks/bench_cell_timing.py [--duration 30] [--idle 10] [--baseline]
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import random
import threading
import time
import uuid
from multiprocessing.connection import Connection

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

from figures import Figure, add_json_option, write_json

from positioner_bringup.cell import Cell, NodeSpec, cell_nodes, plant_nodes
from positioner_msgs.msg import ActuatorState
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    DRIVE_TOPIC,
    SIM_NODE,
    STATE_TOPIC,
)
from positioner_runtime.node_main import EXECUTORS, spin_until_stopped
from positioner_runtime.polled import PolledSubscription

PERIOD_S = 0.0025
POLL_PERIOD_S = 0.01
POLLED_QOS = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)
"""Best effort as the streams' sensor-data QoS, deep enough for a poll that comes a whole second
late."""
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')
GOALS = {
    'latency_p99_ms': '<= 0.5',
    'drive_dev_p99_ms': '<= 0.3',
    'missed_pct': '< 0.1',
    'idle_cpu_cell_pct': '<= 15',
    'stepping_cpu_cell_pct': '<= 20',
}
"""Issue 13's goals for one cell, as ``positioner cell`` runs it (layout ``cell``)."""
IDLE_AUTOTUNE_GOAL = ('idle_cpu_positioner_autotune_pct', '<= 1')
"""The idle autotune's goal, measurable where it has a process of its own (layout ``per_node``)."""


def cpu_seconds(pid: int) -> float:
    fields = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


class _Probe:
    """Stamps of states and drives, (sent, received) in s, polled from a thread of its own (the
    events executor cannot hand a callback its message info); diagnostics and commands on the
    events executor."""

    def __init__(self, namespace: str) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('timing_probe', namespace=namespace, context=self.context)
        self.states: list[tuple[float, float]] = []
        self.drives: list[tuple[float, float]] = []
        self.sim_steps = self.late_drive_steps = 0
        self.recording = threading.Event()
        self.arrived = threading.Event()
        self._sim_name = f'/{namespace}/{SIM_NODE}'
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 50)
        self.command = self.node.create_publisher(Float64, COMMAND_TOPIC, 10)
        self._executor = EXECUTORS['events'](self.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=spin_until_stopped, args=(self._executor, self.context, self._stop), daemon=True
        )
        self._thread.start()
        self._streams: list[tuple[PolledSubscription, list[tuple[float, float]]]] = []
        self._poller = threading.Thread(target=self._poll, name='timing_probe_poll', daemon=True)

    def watch(self) -> None:
        """Take both 400 Hz streams from now on (until then the probe costs the cell nothing but
        discovery)."""
        self._streams = [
            (PolledSubscription(self.node, ActuatorState, STATE_TOPIC, POLLED_QOS), self.states),
            (PolledSubscription(self.node, Float64, DRIVE_TOPIC, POLLED_QOS), self.drives),
        ]
        self._poller.start()

    def _poll(self) -> None:
        while not self._stop.wait(POLL_PERIOD_S):
            for subscription, stamps in self._streams:
                while (taken := subscription.take_with_info()) is not None:
                    if stamps is self.states:
                        self.arrived.set()
                    if self.recording.is_set():
                        info = taken[1]
                        stamps.append(
                            (info['source_timestamp'] * 1e-9, info['received_timestamp'] * 1e-9)
                        )

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if self.recording.is_set() and status.name.startswith(self._sim_name):
                values = values_of(status)
                self.sim_steps += int(values.get('steps', 0))
                self.late_drive_steps += int(values.get('late_drive_steps', 0))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        if self._poller.is_alive():
            self._poller.join(timeout=5.0)
        for subscription, _ in self._streams:
            subscription.destroy()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _sleep_to_deadlines(seconds: float, conn: Connection) -> None:
    """Sleep to 400 Hz absolute deadlines for ``seconds``, as the sensor clock does, and send how
    late each wake-up was (s)."""
    wait = threading.Event().wait
    lateness = []
    deadline = time.monotonic()
    end = deadline + seconds
    while deadline < end:
        deadline += PERIOD_S
        delay_s = deadline - time.monotonic()
        if delay_s > 0.0:
            wait(delay_s)
        lateness.append(time.monotonic() - deadline)
    conn.send(lateness)
    conn.close()


class WakeFloor:
    """:func:`_sleep_to_deadlines` in a process of its own: the machine's floor under whatever else
    runs meanwhile, measured from :meth:`start` to :meth:`lateness_s`."""

    def __init__(self, seconds: float) -> None:
        spawn = multiprocessing.get_context('spawn')
        self._receiver, sender = spawn.Pipe(duplex=False)
        self._process = spawn.Process(
            target=_sleep_to_deadlines, args=(seconds, sender), daemon=True
        )

    def start(self) -> WakeFloor:
        self._process.start()
        return self

    def lateness_s(self) -> np.ndarray:
        """How late each wake-up was, once the process has slept its seconds."""
        lateness = np.asarray(self._receiver.recv())
        self._process.join()
        return lateness

    @staticmethod
    def dev_p99_ms(lateness_s: np.ndarray) -> float:
        return _dev_p99_ms(np.arange(len(lateness_s)) * PERIOD_S + lateness_s)

    @staticmethod
    def late_p99_ms(lateness_s: np.ndarray) -> float:
        return 1e3 * float(np.percentile(lateness_s, 99))


def _dev_p99_ms(stamps_s: np.ndarray) -> float:
    return 1e3 * float(np.percentile(np.abs(np.diff(stamps_s) - PERIOD_S), 99))


def _latencies_s(states_s: np.ndarray, drives_s: np.ndarray) -> np.ndarray:
    """Each drive's delay after the latest state before it."""
    answered = np.searchsorted(states_s, drives_s, side='right') - 1
    return (drives_s - states_s[np.maximum(answered, 0)])[answered >= 0]


def _cpu_pct(pids: dict[str, int], seconds: float, during=None) -> dict[str, float]:
    """CPU of each process over ``seconds`` (running ``during()`` meanwhile, if given), % of one
    core."""
    before, wall = {n: cpu_seconds(p) for n, p in pids.items()}, time.monotonic()
    end = wall + seconds
    while time.monotonic() < end:
        if during is not None:
            during()
        time.sleep(min(2.0, max(0.0, end - time.monotonic())))
    elapsed = time.monotonic() - wall
    return {n: 100.0 * (cpu_seconds(p) - before[n]) / elapsed for n, p in pids.items()}


def layout(name: str, namespace: str, actuator: str) -> tuple[list[NodeSpec], str | None]:
    """The processes of a measured cell, and the namespace the Cell gives them (None: a host names
    its nodes)."""
    if name == 'cell':
        return plant_nodes({namespace: {'actuator': actuator}}, hosts=1), None
    simulator, controller, autotune = cell_nodes({'actuator': actuator})
    loop = {'per_node': {}, 'timer': {'trigger': 'timer', 'status_rate_hz': 0.0}}[name]
    return [simulator, dataclasses.replace(controller, parameters=loop), autotune], namespace


def measure(name: str, duration_s: float, idle_s: float, actuator: str) -> dict[str, float]:
    namespace = f'bench_{uuid.uuid4().hex[:6]}'
    nodes, cell_namespace = layout(name, namespace, actuator)
    probe = _Probe(namespace)
    try:
        with Cell(nodes, namespace=cell_namespace) as cell:
            deadline = time.monotonic() + 30.0
            while probe.node.count_publishers(DRIVE_TOPIC) < 1 and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(3.0)
            pids = {process.split('/')[-1]: p.pid for process, p in cell.processes.items()}

            def step() -> None:
                probe.command.publish(Float64(data=random.choice((30.0, 40.0, 50.0, 60.0))))

            idle = _cpu_pct(pids, idle_s)
            stepping = _cpu_pct(pids, duration_s, during=step)
            probe.watch()
            if not probe.arrived.wait(30.0):
                raise RuntimeError(f'{name}: no actuator/state reached the probe within 30 s')
            observed_idle = _cpu_pct(pids, idle_s)
            floor = WakeFloor(duration_s).start()
            probe.recording.set()
            observed_stepping = _cpu_pct(pids, duration_s, during=step)
            probe.recording.clear()
            lateness_s = floor.lateness_s()
    finally:
        probe.close()
    states, drives = np.asarray(probe.states), np.asarray(probe.drives)  # columns: sent, received
    sent, received = 0, 1
    state_periods = np.diff(states[:, received])
    latencies = _latencies_s(states[:, received], drives[:, received])
    expected = round((drives[-1, sent] - drives[0, sent]) / PERIOD_S)
    ms = 1e3
    return {
        'state_period_p99_ms': ms * np.percentile(state_periods, 99),
        'state_dev_p99_ms': _dev_p99_ms(states[:, received]),
        'state_dev_sent_p99_ms': _dev_p99_ms(states[:, sent]),
        'state_gap_max_ms': ms * state_periods.max(),
        'latency_p50_ms': ms * np.percentile(latencies, 50),
        'latency_p99_ms': ms * np.percentile(latencies, 99),
        'latency_sent_p99_ms': ms
        * np.percentile(_latencies_s(states[:, sent], drives[:, sent]), 99),
        'drive_dev_p99_ms': _dev_p99_ms(drives[:, received]),
        'drive_dev_sent_p99_ms': _dev_p99_ms(drives[:, sent]),
        'wake_floor_dev_p99_ms': WakeFloor.dev_p99_ms(lateness_s),
        'wake_floor_late_p99_ms': WakeFloor.late_p99_ms(lateness_s),
        'missed_pct': 100.0 * max(0, expected - len(drives) + 1) / expected,
        'late_drive_steps_pct': 100.0 * probe.late_drive_steps / max(1, probe.sim_steps),
        **{f'idle_cpu_{process}_pct': cpu for process, cpu in idle.items()},
        'idle_cpu_cell_pct': sum(idle.values()),
        'stepping_cpu_cell_pct': sum(stepping.values()),
        'observed_idle_cpu_cell_pct': sum(observed_idle.values()),
        'observed_stepping_cpu_cell_pct': sum(observed_stepping.values()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument(
        '--duration', type=float, default=30.0, help='seconds of steps per loop (default 30)'
    )
    parser.add_argument(
        '--idle', type=float, default=10.0, help='seconds idle per loop (default 10)'
    )
    parser.add_argument('--actuator', default='R1-400 Polna')
    parser.add_argument(
        '--baseline',
        action='store_true',
        help='also measure the free-running timer loop with a status every cycle, same run',
    )
    add_json_option(parser)
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    layouts = ('cell', 'per_node', 'timer') if args.baseline else ('cell', 'per_node')
    alone_s = WakeFloor(args.idle).start().lateness_s()
    results = {name: measure(name, args.duration, args.idle, args.actuator) for name in layouts}
    print(
        f'one cell ({args.actuator}): {args.idle:g} s idle, then {args.duration:g} s of steps, '
        'unobserved, then '
        f'both again observed (the timing figures), per layout; '
        f'load average {os.getloadavg()[0]:.2f}'
    )
    print(
        f'wake floor with no cell running: period |dev| p99 {WakeFloor.dev_p99_ms(alone_s):.3f} '
        'ms, '
        f'lateness p99 {WakeFloor.late_p99_ms(alone_s):.3f} ms'
    )
    print(
        f"{'figure':34}"
        + ''.join(f'{name:>10}' for name in layouts)
        + ('   cell/timer' if args.baseline else '')
    )
    for key in dict.fromkeys(key for result in results.values() for key in result):
        row = [results[name].get(key) for name in layouts]
        ratio = (
            f'{row[0] / row[-1]:13.2f}' if args.baseline and row[0] is not None and row[-1] else ''
        )
        print(
            f'{key:34}'
            + ''.join(f'{value:10.3f}' if value is not None else f'{"-":>10}' for value in row)
            + ratio
        )
    timer = results.get('timer', {})
    autotune_key, autotune_goal = IDLE_AUTOTUNE_GOAL
    write_json(
        args.json,
        [
            *(
                Figure(f'cell timing: {key}', results['cell'][key], goal, timer.get(key))
                for key, goal in GOALS.items()
            ),
            Figure(
                'cell timing: wake_floor_dev_p99_ms (beside the cell)',
                results['cell']['wake_floor_dev_p99_ms'],
            ),
            Figure(
                f'cell timing, per node: {autotune_key}',
                results['per_node'][autotune_key],
                autotune_goal,
                timer.get(autotune_key),
            ),
        ],
    )


if __name__ == '__main__':
    main()
