"""Timing of the 400 Hz loop: actuator_sim + positioner_controller as processes, as a cell runs them.

Prints, for the events executor (the nodes' default) and for the single-threaded executor (the
baseline, same run): control period p50/p99, |period - 2.5 ms| p99, missed cycles, sensor-to-drive
latency p50/p99 and the CPU of both nodes. Goals: jitter p99 <= 0.3 ms, missed < 0.1 %, CPU <= 50 %.

    python benchmarks/bench_cell_timing.py [--duration 60]
"""
from __future__ import annotations

import argparse
import os
import random
import threading
import time
import uuid

import numpy as np
import rclpy
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Float64

from positioner_bringup.cell import Cell, NodeSpec
from positioner_msgs.msg import ActuatorState, PositionerStatus
from positioner_runtime.node_main import EXECUTORS, spin_until_stopped

PERIOD_S = 0.0025
CLOCK_TICKS = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    fields = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def measure(executor: str, duration_s: float, actuator: str) -> dict[str, float]:
    namespace = f'bench_{uuid.uuid4().hex[:6]}'
    choice = ('--executor', executor)
    cell = Cell([NodeSpec('positioner_sim', 'actuator_sim', {'actuator': actuator}, 'actuator_sim.yaml', choice),
                 NodeSpec('positioner_controller', 'positioner_controller', {}, 'positioner_controller.yaml', choice)],
                namespace=namespace)
    status_stamps: list[float] = []
    state_arrivals: list[float] = []
    latencies: list[float] = []
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = rclpy.create_node('timing_probe', namespace=namespace, context=context)
    recording = threading.Event()

    def on_status(msg: PositionerStatus) -> None:
        if recording.is_set():
            status_stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    def on_state(_msg: ActuatorState) -> None:
        state_arrivals.append(time.monotonic())

    def on_drive(_msg: Float64) -> None:
        if recording.is_set() and state_arrivals:
            latencies.append(time.monotonic() - state_arrivals[-1])

    probe.create_subscription(PositionerStatus, 'positioner/status', on_status, 50)
    probe.create_subscription(ActuatorState, 'actuator/state', on_state, qos_profile_sensor_data)
    probe.create_subscription(Float64, 'actuator/drive', on_drive, 50)
    command = probe.create_publisher(Float64, 'positioner/command', 10)
    spinner = EXECUTORS['events'](context)  # the cheapest probe, so that it does not itself drop messages
    spinner.add_node(probe)
    stop = threading.Event()
    thread = threading.Thread(target=spin_until_stopped, args=(spinner, context, stop), daemon=True)
    thread.start()
    try:
        with cell:
            time.sleep(3.0)
            pids = [p.pid for p in cell.processes.values()]
            cpu0, wall0 = sum(cpu_seconds(p) for p in pids), time.monotonic()
            recording.set()
            end = time.monotonic() + duration_s
            while time.monotonic() < end:  # a 10 % staircase keeps the loop working
                command.publish(Float64(data=random.choice((30.0, 40.0, 50.0, 60.0))))
                time.sleep(2.0)
            recording.clear()
            cpu = (sum(cpu_seconds(p) for p in pids) - cpu0) / (time.monotonic() - wall0)
    finally:
        stop.set()
        thread.join(timeout=5.0)
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
    periods = np.diff(np.asarray(status_stamps))
    expected = round((status_stamps[-1] - status_stamps[0]) / PERIOD_S)
    return {'period_p50_ms': 1e3 * np.percentile(periods, 50), 'period_p99_ms': 1e3 * np.percentile(periods, 99),
            'jitter_p99_ms': 1e3 * np.percentile(np.abs(periods - PERIOD_S), 99),
            'missed_pct': 100.0 * max(0, expected - len(periods)) / expected,
            'latency_p50_ms': 1e3 * np.percentile(latencies, 50), 'latency_p99_ms': 1e3 * np.percentile(latencies, 99),
            'cpu_pct_of_core': 100.0 * cpu}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--duration', type=float, default=60.0, help='seconds per executor (default 60)')
    parser.add_argument('--actuator', default='R1-400 Polna')
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    results = {name: measure(name, args.duration, args.actuator) for name in ('events', 'single')}
    print(f'actuator_sim + positioner_controller, {args.duration:g} s each, {args.actuator}')
    print(f"{'figure':18} {'events':>10} {'single':>10} {'events/single':>14}")
    for key in results['events']:
        e, s = results['events'][key], results['single'][key]
        print(f'{key:18} {e:10.3f} {s:10.3f} {e / s if s else float("nan"):14.2f}')


if __name__ == '__main__':
    main()
