"""A flood of set points against one cell: the controller's loop while a peer publishes
``positioner/command`` as fast as one Python publisher can (paced to ``--rate``, default 20 kHz).

The cell runs as ``positioner cell`` runs it (``--layout cell``: the three nodes in one process) or
a process per node (``--layout per_node``). The flood comes from a process of its own, so that
neither the probe nor the cell shares its interpreter; it publishes values that change every
message (each one a new command) and, last, a distinct value. Figures, from the controller's own
``control loop`` statuses on ``/diagnostics`` (one a second):

* ``flood_rate_hz``: the commands per second the publisher reached;
* ``missed_pct``: missed cycles (gaps in the sensor stamps the controller saw) over the cycles it
  ran plus those it missed, during the flood, and ``quiet_missed_pct`` over the same length of time
  before it (what the loaded machine costs without a flood);
* ``cycle_rate_hz``: the cycles run per second during the flood;
* ``follows_last``: 1 if the controller's status showed the flood's last command afterwards;
* ``controller_cpu_pct``: the CPU of the controller's process (the whole cell's in layout
  ``cell``), % of one core, during the flood, and ``quiet_`` before it.

    python benchmarks/bench_command_flood.py [--duration 10] [--rate 20000] [--layout cell]

As root, ``chrt -f 10 python benchmarks/bench_command_flood.py`` runs the cell (and the probe) at
real-time priority, as a cell on a loaded host would run; the flood stays at normal priority.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import threading
import time
import uuid
from multiprocessing.connection import Connection

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from std_msgs.msg import Float64

from figures import Figure, add_json_option, write_json
from positioner_bringup.cell import Cell, cell_nodes, plant_nodes
from positioner_controller.controller_node import COMMAND_QOS
from positioner_msgs.msg import PositionerStatus
from positioner_runtime.diagnostics import values_of
from positioner_runtime.names import (
    COMMAND_TOPIC,
    CONTROLLER_NODE,
    DIAGNOSTICS_TOPIC,
    STATUS_TOPIC,
)
from positioner_runtime.node_main import EXECUTORS, spin_until_stopped

ACTUATOR = 'AT63SR5 Air Torque'
LAST_COMMAND_PCT = 37.25
"""The flood's last command: a value none of the others takes."""
MISSED_GOAL = '< 1'
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def cpu_s(pid: int) -> float:
    """User and system CPU seconds of process ``pid`` so far."""
    fields = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def flood(namespace: str, rate_hz: float, duration_s: float, conn: Connection) -> None:
    """Publish ``positioner/command`` at up to ``rate_hz`` for ``duration_s`` once a reader
    matched, then LAST_COMMAND_PCT; send (messages published, seconds taken). At normal priority
    even under ``chrt``: a peer's publisher is no real-time process of the cell's host."""
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('command_flood', namespace=namespace, context=context)
    publisher = node.create_publisher(Float64, COMMAND_TOPIC, COMMAND_QOS)
    deadline = time.monotonic() + 30.0
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    conn.send('matched')
    msg = Float64()
    sent = 0
    start = time.monotonic()
    end = start + duration_s
    period_s = 1.0 / rate_hz
    while (now := time.monotonic()) < end:
        if sent < (now - start) / period_s:  # paced, never ahead; behind: as fast as it goes
            msg.data = 40.0 + (sent % 2000) * 0.01  # every message a new command
            publisher.publish(msg)
            sent += 1
    took_s = time.monotonic() - start
    for _ in range(5):  # the last command, a few times: the controller must end on it
        publisher.publish(Float64(data=LAST_COMMAND_PCT))
        time.sleep(0.01)
    conn.send((sent, took_s))
    conn.close()
    node.destroy_node()
    rclpy.try_shutdown(context=context)


class LoopWatch:
    """The controller's ``control loop`` statuses and its positioner/status, on a probe node."""

    def __init__(self, namespace: str) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(
            f'flood_probe_{uuid.uuid4().hex[:6]}', namespace=namespace, context=self.context
        )
        self.loops: list[tuple[float, DiagnosticStatus]] = []
        self.statuses: list[PositionerStatus] = []
        self._name = f'{namespace}/{CONTROLLER_NODE}: control loop'
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, 50)
        self.node.create_subscription(PositionerStatus, STATUS_TOPIC, self.statuses.append, 10)
        executor = EXECUTORS['events'](self.context)
        executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=spin_until_stopped, args=(executor, self.context, self._stop), daemon=True
        )
        self._thread.start()

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        self.loops.extend((now, s) for s in msg.status if s.name == self._name)

    def missed(self, start_s: float, end_s: float) -> tuple[int, int]:
        """(cycles run, cycles missed) of the statuses that arrived from 1 s after ``start_s``
        (their window began after it) up to ``end_s``."""
        cycles = missed = 0
        for at_s, status in self.loops:
            if start_s + 1.0 <= at_s <= end_s:
                values = values_of(status)
                cycles += int(values['cycles'])
                missed += int(values['missed_cycles'])
        return cycles, missed

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return bool(predicate())


