"""Cost of simulated time to the autotune node: an idle autotune while a 400 Hz /clock runs.

One process publishes /clock at ``--rate`` (the simulator's 400 Hz; 800 at real-time factor 2).
Then, one after the other, in a process each: the baseline, a plain node with ``use_sim_time`` on
the multi-threaded executor the autotune spins on (its own /clock subscription there, as rclpy
makes it), and the installed autotune node, whose sampler receives /clock on the events executor
(`positioner_runtime.node_main.receive_clock_on`). Each runs idle for ``--duration`` s after a 2 s
warm-up, and prints its CPU (process time over wall time), the spins of its executor per second and
where its clock stands (simulated seconds: the clock was followed). Prints the ratio autotune /
baseline. It runs on a ROS domain of its own (``--domain``), as its /clock would reach every node
of the graph. Run: ``source ./env.sh && python benchmarks/bench_sim_time.py [--rate 400]
[--duration 10] [--domain 97]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

from figures import Figure, add_json_option, write_json


def publish_clock(rate_hz: float, duration_s: float) -> None:
    """Role `clock`: /clock at rate_hz on a fixed schedule, simulated time = wall time since
    start."""
    import rclpy
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock

    rclpy.init()
    node = rclpy.create_node('bench_clock')
    publisher = node.create_publisher(Clock, '/clock', 10)
    started, sent = time.perf_counter(), 0
    while (t_s := sent / rate_hz) < duration_s:
        delay_s = started + t_s - time.perf_counter()
        if delay_s > 0:
            time.sleep(delay_s)
        publisher.publish(Clock(clock=Time(sec=int(t_s), nanosec=int(t_s % 1.0 * 1e9))))
        sent += 1


def run_idle(role: str, duration_s: float) -> None:
    """Role `baseline` or `autotune`: spin the node idle as its process would; print the figures as
    JSON."""
    import rclpy
    from rclpy.parameter import Parameter

    from positioner_runtime.node_main import EXECUTORS

    rclpy.init()
    sim_time = [Parameter('use_sim_time', value=True)]
    from positioner_autotune.autotune_node import (
        EXECUTOR,
        AutotuneNode,
    )  # both spin on the autotune's executor

    if role == 'autotune':
        node = AutotuneNode(parameter_overrides=sim_time)
    else:
        node = rclpy.create_node('bench_baseline', parameter_overrides=sim_time)
        node.create_timer(1.0, lambda: None)  # the autotune's diagnostics timer
    executor = EXECUTORS[EXECUTOR](rclpy.get_default_context())
    executor.add_node(node)
    warm_until = time.monotonic() + 2.0
    while time.monotonic() < warm_until:
        executor.spin_once(timeout_sec=0.1)
    cpu0, wall0, spins = time.process_time(), time.monotonic(), 0
    while time.monotonic() < wall0 + duration_s:
        executor.spin_once(timeout_sec=0.1)
        spins += 1
    wall_s = time.monotonic() - wall0
    print(
        json.dumps(
            {
                'cpu_pct': 100.0 * (time.process_time() - cpu0) / wall_s,
                'spins_per_s': spins / wall_s,
                'clock_s': node.get_clock().now().nanoseconds * 1e-9,
            }
        ),
        flush=True,
    )
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rate', type=float, default=400.0, help='/clock rate, Hz')
    parser.add_argument('--duration', type=float, default=10.0, help='idle window of each node, s')
    parser.add_argument('--domain', type=int, default=97, help='ROS_DOMAIN_ID of the benchmark')
    parser.add_argument(
        '--role', choices=('clock', 'baseline', 'autotune'), help=argparse.SUPPRESS
    )
    add_json_option(parser)
    options = parser.parse_args()
    if options.role == 'clock':
        publish_clock(options.rate, 2 * (options.duration + 10.0))
        return 0
    if options.role:
        run_idle(options.role, options.duration)
        return 0
    env = {**os.environ, 'ROS_DOMAIN_ID': str(options.domain)}
    clock = subprocess.Popen(
        [
            sys.executable,
            __file__,
            '--role',
            'clock',
            '--rate',
            str(options.rate),
            '--duration',
            str(options.duration),
        ],
        env=env,
    )
    try:
        figures = {}
        for role in ('baseline', 'autotune'):
            done = subprocess.run(
                [sys.executable, __file__, '--role', role, '--duration', str(options.duration)],
                capture_output=True,
                text=True,
                check=True,
                env=env,
            )
            figures[role] = json.loads(done.stdout.strip().splitlines()[-1])
            print(
                f"{role:9s} CPU {figures[role]['cpu_pct']:5.1f} %  executor spins "
                f"{figures[role]['spins_per_s']:7.0f}/s  "
                f"clock at {figures[role]['clock_s']:.2f} s (simulated)"
            )
    finally:
        clock.kill()
        clock.wait()
    print(
        f"/clock {options.rate:g} Hz: autotune / baseline CPU = "
        f"{figures['autotune']['cpu_pct'] / max(figures['baseline']['cpu_pct'], 1e-9):.2f}"
    )
    write_json(
        options.json,
        [
            Figure(
                f'idle autotune on a {options.rate:g} Hz /clock, CPU %',
                figures['autotune']['cpu_pct'],
                baseline=figures['baseline']['cpu_pct'],
            )
        ],
    )
    return 0


if __name__ == '__main__':
    sys.exit(main())