def pct(missed: int, cycles: int) -> float:
    return 100.0 * missed / (cycles + missed) if cycles + missed else float('nan')


def measure(layout: str, rate_hz: float, duration_s: float) -> list[Figure]:
    namespace = f'/flood_{uuid.uuid4().hex[:6]}'
    actuator = {'actuator': ACTUATOR}
    nodes = (
        plant_nodes({namespace: actuator}, hosts=1) if layout == 'cell' else cell_nodes(actuator)
    )
    watch = LoopWatch(namespace)
    try:
        with Cell(nodes, namespace=None if layout == 'cell' else namespace) as cell:
            if not wait_for(lambda: watch.statuses and not watch.statuses[-1].stale_input, 60.0):
                raise SystemExit('the cell did not come up')
            (pid,) = [
                p.pid
                for name, p in cell.processes.items()
                if name.startswith('plant_host') or 'positioner_controller' in name
            ]
            quiet_start, quiet_cpu_s = time.monotonic(), cpu_s(pid)
            time.sleep(duration_s + 1.0)
            quiet = watch.missed(quiet_start, time.monotonic())
            quiet_cpu_pct = 100 * (cpu_s(pid) - quiet_cpu_s) / (time.monotonic() - quiet_start)
            spawn = multiprocessing.get_context('spawn')
            receiver, sender = spawn.Pipe(duplex=False)
            process = spawn.Process(
                target=flood, args=(namespace, rate_hz, duration_s, sender), daemon=True
            )
            process.start()
            if not receiver.poll(60.0) or receiver.recv() != 'matched':
                raise SystemExit('the flood publisher did not start')
            flood_start, flood_cpu_s = time.monotonic(), cpu_s(pid)
            sent, took_s = receiver.recv()
            flood_end = time.monotonic()
            flood_cpu_pct = 100 * (cpu_s(pid) - flood_cpu_s) / (flood_end - flood_start)
            process.join(timeout=10.0)
            follows = wait_for(
                lambda: watch.statuses and watch.statuses[-1].command_pct == LAST_COMMAND_PCT,
                10.0,
            )
            wait_for(lambda: watch.loops and watch.loops[-1][0] > flood_end + 1.0, 5.0)
            flooded = watch.missed(flood_start, flood_end + 1.0)
    finally:
        watch.close()
    cycles, missed = flooded
    print(
        f'{layout}: flood {sent} commands in {took_s:.2f} s ({sent / took_s:.0f} Hz); '
        f'during it {cycles} cycles run, {missed} missed ({pct(missed, cycles):.2f} %); '
        f'quiet before: {quiet[0]} run, {quiet[1]} missed ({pct(quiet[1], quiet[0]):.2f} %); '
        f'follows the last command: {follows}; controller CPU {flood_cpu_pct:.0f} % of a core '
        f'(quiet: {quiet_cpu_pct:.0f} %)'
    )
    return [
        Figure(f'{layout}_flood_rate_hz', sent / took_s),
        Figure(
            f'{layout}_missed_pct',
            pct(missed, cycles),
            MISSED_GOAL,
            baseline=pct(quiet[1], quiet[0]),
        ),
        Figure(f'{layout}_cycle_rate_hz', cycles / (flood_end + 1.0 - flood_start - 1.0)),
        Figure(f'{layout}_follows_last', float(follows), '== 1'),
        Figure(f'{layout}_controller_cpu_pct', flood_cpu_pct, baseline=quiet_cpu_pct),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=10.0, help='flood length, s')
    parser.add_argument('--rate', type=float, default=20000.0, help='commands per second')
    parser.add_argument('--layout', choices=('cell', 'per_node', 'both'), default='cell')
    add_json_option(parser)
    options = parser.parse_args()
    layouts = ('cell', 'per_node') if options.layout == 'both' else (options.layout,)
    figures = [f for layout in layouts for f in measure(layout, options.rate, options.duration)]
    for figure in figures:
        print(f'{figure.name:28s} {figure.value:10.3f}  {figure.goal}')
    write_json(options.json, figures)


if __name__ == '__main__':
    main()
